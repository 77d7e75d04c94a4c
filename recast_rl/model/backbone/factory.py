"""One encoder choice for every caller: ``{"type": "small" | "hf", **fields}`` -> an encoder sized to the data.

A recipe's ``encoder`` node, ``RecastPolicy.from_preset(encoder=...)`` and a checkpoint's record all go
through here, so the two encoders are built, recorded and rebuilt the same way::

    small: SmallEncoderConfig fields (e.g. {"type": "small", "text_encoder": "gru"})
    hf:    HFEncoderConfig fields    (e.g. {"type": "hf", "name_or_path": "/models/Qwen3-VL-4B-Instruct"})
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from recast_rl.core.validation import require
from recast_rl.model.backbone.base import VisionLanguageEncoder
from recast_rl.model.backbone.small import SmallEncoderConfig, SmallVisionLanguageEncoder

ENCODER_TYPES: tuple[str, ...] = ("small", "hf")
#: the small encoder's fields sized from the data and the policy, never set in an encoder choice
SIZED_FIELDS: dict[str, str] = {
    "cameras": "the data's cameras (the demo store's images/<camera> fields, sorted)",
    "image_size": "the data's image size (the store's camera images)",
    "proprio_dim": "the data's proprio width",
    "task_state_dim": "the data's task_state width",
    "token_dim": "the policy's context width (the preset's context_dim)",
}


def encoder_type(values: Mapping[str, Any] | None) -> str:
    """The ``type`` of an encoder choice (``small`` when absent), checked."""
    kind = (values or {}).get("type", "small")
    require(kind in ENCODER_TYPES, "encoder.type", kind, f"one of {ENCODER_TYPES}")
    return kind


def build_encoder(values: Mapping[str, Any] | None, *, token_dim: int, cameras: Sequence[str],
                  image_size: tuple[int, int], proprio_dim: int, task_state_dim: int) -> VisionLanguageEncoder:
    """The encoder ``values`` choose, sized to the data (``cameras`` [sorted], ``image_size``, P, S) and to the
    expert's context width ``token_dim``."""
    values = dict(values or {})
    kind = encoder_type(values)
    values.pop("type", None)
    sizes = {"token_dim": token_dim, "proprio_dim": proprio_dim, "task_state_dim": task_state_dim}
    if kind == "small":
        _check_small_fields(values)
        return SmallVisionLanguageEncoder(SmallEncoderConfig(
            **{"cameras": tuple(cameras), "image_size": tuple(image_size), **sizes, **values}))
    from recast_rl.model.backbone.hf_config import build_hf_encoder, hf_config_from_mapping

    config = hf_config_from_mapping(values)
    _check_data_fits("encoder.cameras", list(config.cameras), list(cameras), "the data's cameras")
    _check_data_fits("encoder.image_size", list(config.image_size), list(image_size), "the data's image size")
    config.cameras, config.image_size = tuple(config.cameras or cameras), tuple(config.image_size or image_size)
    for name, value in sizes.items():  # set from the data and the policy: a configured one must agree
        require(getattr(config, name) in (0, value), f"encoder.{name}", getattr(config, name),
                f"{value} ({SIZED_FIELDS[name]}) or 0 (take it from there)")
        setattr(config, name, value)
    return build_hf_encoder(config)


def _check_small_fields(values: Mapping[str, Any]) -> None:
    """The small encoder's fields of an encoder choice: known ones, none of those sized from the data."""
    known = set(SmallEncoderConfig.__dataclass_fields__)
    unknown = sorted(set(values) - known)
    require(not unknown, "encoder", unknown, f"fields of the small encoder: {sorted(known - set(SIZED_FIELDS))}")
    for name, source in SIZED_FIELDS.items():
        if name in values:
            value = values[name]
            require(False, f"encoder.{name}", list(value) if isinstance(value, Sequence) and not isinstance(value, str)
                    else value, f"no such setting for the small encoder: it is taken from {source}; drop "
                    f"'+encoder.{name}=...'")


def _check_data_fits(field: str, configured: list, data: list, what: str) -> None:
    require(not configured or configured == data, field, configured,
            f"{what}, {data} (or leave it empty to take them): images of another size or cameras are refused")


def encoder_record(encoder: VisionLanguageEncoder) -> dict[str, Any]:
    """``{"type", "config"}`` that :func:`rebuild_encoder` turns back into ``encoder``'s architecture."""
    if isinstance(encoder, SmallVisionLanguageEncoder):
        return {"type": "small", "config": encoder.config.to_dict()}
    from recast_rl.model.backbone.hf import HFVisionLanguageEncoder
    from recast_rl.model.backbone.hf_config import hf_encoder_config

    if isinstance(encoder, HFVisionLanguageEncoder):
        return {"type": "hf", "config": hf_encoder_config(encoder).to_dict()}
    raise TypeError(f"encoder: a {type(encoder).__name__} cannot be recorded; expected SmallVisionLanguageEncoder "
                    "or an HFVisionLanguageEncoder built by build_hf_encoder")


def check_encoder_choice(values: Any) -> bool:
    """Refuse a bad encoder choice before anything is built or written (the recipes' schema calls this): the
    ``type``, each field's type and range (the config dataclass's own checks), and for ``hf`` that
    ``name_or_path`` is a Qwen-VL checkpoint directory or a hub id. True when it is good."""
    require(isinstance(values, Mapping), "encoder", values, "a mapping {type: small | hf, ...fields}")
    kind = encoder_type(values)
    fields = {k: v for k, v in values.items() if k != "type"}
    if kind == "small":
        _check_small_fields(fields)
        SmallEncoderConfig(**fields)
        return True
    from recast_rl.model.backbone.hf_config import hf_config_from_mapping, resolve_backbone

    resolve_backbone(hf_config_from_mapping(fields).name_or_path)
    return True
