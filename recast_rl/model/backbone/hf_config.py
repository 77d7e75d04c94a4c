"""The Hugging Face encoder as plain config values: what a recipe names, what a checkpoint records.

``HFEncoderConfig`` says which Qwen-VL checkpoint to read (``name_or_path``), in which dtype, what of it is
trained (``train``: ``none`` keeps the backbone frozen, ``all`` fine-tunes it as the paper does, ``lora``
trains low-rank adapters through ``peft``) and how it meets the observation (cameras, image size, prompt).
``build_hf_encoder`` turns it into an :class:`HFVisionLanguageEncoder`, loading nothing from the network
unless ``name_or_path`` is a hub id (``owner/name``) that is not a local directory.

``backbone_entries`` / ``backbone_sha256`` name and fingerprint the backbone weights a checkpoint does not
hold (a frozen backbone, or a LoRA run's base weights): the checkpoint references them by path and
checksum instead of copying gigabytes (recast_rl/checkpoint.py).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from recast_rl.core.validation import is_positive_int, require
from recast_rl.model.backbone.hf import HFVisionLanguageEncoder, QwenVLImagePreprocessing, _require_transformers

logger = logging.getLogger(__name__)

DTYPES: dict[str, torch.dtype] = {"float32": torch.float32, "bfloat16": torch.bfloat16}
TRAIN_MODES: tuple[str, ...] = ("none", "all", "lora")
#: the model types of the checkpoints the adapter reads (their config.json ``model_type``)
QWEN_VL_TYPES: tuple[str, ...] = ("qwen2_vl", "qwen2_5_vl", "qwen3_vl")
#: the language model's attention projections LoRA adapts
LORA_TARGETS: tuple[str, ...] = ("q_proj", "k_proj", "v_proj", "o_proj")


@dataclass
class HFEncoderConfig:
    """Configuration of the Hugging Face encoder (plain values: saved as JSON with the policy).

    ``token_dim``, ``proprio_dim`` and ``task_state_dim`` are set from the policy and the data; ``cameras`` and
    ``image_size`` too when left empty (the store's cameras and their size)."""

    name_or_path: str = ""
    """A local Qwen-VL checkpoint directory (``save_pretrained``'s layout) or a hub id such as
    ``Qwen/Qwen3-VL-4B-Instruct``; only a hub id that is not a local directory reaches the network."""
    dtype: str = "float32"
    """The backbone's weights: "float32" or "bfloat16" (the projection and the action expert stay float32)."""
    train: str = "none"
    """What of the backbone trains: "none" (frozen, referenced by path and checksum in checkpoints), "all" (full
    fine-tuning, the paper's setting; the weights go into checkpoints) or "lora" (low-rank adapters on the
    language model's attention, ``lora_rank``; the base stays frozen and referenced)."""
    lora_rank: int = 8
    """Rank r of the LoRA adapters (``train: lora``; alpha = 2r)."""
    gradient_checkpointing: bool = False
    """Recompute the backbone's activations in the backward pass (memory for time; trained backbones only)."""
    layer: int = -1
    """Which of the language model's hidden states feeds the policy (HF's convention: -1 the last)."""
    prompt: str = "{instruction}"
    """Format string applied to the instruction before tokenising."""
    max_instruction_len: int = 64
    """Most instruction tokens; a longer instruction is refused (fixes the context length compile_step pads to)."""
    cameras: tuple[str, ...] = ()
    """Camera names in token order; empty: the data's cameras, sorted."""
    image_size: tuple[int, ...] = ()
    """(H, W) every camera image has; empty: the data's size. Images of another size are refused."""
    token_dim: int = 0
    """Width D of the context tokens (set from the policy's expert)."""
    proprio_dim: int = 0
    """P (set from the data; 0: no proprio token)."""
    task_state_dim: int = 0
    """S (set from the data; 0: no task-state token)."""

    def __post_init__(self) -> None:
        self.cameras = tuple(self.cameras)
        self.image_size = tuple(self.image_size)
        require(isinstance(self.name_or_path, str) and self.name_or_path not in ("", "???"), "encoder.name_or_path",
                self.name_or_path, "a local Qwen-VL checkpoint directory or a hub id (owner/name)")
        require(self.dtype in DTYPES, "encoder.dtype", self.dtype, f"one of {tuple(DTYPES)}")
        require(self.train in TRAIN_MODES, "encoder.train", self.train, f"one of {TRAIN_MODES}")
        require(is_positive_int(self.lora_rank), "encoder.lora_rank", self.lora_rank, "a positive int")
        require(isinstance(self.gradient_checkpointing, bool), "encoder.gradient_checkpointing",
                self.gradient_checkpointing, "true or false")
        require(isinstance(self.layer, int) and not isinstance(self.layer, bool), "encoder.layer", self.layer,
                "an int (a hidden-state index)")
        require(isinstance(self.prompt, str) and "{instruction}" in self.prompt, "encoder.prompt", self.prompt,
                "a format string containing '{instruction}'")
        require(is_positive_int(self.max_instruction_len), "encoder.max_instruction_len", self.max_instruction_len,
                "a positive int")
        require(all(isinstance(c, str) and c for c in self.cameras) and len(set(self.cameras)) == len(self.cameras),
                "encoder.cameras", list(self.cameras), "distinct camera names (empty: the data's)")
        require(len(self.image_size) in (0, 2) and all(is_positive_int(s) for s in self.image_size),
                "encoder.image_size", list(self.image_size), "[H, W] of positive ints (empty: the data's)")
        for name in ("token_dim", "proprio_dim", "task_state_dim"):
            value = getattr(self, name)
            require(isinstance(value, int) and not isinstance(value, bool) and value >= 0, f"encoder.{name}", value,
                    "an int >= 0")

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able values (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @property
    def referenced(self) -> bool:
        """Whether checkpoints reference the backbone's (base) weights instead of holding them."""
        return self.train != "all"


def is_hub_id(name: str) -> bool:
    """``owner/name`` with no path syntax (no leading ``/``, ``.`` or ``~``, one slash)."""
    return (name.count("/") == 1 and not name.startswith(("/", ".", "~")) and all(name.split("/"))
            and not name.endswith(".json"))


def resolve_backbone(name_or_path: str) -> tuple[str, bool]:
    """``(what to load, local_files_only)``: a local directory holding a Qwen-VL ``config.json`` (checked), or a
    hub id. A path that is not such a directory is refused, naming what was looked for."""
    path = Path(name_or_path).expanduser()
    if path.is_dir():
        config = path / "config.json"
        if not config.is_file():
            raise ValueError(f"encoder.name_or_path={name_or_path!r}: {config} is missing; expected a "
                                    "Qwen-VL checkpoint directory (save_pretrained's layout: config.json, weights, "
                                    "the processor's tokenizer and preprocessor files)")
        try:
            model_type = json.loads(config.read_text()).get("model_type")
        except (json.JSONDecodeError, OSError, AttributeError) as e:
            raise ValueError(f"encoder.name_or_path={name_or_path!r}: {config} is not a JSON model config: {e}") from e
        if model_type not in QWEN_VL_TYPES:
            raise ValueError(f"encoder.name_or_path={name_or_path!r}: {config} has model_type={model_type!r}; "
                             f"expected a Qwen-VL checkpoint (one of {QWEN_VL_TYPES})")
        return str(path), True
    if is_hub_id(name_or_path):
        logger.info("encoder.name_or_path=%r is not a local directory: loading it from the Hugging Face hub",
                    name_or_path)
        return name_or_path, False
    raise ValueError(f"encoder.name_or_path={name_or_path!r}: no such directory ({path.resolve()}), and not a "
                            "hub id (owner/name); expected a Qwen-VL checkpoint directory holding config.json")


def build_hf_encoder(config: HFEncoderConfig, *, model: nn.Module | None = None,
                     processor: Any | None = None) -> HFVisionLanguageEncoder:
    """The encoder ``config`` describes: the checkpoint (or the given ``model`` / ``processor``: a checkpoint's
    rebuild passes an architecture made from the recorded config), cast to ``config.dtype``, frozen, fully
    trainable or with LoRA adapters, with gradient checkpointing when asked."""
    require(bool(config.cameras), "encoder.cameras", list(config.cameras),
            "at least one camera: the Hugging Face encoder reads images (collect the store with obs_mode=rgb)")
    require(len(config.image_size) == 2, "encoder.image_size", list(config.image_size), "[H, W]")
    require(config.token_dim > 0, "encoder.token_dim", config.token_dim, "a positive int (the expert's context_dim)")
    transformers = _require_transformers()
    dtype = DTYPES[config.dtype]
    if model is None or processor is None:
        source, local_only = resolve_backbone(config.name_or_path)
        if processor is None:
            processor = transformers.AutoProcessor.from_pretrained(source, local_files_only=local_only)
        if model is None:
            model = transformers.AutoModel.from_pretrained(source, dtype=dtype, local_files_only=local_only)
    model = model.to(dtype)
    encoder = HFVisionLanguageEncoder(
        model, token_dim=config.token_dim, cameras=config.cameras, image_size=tuple(config.image_size),
        preprocessing=QwenVLImagePreprocessing.from_image_processor(processor.image_processor),
        tokenizer=processor.tokenizer, proprio_dim=config.proprio_dim, task_state_dim=config.task_state_dim,
        layer=config.layer, freeze=config.train != "all", prompt=config.prompt,
        max_instruction_len=config.max_instruction_len)
    encoder.processor = processor
    encoder.hf_config = config
    if config.train == "lora":
        _add_lora(encoder, config.lora_rank)
    if config.gradient_checkpointing and config.train != "none":
        encoder.vlm.gradient_checkpointing_enable(gradient_checkpointing_kwargs={"use_reentrant": False})
    return encoder


def _add_lora(encoder: HFVisionLanguageEncoder, rank: int) -> None:
    """Low-rank adapters on the language model's attention projections (peft); only they train."""
    try:
        import peft
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("encoder.train=lora needs `peft` (the project's `vlm` extra): "
                          "pip install 'recast-rl[vlm]'") from e
    lora = peft.LoraConfig(r=rank, lora_alpha=2 * rank, lora_dropout=0.0, target_modules=list(LORA_TARGETS))
    language_model = encoder.vlm.language_model
    encoder.vlm.language_model = peft.inject_adapter_in_model(lora, language_model)
    for name, parameter in encoder.vlm.named_parameters():
        parameter.requires_grad_("lora_" in name)
    encoder.frozen = False  # the adapters need gradients through the backbone's forward


def hf_encoder_config(encoder: HFVisionLanguageEncoder) -> HFEncoderConfig:
    """The config an encoder was built from (``build_hf_encoder`` records it)."""
    config = getattr(encoder, "hf_config", None)
    if not isinstance(config, HFEncoderConfig):
        raise ValueError("this HFVisionLanguageEncoder was not built by build_hf_encoder: its config is unknown, so "
                         "a checkpoint could not rebuild it; build it with build_hf_encoder(HFEncoderConfig(...))")
    return config


def backbone_entries(encoder: HFVisionLanguageEncoder) -> list[str]:
    """The encoder's state-dict entries a checkpoint references instead of holding: every backbone entry that
    does not train when the backbone is frozen or carries LoRA adapters (none when it is fine-tuned)."""
    if not hf_encoder_config(encoder).referenced:
        return []
    trained = {name for name, p in encoder.vlm.named_parameters() if p.requires_grad}
    return sorted(f"vlm.{name}" for name in encoder.vlm.state_dict() if name not in trained)


def backbone_sha256(encoder: HFVisionLanguageEncoder, entries: list[str] | None = None) -> str:
    """sha256 over the referenced entries (names, dtypes, shapes and bytes, in sorted order)."""
    state = encoder.state_dict()
    digest = hashlib.sha256()
    for name in backbone_entries(encoder) if entries is None else entries:
        tensor = state[name].detach().cpu().contiguous()
        digest.update(f"{name}|{tensor.dtype}|{list(tensor.shape)}|".encode())
        digest.update(tensor.view(-1).view(torch.uint8).numpy().tobytes() if tensor.numel() else b"")
    return digest.hexdigest()


def hf_config_from_mapping(values: Mapping[str, Any]) -> HFEncoderConfig:
    """``HFEncoderConfig`` from a recipe's ``encoder`` node or a checkpoint record (``type`` dropped); an unknown
    field is refused, naming it and the valid ones."""
    fields = {f.name for f in dataclasses.fields(HFEncoderConfig)}
    values = {k: v for k, v in values.items() if k != "type"}
    unknown = sorted(set(values) - fields)
    require(not unknown, "encoder", unknown, f"fields of the hf encoder: {sorted(fields)}")
    return HFEncoderConfig(**values)



# --- what a checkpoint holds of the backbone -----------------------------------------------------------------
def save_backbone_files(encoder: HFVisionLanguageEncoder, directory: Path) -> list[Path]:
    """Write what rebuilds the backbone's architecture offline into ``directory``: the model's ``config.json``
    and the processor's files (tokenizer, image processor). Returns the files written."""
    directory.mkdir(parents=True, exist_ok=True)
    encoder.vlm.config.save_pretrained(directory)
    processor = getattr(encoder, "processor", None)
    if processor is None:
        raise ValueError("this HFVisionLanguageEncoder has no processor: build it with build_hf_encoder so a "
                         "checkpoint can hold its tokenizer and image processor")
    processor.save_pretrained(directory)
    return sorted(p for p in directory.rglob("*") if p.is_file())


def backbone_reference(encoder: HFVisionLanguageEncoder) -> dict[str, Any] | None:
    """``{"name_or_path", "sha256", "entries"}`` of the weights a checkpoint references (None when it holds
    them all: a fine-tuned backbone)."""
    entries = backbone_entries(encoder)
    if not entries:
        return None
    name = hf_encoder_config(encoder).name_or_path
    path = Path(name).expanduser()
    return {"name_or_path": str(path.resolve()) if path.is_dir() else name, "sha256": backbone_sha256(encoder, entries),
            "entries": len(entries)}


def rebuild_hf_encoder(config: HFEncoderConfig, files: Path, reference: Mapping[str, Any] | None,
                       source: str) -> HFVisionLanguageEncoder:
    """The encoder a checkpoint recorded, offline: the processor and the architecture from ``files`` (the
    checkpoint's backbone folder); a referenced backbone's weights from its path, checked against the recorded
    sha256 (a missing or different copy is refused); a fine-tuned one's come with the checkpoint's weights."""
    transformers = _require_transformers()
    processor = transformers.AutoProcessor.from_pretrained(str(files), local_files_only=True)
    dtype = DTYPES[config.dtype]
    if reference is None:
        model_config = transformers.AutoConfig.from_pretrained(str(files), local_files_only=True)
        model = transformers.AutoModel.from_config(model_config, dtype=dtype)
    else:
        name = reference["name_or_path"]
        try:
            where, local_only = resolve_backbone(name)
        except ValueError as e:
            raise FileNotFoundError(f"{source}: the checkpoint references its frozen backbone at {name!r} "
                                    f"(sha256 {reference['sha256'][:16]}...), which cannot be read: {e}") from e
        model = transformers.AutoModel.from_pretrained(where, dtype=dtype, local_files_only=local_only)
    encoder = build_hf_encoder(dataclasses.replace(config), model=model, processor=processor)
    if reference is not None:
        found = backbone_sha256(encoder)
        if found != reference["sha256"]:
            raise ValueError(f"{source}: the backbone at {reference['name_or_path']!r} differs from the one the "
                             f"checkpoint was trained with (sha256 {found[:16]}..., recorded "
                             f"{reference['sha256'][:16]}...): point encoder.name_or_path at the original copy")
    return encoder


def check_dtype_on_device(dtype: str, device: torch.device) -> None:
    """Refuse a backbone dtype the device cannot run (bfloat16 on a CUDA GPU without bf16 support)."""
    if dtype == "bfloat16" and device.type == "cuda" and not torch.cuda.is_bf16_supported():
        raise ValueError(f"encoder.dtype='bfloat16' is invalid on {device} ({torch.cuda.get_device_name(device)}): "
                         "expected 'float32' on a GPU without bfloat16 support")
