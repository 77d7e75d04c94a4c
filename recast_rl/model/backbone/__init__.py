"""Context encoders: observation (images, proprio, task state, instruction) -> tokens + padding mask.

- ``VisionLanguageEncoder``: the interface the policy calls.
- ``SmallVisionLanguageEncoder`` / ``SmallEncoderConfig``: the small trainable CPU default.
- ``HFVisionLanguageEncoder``: a Hugging Face Qwen-VL adapter (needs the ``vlm`` extra); ``HFEncoderConfig``
  and ``build_hf_encoder`` (hf_config.py) make it from plain config values.
- ``build_encoder`` / ``encoder_record`` (factory.py): the one encoder choice (``{"type": "small" | "hf"}``)
  recipes, ``RecastPolicy.from_preset`` and checkpoints share.
"""

from recast_rl.model.backbone.base import VectorToken, VisionLanguageEncoder
from recast_rl.model.backbone.factory import ENCODER_TYPES, build_encoder, encoder_record
from recast_rl.model.backbone.hf import HFVisionLanguageEncoder, QwenVLImagePreprocessing
from recast_rl.model.backbone.hf_config import HFEncoderConfig, build_hf_encoder
from recast_rl.model.backbone.small import SmallEncoderConfig, SmallVisionLanguageEncoder
from recast_rl.model.backbone.tokenizer import WordHashTokenizer

__all__ = [
    "ENCODER_TYPES",
    "HFEncoderConfig",
    "HFVisionLanguageEncoder",
    "QwenVLImagePreprocessing",
    "SmallEncoderConfig",
    "SmallVisionLanguageEncoder",
    "VectorToken",
    "VisionLanguageEncoder",
    "WordHashTokenizer",
    "build_encoder",
    "build_hf_encoder",
    "encoder_record",
]
