"""The default encoder: small, trainable from scratch, fast on a CPU.

Token layout (T = n_cameras·grid² + [proprio] + [task_state] + L)::

    [cam_0 grid tokens | cam_1 grid tokens | ... | proprio | task_state | instruction (L, padded)]

- Images: uint8 -> float in [-1, 1]; a conv stem shared by all cameras (stride-2 convs, GroupNorm,
  GELU), adaptive average pooling to a fixed ``grid_size x grid_size`` grid, a linear map to D,
  plus a learned position embedding per grid cell and a learned embedding per camera.
- Instruction: ``WordHashTokenizer`` ids -> embedding + learned position embedding -> a few
  pre-norm transformer layers whose attention ignores padding (``text_encoder="transformer"``), or
  embedding -> a bidirectional GRU without positions (``"gru"``); either way a valid token's output
  does not depend on how far its batch is padded.
- Proprio / task state: one token each from a 2-layer MLP (``state_token="separate"``), or one token
  from a 2-layer MLP over their concatenation (``"joint"``: the MLP can form differences such as
  button position minus TCP position directly, instead of through cross-attention over two tokens).
- A final LayerNorm over all tokens; padded positions are set to zero and masked False.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from recast_rl.core.validation import is_positive_int, require
from recast_rl.model.backbone.base import VectorToken, VisionLanguageEncoder
from recast_rl.model.backbone.tokenizer import PAD_ID, WordHashTokenizer


@dataclass
class SmallEncoderConfig:
    """Configuration of ``SmallVisionLanguageEncoder`` (plain values only: saved as JSON with the policy)."""

    token_dim: int = 128
    """Width D of every output token."""
    cameras: tuple[str, ...] = ("base_camera",)
    """Camera names, in token order; may be empty for state-only policies."""
    image_size: tuple[int, int] = (64, 64)
    """(H, W) of every camera image (an int means square)."""
    image_channels: int = 3
    """C of every camera image (channels first)."""
    stem_channels: tuple[int, ...] = (32, 64, 128)
    """Output channels of the stride-2 conv layers of the image stem."""
    grid_size: int = 4
    """Each camera gives grid_size² tokens (adaptive average pooling of the stem's feature map)."""
    proprio_dim: int = 0
    """P, size of the proprio vector; 0 = not used (passing one then raises)."""
    task_state_dim: int = 0
    """S, size of the low-dimensional task state; 0 = not used (passing one then raises)."""
    vocab_size: int = 4096
    """Hashed word vocabulary, 2 special ids (pad, start) included."""
    max_instruction_len: int = 32
    """Most instruction tokens (start token included); longer instructions raise in tokenize()."""
    text_encoder: str = "transformer"
    """What reads the instruction's word embeddings: "transformer" (learned positions, pre-norm layers whose
    attention ignores padding) or "gru" (a bidirectional GRU, no position embedding; each output token is
    the concatenation of the forward and backward states at that word)."""
    text_layers: int = 1
    """Layers of that encoder over the instruction tokens (0 = embeddings only)."""
    text_heads: int = 4
    """Attention heads of the transformer layers; must divide token_dim."""
    state_token: str = "separate"
    """"separate": one token for proprio and one for the task state; "joint": one token from both."""

    def __post_init__(self) -> None:
        # Configs arrive from YAML/JSON as lists: normalise to tuples before checking.
        if isinstance(self.image_size, int):
            self.image_size = (self.image_size, self.image_size)
        self.image_size = tuple(self.image_size)
        self.cameras = tuple(self.cameras)
        self.stem_channels = tuple(self.stem_channels)
        for name in ("token_dim", "image_channels", "grid_size", "max_instruction_len", "text_heads"):
            _positive(name, getattr(self, name))
        for name in ("proprio_dim", "task_state_dim", "text_layers"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 0:
                raise ValueError(f"{name}: expected an int >= 0, got {getattr(self, name)!r}")
        if len(self.cameras) != len(set(self.cameras)) or not all(isinstance(c, str) and c for c in self.cameras):
            raise ValueError(f"cameras: expected distinct non-empty names, got {list(self.cameras)}")
        if not self.stem_channels or not all(isinstance(c, int) and c > 0 for c in self.stem_channels):
            raise ValueError(f"stem_channels: expected a non-empty tuple of positive ints, got {self.stem_channels}")
        stride = 2 ** len(self.stem_channels)
        smallest = stride * self.grid_size
        if len(self.image_size) != 2 or not all(isinstance(s, int) and s >= smallest for s in self.image_size):
            raise ValueError(
                f"image_size: expected (H, W) with both >= {smallest} "
                f"(grid_size={self.grid_size} cells after a "
                f"stride-{stride} stem), got {self.image_size}"
            )
        if self.vocab_size <= 2:
            raise ValueError(f"vocab_size: expected > 2 (pad and start ids are reserved), got {self.vocab_size}")
        if self.text_encoder not in TEXT_ENCODERS:
            raise ValueError(f"text_encoder={self.text_encoder!r} is invalid: expected one of {TEXT_ENCODERS}")
        if self.text_encoder == "gru" and self.token_dim % 2:
            raise ValueError(f"token_dim: expected an even width with text_encoder='gru' (two directions of "
                             f"token_dim / 2), got {self.token_dim}")
        if self.state_token not in STATE_TOKENS:
            raise ValueError(f"state_token={self.state_token!r} is invalid: expected one of {STATE_TOKENS}")
        if self.token_dim % self.text_heads:
            raise ValueError(f"text_heads: expected a divisor of token_dim={self.token_dim}, got {self.text_heads}")

    def to_dict(self) -> dict:
        """Plain JSON-able values (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}


STATE_TOKENS: tuple[str, ...] = ("separate", "joint")
TEXT_ENCODERS: tuple[str, ...] = ("transformer", "gru")


def _positive(name: str, value: object) -> None:
    require(is_positive_int(value), name, value, "a positive int")


class ImageStem(nn.Module):
    """uint8 [N, C, H, W] -> grid tokens [N, grid², D]."""

    def __init__(self, in_channels: int, channels: tuple[int, ...], grid_size: int, token_dim: int) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        prev = in_channels
        for i, c in enumerate(channels):
            k = 5 if i == 0 else 3
            layers += [nn.Conv2d(prev, c, k, stride=2, padding=k // 2), nn.GroupNorm(min(8, c), c), nn.GELU()]
            prev = c
        self.convs = nn.Sequential(*layers)
        self.pool = nn.AdaptiveAvgPool2d(grid_size)
        self.proj = nn.Linear(prev, token_dim)

    def forward(self, images: Tensor) -> Tensor:
        x = images.float() / 127.5 - 1.0  # [N, C, H, W] in [-1, 1]
        x = self.pool(self.convs(x))  # [N, C', g, g]
        return self.proj(x.flatten(2).transpose(1, 2))  # [N, g², D]


class BidirectionalGRU(nn.Module):
    """[B, L, D] tokens with a right-padding mask -> [B, L, D]: layers of a forward and a backward GRU of
    width D / 2 each, concatenated. The backward pass reads each sequence reversed within its own length
    (an index gather, no packing: the same shapes for every batch, so it traces under torch.compile), so
    a valid token's output does not depend on how far its batch is padded."""

    def __init__(self, width: int, layers: int) -> None:
        super().__init__()
        self.forward_layers = nn.ModuleList(nn.GRU(width, width // 2, batch_first=True) for _ in range(layers))
        self.backward_layers = nn.ModuleList(nn.GRU(width, width // 2, batch_first=True) for _ in range(layers))

    def forward(self, tokens: Tensor, mask: Tensor) -> Tensor:
        length = tokens.shape[1]
        lengths = mask.sum(1, keepdim=True)  # [B, 1]
        positions = torch.arange(length, device=tokens.device).expand_as(mask)  # [B, L]
        # position i of the reversed sequence holds token (n - 1 - i) for i < n; padding stays in place
        reverse = torch.where(mask, lengths - 1 - positions, positions)[..., None].expand_as(tokens)  # [B, L, D]
        for fwd, bwd in zip(self.forward_layers, self.backward_layers, strict=True):
            ahead, _ = fwd(tokens)  # [B, L, D/2]; right padding: valid positions never see a pad
            behind, _ = bwd(tokens.gather(1, reverse))
            behind = behind.gather(1, reverse[..., : behind.shape[-1]])  # back to reading order
            tokens = torch.cat([ahead, behind], dim=-1) * mask[..., None]  # [B, L, D]
        return tokens


class SmallVisionLanguageEncoder(VisionLanguageEncoder):
    """Small trainable context encoder; see the module docstring for the token layout."""

    def __init__(self, config: SmallEncoderConfig) -> None:
        super().__init__()
        self.config = config
        d = config.token_dim
        self.token_dim = d
        self.cameras = config.cameras
        self.image_size = config.image_size
        self.image_channels = config.image_channels
        self.proprio_dim = config.proprio_dim
        self.task_state_dim = config.task_state_dim
        self.max_instruction_len = config.max_instruction_len
        self.tokenizer = WordHashTokenizer(config.vocab_size, config.max_instruction_len)

        num_cells = config.grid_size**2
        self.stem = ImageStem(config.image_channels, config.stem_channels, config.grid_size, d)
        self.image_pos = nn.Parameter(torch.zeros(num_cells, d))  # [g², D]
        self.camera_embed = nn.Parameter(torch.zeros(len(config.cameras), d))  # [n_cam, D]
        joint = config.state_token == "joint" and config.proprio_dim and config.task_state_dim
        self.joint_state_token = VectorToken(config.proprio_dim + config.task_state_dim, d) if joint else None
        self.proprio_token = VectorToken(config.proprio_dim, d) if config.proprio_dim and not joint else None
        self.task_state_token = VectorToken(config.task_state_dim, d) if config.task_state_dim and not joint else None
        self.word_embed = nn.Embedding(config.vocab_size, d, padding_idx=PAD_ID)
        gru = config.text_encoder == "gru"
        # the GRU reads order from its recurrence: no position embedding
        self.word_pos = None if gru else nn.Parameter(torch.zeros(config.max_instruction_len, d))  # [L_max, D]
        self.text_gru = BidirectionalGRU(d, config.text_layers) if gru and config.text_layers else None
        self.text = (
            nn.TransformerEncoder(
                nn.TransformerEncoderLayer(
                    d,
                    config.text_heads,
                    dim_feedforward=2 * d,
                    dropout=0.0,
                    activation="gelu",
                    batch_first=True,
                    norm_first=True,
                ),
                config.text_layers,
                enable_nested_tensor=False,
            )
            if config.text_layers and not gru
            else None
        )
        self.out_norm = nn.LayerNorm(d)
        for p in (self.image_pos, self.camera_embed, self.word_pos):
            if p is not None:
                nn.init.trunc_normal_(p, std=0.02)
        nn.init.trunc_normal_(self.word_embed.weight, std=0.02)

    def vector_dtype(self) -> torch.dtype:
        return self.word_embed.weight.dtype  # the state MLPs' too: the whole encoder is one dtype

    def tokenize(self, instructions: list[str]) -> tuple[Tensor, Tensor]:
        return self.tokenizer(instructions)

    def num_tokens(self, instruction_len: int) -> int:
        states = (int(self.proprio_token is not None) + int(self.task_state_token is not None)
                  + int(self.joint_state_token is not None))
        return len(self.cameras) * self.config.grid_size**2 + states + instruction_len

    def forward(
        self,
        images: dict[str, Tensor] | None,
        proprio: Tensor | None,
        task_state: Tensor | None,
        instruction_tokens: Tensor,
        instruction_mask: Tensor,
    ) -> tuple[Tensor, Tensor]:
        batch = self.check_inputs(images, proprio, task_state, instruction_tokens, instruction_mask)
        length = instruction_tokens.shape[1]
        if length > self.config.max_instruction_len:
            raise ValueError(
                f"instruction_tokens: expected at most max_instruction_len={self.config.max_instruction_len} "
                f"tokens, got {length}"
            )
        parts: list[Tensor] = []
        if self.cameras:
            stacked = torch.cat([images[c] for c in self.cameras])  # [n_cam·B, C, H, W]
            grid = self.stem(stacked).unflatten(0, (len(self.cameras), batch))  # [n_cam, B, g², D]
            grid = grid + self.image_pos + self.camera_embed[:, None, None, :]
            parts.append(grid.permute(1, 0, 2, 3).flatten(1, 2))  # [B, n_cam·g², D]
        if self.joint_state_token is not None:
            parts.append(self.joint_state_token(torch.cat([proprio, task_state], dim=-1)))  # [B, 1, D]
        if self.proprio_token is not None:
            parts.append(self.proprio_token(proprio))  # [B, 1, D]
        if self.task_state_token is not None:
            parts.append(self.task_state_token(task_state))  # [B, 1, D]
        words = self.word_embed(instruction_tokens)  # [B, L, D]
        if self.word_pos is not None:
            words = words + self.word_pos[:length]
        if self.text is not None:
            words = self.text(words, src_key_padding_mask=~instruction_mask)
        if self.text_gru is not None:
            words = self.text_gru(words, instruction_mask)
        parts.append(words)

        tokens = self.out_norm(torch.cat(parts, dim=1))  # [B, T, D]
        n_fixed = tokens.shape[1] - length
        mask = torch.cat([instruction_mask.new_ones(batch, n_fixed), instruction_mask], dim=1)  # [B, T]
        return tokens * mask.unsqueeze(-1), mask
