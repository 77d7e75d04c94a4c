"""Execution memory: the fast-weight state W_t and three ways to organise it.

* ``SharedMemory`` (RecastVLA, paper Eq. 2-5): one state W shared by all J access sites, read
  through site-specific projections and updated by one step on a loss pooled over sites and
  flow evaluations.
* ``LayerLocalMemory`` (the paper's App. A.2 control): one state, W_0, step size and flow gate per
  site, each updated only from its own site's features.
* ``NoMemory`` (Matched Base): no reads, no state, no memory parameters.

All three share one interface::

    read(h [*C, B, N, D], state (or its fields, state_fields(state)), site) -> h~ [*C, B, N, D]
    update(state, write_features [C, J, B, N, D], tau [C, B]) -> next state
        = check_step(), then step_fields(fields, write_features, tau) (the tensor-only step that
          torch.compile traces), then guard(fields, batch_size, device) -> TensorDict [B]
    initial_state(batch_size) -> TensorDict [B]     reset(state, mask [B]) -> TensorDict [B]

The state is a TensorDict with batch size [B] holding ``w1 [B, *P, M, Hd]``, ``b1 [B, *P, Hd]``,
``w2 [B, *P, Hd, M]``, ``b2 [B, *P, M]``; ``*P`` is empty for the shared memory and ``[J]`` for the
layer-local one. Each env's state moves by its own write loss, never by a batch mean. Updates run
in float32 with autocast disabled, so mixed precision never touches the state or the step size.
"""

from __future__ import annotations

import logging
import math

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from torch import Tensor, nn

from recast_rl.config import MemoryConfig
from recast_rl.core.validation import is_positive_float
from recast_rl.keys import FAST_STATE_FIELDS
from recast_rl.model.fast_mlp import fast_mlp, write_loss, write_loss_grad

logger = logging.getLogger(__name__)

FastState = tuple[Tensor, ...]
"""A fast state's fields as plain tensors (w1, b1, w2, b2), each [B, ...] (see ``state_fields``)."""


class MemoryDivergenceError(RuntimeError):
    """A fast state became non-finite or drifted too far from W_0."""


class FlowGate(nn.Module):
    """g_ψ(τ) in (0, 1): an MLP 1 → hidden → 1 with SiLU and a sigmoid, applied elementwise."""

    def __init__(self, hidden: int = 16) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(1, hidden), nn.SiLU(), nn.Linear(hidden, 1))

    def forward(self, tau: Tensor) -> Tensor:
        return torch.sigmoid(self.net(tau.unsqueeze(-1))).squeeze(-1)  # same shape as tau


def _layer_norm(x: Tensor) -> Tensor:
    """LayerNorm without affine parameters (the projections after it are learned)."""
    return F.layer_norm(x, x.shape[-1:])


class NoMemory(nn.Module):
    """Matched Base: the action expert without execution memory."""

    has_state = False

    def __init__(self, config: MemoryConfig | None = None) -> None:
        super().__init__()
        self.config = config

    def read(self, h: Tensor, state: TensorDict, site: int) -> Tensor:
        return h

    def update(self, state: TensorDict, write_features: Tensor, tau: Tensor) -> TensorDict:
        return state

    def step_fields(self, fields: FastState, write_features: Tensor, tau: Tensor) -> FastState:
        return fields

    def check_step(self) -> None:
        pass

    def guard(self, fields: FastState, batch_size: torch.Size, device: torch.device | None) -> TensorDict:
        return TensorDict({}, batch_size=batch_size, device=device)

    def initial_state(self, batch_size: int, device: torch.device | str | None = None) -> TensorDict:
        return TensorDict({}, batch_size=[batch_size], device=device)

    def reset(self, state: TensorDict, mask: Tensor) -> TensorDict:
        return state

    def state_shapes(self) -> dict[str, tuple[int, ...]]:
        return {}

    @property
    def num_state_values(self) -> int:
        return 0


class _FastWeightMemory(nn.Module):
    """What the shared and layer-local memories have in common: W_0, the projections, the guard.

    ``state_prefix`` is ``()`` for one shared state and ``(J,)`` for one state per site.
    """

    has_state = True

    def __init__(self, config: MemoryConfig, state_prefix: tuple[int, ...]) -> None:
        super().__init__()
        self.config = config
        d, j, m, hd = config.width, config.num_sites, config.memory_dim, config.memory_hidden
        self.state_prefix = state_prefix
        scale = 1.0  # W_0's initial weights in units of 1/sqrt(fan_in)
        self.init_state = nn.ParameterDict({
            "w1": nn.Parameter(torch.randn(*state_prefix, m, hd) * (scale / math.sqrt(m))),
            "b1": nn.Parameter(torch.zeros(*state_prefix, hd)),
            "w2": nn.Parameter(torch.randn(*state_prefix, hd, m) * (scale / math.sqrt(hd))),
            "b2": nn.Parameter(torch.zeros(*state_prefix, m)),
        })
        self.query_proj = nn.ModuleList(nn.Linear(d, m) for _ in range(j))
        self.out_proj = nn.ModuleList(nn.Linear(m, d) for _ in range(j))
        self.key_proj = nn.ModuleList(nn.Linear(d, m) for _ in range(j))
        self.value_proj = nn.ModuleList(nn.Linear(d, m) for _ in range(j))
        self.read_gate = nn.Parameter(torch.full((j,), float(config.read_gate_init)))
        self.num_guard_resets = 0
        self._step_scale = 1.0

    @property
    def step_scale(self) -> float:
        """Multiplies η; the training recipe's inner-lr warmup ramps it to 1 (deployment: always 1)."""
        return self._step_scale

    @step_scale.setter
    def step_scale(self, value: float) -> None:
        if not is_positive_float(value):
            raise ValueError(f"memory step_scale={value!r} is invalid: expected a finite positive float")
        self._step_scale = float(value)

    # --- state -----------------------------------------------------------------------------------
    def state_shapes(self) -> dict[str, tuple[int, ...]]:
        """Per-env shape of each state field (without the batch dim)."""
        return {name: tuple(self.init_state[name].shape) for name in FAST_STATE_FIELDS}

    @property
    def num_state_values(self) -> int:
        """Fast-state values per env (262,912 for the paper's shared memory)."""
        return sum(p.numel() for p in self.init_state.values())

    def initial_state(self, batch_size: int, device: torch.device | str | None = None) -> TensorDict:
        """W_0 for ``batch_size`` envs; expanded, so gradients reach ``init_state``."""
        fields = {name: self.init_state[name].expand(batch_size, *self.init_state[name].shape)
                  for name in FAST_STATE_FIELDS}
        state = TensorDict(fields, batch_size=[batch_size])
        return state if device is None else state.to(device)

    def reset(self, state: TensorDict, mask: Tensor) -> TensorDict:
        """Replace the state by W_0 where ``mask`` [B] (bool) is true."""
        fields = {}
        for name in FAST_STATE_FIELDS:
            current = state.get(name)
            where = mask.reshape(mask.shape[0], *([1] * (current.dim() - 1)))
            fields[name] = torch.where(where, self.init_state[name].to(current.dtype), current)
        return TensorDict(fields, batch_size=state.batch_size, device=state.device)

    # --- read: Eq. 2 -----------------------------------------------------------------------------
    def site_fields(self, fields: FastState, site: int) -> FastState:
        """The (w1, b1, w2, b2) site ``site`` reads, each [B, ...], from all of the state's fields."""
        raise NotImplementedError

    def read(self, h: Tensor, state: TensorDict | FastState, site: int) -> Tensor:
        """h~ = h + tanh(γ_j)·P^O_j f_W(P^Q_j LN(h)); h [*C, B, N, D], state [B].

        ``state`` is the TensorDict W_t or its fields as plain tensors (``state_fields(W_t)``, what
        the expert passes: it extracts them once per forward instead of once per site).
        """
        fields = state_fields(state) if isinstance(state, TensorDictBase) else state
        w1, b1, w2, b2 = self.site_fields(fields, site)
        query_proj, out_proj = self.query_proj[site], self.out_proj[site]
        query = self._normalise_key(F.linear(_layer_norm(h), query_proj.weight, query_proj.bias))  # [*C, B, N, M]
        recalled = fast_mlp(w1, b1, w2, b2, query.to(w1.dtype), self.config.inner_norm)  # [*C, B, N, M]
        read = F.linear(recalled.to(h.dtype), out_proj.weight, out_proj.bias)  # [*C, B, N, D]
        return torch.addcmul(h, torch.tanh(self.read_gate[site]), read)

    # --- write: Eq. 3 ----------------------------------------------------------------------------
    def keys_values(self, write_features: Tensor) -> tuple[Tensor, Tensor]:
        """k, v = P^K_j LN(sg(z)), P^V_j LN(sg(z)): [C, J, B, N, D] -> 2 x [C, J, B, N, M] (fp32)."""
        return self._keys_values(self._write_input(write_features))

    def _write_input(self, write_features: Tensor) -> Tensor:
        """LN(sg(z)) in the state's dtype: [C, J, B, N, D] -> [C, J, B, N, D]."""
        if write_features.dim() != 5 or write_features.shape[1] != self.config.num_sites:
            raise ValueError(
                f"write_features has shape {tuple(write_features.shape)}: expected "
                f"[C, J={self.config.num_sites}, B, N, D={self.config.width}]")
        return _layer_norm(write_features.detach().to(self.state_dtype))

    def _keys_values(self, z: Tensor) -> tuple[Tensor, Tensor]:
        """Every site's key and value projections in one batched GEMM: z [C, J, B, N, D] -> 2 x [C, J, B, N, M]."""
        keys, values = _per_site_linear(z, self.key_proj, self.value_proj).chunk(2, dim=-1)  # [C, J, B, N, M] each
        return self._normalise_key(keys), values

    def _normalise_key(self, x: Tensor) -> Tensor:
        """``memory.key_norm`` on keys and queries [..., M]: none, unit L2 norm, or RMS 1 (norm √M)."""
        if self.config.key_norm == "l2":
            return F.normalize(x, dim=-1)
        if self.config.key_norm == "rms":
            return F.rms_norm(x, x.shape[-1:])
        return x

    @property
    def state_dtype(self) -> torch.dtype:
        """dtype of the state and the write step: W_0's (float32 unless the module was cast)."""
        return self.init_state["w1"].dtype

    @property
    def step_size(self) -> Tensor:
        """η = η_0·exp(ρ) (``step_size="exp"``) or η_max·sigmoid(ρ) ("bounded"), times ``step_scale``."""
        if self.config.step_size == "bounded":
            eta = self.config.max_lr * torch.sigmoid(self.log_lr)
        else:
            eta = self.config.base_lr * torch.exp(self.log_lr)
        return eta if self.step_scale == 1.0 else eta * self.step_scale

    def update(self, state: TensorDict, write_features: Tensor, tau: Tensor) -> TensorDict:
        """One gradient step on the write loss, evaluated at the incoming state (Eq. 5), then the guard."""
        self.check_step()
        fields = self.step_fields(state_fields(state), write_features, tau)
        return self.guard(fields, state.batch_size, state.device)

    def step_fields(self, fields: FastState, write_features: Tensor, tau: Tensor) -> FastState:
        """Eq. 5 on plain tensors: (w1, b1, w2, b2) [B, ...] -> the next ones, in the state's dtype.

        No checks and no guard (``update`` adds both): only tensor arithmetic, so that
        ``torch.compile`` traces it as one graph (the training objective's ``compile_step``).
        """
        with torch.autocast(device_type=write_features.device.type, enabled=False):
            keys, values, weights = self._write_terms(write_features, tau)
            state32 = [w.to(self.state_dtype) for w in fields]
            grads = write_loss_grad(*state32, keys, values, weights, self.config.inner_norm)
            stepped = [w - self._step_size_like(w) * g for w, g in zip(state32, grads, strict=True)]
            if self.config.weight_norm:
                stepped = self._project_to_init_norms(stepped)
        return tuple(stepped)

    def check_step(self) -> None:
        """Refuse a step ``step_fields`` cannot take: ``weight_norm`` with an all-zero column of W_0."""
        if not self.config.weight_norm:
            return
        for name in ("w1", "w2"):
            zero = self.init_state[name].norm(dim=-2) == 0  # [*P, F]
            if bool(zero.any()):
                raise ValueError(
                    f"memory.weight_norm=True needs every column of W_0's {name} to have a non-zero norm: "
                    f"{int(zero.sum())} column(s) of init_state[{name!r}] are all zero")

    def _project_to_init_norms(self, fields: list[Tensor]) -> list[Tensor]:
        """``memory.weight_norm``: each column of w1 [B, *P, M, Hd] and w2 [B, *P, Hd, M] (one unit's
        incoming weights) rescaled to the norm of the same column of W_0; biases unchanged."""
        projected = list(fields)
        for index, name in enumerate(FAST_STATE_FIELDS):
            if name not in ("w1", "w2"):
                continue
            target = self.init_state[name].norm(dim=-2, keepdim=True)  # [*P, 1, F]
            current = fields[index].norm(dim=-2, keepdim=True)  # [B, *P, 1, F]
            projected[index] = fields[index] * (target / current)
        return projected

    def write_loss(self, state: TensorDict, write_features: Tensor, tau: Tensor) -> Tensor:
        """L^write per env [B] (per env and site [B, J] for the layer-local memory), by autograd-able ops.

        ``update`` does not call this; it exists to check the closed-form step against autograd.
        """
        keys, values, weights = self._write_terms(write_features, tau)
        fields = (state.get(name).to(self.state_dtype) for name in FAST_STATE_FIELDS)
        return write_loss(*fields, keys, values, weights, self.config.inner_norm)

    def _write_terms(self, write_features: Tensor, tau: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        raise NotImplementedError

    def _step_size_like(self, field: Tensor) -> Tensor:
        """η shaped to broadcast against one state field [B, *P, ...]."""
        raise NotImplementedError

    # --- guard -----------------------------------------------------------------------------------
    def drift(self, state: TensorDict) -> Tensor:
        """‖W_t - W_0‖ per env over all state fields: state [B] -> [B] (no gradient)."""
        with torch.no_grad():
            fields = list(state_fields(state))
            batch = fields[0].shape[0]
            init = [self.init_state[name].detach().to(w.device) for name, w in zip(FAST_STATE_FIELDS, fields,
                                                                                     strict=True)]
            diffs = torch._foreach_sub(fields, init)  # W_t - W_0, one dispatch for the four fields
            return torch.linalg.vector_norm(torch.cat([d.reshape(batch, -1) for d in diffs], dim=1), dim=1)

    def guard(self, fields: FastState, batch_size: torch.Size, device: torch.device | None) -> TensorDict:
        """The state W_{t+1} [B] made of ``step_fields``' output, through the guard."""
        state = TensorDict(dict(zip(FAST_STATE_FIELDS, fields, strict=True)), batch_size=batch_size, device=device)
        return self._guard(state)

    def _guard(self, state: TensorDict) -> TensorDict:
        """Refuse (or reset) envs whose state is non-finite or drifted past max_drift_ratio·‖W_0‖."""
        with torch.no_grad():
            drift = self.drift(state)  # [B]; a non-finite entry anywhere makes it non-finite
            init_norm = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(list(self.init_state.values()))))
            bad = ~(drift <= self.config.max_drift_ratio * init_norm)  # [B]; NaN compares False: bad too
            if not bool(bad.any()):
                return state
            envs = bad.nonzero().flatten().tolist()
        if self.config.on_divergence == "raise":
            raise MemoryDivergenceError(
                f"fast state of env(s) {envs} is non-finite or drifted more than "
                f"max_drift_ratio={self.config.max_drift_ratio} x ||W_0||; set "
                "memory.on_divergence='reset' to restore W_0 for those envs instead")
        self.num_guard_resets += len(envs)
        logger.warning("fast state of env(s) %s diverged: reset to W_0 (%d resets so far)", envs,
                       self.num_guard_resets)
        return self.reset(state, bad)


class SharedMemory(_FastWeightMemory):
    """One fast state shared by all sites (RecastVLA).

    Parameters: ``init_state`` (W_0), ``query_proj``/``out_proj``/``key_proj``/``value_proj``
    (one per site), ``read_gate`` [J] (γ), ``site_logits`` [J] (β, α = softmax β),
    ``log_lr`` [] (ρ) and ``flow_gate`` (g_ψ).
    """

    def __init__(self, config: MemoryConfig | None = None, *, width: int | None = None,
                 num_sites: int | None = None, memory_dim: int | None = None,
                 memory_hidden: int | None = None) -> None:
        super().__init__(_resolve_config(config, width, num_sites, memory_dim, memory_hidden), ())
        self.site_logits = nn.Parameter(torch.zeros(self.config.num_sites))
        self.log_lr = nn.Parameter(torch.zeros(()))
        self.flow_gate = FlowGate(self.config.flow_gate_hidden)

    def site_fields(self, fields: FastState, site: int) -> FastState:
        return fields

    def _write_terms(self, write_features: Tensor, tau: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Eq. 4 as one weighted sum over C·J·N tokens per env: keys/values [B, L, M], weights [B, L]."""
        z = self._write_input(write_features)  # [C, J, B, N, D]
        keys, values = self._keys_values(z)  # [C, J, B, N, M]
        c, j, b, n, m = keys.shape
        gate = self.flow_gate(tau.to(self.state_dtype))  # [C, B]
        alpha = torch.softmax(self.site_logits, dim=0)  # [J]
        weights = gate[:, None, :] * alpha[None, :, None] / (c * n * m)  # [C, J, B]
        weights = weights[..., None].expand(c, j, b, n)  # [C, J, B, N]
        return _pool_sites(keys), _pool_sites(values), _pool_sites(weights)

    def _step_size_like(self, field: Tensor) -> Tensor:
        return self.step_size  # []


class LayerLocalMemory(_FastWeightMemory):
    """One fast state per site, each with its own W_0^(j), η_j and g_ψj (App. A.2).

    Same per-site MLP and projections as ``SharedMemory``; ``log_lr`` is [J] and ``flow_gate`` is a
    ``ModuleList`` of J gates. The site weights α are omitted (writes are never pooled).
    """

    def __init__(self, config: MemoryConfig | None = None, *, width: int | None = None,
                 num_sites: int | None = None, memory_dim: int | None = None,
                 memory_hidden: int | None = None) -> None:
        config = _resolve_config(config, width, num_sites, memory_dim, memory_hidden)
        super().__init__(config, (config.num_sites,))
        self.log_lr = nn.Parameter(torch.zeros(config.num_sites))
        self.flow_gate = nn.ModuleList(FlowGate(config.flow_gate_hidden) for _ in range(config.num_sites))

    def site_fields(self, fields: FastState, site: int) -> FastState:
        return tuple(w[:, site] for w in fields)

    def _write_terms(self, write_features: Tensor, tau: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Eq. 8 per site: keys/values [B, J, C·N, M], weights [B, J, C·N]."""
        z = self._write_input(write_features)  # [C, J, B, N, D]
        keys, values = self._keys_values(z)  # [C, J, B, N, M]
        c, j, b, n, m = keys.shape
        gate = torch.stack([self.flow_gate[s](tau.to(self.state_dtype)) for s in range(j)], dim=1)  # [C, J, B]
        weights = (gate / (c * n * m))[..., None].expand(c, j, b, n)  # [C, J, B, N]
        return _per_site(keys), _per_site(values), _per_site(weights)

    def _step_size_like(self, field: Tensor) -> Tensor:
        eta = self.step_size  # [J]
        return eta.view(1, -1, *([1] * (field.dim() - 2)))  # [1, J, 1, ...]


def state_fields(state: TensorDictBase) -> FastState:
    """A fast state's fields as plain tensors, in ``FAST_STATE_FIELDS`` order: (w1, b1, w2, b2)."""
    return tuple(state.get(name) for name in FAST_STATE_FIELDS)


def _per_site_linear(x: Tensor, *projections: nn.ModuleList) -> Tensor:
    """Site j's projections on slice j of x [C, J, B, N, D], outputs concatenated: -> [C, J, B, N, ΣF].

    One einsum over the stacked weights for all sites (and, given several lists, all projections)
    instead of one Linear call per site and projection and a torch.stack.
    """
    weight = torch.cat([torch.stack([p.weight for p in group]) for group in projections], dim=1)  # [J, ΣF, D]
    bias = torch.cat([torch.stack([p.bias for p in group]) for group in projections], dim=1)  # [J, ΣF]
    return torch.einsum("cjbnd,jfd->cjbnf", x, weight) + bias[:, None, None, :]


def _pool_sites(x: Tensor) -> Tensor:
    """[C, J, B, N, *F] -> [B, C·J·N, *F]: every evaluation and site writes into the one state."""
    c, j, b, n = x.shape[:4]
    return x.movedim(2, 0).reshape(b, c * j * n, *x.shape[4:])


def _per_site(x: Tensor) -> Tensor:
    """[C, J, B, N, *F] -> [B, J, C·N, *F]: each site writes into its own state."""
    c, j, b, n = x.shape[:4]
    return x.permute(2, 1, 0, 3, *range(4, x.dim())).reshape(b, j, c * n, *x.shape[4:])


def _resolve_config(config: MemoryConfig | None, width: int | None, num_sites: int | None,
                    memory_dim: int | None, memory_hidden: int | None) -> MemoryConfig:
    keywords = {"width": width, "num_sites": num_sites, "memory_dim": memory_dim,
                "memory_hidden": memory_hidden}
    given = {k: v for k, v in keywords.items() if v is not None}
    if config is not None:
        if given:
            raise ValueError(f"pass either config or the keywords {sorted(given)}, not both")
        return config
    missing = sorted(k for k, v in keywords.items() if v is None)
    if missing:
        raise ValueError(f"memory keywords {missing} are missing: pass all of {sorted(keywords)} or a config")
    return MemoryConfig(**given)


def build_memory(kind: str, config: MemoryConfig) -> NoMemory | SharedMemory | LayerLocalMemory:
    """The memory organisation named by ``kind``: "shared", "layer_local" or "none"."""
    builders = {"shared": SharedMemory, "layer_local": LayerLocalMemory, "none": NoMemory}
    if kind not in builders:
        raise ValueError(f"memory={kind!r} is unknown: expected one of {sorted(builders)}")
    return builders[kind](config)
