"""Sequential flow matching through the execution memory (paper Sec. 3.4, Eq. 6-7, Algorithm 1).

A batch is ``[B, T]`` windows of raw demo frames (``DemoStore.window_sampler(T, B).sample()``).
Each window starts at W_0 and is unrolled frame by frame::

    W ← W_0
    for t in 0 .. T-1:
        draw R pairs (ε_{t,r}, τ_{t,r});  A^τ = (1-τ)ε + τA*_t,  u* = A*_t - ε      # Eq. 6
        v_{t,r}, z_{t,r} = v_θ,ψ(o_t, l, A^τ_{t,r}, τ_{t,r}; W)                    # all R read W
        ℓ_{t,r} = ‖v_{t,r} - u*_{t,r}‖² / (valid entries of A*_t)                   # Eq. 7
        if t < T-1:  W ← memory.update(W, write features, their τ)                 # graph kept

The write features are either the R replicas' own (``write_source="noised"``, the paper's
training recipe: C = R) or those of the policy's K-step Euler generation from fresh noise on the
deployment grid τ_c = c/K (``write_source="generated"``: C = K, as at deployment). The DiT
forward of the generation runs without a graph (the write step's stop-gradient would cut it
anyway); the update itself keeps its graph, so later frames' losses train the key/value
projections, the flow gate, the site weights, the step size, W_0 and the earlier states.

Normalisation: ℓ_{t,r} divides the squared error summed over the chunk's valid entries
(``action_chunk_mask``) by their number (H·d_a when nothing is padded); ``loss_flow`` averages
ℓ over the R replicas and the valid frames (``("collector", "mask")``) of all windows, which is
Eq. 7's 1/(TR) Σ_t Σ_r averaged over the batch when nothing is padded. The first ``burn_in``
positions advance the state without a graph and add no loss.

``write_repeats`` N > 1 (off by default, 1; not in the paper; for the training loss only) applies each position's
write r times, W_{t+1} = U^r(W_t) with U the guarded update from the position's own write features and r drawn per
position from 1 .. N (for the whole batch, with ``generator``); every repeat keeps its graph. A T-frame window's
reads then meet states of up to N·(T − 1) writes, as a longer window's would. A memory without a state draws
nothing. On the query-marked recall task it bought retention 16 frames past T = 4 on every seed, and on the
button tasks it cost the counting task (docs/results.md, "Repeated writes in training").

Matched Base (``NoMemory``) and the layer-local control use the same objective: only the
policy's memory differs (NoMemory's update is the identity, so its loss is T independent
single-frame flow-matching losses).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torchrl.objectives import LossModule

from recast_rl import keys
from recast_rl.core.validation import is_count, is_finite_number, is_positive_int, require
from recast_rl.model import flow
from recast_rl.model.action_expert import ContextCache, euler_chunk
from recast_rl.model.compiled import (
    compiled_position,
    dense_fields,
    expert_forward,
    memory_step,
    static_context,
    static_context_length,
)
from recast_rl.model.memory import state_fields
from recast_rl.policy import RecastPolicy

WRITE_SOURCES: tuple[str, ...] = ("noised", "generated")


@dataclass
class FrameStep:
    """What the unroll computed at one window position t (all tensors on the policy's device)."""

    state: TensorDict
    """W_t, the state every replica (and the generation) read [B]."""
    noise: Tensor
    """ε [R, B, H, d_a]."""
    tau: Tensor
    """τ [R, B]."""
    actions_tau: Tensor
    """A^τ [R, B, H, d_a] (normalised action space)."""
    target: Tensor
    """u* = A* - ε [R, B, H, d_a]."""
    velocity: Tensor
    """v [R, B, H, d_a] (no graph at burn-in positions)."""
    slots: Tensor
    """The slot tokens after the expert's last site, mean over the N slots [R, B, D]: what the next-press
    head reads (``SequentialFlowMatchingLoss(next_press_weight=)``)."""
    generation_noise: Tensor | None
    """The generation's start noise [B, H, d_a] (``write_source="generated"`` and t < T-1), else None."""


def unroll(policy: RecastPolicy, windows: TensorDictBase, *, replicas: int, write_source: str = "noised",
           burn_in: int = 0, generator: torch.Generator | None = None,
           compile_step: bool = False, write_repeats: int = 1,
           reset_each_call: bool = False) -> list[FrameStep]:
    """Run Algorithm 1's forward pass over ``windows`` [B, T]; one ``FrameStep`` per position.

    Draw order per position (so a seeded ``generator`` reproduces a call): τ [R, B], ε [R, B, H, d_a],
    then the generation noise [B, H, d_a] (generated write source, all positions but the last), then, with
    ``write_repeats`` > 1, the position's repeat count r (all positions but the last). Each write is then
    applied r times, r drawn per position from 1 .. ``write_repeats`` for the whole batch (the module
    docstring); ``write_repeats=1`` draws nothing and writes once, as at deployment.
    ``compile_step`` runs each position's expert forward and memory step through it (``compiled_position``),
    the guard and the checks staying eager, on each position's context padded to one length (``static_context``).
    ``reset_each_call`` skips every write, so each position reads W_0 (evaluate.py's ``reset_each_call``,
    teacher-forced); the draws stay those of the full unroll, so both see the same τ, ε and generation noise.
    """
    _check_windows(policy, windows, burn_in)
    _check_write_repeats(write_repeats)
    require(isinstance(reset_each_call, bool), "reset_each_call", reset_each_call,
            "a bool (True: every position reads W_0)")
    # trailing positions padded in every window (windows from the episode start, all episodes shorter)
    # add no loss and feed no later loss: the unroll stops after the last valid one (bit-for-bit the same
    # losses; the steps list is that much shorter)
    valid = windows.get(keys.WINDOW_MASK).any(0).nonzero()
    window = max(int(valid.max()) + 1 if valid.numel() else 1, burn_in + 1)
    windows = windows[:, :window]
    batch = windows.batch_size[0]
    cfg = policy.config.expert
    device = policy.expert.slots.device
    contexts = _frame_contexts(policy.encode(windows.reshape(-1)), window)  # encoded once per frame
    if compile_step:  # one dense context shape whatever the batch's instructions and unroll length
        length = static_context_length(contexts[0].mask.shape[1], policy.encoder.max_tokens())
        contexts = [static_context(context, length) for context in contexts]
    targets = policy.normalizer.normalize("action", windows.get(keys.ACTION_CHUNK).to(device))  # [B, T, H, d_a]
    memory = policy.memory
    memory.check_step()
    forward, step = compiled_position() if compile_step else (expert_forward, memory_step)
    state = memory.initial_state(batch, device=device)
    steps = []
    for t in range(window):
        with torch.set_grad_enabled(torch.is_grad_enabled() and t >= burn_in):
            tau = flow.sample_flow_time((replicas, batch), device=device, generator=generator)  # [R, B]
            noise = torch.randn(replicas, batch, cfg.chunk_size, cfg.action_dim, device=device,
                                generator=generator)  # [R, B, H, d_a]
            clean = targets[:, t]  # [B, H, d_a]
            actions_tau = flow.interpolate(clean, noise, tau)  # [R, B, H, d_a]
            # the expert directly: the frame's context is already encoded (no windows[:, t] TensorDict)
            fields = state_fields(state) if memory.has_state else ()
            if compile_step:
                fields = dense_fields(fields)
            v, write_features = forward(policy.expert, memory, actions_tau, tau, contexts[t], fields)
            slots = write_features[:, -1].mean(-2)  # [R, B, D]: the last site's slots, for the next-press head
            generation_noise = None
            next_state = state
            if t < window - 1 and memory.has_state:
                if write_source == "generated":
                    generation_noise = torch.randn(batch, cfg.chunk_size, cfg.action_dim, device=device,
                                                   generator=generator)  # [B, H, d_a], τ = 0
                repeats = _draw_repeats(write_repeats, device, generator)
                if not reset_each_call:
                    if write_source == "generated":
                        with torch.no_grad():  # the write's stop-gradient cuts the DiT graph anyway
                            _, write_features, write_tau = euler_chunk(policy.expert, memory, contexts[t],
                                                                       generation_noise, state,
                                                                       policy.config.num_flow_steps)
                    else:
                        write_tau = tau
                    next_fields = step(memory, fields, write_features, write_tau)  # C = R or K
                    for _ in range(repeats - 1):  # the same write again
                        repeated = state_fields(memory.guard(next_fields, state.batch_size, state.device))
                        next_fields = step(memory, dense_fields(repeated) if compile_step else repeated,
                                           write_features, write_tau)
                    next_state = memory.guard(next_fields, state.batch_size, state.device)
        steps.append(FrameStep(state=state, noise=noise, tau=tau, actions_tau=actions_tau,
                               target=flow.velocity_target(clean, noise), velocity=v, slots=slots,
                               generation_noise=generation_noise))
        state = next_state
    return steps


def _check_write_repeats(write_repeats: int) -> None:
    require(is_positive_int(write_repeats), "write_repeats", write_repeats,
            "a positive integer (the most times a write is applied; 1: once, as at deployment)")


def _draw_repeats(most: int, device: torch.device, generator: torch.Generator | None) -> int:
    """r from 1 .. ``most`` (uniform; no draw when ``most`` is 1): how many times a position's write is applied."""
    if most == 1:
        return 1
    return int(torch.randint(1, most + 1, (), device=device, generator=generator))


class SequentialFlowMatchingLoss(LossModule):
    """Algorithm 1 as a TorchRL loss: ``loss(windows [B, T]) -> TensorDict`` (see the module docstring).

    Output (batch size []): ``loss_flow`` (the scalar to backpropagate), ``loss_per_frame`` [T]
    (detached; mean ℓ over the batch's valid frames at each window position, NaN where none is
    valid) and ``loss_last_frame`` (detached; ``loss_per_frame[-1]``).

    Args:
        policy: the RecastPolicy to train (any memory kind).
        replicas: R, (ε, τ) draws per frame.
        write_source: ``"noised"`` (the replicas' features, C = R) or ``"generated"`` (the policy's
            own K-step Euler generation, C = K).
        burn_in: leading window positions that only advance the state (no graph, no loss).
        generator: draws ε, τ and the generation noise; None uses the global RNG.
        compile_step: run each position's expert forward and memory step through ``torch.compile``
            (``compiled_position``; off by default: the first step pays 1-2 minutes of compilation
            on a CPU core, then a step is faster, docs/results.md "Compiling the training step").
        write_repeats: the most times a position's write is applied in training (module docstring); 1 (the
            default) writes once, as at deployment. For the training loss only: a validation loss that
            should measure the deployed policy keeps 1.
        next_press_weight: λ of the next-press loss; 0 (the default) adds nothing. When positive, the
            policy's next-press head (``PolicyConfig.next_press_classes``) reads each position's slots
            (:attr:`FrameStep.slots`) and is trained with cross-entropy to name the next press of the frame's
            program, the label ``next_press_table[instruction id, progress]``: dense supervision of what the
            action loss supervises only at the few frames where the button choice shows in the actions
            (docs/objectives.md, "The next-press loss"). The output then also holds ``loss_next_press``
            (detached, before the λ). Training only: nothing at deployment reads the head.
        next_press_table: ``[I, P]`` int64 labels by (instruction id, correct presses so far), ignore index
            -100 (``recast_rl.envs.tasks.programs.next_press_table`` over the store's instructions); the
            windows must then carry the progress ``("eval", "progress")`` (stores collected with it).
    """

    def __init__(self, policy: RecastPolicy, *, replicas: int = 4, write_source: str = "noised",
                 burn_in: int = 0, generator: torch.Generator | None = None, compile_step: bool = False,
                 write_repeats: int = 1, next_press_weight: float = 0.0,
                 next_press_table: Tensor | None = None) -> None:
        super().__init__()
        _check_write_repeats(write_repeats)
        self.write_repeats = write_repeats
        require(is_positive_int(replicas), "replicas", replicas, "a positive integer")
        require(write_source in WRITE_SOURCES, "write_source", write_source, f"one of {WRITE_SOURCES}")
        require(is_count(burn_in), "burn_in", burn_in, "an integer >= 0")
        self.policy = policy
        self.replicas = replicas
        self.write_source = write_source
        self.burn_in = burn_in
        self.generator = generator
        require(isinstance(compile_step, bool), "compile_step", compile_step, "true or false")
        self.compile_step = compile_step
        observation_keys = [k for k in policy.in_keys if k not in policy.state_keys and k != keys.IS_INIT]
        self.in_keys = [*observation_keys, keys.ACTION_CHUNK, keys.ACTION_CHUNK_MASK, keys.WINDOW_MASK]
        self.out_keys = ["loss_flow", "loss_per_frame", "loss_last_frame"]
        self.next_press_weight = _check_next_press(policy, next_press_weight, next_press_table)
        self.next_press_table = next_press_table
        if self.next_press_weight > 0:
            self.in_keys += [keys.PROGRESS, keys.INSTRUCTION_ID]
            self.out_keys.append("loss_next_press")

    def _forward_value_estimator_keys(self, **kwargs) -> None:  # no value estimator
        pass

    def unroll(self, windows: TensorDictBase) -> list[FrameStep]:
        """The per-frame predictions ``forward`` reduces (for inspection and tests)."""
        return unroll(self.policy, windows, replicas=self.replicas, write_source=self.write_source,
                      burn_in=self.burn_in, generator=self.generator, compile_step=self.compile_step,
                      write_repeats=self.write_repeats)

    def forward(self, windows: TensorDictBase) -> TensorDict:
        steps = self.unroll(windows)
        out = reduce_frame_losses(steps, windows, burn_in=self.burn_in)
        if self.next_press_weight > 0:
            next_press = next_press_loss(self.policy, steps, windows, self.next_press_table, burn_in=self.burn_in)
            out.set("loss_flow", out.get("loss_flow") + self.next_press_weight * next_press)
            out.set("loss_next_press", next_press.detach())
        return out


def _check_next_press(policy: RecastPolicy, weight: float, table: Tensor | None) -> float:
    require(is_finite_number(weight) and weight >= 0, "next_press_weight", weight, "a finite float >= 0")
    if weight == 0:
        return 0.0
    if policy.next_press_head is None:
        raise ValueError(f"next_press_weight={weight} needs the policy's next-press head: build the policy with "
                         "next_press_classes > 0 (PolicyConfig.next_press_classes)")
    if table is None or table.dim() != 2 or table.dtype != torch.int64:
        raise ValueError(f"next_press_weight={weight} needs next_press_table, int64 [instructions, progress "
                         f"values]; got {None if table is None else (table.dtype, list(table.shape))}")
    classes = policy.config.next_press_classes
    bad = table[(table != -100) & ((table < 0) | (table >= classes))]
    require(bad.numel() == 0, "next_press_table", sorted(set(bad.tolist())),
            f"labels in [0, {classes}) (the policy's next_press_classes) or -100 (no label)")
    return float(weight)


def next_press_loss(policy: RecastPolicy, steps: list[FrameStep], windows: TensorDictBase, table: Tensor, *,
                    burn_in: int = 0) -> Tensor:
    """Cross-entropy of the next-press head on each trained position's slots [R, B, D], over the valid frames
    that have a label: a scalar (0 when no frame has one)."""
    device = steps[0].velocity.device
    if keys.PROGRESS not in windows.keys(True):
        raise KeyError(f"windows have no {keys.PROGRESS!r}: the next-press loss labels frames by their progress; "
                       "collect the store again (recipes/collect_demos.py stores it for the button tasks)")
    progress = windows.get(keys.PROGRESS)[..., 0].to(device).clamp(0, table.shape[1] - 1)  # [B, T]
    instruction = windows.get(keys.INSTRUCTION_ID).to(device)  # [B, T]
    labels = table.to(device)[instruction, progress]  # [B, T]
    labels = torch.where(windows.get(keys.WINDOW_MASK).to(device), labels, torch.full_like(labels, -100))
    head = policy.next_press_head
    logits = torch.stack([head(step.slots) for step in steps[burn_in:]], dim=2)  # [R, B, T', classes]
    targets = labels[:, burn_in:len(steps)].expand(logits.shape[0], -1, -1)  # [R, B, T']
    if bool((targets == -100).all()):
        return logits.sum() * 0.0
    return F.cross_entropy(logits.flatten(0, 2), targets.flatten(), ignore_index=-100)


def squared_writes(steps: list[FrameStep], *, start: int = 0) -> Tensor:
    """‖W_{t+1} − W_t‖² over all state fields, for each write t = start .. len(steps) − 2: [writes, B] (with a
    graph where the states have one). Needs a policy with a fast state and at least one write."""
    return torch.stack([
        sum((after - before).pow(2).flatten(1).sum(1) for before, after in
            zip(state_fields(steps[t].state), state_fields(steps[t + 1].state), strict=True))
        for t in range(start, len(steps) - 1)])


def reduce_frame_losses(steps: list[FrameStep], windows: TensorDictBase, *, burn_in: int = 0) -> TensorDict:
    """ℓ_{t,r} per frame (Eq. 7 with padded entries left out) -> the loss TensorDict of ``forward``."""
    device = steps[0].velocity.device
    chunk_mask = windows.get(keys.ACTION_CHUNK_MASK).to(device)  # [B, T, H]
    frame_mask = windows.get(keys.WINDOW_MASK).to(device)  # [B, T]
    replicas = steps[0].velocity.shape[0]
    sums, counts = [], []
    for t, step in enumerate(steps):
        entries = chunk_mask[:, t] & frame_mask[:, t, None]  # [B, H]
        error = (step.velocity - step.target).pow(2)  # [R, B, H, d_a]
        error = torch.where(entries[None, :, :, None], error, torch.zeros((), dtype=error.dtype, device=device))
        num_entries = entries.sum(-1) * error.shape[-1]  # [B]
        valid = num_entries > 0  # [B]
        per_frame = error.sum((-1, -2)) / num_entries.clamp(min=1)  # [R, B]
        sums.append((per_frame * valid).sum())
        counts.append(valid.sum() * replicas)
    missing = windows.batch_size[1] - len(steps)  # trailing all-padded positions the unroll skipped
    zero = torch.zeros((), device=device)
    sums, counts = sums + [zero] * missing, counts + [zero.long()] * missing
    sums_t, counts_t = torch.stack(sums), torch.stack(counts)  # [T] each
    trained = slice(burn_in, None)
    num_trained = counts_t[trained].sum()
    if int(num_trained) == 0:
        raise ValueError(f"windows have no valid frame after burn_in={burn_in}: every position is padded "
                         f"({keys.WINDOW_MASK!r} / {keys.ACTION_CHUNK_MASK!r} all False)")
    loss_per_frame = (sums_t / counts_t).detach()  # NaN where no window is valid at t
    return TensorDict({
        "loss_flow": sums_t[trained].sum() / num_trained,
        "loss_per_frame": loss_per_frame,
        "loss_last_frame": loss_per_frame[-1],
    }, batch_size=[])


def _frame_contexts(context: ContextCache, window: int) -> list[ContextCache]:
    """Cross-attention keys/values of windows flattened [B·T] (b-major) -> one cache [B] per position."""
    return [ContextCache(keys=[k[t::window] for k in context.keys], values=[v[t::window] for v in context.values],
                         mask=context.mask[t::window]) for t in range(window)]


def _check_windows(policy: RecastPolicy, windows: TensorDictBase, burn_in: int) -> None:
    if windows.batch_dims != 2:
        raise ValueError(f"windows have batch size {tuple(windows.batch_size)}: expected [B, T] "
                         "(DemoStore.window_sampler(T, B).sample())")
    batch, window = windows.batch_size
    if burn_in >= window:
        raise ValueError(f"burn_in={burn_in} leaves no trained position in windows of T={window}: "
                         "expected burn_in < T")
    present = set(windows.keys(True))
    h, d_a = policy.config.expert.chunk_size, policy.config.expert.action_dim
    expected = {keys.ACTION_CHUNK: ((batch, window, h, d_a), None),
                keys.ACTION_CHUNK_MASK: ((batch, window, h), torch.bool),
                keys.WINDOW_MASK: ((batch, window), torch.bool)}
    for key, (shape, dtype) in expected.items():
        if key not in present:
            raise KeyError(f"windows have no {key!r}: expected {'bool ' if dtype else ''}{list(shape)} "
                           "(windows from DemoStore.window_sampler carry it)")
        value = windows.get(key)
        if tuple(value.shape) != shape or (dtype is not None and value.dtype != dtype):
            raise ValueError(f"windows[{key!r}] is {value.dtype} {list(value.shape)}: expected "
                             f"{dtype or 'float'} {list(shape)} (policy chunk_size H={h}, action_dim d_a={d_a})")
