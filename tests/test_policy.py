"""RecastPolicy as a stateful TorchRL policy: state carried, reset, recomputable, and guarded."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs import Compose, InitTracker, TransformedEnv
from torchrl.envs.transforms import MultiAction

from recast_rl import keys
from recast_rl.envs.transforms import ChunkedActions
from recast_rl.model import flow
from recast_rl.policy import MissingPolicyStateError, RecastPolicy
from tests.support.toy_env import ToyEnv

OBS = dict(action_dim=3, proprio_dim=5, task_state_dim=4)


def _policy(memory="shared", seed=0):
    torch.manual_seed(seed)
    policy = RecastPolicy.from_preset("tiny", memory, **OBS).eval()
    with torch.no_grad():  # move every parameter off its init so the memory path is fully active
        for p in policy.parameters():
            p.add_(0.05 * torch.randn_like(p))
    policy.noise_generator = torch.Generator().manual_seed(123)
    return policy


def _env(policy, episode_lens=(9,)):
    transforms = Compose(ChunkedActions(), InitTracker(), policy.make_tensordict_primer())
    return TransformedEnv(ToyEnv(episode_lens), transforms)


def _replay_call(policy, frame, noise):
    """The deployment loop transcribed independently: K Euler steps reading W_t, one update."""
    obs = frame.unsqueeze(0) if frame.batch_dims == 0 else frame
    state = obs.get(keys.FAST_STATE).to_tensordict()
    context = policy.encode(obs)
    actions, feats, taus = noise, [], []
    for tau_c in flow.euler_grid(policy.config.num_flow_steps):
        tau = torch.full((1, obs.batch_size[0]), tau_c)
        v, z = policy.expert(actions, tau, context, policy.memory, state)
        actions = actions + v / policy.config.num_flow_steps
        feats.append(z)
        taus.append(tau)
    return policy.normalizer.denormalize("action", actions[0]), policy.memory.update(
        state, torch.cat(feats), torch.cat(taus))


def _assert_state_equal(a, b):
    for name in keys.FAST_STATE_FIELDS:
        torch.testing.assert_close(a[name], b[name], rtol=1e-5, atol=1e-6)


def _w0(policy):
    return TensorDict({k: v.detach() for k, v in policy.memory.init_state.items()}, [])


@pytest.mark.parametrize("memory", ["shared", "layer_local"])
def test_two_episode_rollout_carries_resets_and_recomputes_the_state(memory):
    policy = _policy(memory)
    env = _env(policy, (9,))  # H=4 -> 3 policy calls per episode
    with torch.no_grad():
        rollout = env.rollout(6, policy, break_when_any_done=False)[0]  # [T]
    is_init = rollout[keys.IS_INIT].squeeze(-1)
    assert is_init.tolist() == [True, False, False, True, False, False]
    noise_gen = torch.Generator().manual_seed(123)
    h, d_a = policy.config.expert.chunk_size, policy.config.expert.action_dim
    for t in range(6):
        frame = rollout[t]
        if is_init[t]:
            _assert_state_equal(frame[keys.FAST_STATE], _w0(policy))
        else:  # the call read the previous call's W_{t+1}
            _assert_state_equal(frame[keys.FAST_STATE], rollout[t - 1][keys.NEXT_FAST_STATE])
        nxt = frame[keys.NEXT_FAST_STATE]
        assert not torch.allclose(nxt["w1"], frame[keys.FAST_STATE]["w1"])
        noise = torch.randn(1, 1, h, d_a, generator=noise_gen)
        actions, replayed = _replay_call(policy, frame, noise)
        torch.testing.assert_close(frame[keys.ACTION], actions[0], rtol=1e-5, atol=1e-6)
        _assert_state_equal(nxt, replayed[0])


def test_collector_batches_spanning_episode_boundaries_keep_the_state():
    policy = _policy()
    collector = Collector(_env(policy, (9,)), policy, frames_per_batch=4, total_frames=12)
    frames = torch.cat([batch.reshape(-1) for batch in collector])  # 12 calls, batches of 4
    collector.shutdown()
    is_init = frames[keys.IS_INIT].squeeze(-1)
    assert is_init.tolist() == [True, False, False] * 4
    for t in range(12):
        if is_init[t]:
            _assert_state_equal(frames[t][keys.FAST_STATE], _w0(policy))
        else:  # includes t = 4 and t = 8, the first calls of the second and third batch
            _assert_state_equal(frames[t][keys.FAST_STATE], frames[t - 1][keys.NEXT_FAST_STATE])


def test_batched_envs_with_different_episode_lengths_reset_per_env():
    policy = _policy()
    with torch.no_grad():
        rollout = _env(policy, (9, 5)).rollout(6, policy, break_when_any_done=False)  # [2, T]
    is_init = rollout[keys.IS_INIT].squeeze(-1)
    assert is_init[0].tolist() == [True, False, False, True, False, False]
    assert is_init[1].tolist() == [True, False, True, False, True, False]
    for env_i in range(2):
        for t in range(6):
            state = rollout[env_i, t][keys.FAST_STATE]
            expected = _w0(policy) if is_init[env_i, t] else rollout[env_i, t - 1][keys.NEXT_FAST_STATE]
            _assert_state_equal(state, expected)


def test_plain_multi_action_loses_the_last_update_of_an_episode():
    """Why ChunkedActions re-sets the policy's next state: TorchRL's skipped-step path overwrites it."""
    policy = _policy()
    env = TransformedEnv(ToyEnv((9,)), Compose(MultiAction(), InitTracker(), policy.make_tensordict_primer()))
    with torch.no_grad():
        rollout = env.rollout(3, policy, break_when_any_done=False)[0]
    last = rollout[2]  # the chunk that hit done at its first step, then skipped the rest
    torch.testing.assert_close(last[keys.NEXT_FAST_STATE]["w1"], last[keys.FAST_STATE]["w1"])


def test_missing_primer_is_reported():
    policy = _policy()
    env = TransformedEnv(ToyEnv((9,)), Compose(MultiAction(), InitTracker()))
    with pytest.raises(MissingPolicyStateError, match="make_tensordict_primer"):
        env.rollout(3, policy, break_when_any_done=False)


def test_missing_init_tracker_is_reported():
    policy = _policy()
    env = TransformedEnv(ToyEnv((9,)), Compose(MultiAction(), policy.make_tensordict_primer()))
    with pytest.raises(MissingPolicyStateError, match="InitTracker"):
        env.rollout(3, policy, break_when_any_done=False)


def test_matched_base_has_no_state_keys_and_rolls_out():
    policy = _policy("none")
    assert not any(keys.FAST_STATE in (k if isinstance(k, tuple) else (k,)) for k in policy.in_keys + policy.out_keys)
    assert sum(p.numel() for p in policy.memory.parameters()) == 0
    with torch.no_grad():
        rollout = _env(policy).rollout(3, policy, break_when_any_done=False)
    assert keys.FAST_STATE not in rollout
    assert rollout[keys.ACTION].shape == (1, 3, policy.config.expert.chunk_size, 3)


def test_control_loop_api_holds_the_state_and_resets():
    policy = _policy()
    obs = ToyEnv((9,)).reset()[0]
    raw = {keys.PROPRIO: obs[keys.PROPRIO], keys.TASK_STATE: obs[keys.TASK_STATE],
           keys.INSTRUCTION: "press blue twice"}
    policy.reset()
    policy.noise_generator.manual_seed(7)
    first = policy.act(raw)
    second = policy.act(raw)  # same observation, later state
    policy.reset()
    policy.noise_generator.manual_seed(7)
    again = policy.act(raw)
    assert first.shape == (policy.config.expert.chunk_size, 3)
    torch.testing.assert_close(again, first)
    policy.noise_generator.manual_seed(7)
    assert not torch.allclose(policy.act(raw), first)  # the third call reads W_2, not W_0
    assert not torch.allclose(second, first)


def test_normalisation_statistics_are_saved_and_applied():
    policy = _policy()
    policy.normalizer.set_statistics("action", torch.full((3,), 5.0), torch.full((3,), 0.001))
    state = policy.state_dict()
    assert torch.equal(state["normalizer.action_mean"], torch.full((3,), 5.0))
    torch.testing.assert_close(state["normalizer.action_std"], torch.full((3,), 0.01))  # MIN_STD floor
    raw = {keys.PROPRIO: torch.zeros(5), keys.TASK_STATE: torch.zeros(4), keys.INSTRUCTION: "go"}
    policy.reset()
    chunk = policy.act(raw)
    assert (chunk - 5.0).abs().max() < 1.0  # denormalised around the demo mean
    with pytest.raises(ValueError, match=r"proprio mean has shape \(2,\)"):
        policy.normalizer.set_statistics("proprio", torch.zeros(2), torch.ones(2))


def test_from_env_reads_sizes_from_specs():
    env = ToyEnv((9,), proprio_dim=6, task_state_dim=2, action_dim=4)
    policy = RecastPolicy.from_env(env, "tiny")
    assert policy.encoder.proprio_dim == 6 and policy.encoder.task_state_dim == 2
    assert policy.config.expert.action_dim == 4


def test_velocity_shapes_and_single_eval_form():
    policy = _policy()
    obs = ToyEnv((9, 9)).reset()
    h = policy.config.expert.chunk_size
    state = policy.initial_state(2)
    x, tau = torch.randn(3, 2, h, 3), torch.rand(3, 2)
    v, z = policy.velocity(obs, x, tau, state)
    assert v.shape == x.shape
    assert z.shape[:3] == (3, policy.config.memory.num_sites, 2)
    v1, _ = policy.velocity(obs, x[0], tau[0], state)
    torch.testing.assert_close(v1, v[0], rtol=1e-5, atol=1e-6)


def test_a_loaded_policy_acts_like_the_saved_one_on_raw_observations():
    policy = _policy()
    policy.normalizer.set_statistics("proprio", torch.arange(5.0), torch.full((5,), 2.0))
    policy.normalizer.set_statistics("action", torch.full((3,), 0.5), torch.full((3,), 0.2))
    clone = RecastPolicy.from_preset("tiny", **OBS).eval()
    clone.load_state_dict(policy.state_dict())
    raw = {keys.PROPRIO: torch.randn(5), keys.TASK_STATE: torch.randn(4), keys.INSTRUCTION: "press blue twice"}
    chunks = []
    for p in (policy, clone):
        p.noise_generator = torch.Generator().manual_seed(3)
        p.reset()
        chunks.append(torch.stack([p.act(raw), p.act(raw)]))
    torch.testing.assert_close(chunks[0], chunks[1])


@pytest.mark.parametrize("memory", ["shared", "layer_local"])
def test_a_later_call_trains_every_memory_parameter_through_the_update(memory):
    """An action loss at call 2 reaches the write path of call 1 (key/value, gate, step size, W_0)."""
    policy = _policy(memory).train()
    obs = ToyEnv((9, 9)).reset()
    h = policy.config.expert.chunk_size
    state = policy.initial_state(2)
    x, tau = torch.randn(2, 2, h, 3), torch.rand(2, 2)
    _, z = policy.velocity(obs, x, tau, state)
    state = policy.memory.update(state, z, tau)
    v, _ = policy.velocity(obs, x, tau, state)
    v.pow(2).mean().backward()
    for name, p in policy.memory.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_compile_call_is_refused_unless_a_bool():
    policy = _policy()
    with pytest.raises(ValueError, match="compile_call=1 is invalid: expected true or false"):
        policy.compile_call = 1
    assert policy.compile_call is False  # off by default


@pytest.mark.slow  # inductor compiles the generation and the memory step: ~1 min
def test_compiled_calls_give_the_eager_chunks_and_states():
    """Three control-loop calls, eager and compiled, from the same noise: the same chunks and W_3."""
    policy = _policy()
    obs = ToyEnv((9,)).reset()[0]
    raw = {keys.PROPRIO: obs[keys.PROPRIO], keys.TASK_STATE: obs[keys.TASK_STATE],
           keys.INSTRUCTION: "press blue twice"}
    results = []
    for compiled in (False, True):
        policy.compile_call = compiled
        policy.reset()
        policy.noise_generator.manual_seed(7)
        chunks = [policy.act(raw) for _ in range(3)]
        results.append((chunks, policy._control_state))
    (eager_chunks, eager_state), (compiled_chunks, compiled_state) = results
    for got, want in zip(compiled_chunks, eager_chunks, strict=True):
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    _assert_state_equal(compiled_state, eager_state)
    assert not torch.allclose(eager_chunks[2], eager_chunks[0])  # the later calls read a moved state


def test_a_non_finite_or_float64_observation_is_refused_naming_the_key():
    """A NaN proprio returned a chunk of NaN actions through act(), the path a robot script uses; a float64
    one failed deep in a matmul ("mat1 and mat2 must have the same dtype")."""
    from tensordict import TensorDict

    policy = RecastPolicy.from_preset("tiny", "none", action_dim=4, proprio_dim=12)
    nan = torch.zeros(12)
    nan[3] = float("nan")
    with pytest.raises(ValueError, match=r"proprio: expected finite values, got 1 non-finite entries in batch rows "
                                         r"\[0\]"):
        policy.act({"proprio": nan, "instruction": "press orange once"})
    td = TensorDict({"proprio": torch.zeros(1, 12, dtype=torch.float64), "instruction": ["press orange once"],
                     "is_init": torch.ones(1, 1, dtype=torch.bool)}, batch_size=[1])
    with pytest.raises(ValueError, match=r"proprio: expected torch.float32 \(the encoder's dtype\), got float64"):
        policy(td)
    chunk = policy.act({"proprio": torch.zeros(12), "instruction": "press orange once"})
    assert torch.isfinite(chunk).all()
