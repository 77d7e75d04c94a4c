"""Per-task hooks: what a task exposes as ``task_state`` and which instruction an episode gets.

The ``task_state`` observation is a deliberate choice per task. Markov ManiSkill tasks expose
their ``extra`` observation (object poses, goal positions); memory tasks must expose only a
whitelist (no velocities, timers, press counts or progress flags), so their module registers a
hook that calls their whitelist method (``recast_rl/envs/tasks/button_base.py``)::

    from recast_rl.envs.hooks import TaskHooks, instruction_attribute, register_task_hooks, whitelist_method
    register_task_hooks("MyMemoryTask-v1", TaskHooks(task_state=whitelist_method("memory_task_state"),
                                                     instruction=instruction_attribute("instruction")))

(the button tasks register ``MEMORY_TASK_HOOKS``: ``whitelist_method("memory_task_state")`` and
their per-env instructions)

A task without a registered hook gets :data:`MARKOV_HOOKS` (ManiSkill's ``extra`` observation,
instructions drawn from the env config), and that choice is logged once.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import torch
from mani_skill.utils.common import flatten_state_dict

logger = logging.getLogger(__name__)

# (unwrapped ManiSkill env, its state_dict observation, its info) -> float tensor [N, S]
TaskStateFn = Callable[[Any, Mapping[str, Any], Mapping[str, Any]], torch.Tensor]
# (unwrapped ManiSkill env) -> one instruction per parallel env, len N
InstructionFn = Callable[[Any], list[str]]


@dataclass(frozen=True)
class TaskHooks:
    """How one task fills ``task_state`` and ``instruction``.

    Attributes:
        task_state: returns the low-dimensional task observation, float ``[N, S]``.
        instruction: returns one text per parallel env; ``None`` means the env draws one per
            episode from its config's ``instructions`` (seeded by ``set_seed``).
    """

    task_state: TaskStateFn
    instruction: InstructionFn | None = None


def maniskill_extra_state(env: Any, obs: Mapping[str, Any], info: Mapping[str, Any]) -> torch.Tensor:
    """ManiSkill's ``extra`` observation of a ``state_dict`` obs, flattened to float ``[N, S]``."""
    extra = obs["extra"]
    if not extra:
        raise ValueError(
            f"task {type(env).__name__} has an empty ManiSkill 'extra' observation; register a "
            "TaskHooks with register_task_hooks() that says what its task_state is"
        )
    return flatten_state_dict(dict(extra), use_torch=True, device=env.device).float()


def whitelist_method(name: str) -> TaskStateFn:
    """Hook calling ``env.<name>()``, which returns the task's whitelisted state ``[N, S]``."""

    def task_state(env: Any, obs: Mapping[str, Any], info: Mapping[str, Any]) -> torch.Tensor:
        method = getattr(env, name, None)
        if method is None:
            raise AttributeError(f"task {type(env).__name__} has no method {name!r} for its task_state hook")
        return method().float()

    return task_state


def instruction_attribute(name: str) -> InstructionFn:
    """Hook reading ``env.<name>``: a str (same for all envs) or a list of N strings."""

    def instruction(env: Any) -> list[str]:
        value = getattr(env, name)
        return [value] * env.num_envs if isinstance(value, str) else list(value)

    return instruction


MARKOV_HOOKS = TaskHooks(task_state=maniskill_extra_state)
_REGISTRY: dict[str, TaskHooks] = {}


def register_task_hooks(task_id: str, hooks: TaskHooks) -> None:
    """Register the hooks of ``task_id`` (call it next to the task's ``@register_env``)."""
    if task_id in _REGISTRY and _REGISTRY[task_id] != hooks:
        raise ValueError(f"task hooks for {task_id!r} are already registered: {_REGISTRY[task_id]}")
    _REGISTRY[task_id] = hooks


def task_hooks(task_id: str) -> TaskHooks:
    """The hooks registered for ``task_id``, else :data:`MARKOV_HOOKS` (logged)."""
    if task_id not in _REGISTRY:
        logger.info("task %s: no registered TaskHooks, task_state = ManiSkill's 'extra' observation", task_id)
    return _REGISTRY.get(task_id, MARKOV_HOOKS)
