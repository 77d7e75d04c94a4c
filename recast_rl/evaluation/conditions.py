"""State conditions of the paper's state studies (Table 2, App. A.3-A.4), as policy wrappers.

* ``full``: the policy as deployed; W_0 at an episode's first call, then one update per call.
* ``reset_each_call``: W_0 is restored before *every* call (each call still writes, but the next
  call never reads it): the same checkpoint without execution memory.
* imported (``similar_task`` / ``other_task``): at an episode's first call the policy reads an
  imported state (the final state of a source rollout) instead of W_0, then updates as usual.

The wrapper hands the policy a shallow copy of the tensordict whose ``is_init`` / ``fast_state``
say what the condition wants, and writes the policy's outputs back; the env's own ``is_init`` is
never changed.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from recast_rl import keys
from recast_rl.policy import RecastPolicy

FULL = "full"
RESET_EACH_CALL = "reset_each_call"
SIMILAR_TASK = "similar_task"
OTHER_TASK = "other_task"
CONDITIONS: tuple[str, ...] = (FULL, RESET_EACH_CALL, SIMILAR_TASK, OTHER_TASK)
IMPORTED_CONDITIONS: tuple[str, ...] = (SIMILAR_TASK, OTHER_TASK)


class StateConditionPolicy(TensorDictModuleBase):
    """Run ``policy`` under one state condition.

    Args:
        policy: a RecastPolicy with a fast state (Matched Base has none: only ``full`` applies).
        condition: one of :data:`CONDITIONS`.
        imported_state: one env's state (TensorDict without batch dims) read at each episode's first
            call; required for the imported conditions, refused otherwise.
    """

    def __init__(self, policy: RecastPolicy, condition: str, imported_state: TensorDict | None = None) -> None:
        super().__init__()
        if condition not in CONDITIONS:
            raise ValueError(f"condition={condition!r} is unknown: expected one of {CONDITIONS}")
        if condition != FULL and not policy.state_keys:
            raise ValueError(f"condition={condition!r} needs a policy with a fast state; this one has "
                             f"memory_kind={policy.config.memory_kind!r} (only 'full' applies)")
        if (condition in IMPORTED_CONDITIONS) != (imported_state is not None):
            raise ValueError(f"condition={condition!r}: imported_state is required exactly for {IMPORTED_CONDITIONS}")
        if imported_state is not None:
            expected = policy.memory.state_shapes()
            got = {name: tuple(imported_state.get(name).shape) for name in sorted(imported_state.keys())}
            if got != expected:
                raise ValueError(f"imported_state has fields/shapes {got}; this policy expects {expected}")
        self.policy = policy
        self.condition = condition
        self.imported_state = imported_state
        self.in_keys = list(policy.in_keys)
        self.out_keys = list(policy.out_keys)

    def make_tensordict_primer(self):
        return self.policy.make_tensordict_primer()

    @property
    def config(self):
        return self.policy.config

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.condition == FULL:
            return self.policy(tensordict)
        view = tensordict.copy()  # shallow: the env's is_init stays untouched
        is_init = tensordict.get(keys.IS_INIT)  # bool [*B, 1]
        if self.condition == RESET_EACH_CALL:
            view.set(keys.IS_INIT, torch.ones_like(is_init))
        else:
            batch_shape = tensordict.batch_size
            state = tensordict.get(keys.FAST_STATE)
            imported = self.imported_state.to(state.device)
            imported = imported.expand(batch_shape) if len(batch_shape) else imported
            where = is_init.reshape(batch_shape)
            fields = {}
            for name in sorted(imported.keys()):  # iterating a TensorDict walks its batch dim, not its keys
                current = state.get(name)
                mask = where.reshape(*batch_shape, *([1] * (current.dim() - len(batch_shape))))
                fields[name] = torch.where(mask, imported.get(name).to(current.dtype), current)
            view.set(keys.FAST_STATE, TensorDict(fields, batch_size=batch_shape, device=state.device))
            view.set(keys.IS_INIT, torch.zeros_like(is_init))
        out = self.policy(view)
        for key in self.out_keys:
            tensordict.set(key, out.get(key))
        tensordict.set(keys.FAST_STATE, out.get(keys.FAST_STATE))  # the state this call read
        return tensordict
