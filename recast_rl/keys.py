"""Every TensorDict key recast-rl reads or writes, in one place.

Layout of one env step (leading batch dims ``[*B]``: env batch, then time in a rollout)::

    TensorDict(
        images: TensorDict(                  # one uint8 entry per camera
            <camera>: uint8 [*B, C, H, W]),
        proprio: float32 [*B, P]             # robot joint positions, gripper, end-effector pos
        task_state: float32 [*B, S]          # low-dimensional task observation (whitelisted)
        instruction: str (NonTensorData)     # raw text; tokenising is the policy's job
        is_init: bool [*B, 1]                # InitTracker: first step of an episode
        step_count: int64 [*B, 1]            # StepCounter: env steps since reset
        fast_state: TensorDict(              # the policy's execution memory W_t (shared memory)
            w1 [*B, M, Hd], b1 [*B, Hd],     #   layer-local memory: one more dim J after *B
            w2 [*B, Hd, M], b2 [*B, M]),
        action: float32 [*B, H, d_a]         # one action chunk per policy call (MultiAction)
        flow_noise: float32 [*B, H, d_a]     # optional: the chunk's τ=0 noise (evaluation's common noise)
        episode_seed: int64 [*B, 1]          # evaluation only: the reset seed of the env's episode
        next: TensorDict(
            <observation keys>, reward [*B, 1], done/terminated/truncated bool [*B, 1],
            success bool [*B, 1], eval: TensorDict(<flag>: bool [*B, 1]),
            fast_state: TensorDict(...)),    # W_{t+1}, written by the policy
    )

Demo-store frames additionally carry ``task_id`` int64 [*B], ``episode`` int64 [*B],
``action_chunk`` float32 [*B, H, d_a] (A*_t = a_t .. a_{t+H-1}) and
``action_chunk_mask`` bool [*B, H] (False where the chunk runs past the episode end),
``frame_index`` int64 [*B] (the frame's env step within its episode), ``instruction_id`` int64 [*B]
(row of the store's instruction table; windows give the text back under ``instruction``) and
``episode_success`` bool [*B]. In a store, ``action`` is the per-step action float32 [*B, d_a].
Windows sampled from a store are [B, T] and carry ``("collector", "mask")`` bool [B, T]
(False at padded positions past an episode's end).
"""

from __future__ import annotations

from tensordict.utils import NestedKey

# --- observations -------------------------------------------------------------------------------
IMAGES: NestedKey = "images"
PROPRIO: NestedKey = "proprio"
TASK_STATE: NestedKey = "task_state"
INSTRUCTION: NestedKey = "instruction"

# --- env bookkeeping ----------------------------------------------------------------------------
ACTION: NestedKey = "action"
REWARD: NestedKey = "reward"
DONE: NestedKey = "done"
TERMINATED: NestedKey = "terminated"
TRUNCATED: NestedKey = "truncated"
SUCCESS: NestedKey = "success"
EVAL_INFO: NestedKey = "eval"  # a task's evaluate() info: bool flags [*B, 1] and int counts such as progress
PROGRESS: NestedKey = (EVAL_INFO, "progress")  # int64 [*B, 1]: a button task's correct presses so far (privileged:
                                               #   evaluation, and the next-press loss's label in a demo store)
IS_INIT: NestedKey = "is_init"
STEP_COUNT: NestedKey = "step_count"
STEP_MASK: NestedKey = "_step"  # TorchRL's partial-step mask (MultiAction stops a chunk with it)
RESET_MASK: NestedKey = "_reset"
# bool [*B]: False asks ManiSkillEnv not to render cameras on this step (ChunkedActions sets it on
# every step of a chunk but the last); absent means render. Done steps and resets always render.
RENDER_MASK: NestedKey = "_render"
# int64 [*B, 1]: the reset seed of the current episode (recast_rl.evaluation.EpisodeSeeds writes it)
EPISODE_SEED: NestedKey = "episode_seed"

# --- policy state -------------------------------------------------------------------------------
FAST_STATE: NestedKey = "fast_state"
NEXT_FAST_STATE: NestedKey = ("next", FAST_STATE)
FAST_STATE_FIELDS: tuple[str, ...] = ("w1", "b1", "w2", "b2")
# float32 [*B, H, d_a]: when present, the policy starts its Euler integration from this noise instead
# of drawing it (recast_rl.evaluation.EpisodeNoise: the same noise for every policy compared)
FLOW_NOISE: NestedKey = "flow_noise"

# --- demo store ---------------------------------------------------------------------------------
TASK_ID: NestedKey = "task_id"
EPISODE: NestedKey = "episode"
ACTION_CHUNK: NestedKey = "action_chunk"
ACTION_CHUNK_MASK: NestedKey = "action_chunk_mask"
FRAME_INDEX: NestedKey = "frame_index"  # int64 [*B]: env step of the frame within its episode
INSTRUCTION_ID: NestedKey = "instruction_id"  # int64 [*B]: row of the store's instruction table
EPISODE_SUCCESS: NestedKey = "episode_success"  # bool [*B]: the frame's episode ended in success
WINDOW_MASK: NestedKey = ("collector", "mask")  # bool [B, T]: real (True) vs padded window positions


def camera_key(camera: str) -> tuple[str, str]:
    """Key of one camera's uint8 image ``[*B, C, H, W]``."""
    if not camera or not isinstance(camera, str):
        raise ValueError(f"camera name must be a non-empty string, got {camera!r}")
    return (IMAGES, camera)


def eval_info_key(name: str) -> tuple[str, str]:
    """Key of one entry of a task's ``evaluate()`` info ``[*B, 1]``: a bool flag (``is_grasped``) or an
    int64 count (``progress``, the correct presses so far)."""
    return (EVAL_INFO, name)
