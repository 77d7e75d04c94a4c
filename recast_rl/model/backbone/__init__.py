"""Context encoders: observation (images, proprio, task state, instruction) -> tokens + padding mask.

- ``VisionLanguageEncoder``: the interface the policy calls.
- ``SmallVisionLanguageEncoder`` / ``SmallEncoderConfig``: the small trainable CPU default.
- ``HFVisionLanguageEncoder``: a Hugging Face Qwen-VL adapter (needs the ``vlm`` extra).
"""

from recast_rl.model.backbone.base import VectorToken, VisionLanguageEncoder
from recast_rl.model.backbone.hf import HFVisionLanguageEncoder, QwenVLImagePreprocessing
from recast_rl.model.backbone.small import SmallEncoderConfig, SmallVisionLanguageEncoder
from recast_rl.model.backbone.tokenizer import WordHashTokenizer

__all__ = [
    "HFVisionLanguageEncoder",
    "QwenVLImagePreprocessing",
    "SmallEncoderConfig",
    "SmallVisionLanguageEncoder",
    "VectorToken",
    "VisionLanguageEncoder",
    "WordHashTokenizer",
]
