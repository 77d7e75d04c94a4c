"""Adapter for a Hugging Face Qwen-VL model (the paper: Qwen3-VL-4B-Instruct) as a context encoder.

The adapter owns the three things a processor normally does, so that they run in torch on the
policy's device and are fixed by plain config values:

- image preprocessing (``QwenVLImagePreprocessing``): resize to the model's patch grid, rescale,
  normalise and cut into the flattened patches ``pixel_values`` the vision tower expects;
- the prompt layout: per camera ``<vision_start> <image_pad> x n <vision_end>``, then the
  instruction's tokens (no chat template: the policy is fine-tuned on this fixed layout);
- position bookkeeping: ``mm_token_type_ids`` and the attention mask for Qwen's 3-D rotary positions.

Only tokenising text needs the checkpoint's tokenizer, which is injected (``tokenizer=``) or
loaded by ``from_pretrained``. ``transformers`` is imported lazily: the rest of ``recast_rl``
works without the ``vlm`` extra.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn

from recast_rl.model.backbone.base import VectorToken, VisionLanguageEncoder

logger = logging.getLogger(__name__)


def _require_transformers() -> Any:
    try:
        import transformers
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(
            "HFVisionLanguageEncoder needs `transformers` (the project's `vlm` extra): "
            "pip install 'recast-rl[vlm]' (transformers>=4.57, with Qwen3-VL)"
        ) from e
    return transformers


@dataclass
class QwenVLImagePreprocessing:
    """The Qwen2-VL / Qwen3-VL image processor's maths, in torch (defaults: Qwen3-VL-4B-Instruct's)."""

    patch_size: int = 16
    temporal_patch_size: int = 2
    merge_size: int = 2
    image_mean: tuple[float, ...] = (0.5, 0.5, 0.5)
    image_std: tuple[float, ...] = (0.5, 0.5, 0.5)
    min_pixels: int = 65536
    max_pixels: int = 16777216

    def __post_init__(self) -> None:
        self.image_mean, self.image_std = tuple(self.image_mean), tuple(self.image_std)
        for name in ("patch_size", "temporal_patch_size", "merge_size", "min_pixels", "max_pixels"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) <= 0:
                raise ValueError(f"{name}: expected a positive int, got {getattr(self, name)!r}")
        if self.min_pixels > self.max_pixels:
            raise ValueError(f"min_pixels: expected <= max_pixels={self.max_pixels}, got {self.min_pixels}")
        if len(self.image_mean) != len(self.image_std):
            raise ValueError(f"image_std: expected {len(self.image_mean)} values like image_mean, got {self.image_std}")

    @classmethod
    def from_image_processor(cls, image_processor: Any) -> QwenVLImagePreprocessing:
        """Read the values from a loaded ``Qwen2VLImageProcessor`` (what a Qwen3-VL checkpoint ships)."""
        size = image_processor.size
        get = size.get if isinstance(size, dict) else lambda k: getattr(size, k, None)
        min_pixels = getattr(image_processor, "min_pixels", None) or get("shortest_edge")
        max_pixels = getattr(image_processor, "max_pixels", None) or get("longest_edge")
        return cls(
            patch_size=int(image_processor.patch_size),
            temporal_patch_size=int(image_processor.temporal_patch_size),
            merge_size=int(image_processor.merge_size),
            image_mean=tuple(float(m) for m in image_processor.image_mean),
            image_std=tuple(float(s) for s in image_processor.image_std),
            min_pixels=int(min_pixels),
            max_pixels=int(max_pixels),
        )

    def resized_size(self, height: int, width: int) -> tuple[int, int]:
        """The processor's ``smart_resize``: multiples of patch·merge, area within [min, max]_pixels."""
        factor = self.patch_size * self.merge_size
        if max(height, width) / min(height, width) > 200:
            raise ValueError(f"image_size: aspect ratio must be < 200, got {height}x{width}")
        h = max(factor, round(height / factor) * factor)
        w = max(factor, round(width / factor) * factor)
        if h * w > self.max_pixels:
            beta = math.sqrt(height * width / self.max_pixels)
            h = max(factor, math.floor(height / beta / factor) * factor)
            w = max(factor, math.floor(width / beta / factor) * factor)
        elif h * w < self.min_pixels:
            beta = math.sqrt(self.min_pixels / (height * width))
            h = math.ceil(height * beta / factor) * factor
            w = math.ceil(width * beta / factor) * factor
        return h, w

    def grid(self, height: int, width: int) -> tuple[int, int, int]:
        """``image_grid_thw`` row of one image: (1, H'/patch, W'/patch)."""
        h, w = self.resized_size(height, width)
        return 1, h // self.patch_size, w // self.patch_size

    def num_tokens(self, height: int, width: int) -> int:
        """Language-model tokens per image (patches merged merge_size x merge_size)."""
        _, gh, gw = self.grid(height, width)
        return gh * gw // self.merge_size**2

    def __call__(self, images: Tensor) -> Tensor:
        """uint8 [N, C, H, W] -> patches [N, gh·gw, C·temporal_patch·patch²] in the processor's order."""
        n, c, height, width = images.shape
        h, w = self.resized_size(height, width)
        if (h, w) != (height, width):
            # As the processor does: bicubic, antialiased, on the uint8 image. torchvision is imported here, not
            # at the top: importing it costs ~2.4 s, and every process that loads a checkpoint imports this module.
            import torchvision.transforms.v2.functional as TF

            images = TF.resize(images, [h, w], interpolation=TF.InterpolationMode.BICUBIC, antialias=True)
        x = images.float()  # [N, C, H', W'] in [0, 255]
        mean = x.new_tensor(self.image_mean).view(1, c, 1, 1)
        std = x.new_tensor(self.image_std).view(1, c, 1, 1)
        x = (x / 255.0 - mean) / std
        p, m, tp = self.patch_size, self.merge_size, self.temporal_patch_size
        gh, gw = h // p, w // p
        # A still image is a clip of temporal_patch_size identical frames.
        x = x.unsqueeze(1).expand(n, tp, c, h, w)
        x = x.reshape(n, tp, c, gh // m, m, p, gw // m, m, p)
        # Patches ordered merge-block by merge-block; each patch flattened as (C, t, p, p).
        x = x.permute(0, 3, 6, 4, 7, 2, 1, 5, 8)
        return x.reshape(n, gh * gw, c * tp * p * p)


class HFVisionLanguageEncoder(VisionLanguageEncoder):
    """A Qwen-VL model's hidden states (one chosen layer), projected to ``token_dim``, as context tokens.

    Token layout (T = n_cameras·(n_img + 2) + [proprio] + [task_state] + L)::

        [<vs> cam_0 image tokens <ve> | ... | proprio | task_state | instruction (L, padded)]

    ``model`` is a ``Qwen3VLModel`` (``transformers.AutoModel`` of a Qwen3-VL checkpoint; the
    ``...ForConditionalGeneration`` class also works through its ``.model``). ``tokenizer`` maps a
    list of strings to ``{"input_ids": list[list[int]]}`` (any HF tokenizer does); without one,
    ``tokenize`` raises and ids must come from elsewhere.

    Args:
        layer: which entry of the language model's ``hidden_states`` to use, in HF's convention:
            0 = input embeddings, i = output of decoder layer i, -1 = the last (after the final norm).
        freeze: keep the VLM's weights fixed (no grad, always in eval mode, forward under no_grad);
            the projection and the proprio / task-state MLPs stay trainable.
        drop_unused_layers: delete the decoder layers after ``layer`` (they cannot change its
            output) to save memory and time. This edits ``model`` in place.
        prompt: format string with ``{instruction}`` applied before tokenising.
    """

    def __init__(
        self,
        model: nn.Module,
        *,
        token_dim: int,
        cameras: Sequence[str],
        image_size: int | tuple[int, int],
        preprocessing: QwenVLImagePreprocessing | None = None,
        tokenizer: Callable[..., Any] | None = None,
        image_channels: int = 3,
        proprio_dim: int = 0,
        task_state_dim: int = 0,
        layer: int = -1,
        freeze: bool = True,
        drop_unused_layers: bool = True,
        prompt: str = "{instruction}",
        max_instruction_len: int | None = None,
    ) -> None:
        super().__init__()
        inner = getattr(model, "model", None)
        if isinstance(inner, nn.Module) and hasattr(inner, "visual") and hasattr(inner, "language_model"):
            model = inner  # ...ForConditionalGeneration: use the base model, skip the LM head
        config = getattr(model, "config", None)
        for name in ("image_token_id", "vision_start_token_id", "vision_end_token_id", "text_config"):
            if not hasattr(config, name) or not hasattr(model, "language_model"):
                raise ValueError(
                    f"model: expected a Qwen-VL model whose config has {name!r} "
                    "(e.g. transformers.Qwen3VLModel), "
                    f"got {type(model).__name__}"
                )
        if not cameras:
            raise ValueError("cameras: expected at least one camera for a vision-language model, got []")
        if token_dim <= 0:
            raise ValueError(f"token_dim: expected a positive int, got {token_dim}")
        if "{instruction}" not in prompt:
            raise ValueError(f"prompt: expected a format string containing '{{instruction}}', got {prompt!r}")
        self.token_dim = token_dim
        self.cameras = tuple(cameras)
        self.image_size = (image_size, image_size) if isinstance(image_size, int) else tuple(image_size)
        self.image_channels = image_channels
        self.proprio_dim = proprio_dim
        self.task_state_dim = task_state_dim
        self.preprocessing = preprocessing or QwenVLImagePreprocessing()
        if len(self.preprocessing.image_mean) != image_channels:
            raise ValueError(
                f"image_channels: expected {len(self.preprocessing.image_mean)} (the preprocessing's mean), "
                f"got {image_channels}"
            )
        self.tokenizer = tokenizer
        self.prompt = prompt
        self.max_instruction_len = max_instruction_len
        self.frozen = freeze

        num_layers = len(model.language_model.layers)
        if not -(num_layers + 1) <= layer <= num_layers:
            raise ValueError(f"layer: expected in [{-(num_layers + 1)}, {num_layers}], got {layer}")
        self.layer = layer % (num_layers + 1)  # index into hidden_states (length num_layers + 1)
        if drop_unused_layers and self.layer < num_layers:
            # Layer k's output no longer is the last hidden state: drop the final norm with the later layers.
            model.language_model.layers = model.language_model.layers[: self.layer]
            model.language_model.norm = nn.Identity()
            logger.info("kept %d of %d decoder layers (layer=%d)", self.layer, num_layers, layer)
        # the chosen layer is the last one kept (always, once later layers are dropped): its output is the model's
        # last_hidden_state, so the forward asks for no per-layer outputs
        self._last_layer = self.layer == len(model.language_model.layers)
        self.vlm = model
        if freeze:
            self.vlm.requires_grad_(False)
            self.vlm.eval()

        hidden = config.text_config.hidden_size
        self.proj = nn.Sequential(nn.LayerNorm(hidden), nn.Linear(hidden, token_dim))
        self.proprio_token = VectorToken(proprio_dim, token_dim) if proprio_dim else None
        self.task_state_token = VectorToken(task_state_dim, token_dim) if task_state_dim else None
        self._image_tokens = self.preprocessing.num_tokens(*self.image_size)
        self._grid = self.preprocessing.grid(*self.image_size)

    @classmethod
    def from_pretrained(
        cls,
        path_or_id: str,
        *,
        token_dim: int,
        cameras: Sequence[str],
        image_size: int | tuple[int, int],
        processor: Any | None = None,
        dtype: torch.dtype | str | None = None,
        local_files_only: bool = False,
        model_kwargs: dict[str, Any] | None = None,
        **encoder_kwargs: Any,
    ) -> HFVisionLanguageEncoder:
        """Load model and processor (tokenizer + image processor) from a local folder or a hub id.

        ``processor`` overrides the loaded one; ``encoder_kwargs`` go to ``__init__``
        (``layer``, ``freeze``, ``proprio_dim``, ...).
        """
        transformers = _require_transformers()
        if processor is None:
            processor = transformers.AutoProcessor.from_pretrained(path_or_id, local_files_only=local_files_only)
        model = transformers.AutoModel.from_pretrained(
            path_or_id, dtype=dtype, local_files_only=local_files_only, **(model_kwargs or {})
        )
        return cls(
            model,
            token_dim=token_dim,
            cameras=cameras,
            image_size=image_size,
            preprocessing=QwenVLImagePreprocessing.from_image_processor(processor.image_processor),
            tokenizer=processor.tokenizer,
            **encoder_kwargs,
        )

    def train(self, mode: bool = True) -> HFVisionLanguageEncoder:
        super().train(mode)
        if self.frozen:
            self.vlm.eval()
        return self

    def tokenize(self, instructions: list[str]) -> tuple[Tensor, Tensor]:
        if self.tokenizer is None:
            raise ValueError(
                "tokenizer: this encoder has none; pass tokenizer= "
                "(e.g. AutoProcessor.from_pretrained(path).tokenizer) "
                "or build it with HFVisionLanguageEncoder.from_pretrained"
            )
        if isinstance(instructions, str) or not all(isinstance(s, str) for s in instructions) or not instructions:
            raise ValueError(f"instructions: expected a non-empty list of str, got {instructions!r:.80}")
        texts = [self.prompt.format(instruction=s) for s in instructions]
        encoded = self.tokenizer(texts, add_special_tokens=False)["input_ids"]
        # Right padding, done here so the tokenizer's own padding_side and pad token do not matter.
        length = max(1, *(len(e) for e in encoded))
        if self.max_instruction_len is not None and length > self.max_instruction_len:
            raise ValueError(
                f"instructions: the longest has {length} tokens, more than max_instruction_len="
                f"{self.max_instruction_len}"
            )
        ids = torch.zeros(len(texts), length, dtype=torch.int64)  # [B, L]
        mask = torch.zeros(len(texts), length, dtype=torch.bool)  # [B, L]
        for i, e in enumerate(encoded):
            ids[i, : len(e)] = torch.as_tensor(e, dtype=torch.int64)
            mask[i, : len(e)] = True
        return ids, mask

    def num_tokens(self, instruction_len: int) -> int:
        states = int(self.proprio_token is not None) + int(self.task_state_token is not None)
        return self._prefix_len + states + instruction_len

    @property
    def _prefix_len(self) -> int:
        return len(self.cameras) * (self._image_tokens + 2)

    def _prefix_ids(self, device: torch.device) -> Tensor:
        cfg = self.vlm.config
        block = [cfg.vision_start_token_id] + [cfg.image_token_id] * self._image_tokens + [cfg.vision_end_token_id]
        return torch.tensor(block * len(self.cameras), dtype=torch.int64, device=device)  # [P]

    def forward(
        self,
        images: dict[str, Tensor] | None,
        proprio: Tensor | None,
        task_state: Tensor | None,
        instruction_tokens: Tensor,
        instruction_mask: Tensor,
    ) -> tuple[Tensor, Tensor]:
        batch = self.check_inputs(images, proprio, task_state, instruction_tokens, instruction_mask)
        device = instruction_tokens.device
        # Batch-major, camera-minor: the order the image placeholders appear in input_ids.
        stacked = torch.stack([images[c] for c in self.cameras], dim=1).flatten(0, 1)  # [B·n_cam, C, H, W]
        patches = self.preprocessing(stacked)  # [B·n_cam, gh·gw, C·t·p²]
        param = next(self.vlm.parameters())
        pixel_values = patches.flatten(0, 1).to(param.dtype)  # [B·n_cam·gh·gw, C·t·p²]
        grid_thw = torch.tensor([self._grid], dtype=torch.int64, device=device).expand(len(stacked), 3)

        prefix = self._prefix_ids(device).expand(batch, -1)  # [B, P]
        input_ids = torch.cat([prefix, instruction_tokens], dim=1)  # [B, P + L]
        attention_mask = torch.cat([torch.ones_like(prefix), instruction_mask.long()], dim=1)  # [B, P + L]
        mm_token_type_ids = (input_ids == self.vlm.config.image_token_id).int()  # 1 = image, 0 = text

        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.frozen):
            out = self.vlm(
                input_ids=input_ids,
                attention_mask=attention_mask,
                pixel_values=pixel_values,
                image_grid_thw=grid_thw,
                mm_token_type_ids=mm_token_type_ids,
                output_hidden_states=not self._last_layer,
                use_cache=False,
            )
        if not self._last_layer and out.hidden_states is None:
            raise RuntimeError(f"layer={self.layer}: the backbone returned no hidden_states; build the encoder with "
                               "drop_unused_layers=True (the chosen layer's output is then the last hidden state)")
        hidden = out.last_hidden_state if self._last_layer else out.hidden_states[self.layer]  # [B, P + L, hidden]
        tokens = self.proj(hidden.to(self.proj[1].weight.dtype))  # [B, P + L, D]

        n_prefix = prefix.shape[1]
        parts = [tokens[:, :n_prefix]]
        if self.proprio_token is not None:
            parts.append(self.proprio_token(proprio))  # [B, 1, D]
        if self.task_state_token is not None:
            parts.append(self.task_state_token(task_state))  # [B, 1, D]
        parts.append(tokens[:, n_prefix:])
        tokens = torch.cat(parts, dim=1)  # [B, T, D]
        n_fixed = tokens.shape[1] - instruction_mask.shape[1]
        mask = torch.cat([instruction_mask.new_ones(batch, n_fixed), instruction_mask], dim=1)  # [B, T]
        return tokens * mask.unsqueeze(-1), mask
