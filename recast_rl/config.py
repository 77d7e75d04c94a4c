"""Typed configuration of the RecastVLA policy and its presets.

Four presets: ``paper`` (the paper's DiT-B action expert), ``small`` (a wider CPU preset),
``demo`` (the main job on a 2-core CPU) and ``tiny`` (tests). Every dataclass checks itself in
``__post_init__`` and raises ``ValueError`` naming the field, the value received and what is expected.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from recast_rl.core.validation import is_positive_float, is_positive_int, require

MEMORY_KINDS: tuple[str, ...] = ("shared", "layer_local", "none")
DIVERGENCE_POLICIES: tuple[str, ...] = ("raise", "reset")
KEY_NORMS: tuple[str, ...] = ("none", "l2", "rms")
STEP_SIZE_FORMS: tuple[str, ...] = ("exp", "bounded")
#: MemoryConfig fields removed in 0.1.0 (measured, or used by no preset or recipe; docs/training.md "Removed
#: options"), with the value they held by default: a checkpoint that recorded the default still loads
REMOVED_MEMORY_FIELDS: dict[str, Any] = {"w0_init": 1.0, "out_proj_init": "default", "write_gate": "none",
                                         "write_gate_init": 0.0}
#: the last commit that had them
REMOVED_IN = "c0274f9"


def _positive_int(name: str, value: Any) -> None:
    require(is_positive_int(value), name, value, "a positive integer")


@dataclass
class MemoryConfig:
    """Fast-weight execution memory (paper Sec. 3.2-3.3).

    The fields from ``inner_norm`` to ``weight_norm`` are the learning options of docs/policy.md
    ("Memory options"); their defaults are the paper's equations, and each non-default value is a
    named deviation (docs/paper_map.md). ``MEMORY_FLAVOURS`` bundles the combination the CPU main
    job uses.
    """

    width: int | None = None
    """D: width of the slot features the memory reads and writes. Derived: :class:`PolicyConfig` sets it
    to ``expert.width`` (give it only for a memory built on its own; a given value must agree)."""
    num_sites: int | None = None
    """J: number of access sites (one per cross-/self-attention block pair). Derived: :class:`PolicyConfig`
    sets it to ``expert.num_blocks // 2`` (give it only for a memory built on its own; it must agree)."""
    memory_dim: int = 64
    """M: input/output width of the fast MLP f_W."""
    memory_hidden: int = 128
    """H_d: hidden width of the fast MLP f_W."""
    base_lr: float = 0.1
    """η_0 in η = η_0·exp(ρ)."""
    read_gate_init: float = 0.1
    """Initial γ_j. Small but non-zero: tanh(γ)=0 would block every gradient into the memory path."""
    flow_gate_hidden: int = 16
    """Hidden width of the flow-time gate g_ψ(τ)."""
    max_drift_ratio: float = 1e3
    """Guard: ‖W_t - W_0‖ may not exceed this multiple of ‖W_0‖."""
    on_divergence: str = "raise"
    """What the guard does on a non-finite or drifting state: "raise" or "reset" (to W_0, counted)."""
    inner_norm: bool = False
    """f_W(x) = x + LN(MLP_W(x)) (the TTT-MLP form) instead of the paper's f_W(x) = MLP_W(x)."""
    key_norm: str = "none"
    """Keys and queries before f_W: "none" (paper), "l2" (unit norm) or "rms" (norm √M)."""
    step_size: str = "exp"
    """η = η_0·exp(ρ) ("exp", the paper; η_0 = ``base_lr``) or η = η_max·sigmoid(ρ) ("bounded")."""
    max_lr: float = 1.0
    """η_max of ``step_size="bounded"`` (η = η_max / 2 at init); unused by "exp"."""
    weight_norm: bool = False
    """After each step, rescale every column of w1 and w2 (one hidden/output unit's incoming weights)
    to the norm of the same column of W_0 (LaCT's weight norm)."""

    def __post_init__(self) -> None:
        for name in ("width", "num_sites"):  # None: derived from the expert by PolicyConfig
            if getattr(self, name) is not None:
                _positive_int(f"memory.{name}", getattr(self, name))
        for name in ("memory_dim", "memory_hidden", "flow_gate_hidden"):
            _positive_int(f"memory.{name}", getattr(self, name))
        require(self.max_drift_ratio > 0, "memory.max_drift_ratio", self.max_drift_ratio, "a positive float")
        require(self.on_divergence in DIVERGENCE_POLICIES, "memory.on_divergence", self.on_divergence,
                 f"one of {DIVERGENCE_POLICIES}")
        for name in ("inner_norm", "weight_norm"):
            require(isinstance(getattr(self, name), bool), f"memory.{name}", getattr(self, name), "true or false")
        require(self.key_norm in KEY_NORMS, "memory.key_norm", self.key_norm, f"one of {KEY_NORMS}")
        require(self.step_size in STEP_SIZE_FORMS, "memory.step_size", self.step_size, f"one of {STEP_SIZE_FORMS}")
        for name in ("base_lr", "max_lr"):
            value = getattr(self, name)
            require(is_positive_float(value), f"memory.{name}", value, "a finite positive float")


@dataclass
class ExpertConfig:
    """GR00T-style DiT action expert: alternating cross-/self-attention blocks."""

    width: int = 128
    """D: token width of slots and action tokens."""
    num_blocks: int = 4
    """Total blocks, cross- and self-attention alternating; must be even (J = num_blocks / 2)."""
    num_heads: int = 4
    num_slots: int = 16
    """N: learned latent slots that interface with the memory."""
    chunk_size: int = 8
    """H: actions per chunk."""
    action_dim: int = 4
    """d_a: action dimension."""
    context_dim: int = 128
    """Width of the vision-language tokens the expert cross-attends to."""
    mlp_ratio: float = 4.0
    time_embed_dim: int = 64
    """Width of the sinusoidal flow-time embedding."""

    def __post_init__(self) -> None:
        for name in ("width", "num_blocks", "num_heads", "num_slots", "chunk_size", "action_dim",
                     "context_dim", "time_embed_dim"):
            _positive_int(f"expert.{name}", getattr(self, name))
        require(self.num_blocks % 2 == 0, "expert.num_blocks", self.num_blocks,
                 "an even number (cross- and self-attention blocks alternate)")
        require(self.width % self.num_heads == 0, "expert.width", self.width,
                 f"a multiple of expert.num_heads={self.num_heads}")
        require(self.mlp_ratio > 0, "expert.mlp_ratio", self.mlp_ratio, "a positive float")

    @property
    def num_sites(self) -> int:
        return self.num_blocks // 2


@dataclass
class PolicyConfig:
    """Everything that defines a RecastVLA policy's architecture."""

    expert: ExpertConfig = field(default_factory=ExpertConfig)
    memory: MemoryConfig = field(default_factory=MemoryConfig)
    memory_kind: str = "shared"
    """"shared" (RecastVLA), "layer_local" (App. A.2 control) or "none" (Matched Base)."""
    num_flow_steps: int = 4
    """K: Euler steps at deployment."""
    next_press_classes: int = 0
    """Outputs of a training-only head on the expert's slot tokens at its last site that names the next
    press of the instructed program (``SequentialFlowMatchingLoss(next_press_weight=)``; the button tasks'
    classes: ``recast_rl.envs.tasks.programs.NEXT_PRESS_CLASSES``); 0: no head. Nothing at deployment reads it."""

    def __post_init__(self) -> None:
        if isinstance(self.expert, dict):
            self.expert = ExpertConfig(**self.expert)
        if isinstance(self.memory, dict):
            self.memory = MemoryConfig(**self.memory)
        require(self.memory_kind in MEMORY_KINDS, "memory_kind", self.memory_kind, f"one of {MEMORY_KINDS}")
        _positive_int("num_flow_steps", self.num_flow_steps)
        require(isinstance(self.next_press_classes, int) and not isinstance(self.next_press_classes, bool)
                and self.next_press_classes >= 0, "next_press_classes", self.next_press_classes,
                "an int >= 0 (0: no next-press head)")
        # the memory's sizes are the expert's: derived here; a config that states them (a saved one) must agree
        require(self.memory.width in (None, self.expert.width), "memory.width", self.memory.width,
                 f"equal to expert.width={self.expert.width} (or left out: it is derived from the expert)")
        require(self.memory.num_sites in (None, self.expert.num_sites), "memory.num_sites", self.memory.num_sites,
                 f"expert.num_blocks / 2 = {self.expert.num_sites} (or left out: it is derived from the expert)")
        self.memory = dataclasses.replace(self.memory, width=self.expert.width, num_sites=self.expert.num_sites)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PolicyConfig:
        """The config of :meth:`to_dict`'s dict. A removed memory field (``REMOVED_MEMORY_FIELDS``) that holds
        its default is dropped; one that holds another value is refused, naming it."""
        memory = data.get("memory")
        if isinstance(memory, dict):
            data = {**data, "memory": without_removed_fields(memory)}
        return cls(**data)


def without_removed_fields(memory: dict[str, Any]) -> dict[str, Any]:
    """``memory`` without the removed fields that hold their default; ``ValueError`` for one that does not
    (the behaviour it selected is gone, so the config cannot be rebuilt)."""
    for name, default in REMOVED_MEMORY_FIELDS.items():
        if name in memory and memory[name] != default:
            raise ValueError(f"memory.{name}={memory[name]!r}: this option was removed (the last commit that had it is "
                             f"{REMOVED_IN}; docs/training.md \"Removed options\"); only its default {default!r} "
                             "can still be read")
    return {k: v for k, v in memory.items() if k not in REMOVED_MEMORY_FIELDS}


_PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    # Paper: DiT-B, 16 blocks of width 768, 12 heads, N=32 slots, J=8 sites, 256→512→256 fast MLP.
    "paper": {
        "expert": dict(width=768, num_blocks=16, num_heads=12, num_slots=32, chunk_size=8, context_dim=768),
        "memory": dict(memory_dim=256, memory_hidden=512),
    },
    # A wider CPU preset: width 128, 4 blocks (J=2), N=16, 64→128→64, 4 heads.
    "small": {
        "expert": dict(width=128, num_blocks=4, num_heads=4, num_slots=16, chunk_size=8, context_dim=128),
        "memory": dict(memory_dim=64, memory_hidden=128),
    },
    # The main job on a 2-core CPU (`make demo`): tiny's layout at twice its width; at the main job's
    # budget it learned the button tasks where tiny did not, for 1.3-1.5x tiny's step time (docs/results.md,
    # "Main job preset").
    "demo": {
        "expert": dict(width=64, num_blocks=4, num_heads=2, num_slots=4, chunk_size=4, context_dim=64,
                       time_embed_dim=16),
        "memory": dict(memory_dim=8, memory_hidden=16),
    },
    # Tests: the smallest configuration that still has two access sites.
    "tiny": {
        "expert": dict(width=32, num_blocks=4, num_heads=2, num_slots=4, chunk_size=4, context_dim=32,
                       time_embed_dim=16),
        "memory": dict(memory_dim=8, memory_hidden=16),
    },
}
PRESETS: tuple[str, ...] = tuple(_PRESETS)

# Memory flavours: named bundles of MemoryConfig options (docs/policy.md "Memory options"). "paper" is
# the paper's equations; "fast" is the combination that learns the hard recall task at the CPU widths
# (chosen by scripts/memory_sweep.py, table in docs/results.md).
MEMORY_FLAVOURS: dict[str, dict[str, Any]] = {
    "paper": {},
    "fast": {"inner_norm": True, "key_norm": "rms", "step_size": "bounded", "max_lr": 1.0, "read_gate_init": 1.0,
             "weight_norm": True},
}


def preset(name: str, memory_kind: str = "shared", memory_flavour: str = "paper", **overrides: Any) -> PolicyConfig:
    """Build a preset's config. ``memory_flavour`` names a bundle of memory options
    (``MEMORY_FLAVOURS``); ``overrides`` may name ``num_flow_steps`` or any field of ``ExpertConfig`` /
    ``MemoryConfig`` and win over the flavour's (``width`` and ``num_blocks`` are the expert's; the
    memory derives its width and site count from them)."""
    if name not in _PRESETS:
        raise ValueError(f"preset={name!r} is unknown: expected one of {PRESETS}")
    if memory_flavour not in MEMORY_FLAVOURS:
        raise ValueError(f"memory_flavour={memory_flavour!r} is unknown: expected one of {tuple(MEMORY_FLAVOURS)}")
    expert = dict(_PRESETS[name]["expert"])
    memory = {**_PRESETS[name]["memory"], **MEMORY_FLAVOURS[memory_flavour]}
    top: dict[str, Any] = {}
    expert_fields = {f.name for f in dataclasses.fields(ExpertConfig)}
    memory_fields = {f.name for f in dataclasses.fields(MemoryConfig)}
    for key, value in overrides.items():
        if key in ("num_flow_steps", "next_press_classes"):
            top[key] = value
        elif key in expert_fields:
            expert[key] = value
        elif key in memory_fields:
            memory[key] = value
        else:
            valid = sorted(expert_fields | memory_fields | {"num_flow_steps", "next_press_classes"})
            raise ValueError(f"override {key}={value!r} is unknown: expected one of {valid}")
    return PolicyConfig(expert=ExpertConfig(**expert), memory=MemoryConfig(**memory),
                        memory_kind=memory_kind, **top)
