"""A ``TransformedEnv`` that never loses a policy's recurrent state at a skipped step.

When every env of a batch finishes inside an action chunk, ``MultiAction`` marks the chunk's last
step as skipped (``"_step"`` all false) and TorchRL builds that step's ``"next"`` from the *input*
tensordict (``EnvBase._skip_tensordict``). Every key of the observation spec is copied, and the
primer put the policy's recurrent state in that spec, so ``("next", "fast_state")`` — W_{t+1},
written by the policy — is replaced by the incoming W_t. The recorded transition then shows no
update on the last call of each episode, and the final state of a rollout (what the state studies
import) is one update short.

``StatefulTransformedEnv`` restores, after every step, the entries the policy wrote under
``("next", <primer key>)``: the base env never produces those keys, so the policy's value is the
right one whether the step ran or was skipped.
"""

from __future__ import annotations

from tensordict import TensorDictBase
from torchrl.envs import TransformedEnv
from torchrl.envs.transforms import Compose, TensorDictPrimer


class StatefulTransformedEnv(TransformedEnv):
    """``TransformedEnv`` whose primer keys in ``"next"`` always come from the policy when it wrote them."""

    def _primer_keys(self) -> list:
        transforms = self.transform if isinstance(self.transform, Compose) else [self.transform]
        found = []
        for transform in transforms:
            if isinstance(transform, TensorDictPrimer):
                found += list(transform.primers.keys(True, True))
        return found

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        next_preset = tensordict.get("next", None)
        next_tensordict = super()._step(tensordict)
        if next_preset is not None:
            written = [key for key in self._primer_keys() if key in next_preset.keys(True, True)]
            if written:
                next_tensordict.update(next_preset.select(*written))
        return next_tensordict
