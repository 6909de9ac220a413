"""``WarmupPolicy``: no-ops until the re-timed state is usable, random actions at first.

Algorithm 1 applies "random or no-op" actions while no delayed state is usable yet
(``valid`` False) and, like every SAC code, uniform random actions for the first
``init_random_frames``. The wrapper does both around any acting policy; the recipes use its mask
(:func:`~lazy_torchrl.collectors.make_collector`) and leave the random warm-up to the TorchRL
collector's own ``init_random_frames``, which replaces the policy's action (no mask) in those
frames: Algorithm 1's "random" choice while not valid.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

__all__ = ["WarmupPolicy"]


class WarmupPolicy(TensorDictModuleBase):
    """Acts with ``policy``, a uniform random action while :attr:`random` is set, zeros while not valid.

    Args:
        policy (TensorDictModuleBase): the acting policy (reads only delayed keys).
        action_spec (TensorSpec): the action spec of one (unbatched) env; random actions are drawn
            for the batch of the data the policy is called on.

    Keyword Args:
        valid_key (nested key, optional): the re-timer's flag; ``None`` for an undelayed env
            (always valid). Defaults to ``("lazy", "valid")``.
        action_key (nested key, optional): Defaults to ``"action"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.data import Bounded
        >>> from lazy_torchrl.modules import WarmupPolicy
        >>> spec = Bounded(-1.0, 1.0, shape=(2,))
        >>> net = TensorDictModule(lambda x: torch.ones(*x.shape[:-1], 2), in_keys=[("lazy", "augmented")], out_keys=["action"])
        >>> policy = WarmupPolicy(net, spec)
        >>> td = TensorDict({("lazy", "augmented"): torch.zeros(3, 4), ("lazy", "valid"): torch.tensor([[False], [True], [True]])}, [3])
        >>> policy(td)["action"].tolist()
        [[0.0, 0.0], [1.0, 1.0], [1.0, 1.0]]
    """

    def __init__(self, policy, action_spec, *, valid_key=("lazy", "valid"), action_key="action"):
        super().__init__()
        self.policy = policy
        self.action_spec = action_spec
        self.valid_key = valid_key
        self.action_key = action_key
        self.random = False
        self.in_keys = list(policy.in_keys) + ([valid_key] if valid_key is not None else [])
        self.out_keys = list(getattr(policy, "out_keys", [action_key]))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.random:
            action = self.action_spec.rand(tensordict.batch_size)
            tensordict.set(self.action_key, action)
        else:
            tensordict = self.policy(tensordict)
            action = tensordict.get(self.action_key)
        if self.valid_key is not None:
            valid = tensordict.get(self.valid_key)
            tensordict.set(self.action_key, torch.where(valid, action, torch.zeros((), dtype=action.dtype)))
        return tensordict
