"""A tiny, randomly initialised Qwen3-VL checkpoint on disk: the real ``transformers`` classes at a few
thousand parameters, so the Hugging Face path runs end to end on a CPU without downloading weights.

``save_tiny_qwen3_vl(path, words)`` writes what ``Qwen/Qwen3-VL-4B-Instruct`` ships (``config.json``, weights,
a ``Qwen3VLProcessor`` with its tokenizer and image processor) at toy sizes: a word-level tokenizer over
``words`` stands in for Qwen's BPE vocabulary. ``qwen3_vl_4b_config()`` gives the 4B model's dimensions for a
randomly initialised model of the paper's compute (benchmarks/gpu_check.py).
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import torch

from recast_rl.model.backbone.hf import _require_transformers

#: Qwen's vision special tokens, kept at the ids the tiny config names
SPECIAL_TOKENS: dict[str, int] = {"<|image_pad|>": 120, "<|video_pad|>": 121, "<|vision_start|>": 122,
                                  "<|vision_end|>": 123}
PATCH_SIZE = 8


def instruction_words(instructions: Iterable[str]) -> list[str]:
    """The distinct lower-case words and punctuation of ``instructions``, sorted (a tiny tokenizer's vocabulary)."""
    return sorted({w for text in instructions for w in re.findall(r"\w+|[^\w\s]", text.lower())})


def tiny_qwen3_vl_config(*, hidden_size: int = 32, num_layers: int = 2) -> Any:
    """A ``Qwen3VLConfig`` of toy width with Qwen3-VL's structure (mRoPE, deepstack, 2x2 patch merge)."""
    transformers = _require_transformers()
    heads = 2
    return transformers.Qwen3VLConfig(
        text_config=dict(
            vocab_size=128, hidden_size=hidden_size, intermediate_size=2 * hidden_size, num_hidden_layers=num_layers,
            num_attention_heads=heads, num_key_value_heads=1, head_dim=hidden_size // heads,
            rope_parameters=dict(rope_type="default", rope_theta=10000.0, mrope_section=[2, 3, 3],
                                 mrope_interleaved=True),
        ),
        vision_config=dict(
            depth=2, hidden_size=hidden_size, intermediate_size=2 * hidden_size, num_heads=heads,
            patch_size=PATCH_SIZE, spatial_merge_size=2, temporal_patch_size=2, out_hidden_size=hidden_size,
            num_position_embeddings=64, deepstack_visual_indexes=[0],
        ),
        image_token_id=SPECIAL_TOKENS["<|image_pad|>"], video_token_id=SPECIAL_TOKENS["<|video_pad|>"],
        vision_start_token_id=SPECIAL_TOKENS["<|vision_start|>"],
        vision_end_token_id=SPECIAL_TOKENS["<|vision_end|>"],
    )  # fmt: skip


def qwen3_vl_4b_config() -> Any:
    """Qwen3-VL-4B-Instruct's dimensions (36 layers of width 2560, 32 / 8 heads, a 24-block vision tower of
    width 1024), for a randomly initialised model of the paper backbone's compute."""
    transformers = _require_transformers()
    return transformers.Qwen3VLConfig(
        text_config=dict(
            vocab_size=151936, hidden_size=2560, intermediate_size=9728, num_hidden_layers=36,
            num_attention_heads=32, num_key_value_heads=8, head_dim=128, tie_word_embeddings=True,
            rope_parameters=dict(rope_type="default", rope_theta=5000000.0, mrope_section=[24, 20, 20],
                                 mrope_interleaved=True),
        ),
        vision_config=dict(
            depth=24, hidden_size=1024, intermediate_size=4096, num_heads=16, patch_size=16, spatial_merge_size=2,
            temporal_patch_size=2, out_hidden_size=2560, num_position_embeddings=2304,
            deepstack_visual_indexes=[5, 11, 17],
        ),
        image_token_id=151655, video_token_id=151656, vision_start_token_id=151652, vision_end_token_id=151653,
    )  # fmt: skip


def save_tiny_qwen3_vl(path: str | Path, words: Iterable[str], *, seed: int = 0, hidden_size: int = 32,
                       num_layers: int = 2, image_pixels: tuple[int, int] = (32 * 32, 128 * 128)) -> Path:
    """Write a tiny random Qwen3-VL (model + processor) to ``path`` with ``save_pretrained``; returns ``path``.

    ``words`` is the tokenizer's vocabulary (``instruction_words``; others map to ``[UNK]``); ``image_pixels``
    the image processor's (min, max) pixel area, so images keep their size between the two."""
    transformers = _require_transformers()
    from tokenizers import Tokenizer, models, normalizers, pre_tokenizers

    words = [w for w in dict.fromkeys(words) if w not in SPECIAL_TOKENS]
    if len(words) + 2 > min(SPECIAL_TOKENS.values()):
        raise ValueError(f"words: the tiny vocabulary holds at most {min(SPECIAL_TOKENS.values()) - 2} words, "
                         f"got {len(words)}")
    vocab = {w: i for i, w in enumerate(["[PAD]", "[UNK]", *words])}
    vocab.update(SPECIAL_TOKENS)
    tokenizer = Tokenizer(models.WordLevel(vocab, unk_token="[UNK]"))
    tokenizer.normalizer = normalizers.Lowercase()
    tokenizer.pre_tokenizer = pre_tokenizers.Whitespace()
    fast = transformers.PreTrainedTokenizerFast(tokenizer_object=tokenizer, pad_token="[PAD]", unk_token="[UNK]",
                                                additional_special_tokens=list(SPECIAL_TOKENS))
    patches = {"patch_size": PATCH_SIZE, "temporal_patch_size": 2, "merge_size": 2}
    image_processor = transformers.Qwen2VLImageProcessor(
        **patches, image_mean=[0.5] * 3, image_std=[0.5] * 3,
        size={"shortest_edge": image_pixels[0], "longest_edge": image_pixels[1]})
    processor = transformers.Qwen3VLProcessor(image_processor=image_processor, tokenizer=fast,
                                              video_processor=transformers.Qwen3VLVideoProcessor(**patches))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = transformers.Qwen3VLModel(tiny_qwen3_vl_config(hidden_size=hidden_size, num_layers=num_layers))
    path = Path(path)
    model.save_pretrained(path)
    processor.save_pretrained(path)
    return path
