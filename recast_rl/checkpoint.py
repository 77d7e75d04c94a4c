"""Checkpoints: safetensors weights + a JSON record, written atomically, read without pickle.

A checkpoint is a directory::

    <path>/
        checkpoint.json        format, version, step, policy + encoder config, train config, tasks,
                               store fingerprint, optimizer/scheduler structure, EMA count, extra
        policy.safetensors     the trained policy's state dict (normaliser statistics included: buffers)
        ema.safetensors        the EMA policy's state dict (when saved)
        training.safetensors   optimizer state tensors (``optimizer.<param>.<name>``) and RNG states
                               (``rng.<name>``), when saved
        backbone/              a Hugging Face encoder's model config and processor files (tokenizer, image
                               processor): its architecture, rebuilt offline. A fine-tuned backbone's weights
                               are in the safetensors files; a frozen one (or a LoRA run's base) is referenced
                               by path and the sha256 of its weights (``encoder.backbone``), checked on load

Integrity: the record holds ``files`` (the sha256 of every safetensors and ``backbone/`` file) and
``record_sha256``, a sha256 over the whole record without that entry (configs, ``files``, ``extra``), so an
edited ``num_flow_steps`` or a same-size corrupted ``ema.safetensors`` is refused on load, naming the file or
the record. Every floating tensor must be finite; a NaN or inf is refused with the tensor's name. A record
written before these checksums (no ``record_sha256``) loads with a warning and only the finiteness check.

Nothing is unpickled: tensors come from safetensors (a header of shapes/dtypes + raw bytes) and
everything else from JSON. A checkpoint is written into a sibling temp directory, every file and
the directory are fsync'ed, then the directory is moved into place with ``os.replace``; a crash
mid-write leaves the previous checkpoint at ``path`` untouched (and a ``.tmp-*`` sibling that the
next save removes). Replacing an existing checkpoint moves the old one aside first (two renames).

Sharing a trained policy uses the field's layout instead: :func:`save_pretrained` writes ``config.json`` +
``model.safetensors`` (+ ``backbone/``), :func:`load_pretrained` reads it from a directory or a hub repository,
with the same checks (``RecastPolicy.save_pretrained`` / ``from_pretrained`` call these).

Public API: :func:`save_checkpoint`, :func:`load_policy`, :func:`load_training_state`,
:func:`read_checkpoint_metadata`, :func:`save_pretrained`, :func:`load_pretrained`, :class:`CheckpointError`.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import uuid
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load, save_file
from torch import nn

from recast_rl.config import PolicyConfig
from recast_rl.core.atomic import fsync_path, json_differences, read_json_record, replace_directory
from recast_rl.model.backbone import SmallEncoderConfig, SmallVisionLanguageEncoder, encoder_record
from recast_rl.policy import RecastPolicy

logger = logging.getLogger(__name__)

FORMAT = "recast-rl-checkpoint"
VERSION = 1
METADATA = "checkpoint.json"
POLICY_WEIGHTS = "policy.safetensors"
EMA_WEIGHTS = "ema.safetensors"
TRAINING_STATE = "training.safetensors"
BACKBONE_FILES = "backbone"
_OPTIM_PREFIX = "optimizer."
_RNG_PREFIX = "rng."
#: record entries of the checksums: sha256 per safetensors file, and over the record without ``record_sha256``
FILES_ENTRY = "files"
RECORD_SHA256 = "record_sha256"


class CheckpointError(RuntimeError):
    """A checkpoint is missing, damaged, or does not fit the model it is loaded into."""


# --- saving -----------------------------------------------------------------------------------------
def save_checkpoint(
    path: str | os.PathLike,
    *,
    policy: RecastPolicy,
    ema_policy: nn.Module | None = None,
    optimizer: torch.optim.Optimizer | None = None,
    scheduler: torch.optim.lr_scheduler.LRScheduler | None = None,
    step: int,
    train_config: Mapping[str, Any] | None = None,
    extra: Mapping[str, Any] | None = None,
    rng_state: Mapping[str, torch.Tensor] | None = None,
) -> Path:
    """Write a checkpoint directory at ``path`` atomically; returns the path.

    Args:
        policy: the trained policy (its config and encoder config are recorded to rebuild it).
        ema_policy: the EMA copy: a :class:`~torch.optim.swa_utils.AveragedModel` (its
            ``n_averaged`` is kept) or a plain policy of the same architecture.
        optimizer, scheduler: saved for resuming (tensors to safetensors, the rest to JSON).
        step: optimiser steps taken.
        train_config: JSON-serialisable training config (recorded, compared on resume).
        extra: JSON-serialisable record, e.g. ``{"tasks": ..., "store": ...}``.
        rng_state: named RNG state tensors (``torch.Generator.get_state()`` values).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    for stale in path.parent.glob(f".{path.name}.tmp-*"):
        shutil.rmtree(stale, ignore_errors=True)  # left by a save that crashed
    meta: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "step": int(step),
        "policy_config": policy.config.to_dict(),
        "encoder": _encoder_record(policy),
        "train_config": _jsonable("train_config", train_config or {}),
        "extra": _jsonable("extra", extra or {}),
        "has_ema": ema_policy is not None,
        "ema_n_averaged": None,
        "optimizer": None,
        "scheduler": None,
    }
    training: dict[str, torch.Tensor] = {}
    if ema_policy is not None:
        ema_module = getattr(ema_policy, "module", ema_policy)
        if hasattr(ema_policy, "n_averaged"):
            meta["ema_n_averaged"] = int(ema_policy.n_averaged)
    if optimizer is not None:
        tensors, meta["optimizer"] = _split_optimizer_state(optimizer.state_dict())
        training.update(tensors)
    if scheduler is not None:
        meta["scheduler"] = _jsonable("scheduler state", scheduler.state_dict())
    for name, value in (rng_state or {}).items():
        training[_RNG_PREFIX + name] = value.detach().cpu().contiguous()

    referenced = set(_referenced_entries(policy))
    def write(tmp: Path) -> dict[str, str]:
        files = {POLICY_WEIGHTS: _save_tensors(tmp / POLICY_WEIGHTS, _held(policy.state_dict(), referenced))}
        if ema_policy is not None:
            files[EMA_WEIGHTS] = _save_tensors(tmp / EMA_WEIGHTS, _held(ema_module.state_dict(), referenced))
        files.update(_save_backbone_files(policy, tmp))
        if training:
            files[TRAINING_STATE] = _save_tensors(tmp / TRAINING_STATE, training)
        return files

    _write_directory(path, meta, METADATA, write)
    logger.info("saved checkpoint %s (step %d)", path, step)
    return path


def _write_directory(path: Path, meta: dict[str, Any], record: str, write: Callable[[Path], dict[str, str]]) -> None:
    """Write a directory atomically: ``write(tmp)`` fills a sibling temp directory and returns {file: sha256},
    which the record (``meta``, written last as ``record``) holds with its own checksum; every file and the
    directory are fsync'ed, then moved into place (``replace_directory``). A failure removes the temp directory."""
    tmp = path.parent / f".{path.name}.tmp-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        meta[FILES_ENTRY] = write(tmp)
        meta[RECORD_SHA256] = record_sha256(meta)
        with open(tmp / record, "w") as f:
            json.dump(meta, f, indent=1)
            f.flush()
            os.fsync(f.fileno())
        fsync_path(tmp)
        replace_directory(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _encoder_record(policy: RecastPolicy) -> dict[str, Any]:
    record = encoder_record(policy.encoder)
    if record["type"] == "hf":
        from recast_rl.model.backbone.hf_config import backbone_reference

        record["backbone"] = backbone_reference(policy.encoder)
    return record


def _referenced_entries(policy: RecastPolicy) -> list[str]:
    """The policy's state-dict entries the checkpoint references instead of holding (a frozen backbone's)."""
    if isinstance(policy.encoder, SmallVisionLanguageEncoder):
        return []
    from recast_rl.model.backbone.hf_config import backbone_entries

    return [f"encoder.{name}" for name in backbone_entries(policy.encoder)]


def _held(state: Mapping[str, torch.Tensor], referenced: set[str]) -> dict[str, torch.Tensor]:
    return {k: v for k, v in state.items() if k not in referenced}


def _save_backbone_files(policy: RecastPolicy, directory: Path) -> dict[str, str]:
    """A Hugging Face encoder's config and processor files under ``backbone/``: {relative name: sha256}."""
    if isinstance(policy.encoder, SmallVisionLanguageEncoder):
        return {}
    from recast_rl.model.backbone.hf_config import save_backbone_files

    written = save_backbone_files(policy.encoder, directory / BACKBONE_FILES)
    for file in written:
        fsync_path(file)
    return {str(f.relative_to(directory)): hashlib.sha256(f.read_bytes()).hexdigest() for f in written}


def _save_tensors(file: Path, tensors: Mapping[str, torch.Tensor]) -> str:
    """Write ``tensors`` and return the file's sha256 (finiteness is checked on load)."""
    save_file({k: v.detach().cpu().contiguous() for k, v in tensors.items()}, str(file))
    fsync_path(file)
    return hashlib.sha256(file.read_bytes()).hexdigest()


def record_sha256(meta: Mapping[str, Any]) -> str:
    """sha256 of the record without its ``record_sha256`` entry (canonical JSON: sorted keys, no spaces)."""
    body = {k: v for k, v in meta.items() if k != RECORD_SHA256}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _check_finite(tensors: Mapping[str, torch.Tensor], file: Path, action: str) -> None:
    """Refuse a floating tensor holding NaN or inf, naming it (and how many entries are bad)."""
    for name, value in tensors.items():
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            bad = int((~torch.isfinite(value)).sum())
            raise CheckpointError(f"{file}: tensor {name!r} {list(value.shape)} holds {bad} non-finite entries "
                                  f"(e.g. {value[~torch.isfinite(value)][0].item()}); expected finite weights "
                                  f"({action})")


def _jsonable(what: str, value: Any) -> Any:
    try:
        return json.loads(json.dumps(value))
    except TypeError as e:
        raise TypeError(f"{what} must be JSON-serialisable to go into a checkpoint: {e}") from e


def _split_optimizer_state(state: dict) -> tuple[dict[str, torch.Tensor], dict]:
    """An optimizer state dict -> (tensors by ``optimizer.<param>.<name>``, JSON structure)."""
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for param_id, entries in state["state"].items():
        for name, value in entries.items():
            if torch.is_tensor(value):
                tensors[f"{_OPTIM_PREFIX}{param_id}.{name}"] = value
            else:
                scalars.setdefault(str(param_id), {})[name] = value
    groups = []
    for group in state["param_groups"]:
        for name, value in group.items():
            if torch.is_tensor(value):
                raise TypeError(f"optimizer param_group entry {name!r} is a tensor; only plain values can be saved")
        groups.append({k: list(v) if isinstance(v, tuple) else v for k, v in group.items()})
    structure = {"state_ids": sorted({str(k) for k in state["state"]}), "scalars": scalars, "param_groups": groups}
    return tensors, _jsonable("optimizer state", structure)


def _join_optimizer_state(structure: dict, tensors: Mapping[str, torch.Tensor]) -> dict:
    state: dict[int, dict[str, Any]] = {int(k): dict(structure["scalars"].get(k, {})) for k in structure["state_ids"]}
    for key, value in tensors.items():
        if key.startswith(_OPTIM_PREFIX):
            param_id, name = key[len(_OPTIM_PREFIX):].split(".", 1)
            state[int(param_id)][name] = value
    groups = [{k: tuple(v) if k == "betas" else v for k, v in g.items()} for g in structure["param_groups"]]
    return {"state": state, "param_groups": groups}


# --- reading ----------------------------------------------------------------------------------------
def _run_dir_hint(path: Path) -> str:
    """For a training run's directory (or its ``checkpoints/``) given where a checkpoint is expected: which of
    its checkpoints to pass instead (``last``, ``best``); empty for any other directory."""
    pointers = path / "checkpoints" if (path / "checkpoints").is_dir() else path
    found = [pointers / name for name in ("last", "best") if (pointers / name / METADATA).is_file()]
    if not found:
        return ""
    what = "a training run's directory" if pointers != path else "a run's checkpoints/ directory"
    return (f"; it is {what}, not a checkpoint: expected one of its checkpoints, "
            f"{' or '.join(str(p) for p in found)} (last: the latest step; best: the lowest validation loss)")


def read_checkpoint_metadata(path: str | os.PathLike) -> dict[str, Any]:
    """The checkpoint's JSON record (checked: format, version, required entries)."""
    path = Path(path)
    file = path / METADATA
    if not path.is_dir():
        raise CheckpointError(f"{path} is not a checkpoint directory (it does not exist or is a file)")
    if not file.is_file():
        raise CheckpointError(f"{file} is missing: {path} is not a complete checkpoint{_run_dir_hint(path)}")
    meta = read_json_record(file, record_format=FORMAT, version=VERSION, error=CheckpointError,
                            what="the checkpoint record")
    for name in ("step", "policy_config", "encoder", "train_config", "extra", "has_ema"):
        if name not in meta:
            raise CheckpointError(f"{file}: entry {name!r} is missing")
    _check_record(meta, file)
    return meta


def _check_record(meta: dict[str, Any], file: Path) -> None:
    """The record's own checksum and the form of its file checksums; a record without them is an older
    checkpoint: accepted with a warning (its weights are still checked for finiteness)."""
    if RECORD_SHA256 not in meta and FILES_ENTRY not in meta:
        logger.warning("%s was written before checkpoints carried sha256 checksums: its record and weights are "
                       "not verified (only their finiteness); re-save it to add them", file)
        return
    digest = meta.get(RECORD_SHA256)
    if not _is_sha256(digest):
        raise CheckpointError(f"{file}: {RECORD_SHA256}={digest!r} is invalid: expected a sha256 hex digest "
                              "(64 lowercase hex characters) over the record")
    found = record_sha256(meta)
    if found != digest:
        raise CheckpointError(f"{file}: the record was modified after it was written (its sha256 is {found[:16]}..., "
                              f"{RECORD_SHA256} says {digest[:16]}...): an edited entry such as policy_config or "
                              "train_config would silently change the policy; restore the record or re-save")
    files = meta.get(FILES_ENTRY)
    if not (isinstance(files, dict) and files and all(_is_sha256(v) for v in files.values())):
        raise CheckpointError(f"{file}: {FILES_ENTRY}={files!r} is invalid: expected {{file name: sha256 hex digest}}")


def _is_sha256(value: Any) -> bool:
    return isinstance(value, str) and len(value) == 64 and all(c in "0123456789abcdef" for c in value)


def _read_tensors(file: Path, meta: Mapping[str, Any]) -> dict[str, torch.Tensor]:
    """The tensors of ``file``: parsed, checked against the record's sha256 (when it has one), finite."""
    if not file.is_file():
        raise CheckpointError(f"{file} is missing from the checkpoint")
    try:
        data = file.read_bytes()
        tensors = load(data)
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"{file} cannot be read as safetensors (truncated or corrupted?): {e}") from e
    files = meta.get(FILES_ENTRY)
    if files is not None:
        expected = files.get(file.name)
        if expected is None:
            raise CheckpointError(f"{file}: the record's {FILES_ENTRY} has no sha256 for {file.name!r}; "
                                  f"expected one of {sorted(files)}")
        found = hashlib.sha256(data).hexdigest()
        if found != expected:
            raise CheckpointError(f"{file} is damaged (modified or corrupted): its sha256 is {found[:16]}..., "
                                  f"the record expects {expected[:16]}... ({len(data)} bytes read)")
    _check_finite(tensors, file, "the checkpoint is damaged or its training diverged")
    return tensors


def build_policy(meta: Mapping[str, Any], source: Path | str = "<checkpoint>") -> RecastPolicy:
    """An untrained policy of the checkpoint's architecture (from its JSON record; a Hugging Face encoder from
    the checkpoint's ``backbone/`` files, its referenced weights checked against their sha256)."""
    encoder = meta["encoder"]
    kind = encoder.get("type")
    if kind not in ("small", "hf"):
        raise CheckpointError(f"{source}: the policy's encoder is {kind!r}; a checkpoint rebuilds 'small' or 'hf'")
    try:
        config = PolicyConfig.from_dict(meta["policy_config"])
        if kind == "small":
            return RecastPolicy(config, SmallVisionLanguageEncoder(SmallEncoderConfig(**encoder["config"])))
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{source}: the recorded policy/encoder config is invalid: {e}") from e
    from recast_rl.model.backbone.hf_config import hf_config_from_mapping, rebuild_hf_encoder

    _check_backbone_files(meta, Path(source))
    try:
        hf = rebuild_hf_encoder(hf_config_from_mapping(encoder["config"]), Path(source) / BACKBONE_FILES,
                                encoder.get("backbone"), str(source))
    except (FileNotFoundError, ValueError, OSError) as e:
        raise CheckpointError(str(e)) from e
    return RecastPolicy(config, hf)


def _check_backbone_files(meta: Mapping[str, Any], path: Path) -> None:
    """Every ``backbone/`` file the record lists is present and unmodified."""
    listed = {name: digest for name, digest in (meta.get(FILES_ENTRY) or {}).items()
              if name.startswith(f"{BACKBONE_FILES}/")}
    if not listed:
        raise CheckpointError(f"{path}: the record lists no {BACKBONE_FILES}/ files; a Hugging Face encoder's "
                              "checkpoint holds its model config and processor there")
    for name, digest in listed.items():
        file = path / name
        if not file.is_file():
            raise CheckpointError(f"{file} is missing from the checkpoint (the encoder's {BACKBONE_FILES}/ files)")
        found = hashlib.sha256(file.read_bytes()).hexdigest()
        if found != digest:
            raise CheckpointError(f"{file} is damaged (modified or corrupted): its sha256 is {found[:16]}..., the "
                                  f"record expects {digest[:16]}...")


def _load_weights(module: nn.Module, file: Path, meta: Mapping[str, Any]) -> None:
    state = _read_tensors(file, meta)
    own = module.state_dict()
    referenced = set(_referenced_entries(module)) if isinstance(module, RecastPolicy) else set()
    missing = sorted(set(own) - set(state) - referenced)
    unexpected = sorted(set(state) - set(own))
    wrong = [f"{k}: checkpoint {list(state[k].shape)}, model {list(own[k].shape)}"
             for k in sorted(set(own) & set(state)) if state[k].shape != own[k].shape]
    if missing or unexpected or wrong:
        parts = []
        if wrong:
            parts.append("shape mismatch " + "; ".join(wrong[:5]) + (" ..." if len(wrong) > 5 else ""))
        if missing:
            parts.append(f"missing {missing[:5]}{' ...' if len(missing) > 5 else ''}")
        if unexpected:
            parts.append(f"unexpected {unexpected[:5]}{' ...' if len(unexpected) > 5 else ''}")
        raise CheckpointError(f"{file} does not fit this model ({type(module).__name__}): " + ", ".join(parts))
    try:
        module.load_state_dict(state, strict=not referenced)
    except (RuntimeError, ValueError) as e:
        raise CheckpointError(f"{file} does not fit this model: {e}") from e


def load_policy(path: str | os.PathLike, *, use_ema: bool = True, device: str | torch.device = "cpu") -> RecastPolicy:
    """Rebuild the policy from the checkpoint's JSON and load its (EMA) weights; returns it in eval mode.

    ``use_ema=True`` loads the EMA weights, which must be present.
    """
    path = Path(path)
    meta = read_checkpoint_metadata(path)
    if use_ema and not meta["has_ema"]:
        raise CheckpointError(f"{path}: the checkpoint holds no EMA weights; call load_policy(..., use_ema=False)")
    policy = build_policy(meta, path)
    _load_weights(policy, path / (EMA_WEIGHTS if use_ema else POLICY_WEIGHTS), meta)
    return policy.to(device).eval()


def load_training_state(
    path: str | os.PathLike,
    *,
    policy: RecastPolicy,
    ema_policy: nn.Module | None,
    optimizer: torch.optim.Optimizer | None,
    scheduler: torch.optim.lr_scheduler.LRScheduler | None,
) -> dict[str, Any]:
    """Load everything a resumed run needs into the given objects (in place).

    Refuses a checkpoint of another architecture (comparing the recorded configs first).
    Returns ``{"step", "train_config", "extra", "rng_state"}``.
    """
    path = Path(path)
    meta = read_checkpoint_metadata(path)
    _check_architecture(meta, policy, path)
    _load_weights(policy, path / POLICY_WEIGHTS, meta)
    if ema_policy is not None:
        if not meta["has_ema"]:
            raise CheckpointError(f"{path}: an EMA policy was given but the checkpoint holds no EMA weights")
        _load_weights(getattr(ema_policy, "module", ema_policy), path / EMA_WEIGHTS, meta)
        if hasattr(ema_policy, "n_averaged") and meta.get("ema_n_averaged") is not None:
            ema_policy.n_averaged.fill_(meta["ema_n_averaged"])
    training = _read_tensors(path / TRAINING_STATE, meta) if (path / TRAINING_STATE).exists() else {}
    if optimizer is not None:
        if meta.get("optimizer") is None:
            raise CheckpointError(f"{path}: an optimizer was given but the checkpoint holds no optimizer state")
        try:
            optimizer.load_state_dict(_join_optimizer_state(meta["optimizer"], training))
        except (KeyError, ValueError, RuntimeError) as e:
            raise CheckpointError(f"{path}: the optimizer state does not fit this optimizer: {e}") from e
    if scheduler is not None:
        if meta.get("scheduler") is None:
            raise CheckpointError(f"{path}: a scheduler was given but the checkpoint holds no scheduler state")
        scheduler.load_state_dict(meta["scheduler"])
    rng = {k[len(_RNG_PREFIX):]: v for k, v in training.items() if k.startswith(_RNG_PREFIX)}
    return {"step": meta["step"], "train_config": meta["train_config"], "extra": meta["extra"], "rng_state": rng}


def _check_architecture(meta: Mapping[str, Any], policy: RecastPolicy, path: Path) -> None:
    """The checkpoint's recorded configs, read back through their dataclasses (a field added after the
    checkpoint was written takes its default), must equal the policy's."""
    try:
        saved = PolicyConfig.from_dict(meta["policy_config"]).to_dict()
        kind = meta["encoder"].get("type")
        saved_encoder = {"type": kind, "config": _recorded_encoder_config(kind, meta["encoder"]["config"])}
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: the recorded policy/encoder config is invalid: {e}") from e
    diffs = _diff("policy_config", saved, policy.config.to_dict())
    current = encoder_record(policy.encoder)
    diffs += _diff("encoder", saved_encoder, {"type": current["type"], "config": current["config"]})
    if diffs:
        raise CheckpointError(f"{path} holds another architecture than the given policy: " + "; ".join(diffs[:8]))


def _recorded_encoder_config(kind: str, values: Mapping[str, Any]) -> dict[str, Any]:
    """A recorded encoder config read back through its dataclass (fields added since take their defaults)."""
    if kind == "small":
        return SmallEncoderConfig(**values).to_dict()
    from recast_rl.model.backbone.hf_config import hf_config_from_mapping

    return hf_config_from_mapping(values).to_dict()


def _diff(prefix: str, saved: Any, current: Any) -> list[str]:
    return json_differences(prefix, saved, current, saved_label="checkpoint", current_label="policy")


# --- sharing: config.json + model.safetensors -------------------------------------------------------------
PRETRAINED_FORMAT = "recast-rl-pretrained"
PRETRAINED_CONFIG = "config.json"
PRETRAINED_WEIGHTS = "model.safetensors"


def save_pretrained(policy: RecastPolicy, path: str | os.PathLike) -> Path:
    """Write ``policy`` to share it, in the field's layout: ``config.json`` (policy and encoder config, checksums)
    and ``model.safetensors`` (its weights, normaliser included), plus ``backbone/`` for a Hugging Face encoder;
    atomically, as a checkpoint. A frozen backbone is referenced as in a checkpoint (path + sha256)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta: dict[str, Any] = {"format": PRETRAINED_FORMAT, "version": VERSION,
                            "policy_config": policy.config.to_dict(), "encoder": _encoder_record(policy)}
    referenced = set(_referenced_entries(policy))

    def write(tmp: Path) -> dict[str, str]:
        files = {PRETRAINED_WEIGHTS: _save_tensors(tmp / PRETRAINED_WEIGHTS, _held(policy.state_dict(), referenced))}
        return {**files, **_save_backbone_files(policy, tmp)}

    _write_directory(path, meta, PRETRAINED_CONFIG, write)
    logger.info("saved the policy to %s (%s + %s)", path, PRETRAINED_CONFIG, PRETRAINED_WEIGHTS)
    return path


def load_pretrained(path_or_repo_id: str | os.PathLike, *, device: str | torch.device = "cpu",
                    revision: str | None = None) -> RecastPolicy:
    """The policy :func:`save_pretrained` wrote, from a local directory or a Hugging Face hub repository id (only
    a repo id that is not a local directory is downloaded, with ``huggingface_hub.snapshot_download``); checked
    as a checkpoint is (record and file checksums, finite weights). Returns it in eval mode."""
    path = Path(path_or_repo_id).expanduser()
    if not path.is_dir():
        from recast_rl.model.backbone.hf_config import is_hub_id

        if not is_hub_id(str(path_or_repo_id)):
            raise CheckpointError(f"{path_or_repo_id}: no such directory, and not a hub repository id (owner/name); "
                                  f"expected a directory holding {PRETRAINED_CONFIG} and {PRETRAINED_WEIGHTS}")
        from huggingface_hub import snapshot_download

        path = Path(snapshot_download(str(path_or_repo_id), revision=revision))
    file = path / PRETRAINED_CONFIG
    if not file.is_file():
        raise CheckpointError(f"{file} is missing: {path} is not a saved recast-rl policy (save_pretrained writes "
                              f"{PRETRAINED_CONFIG} and {PRETRAINED_WEIGHTS})")
    meta = read_json_record(file, record_format=PRETRAINED_FORMAT, version=VERSION, error=CheckpointError,
                            what="the policy's config")
    for name in ("policy_config", "encoder", FILES_ENTRY, RECORD_SHA256):
        if name not in meta:
            raise CheckpointError(f"{file}: entry {name!r} is missing")
    _check_record(meta, file)
    policy = build_policy(meta, path)
    _load_weights(policy, path / PRETRAINED_WEIGHTS, meta)
    return policy.to(device).eval()
