"""RecastPolicy: the stateful TorchRL policy that carries the execution memory across calls.

One call (``forward``) reads the observation, ``is_init`` and the fast state W_t, generates an
action chunk with K Euler evaluations that all read W_t, then forms W_{t+1} from those
evaluations' write features (one update, C = K) and writes it to ``("next", "fast_state")``.
Where ``is_init`` is true the incoming state is first replaced by W_0, per env.

The state travels the way ``torchrl.modules.LSTMModule`` carries its hidden state::

    env = TransformedEnv(base, Compose(InitTracker(), policy.make_tensordict_primer(), ...))

Without the primer the env specs do not know ``fast_state``, ``step_mdp`` drops
``("next", "fast_state")`` and every call would silently restart from W_0 (the state would never
carry history). ``forward`` therefore refuses a tensordict without ``fast_state`` or without
``is_init`` instead of guessing.

Functional pieces for training (the unroll itself lives in the objective):
``encode(obs) -> ContextCache``, ``velocity(obs, actions_tau, tau, state) -> (v, write_features)``
and ``memory.update(state, write_features, tau)``.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from tensordict import NonTensorData, NonTensorStack, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor, nn
from torchrl.data import Composite, Unbounded

from recast_rl import keys
from recast_rl.config import PolicyConfig, preset
from recast_rl.model.action_expert import ActionExpert, ContextCache, sample_chunk
from recast_rl.model.backbone import VisionLanguageEncoder
from recast_rl.model.backbone.factory import build_encoder
from recast_rl.model.compiled import compiled_sample_chunk
from recast_rl.model.memory import build_memory
from recast_rl.model.normalizer import Normalizer


class MissingPolicyStateError(KeyError):
    """The tensordict lacks the fast state or ``is_init`` (the env is missing a transform)."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0])


def check_state_shapes(state: TensorDictBase, shapes: Mapping[str, tuple[int, ...]], batch: int) -> None:
    """Refuse a fast state whose fields are not exactly ``shapes`` (``memory.state_shapes()``) per env,
    naming the field, the shape received and the one expected (before the memory reads it)."""
    names = sorted(state.keys())
    if names != sorted(shapes):
        raise ValueError(f"{keys.FAST_STATE!r} holds fields {names}; expected {sorted(shapes)} "
                         "(memory.state_shapes() of this policy: a state from another memory kind?)")
    for name, shape in shapes.items():
        got = tuple(state.get(name).shape)
        if got != (batch, *shape):
            raise ValueError(
                f"{keys.FAST_STATE!r}.{name} has shape {list(got)}; expected {[batch, *shape]} (batch {batch} x "
                f"memory.state_shapes()[{name!r}]={list(shape)}): a state from another policy or memory config?")


class RecastPolicy(TensorDictModuleBase):
    """Flow-matching VLA policy with a fast-weight execution memory (or none, for Matched Base).

    Reads ``images/<camera>``, ``proprio``, ``task_state``, ``instruction``, ``is_init`` and
    ``fast_state``; writes ``action`` [*B, H, d_a] and ``("next", "fast_state")``.

    Examples:
        >>> import torch
        >>> _ = torch.manual_seed(0)
        >>> policy = RecastPolicy.from_preset("tiny", action_dim=4, proprio_dim=6)  # H=4, shared memory
        >>> chunk = policy.act({"proprio": torch.zeros(6), "instruction": "press blue twice"})
        >>> tuple(chunk.shape)  # one call: H actions; the fast state moved on inside the policy
        (4, 4)
        >>> sorted(name for _, name in policy.state_keys)
        ['b1', 'b2', 'w1', 'w2']
    """

    def __init__(self, config: PolicyConfig, encoder: VisionLanguageEncoder) -> None:
        super().__init__()
        if encoder.token_dim != config.expert.context_dim:
            raise ValueError(f"encoder.token_dim={encoder.token_dim} must equal "
                             f"expert.context_dim={config.expert.context_dim}")
        self.config = config
        self.encoder = encoder
        self.expert = ActionExpert(config.expert)
        self.memory = build_memory(config.memory_kind, config.memory)
        # training only: the next press from the slots at the last site (SequentialFlowMatchingLoss)
        self.next_press_head = (nn.Linear(config.expert.width, config.next_press_classes)
                                if config.next_press_classes else None)
        dims = {"action": config.expert.action_dim}
        if encoder.proprio_dim:
            dims["proprio"] = encoder.proprio_dim
        if encoder.task_state_dim:
            dims["task_state"] = encoder.task_state_dim
        self.normalizer = Normalizer(dims)
        self.noise_generator: torch.Generator | None = None
        self._compile_call = False
        self._control_state: TensorDict | None = None
        self._control_needs_init = True

        obs_keys: list = [keys.camera_key(c) for c in encoder.cameras]
        obs_keys += [keys.PROPRIO] if encoder.proprio_dim else []
        obs_keys += [keys.TASK_STATE] if encoder.task_state_dim else []
        obs_keys += [keys.INSTRUCTION, keys.IS_INIT]
        self.state_keys = [(keys.FAST_STATE, name) for name in self.memory.state_shapes()]
        self.in_keys = obs_keys + self.state_keys
        self.out_keys = [keys.ACTION] + [("next", *k) for k in self.state_keys]

    # --- construction ----------------------------------------------------------------------------
    @classmethod
    def from_preset(cls, name: str, memory: str = "shared", *, action_dim: int,
                    cameras: tuple[str, ...] = (), image_size: tuple[int, int] = (64, 64),
                    proprio_dim: int = 0, task_state_dim: int = 0, encoder: Mapping[str, Any] | None = None,
                    **overrides: Any) -> RecastPolicy:
        """Build with the encoder ``encoder`` chooses (``{"type": "small" | "hf", **fields}``; None: the small
        default, offline); observation sizes as given.

        ``{"type": "small", "state_token": "joint"}`` sets ``SmallEncoderConfig`` fields; ``{"type": "hf",
        "name_or_path": DIR, "train": "all"}`` builds the Hugging Face backbone (``HFEncoderConfig``)."""
        config = preset(name, memory_kind=memory, action_dim=action_dim, **overrides)
        built = build_encoder(encoder, token_dim=config.expert.context_dim, cameras=tuple(cameras),
                              image_size=tuple(image_size), proprio_dim=proprio_dim, task_state_dim=task_state_dim)
        return cls(config, built)

    # --- sharing ----------------------------------------------------------------------------------
    def save_pretrained(self, path: str | Path) -> Path:
        """Write ``config.json`` + ``model.safetensors`` (+ ``backbone/`` for a Hugging Face encoder) to share the
        policy; :meth:`from_pretrained` reads it back (recast_rl.checkpoint.save_pretrained)."""
        from recast_rl.checkpoint import save_pretrained

        return save_pretrained(self, path)

    @classmethod
    def from_pretrained(cls, path_or_repo_id: str | Path, *, device: str | torch.device = "cpu",
                        revision: str | None = None) -> RecastPolicy:
        """A policy :meth:`save_pretrained` wrote, from a local directory or a hub repository id (downloaded only
        when it is not a local directory); checksums verified. In eval mode."""
        from recast_rl.checkpoint import load_pretrained

        return load_pretrained(path_or_repo_id, device=device, revision=revision)

    @classmethod
    def from_env(cls, env, name: str = "small", memory: str = "shared", **overrides: Any) -> RecastPolicy:
        """Read camera, proprio, task-state and action sizes from a TorchRL env's specs."""
        obs_spec = env.observation_spec
        spec_keys = set(obs_spec.keys(True, True))
        cameras = tuple(sorted(k[1] for k in spec_keys if isinstance(k, tuple) and k[0] == keys.IMAGES))
        image_size = tuple(obs_spec[(keys.IMAGES, cameras[0])].shape[-2:]) if cameras else (64, 64)
        proprio_dim = obs_spec[keys.PROPRIO].shape[-1] if keys.PROPRIO in spec_keys else 0
        task_state_dim = obs_spec[keys.TASK_STATE].shape[-1] if keys.TASK_STATE in spec_keys else 0
        action_dim = env.full_action_spec[keys.ACTION].shape[-1]
        return cls.from_preset(name, memory, action_dim=action_dim, cameras=cameras,
                               image_size=image_size, proprio_dim=proprio_dim, task_state_dim=task_state_dim,
                               **overrides)

    @property
    def compile_call(self) -> bool:
        """Whether a call's K-step generation and memory step go through ``torch.compile``
        (``recast_rl.model.compiled``; off by default). The first call per batch shape pays the
        compilation; the state checks, the reset and the guard stay eager."""
        return self._compile_call

    @compile_call.setter
    def compile_call(self, value: bool) -> None:
        if not isinstance(value, bool):
            raise ValueError(f"compile_call={value!r} is invalid: expected true or false")
        self._compile_call = value

    # --- state -----------------------------------------------------------------------------------
    def make_tensordict_primer(self):
        """A ``TensorDictPrimer`` that registers ``fast_state`` in the env specs (see module doc)."""
        from torchrl.envs.transforms import TensorDictPrimer

        shapes = self.memory.state_shapes()
        if not shapes:
            return TensorDictPrimer(Composite(), expand_specs=True)
        return TensorDictPrimer({(keys.FAST_STATE, name): Unbounded(shape=shape) for name, shape in shapes.items()},
                                expand_specs=True)

    def initial_state(self, batch_size: int) -> TensorDict:
        """W_0 for ``batch_size`` envs (an empty TensorDict for Matched Base)."""
        return self.memory.initial_state(batch_size, device=self._device)

    # --- functional pieces -----------------------------------------------------------------------
    def encode(self, obs: TensorDictBase) -> ContextCache:
        """Observation [B] (raw values) -> the expert's cross-attention keys/values."""
        images = None
        if self.encoder.cameras:
            images = {c: obs.get(keys.camera_key(c)) for c in self.encoder.cameras}
        proprio = self.normalizer.normalize("proprio", obs.get(keys.PROPRIO)) if self.encoder.proprio_dim else None
        task_state = (self.normalizer.normalize("task_state", obs.get(keys.TASK_STATE))
                      if self.encoder.task_state_dim else None)
        ids, mask = self.encoder.tokenize(_instructions(obs))
        tokens, token_mask = self.encoder(images, proprio, task_state, ids.to(self._device), mask.to(self._device))
        return self.expert.encode_context(tokens, token_mask)

    def velocity(self, obs: TensorDictBase, actions_tau: Tensor, tau: Tensor, state: TensorDict,
                 context: ContextCache | None = None) -> tuple[Tensor, Tensor]:
        """v and write features for noised, *normalised* chunks.

        actions_tau [C, B, H, d_a] (or [B, H, d_a]), tau [C, B] (or [B]), state W_t [B]
        -> v like actions_tau, write_features [C, J, B, N, D].
        """
        squeeze = actions_tau.dim() == 3
        if squeeze:
            actions_tau, tau = actions_tau.unsqueeze(0), tau.unsqueeze(0)
        context = self.encode(obs) if context is None else context
        v, write_features = self.expert(actions_tau, tau, context, self.memory, state)
        return (v[0] if squeeze else v), write_features

    def generate(self, obs: TensorDictBase, state: TensorDict) -> tuple[Tensor, TensorDict]:
        """K Euler evaluations reading W_t, then one update (C = K): raw chunk [B, H, d_a], W_{t+1}.

        The τ = 0 noise is ``obs["flow_noise"]`` when present (evaluation feeds every compared policy
        the same noise), else drawn from ``noise_generator``.
        """
        cfg = self.config.expert
        expected = (obs.batch_size[0], cfg.chunk_size, cfg.action_dim)
        noise = obs.get(keys.FLOW_NOISE, None)
        if noise is None:
            noise = torch.randn(*expected, device=self._device, generator=self.noise_generator)  # [B, H, d_a], τ = 0
        elif tuple(noise.shape) != expected:
            raise ValueError(f"{keys.FLOW_NOISE!r} has shape {tuple(noise.shape)}; expected {expected} "
                             "(batch, chunk_size, action_dim)")
        else:
            noise = noise.to(self._device, torch.float32)
        call = compiled_sample_chunk if self.compile_call else sample_chunk
        actions, next_state = call(self.expert, self.memory, self.encode(obs), noise, state, self.config.num_flow_steps)
        return self.normalizer.denormalize("action", actions), next_state

    # --- TorchRL entry point ---------------------------------------------------------------------
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        batch_shape = tensordict.batch_size
        flat = tensordict.reshape(-1) if len(batch_shape) else tensordict.unsqueeze(0)
        batch = flat.batch_size[0]
        if keys.IS_INIT not in flat:
            raise MissingPolicyStateError(
                f"tensordict has no {keys.IS_INIT!r}: add torchrl.envs.InitTracker() to the env "
                "(recast_rl.envs.make_env(cfg, policy) does) so the fast state resets at episode starts")
        is_init = flat.get(keys.IS_INIT).reshape(batch)
        if self.state_keys:
            if keys.FAST_STATE not in flat:
                raise MissingPolicyStateError(
                    f"tensordict has no {keys.FAST_STATE!r}: append policy.make_tensordict_primer() to the env "
                    "(without it the state is dropped between calls and every call restarts from W_0)")
            state = flat.get(keys.FAST_STATE).to_tensordict()
            check_state_shapes(state, self.memory.state_shapes(), batch)
            state = self.memory.reset(state, is_init)
        else:
            state = self.memory.initial_state(batch)
        actions, next_state = self.generate(flat, state)
        actions = actions.reshape(*batch_shape, *actions.shape[1:])
        tensordict.set(keys.ACTION, actions)
        if self.state_keys:
            # Record the state this call really read (W_0 where is_init), then W_{t+1}.
            tensordict.set(keys.FAST_STATE, state.reshape(batch_shape))
            tensordict.set(keys.NEXT_FAST_STATE, next_state.reshape(batch_shape))
        return tensordict

    # --- plain control-loop API (robot scripts outside TorchRL) -----------------------------------
    def reset(self) -> None:
        """Start a new episode: the next ``act`` reads W_0."""
        self._control_state = None
        self._control_needs_init = True

    @torch.no_grad()
    def act(self, observation: Mapping[str, Any]) -> Tensor:
        """One policy call on a raw observation; returns the chunk [H, d_a] (or [B, H, d_a]).

        ``observation`` maps ``images`` ({camera: uint8 [C, H, W]}), ``proprio``, ``task_state``
        and ``instruction`` (str) to values, unbatched or with a leading batch dim.
        """
        obs, unbatched = _observation_tensordict(observation)
        batch = obs.batch_size[0]
        obs.set(keys.IS_INIT, torch.full((batch, 1), self._control_needs_init, dtype=torch.bool))
        if self.state_keys:
            state = self._control_state if self._control_state is not None else self.initial_state(batch)
            if state.batch_size[0] != batch:
                raise ValueError(f"observation batch {batch} differs from the episode's batch "
                                 f"{state.batch_size[0]}: call reset() first")
            obs.set(keys.FAST_STATE, state)
        out = self.forward(obs.to(self._device))
        if self.state_keys:
            self._control_state = out.get(keys.NEXT_FAST_STATE)
        self._control_needs_init = False
        action = out.get(keys.ACTION)
        return action[0] if unbatched else action

    @property
    def _device(self) -> torch.device:
        return self.expert.slots.device


def _instructions(obs: TensorDictBase) -> list[str]:
    """The instruction text of each env in a flat [B] observation."""
    if keys.INSTRUCTION not in obs:
        raise KeyError(f"observation has no {keys.INSTRUCTION!r} (the instruction text)")
    value = obs[keys.INSTRUCTION]  # a str when shared by the batch, else a list of str
    texts = [value] * obs.batch_size[0] if isinstance(value, str) else list(value)
    if len(texts) != obs.batch_size[0] or not all(isinstance(t, str) for t in texts):
        raise ValueError(f"{keys.INSTRUCTION!r} must hold one string per env, got {texts!r}")
    return texts


def _observation_tensordict(observation: Mapping[str, Any]) -> tuple[TensorDict, bool]:
    """A raw observation dict -> TensorDict [B]. A str instruction means one unbatched env."""
    instruction = observation.get(keys.INSTRUCTION)
    if isinstance(instruction, str):
        texts, unbatched = [instruction], True
    elif isinstance(instruction, list | tuple) and instruction and all(isinstance(t, str) for t in instruction):
        texts, unbatched = list(instruction), False
    else:
        raise ValueError(f"observation[{keys.INSTRUCTION!r}] is {instruction!r}: expected a str (one env) "
                         "or a list of str (one per env)")
    data: dict[str, Any] = {}
    for key in (keys.PROPRIO, keys.TASK_STATE):
        if key in observation:
            data[key] = torch.as_tensor(observation[key], dtype=torch.float32)
    if keys.IMAGES in observation:
        data[keys.IMAGES] = {c: torch.as_tensor(v) for c, v in observation[keys.IMAGES].items()}
    td = TensorDict(data, batch_size=[]).unsqueeze(0) if unbatched else TensorDict(data, batch_size=[len(texts)])
    td.set(keys.INSTRUCTION, NonTensorStack(*(NonTensorData(t) for t in texts), batch_size=td.batch_size))
    return td, unbatched
