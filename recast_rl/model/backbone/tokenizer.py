"""A deterministic word tokenizer: lower-cased words and punctuation hashed into a fixed vocabulary.

No vocabulary file and no download: ``id = 2 + crc32(utf-8 word) mod (vocab_size - 2)``, with id 0
for padding and id 1 for a start token that begins every instruction (so no instruction is empty
and every sequence has at least one valid position). The tokenizer is fully defined by two plain
config values (``vocab_size``, ``max_len``) plus this code; a ``fingerprint`` buffer (the ids of a
fixed probe sentence) is saved in the state dict, and loading a state dict whose fingerprint does
not match the running code raises instead of silently re-mapping words.

Distinct words may share an id (hash collisions); with a few hundred instruction words and
``vocab_size=4096`` a given pair collides with probability 1/4094.
"""

from __future__ import annotations

import re
import zlib

import torch
from torch import Tensor, nn

PAD_ID = 0
BOS_ID = 1
NUM_SPECIAL = 2
_WORD = re.compile(r"\w+|[^\w\s]")
_PROBE = "pick up the red cube, then put it in the drawer!"


class WordHashTokenizer(nn.Module):
    """``tokenizer(list_of_str) -> (ids int64 [B, L], mask bool [B, L])``, L = longest in the batch."""

    fingerprint: Tensor

    def __init__(self, vocab_size: int, max_len: int) -> None:
        super().__init__()
        if vocab_size <= NUM_SPECIAL:
            raise ValueError(f"vocab_size: expected > {NUM_SPECIAL}, got {vocab_size}")
        if max_len < 1:
            raise ValueError(f"max_len: expected >= 1, got {max_len}")
        self.vocab_size = vocab_size
        self.max_len = max_len
        self.register_buffer("fingerprint", torch.tensor(self._encode(_PROBE), dtype=torch.int64))

    def words(self, text: str) -> list[str]:
        """The units that get one id each: lower-cased words and single punctuation marks."""
        return _WORD.findall(text.lower())

    def _encode(self, text: str) -> list[int]:
        span = self.vocab_size - NUM_SPECIAL
        return [BOS_ID] + [NUM_SPECIAL + zlib.crc32(w.encode("utf-8")) % span for w in self.words(text)]

    def encode(self, text: str) -> list[int]:
        """One instruction -> ids, starting with the start token; raises if longer than ``max_len``."""
        ids = self._encode(text)
        if len(ids) > self.max_len:
            raise ValueError(
                f"instruction {text!r} has {len(ids)} tokens (start token included), more than "
                f"max_instruction_len={self.max_len}; raise max_instruction_len in the encoder config"
            )
        return ids

    def forward(self, instructions: list[str]) -> tuple[Tensor, Tensor]:
        if isinstance(instructions, str) or not all(isinstance(s, str) for s in instructions):
            raise ValueError(f"instructions: expected a list of str, got {type(instructions).__name__}")
        if len(instructions) == 0:
            raise ValueError("instructions: expected at least one instruction, got an empty list")
        encoded = [self.encode(s) for s in instructions]
        length = max(len(e) for e in encoded)
        ids = torch.full((len(encoded), length), PAD_ID, dtype=torch.int64)  # [B, L]
        for i, e in enumerate(encoded):
            ids[i, : len(e)] = torch.tensor(e, dtype=torch.int64)
        return ids, ids != PAD_ID

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, *args) -> None:
        saved = state_dict.get(prefix + "fingerprint")
        if saved is not None and not torch.equal(saved.cpu(), self.fingerprint.cpu()):
            raise ValueError(
                f"{prefix}fingerprint: the checkpoint's tokenizer maps the probe sentence to "
                f"{saved.tolist()}, "
                f"this code to {self.fingerprint.tolist()}; the checkpoint was saved with a different "
                "tokenizer (vocab_size or algorithm) and its word ids would be wrong"
            )
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, *args)
