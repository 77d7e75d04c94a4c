"""The vision-language encoder interface and the input checks every encoder shares.

An encoder turns one observation (flat batch ``B``; the policy flattens any leading dims) into
context tokens for the action expert's cross-attention::

    images:             {camera: uint8 [B, C, H, W]} | None
    proprio:            float [B, P] | None          (normalised by the policy)
    task_state:         float [B, S] | None          (normalised by the policy)
    instruction_tokens: int64 [B, L], instruction_mask: bool [B, L]   (from ``tokenize``)
    ->  tokens float [B, T, token_dim], mask bool [B, T]   (True = valid, False = padding)

Tokenising is a separate call (``tokenize(list[str]) -> (ids, mask)``) so the policy can tokenise
an instruction once per episode or per call and reuse the ids across the K flow evaluations.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch
from torch import Tensor, nn


class VisionLanguageEncoder(nn.Module, ABC):
    """Base class of every context encoder (see the module docstring for the contract).

    Subclasses set these attributes in ``__init__``; the policy reads them to check an env's specs:

    - ``token_dim``: width D of the output tokens.
    - ``cameras``: camera names the encoder expects, in token order (may be empty).
    - ``image_size``: ``(H, W)`` every camera's image must have.
    - ``image_channels``: C of every camera's image.
    - ``proprio_dim`` / ``task_state_dim``: P / S; 0 means the input is not used and must be None.
    - ``max_instruction_len``: the most instruction tokens ``tokenize`` gives; None (the default): no limit.
    """

    token_dim: int
    cameras: tuple[str, ...]
    image_size: tuple[int, int]
    image_channels: int
    proprio_dim: int
    task_state_dim: int
    max_instruction_len: int | None = None

    @abstractmethod
    def tokenize(self, instructions: list[str]) -> tuple[Tensor, Tensor]:
        """Instruction strings -> ids int64 [B, L] and mask bool [B, L] (True = real token), on CPU."""

    @abstractmethod
    def forward(
        self,
        images: dict[str, Tensor] | None,
        proprio: Tensor | None,
        task_state: Tensor | None,
        instruction_tokens: Tensor,
        instruction_mask: Tensor,
    ) -> tuple[Tensor, Tensor]:
        """Observation -> tokens [B, T, token_dim] and mask bool [B, T] (True = valid)."""

    @abstractmethod
    def num_tokens(self, instruction_len: int) -> int:
        """T, the number of output tokens for instructions padded to ``instruction_len``."""

    def max_tokens(self) -> int | None:
        """The most output tokens T of any batch (``num_tokens(max_instruction_len)``); None without a limit."""
        return None if self.max_instruction_len is None else self.num_tokens(self.max_instruction_len)

    def check_inputs(
        self,
        images: dict[str, Tensor] | None,
        proprio: Tensor | None,
        task_state: Tensor | None,
        instruction_tokens: Tensor,
        instruction_mask: Tensor,
    ) -> int:
        """Raise ``ValueError`` naming the offending input unless the inputs match the encoder; return B."""
        if not isinstance(instruction_tokens, Tensor) or instruction_tokens.dtype != torch.int64:
            raise ValueError(
                f"instruction_tokens: expected an int64 tensor [B, L] from tokenize(), "
                f"got {_describe(instruction_tokens)}"
            )
        if instruction_tokens.ndim != 2:
            raise ValueError(f"instruction_tokens: expected shape [B, L], got {tuple(instruction_tokens.shape)}")
        if not isinstance(instruction_mask, Tensor) or instruction_mask.dtype != torch.bool:
            raise ValueError(
                f"instruction_mask: expected a bool tensor [B, L] from tokenize(), got {_describe(instruction_mask)}"
            )
        if instruction_mask.shape != instruction_tokens.shape:
            raise ValueError(
                f"instruction_mask: expected the shape of instruction_tokens "
                f"{tuple(instruction_tokens.shape)}, "
                f"got {tuple(instruction_mask.shape)}"
            )
        batch = instruction_tokens.shape[0]
        _check_images(images, self.cameras, (self.image_channels, *self.image_size), batch)
        dtype = self.vector_dtype()
        _check_vector("proprio", proprio, self.proprio_dim, batch, dtype)
        _check_vector("task_state", task_state, self.task_state_dim, batch, dtype)
        return batch

    def vector_dtype(self) -> torch.dtype | None:
        """The dtype proprio and task state must arrive in (``None``: any float; the encoder converts them)."""
        return None


class VectorToken(nn.Module):
    """A low-dimensional vector (proprio, task state) as one token: MLP in_dim -> D -> D, GELU."""

    def __init__(self, in_dim: int, token_dim: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(in_dim, token_dim), nn.GELU(), nn.Linear(token_dim, token_dim))

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x).unsqueeze(1)  # [B, 1, D]


def _describe(x: object) -> str:
    if isinstance(x, Tensor):
        return f"{str(x.dtype).removeprefix('torch.')} {list(x.shape)}"
    return type(x).__name__


def _check_images(
    images: dict[str, Tensor] | None, cameras: tuple[str, ...], chw: tuple[int, int, int], batch: int
) -> None:
    if not cameras:
        if images:
            raise ValueError(
                f"images: this encoder declares no cameras but got {sorted(images)}; "
                "add them to the encoder config's cameras or drop them from the observation"
            )
        return
    if images is None:
        raise ValueError(f"images: expected cameras {list(cameras)}, got None")
    if not isinstance(images, dict):
        raise ValueError(f"images: expected a dict camera -> uint8 [B, C, H, W], got {type(images).__name__}")
    missing, unexpected = set(cameras) - set(images), set(images) - set(cameras)
    if missing or unexpected:
        raise ValueError(
            f"images: expected cameras {list(cameras)}, got {sorted(images)} "
            f"(missing {sorted(missing)}, unexpected {sorted(unexpected)}); "
            "fix the config's cameras or the env"
        )
    c, h, w = chw
    for name in cameras:
        img = images[name]
        if not isinstance(img, Tensor) or img.dtype != torch.uint8 or tuple(img.shape) != (batch, c, h, w):
            raise ValueError(
                f"images[{name!r}]: expected uint8 [{batch}, {c}, {h}, {w}] (B from instruction_tokens; "
                f"channels first), got {_describe(img)}"
            )


def _check_vector(field: str, x: Tensor | None, dim: int, batch: int, dtype: torch.dtype | None = None) -> None:
    if dim == 0:
        if x is not None:
            raise ValueError(
                f"{field}: this encoder was configured with {field}_dim=0 but got {_describe(x)}; "
                f"set {field}_dim={x.shape[-1] if isinstance(x, Tensor) else '?'} in its config or pass None"
            )
        return
    if x is None:
        raise ValueError(f"{field}: expected float [B, {dim}] ({field}_dim={dim} in the config), got None")
    if not isinstance(x, Tensor) or not x.is_floating_point() or tuple(x.shape) != (batch, dim):
        raise ValueError(f"{field}: expected float [{batch}, {dim}], got {_describe(x)}")
    if dtype is not None and x.dtype != dtype:
        raise ValueError(f"{field}: expected {dtype} (the encoder's dtype), got {_describe(x)}; convert it first, "
                         f"e.g. {field}.to({dtype})")
    finite = torch.isfinite(x)
    if not bool(finite.all()):
        rows = (~finite).any(-1).nonzero().flatten().tolist()
        raise ValueError(f"{field}: expected finite values, got {int((~finite).sum())} non-finite entries in batch "
                         f"rows {rows[:8]}: a NaN or inf observation would give a chunk of NaN actions")
