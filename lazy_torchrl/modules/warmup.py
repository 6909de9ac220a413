"""``WarmupPolicy``: no-ops until the re-timed state is usable, random actions at first.

Algorithm 1 applies "random or no-op" actions while no delayed state is usable yet
(``valid`` False) and, like every SAC code, uniform random actions for the first
``init_random_frames``. The wrapper does both around any acting policy; the recipes use its mask
(:func:`~lazy_torchrl.collectors.make_collector`) and leave the random warm-up to the TorchRL
collector's own ``init_random_frames``, which replaces the policy's action (no mask) in those
frames: Algorithm 1's "random" choice while not valid.

It is also where a non-finite state stops: before acting it checks the policy's input, and on a
frame whose state holds a NaN or inf it never hands a non-finite action to the env. With
``on_nonfinite="skip"`` that frame acts with the same no-op as an invalid one, is flagged
(:data:`~lazy_torchrl.objectives.NONFINITE_STATE`, which the replay buffer counts) and counted
(:attr:`WarmupPolicy.nonfinite_states`); with ``"error"`` it raises
:class:`~lazy_torchrl.objectives.NonFiniteError` before the action is sent.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ..objectives.nonfinite import NONFINITE_STATE, NonFiniteError, check_on_nonfinite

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
        on_nonfinite (str, optional): a valid frame whose state (any floating entry of the policy's
            ``in_keys``) holds a NaN or inf: ``"error"`` (default) raises
            :class:`~lazy_torchrl.objectives.NonFiniteError` naming the key and the batch rows, before
            any action is returned (so before the env is stepped); ``"skip"`` acts with the no-op
            there, writes :data:`~lazy_torchrl.objectives.NONFINITE_STATE` (True on those frames) and
            counts them in :attr:`nonfinite_states`; ``"ignore"`` does not check.

    Attributes:
        nonfinite_states (int): frames acted with the no-op for a non-finite state (``"skip"``).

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
        >>> td[("lazy", "augmented")][2, 0] = float("nan")  # a NaN state on a valid frame
        >>> skip = WarmupPolicy(net, spec, on_nonfinite="skip")
        >>> out = skip(td)
        >>> out["action"].tolist(), out["nonfinite_state"].squeeze(-1).tolist(), skip.nonfinite_states
        ([[0.0, 0.0], [1.0, 1.0], [0.0, 0.0]], [False, False, True], 1)
        >>> policy(td)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        lazy_torchrl.objectives.nonfinite.NonFiniteError: non-finite ('lazy', 'augmented') in the acting policy's input, batch rows [2]: ...
    """

    def __init__(self, policy, action_spec, *, valid_key=("lazy", "valid"), action_key="action", on_nonfinite="error"):
        super().__init__()
        self.policy = policy
        self.action_spec = action_spec
        self.valid_key = valid_key
        self.action_key = action_key
        self.on_nonfinite = check_on_nonfinite(on_nonfinite)
        self.random = False
        self.nonfinite_states = 0
        self._state_keys = list(policy.in_keys)
        self.in_keys = list(policy.in_keys) + ([valid_key] if valid_key is not None else [])
        self.out_keys = list(getattr(policy, "out_keys", [action_key]))
        if self.on_nonfinite != "ignore":
            self.out_keys.append(NONFINITE_STATE)

    def _nonfinite(self, tensordict: TensorDictBase, valid) -> dict:
        """Input key -> its rows (``[*batch, 1]``) that hold a NaN or inf on a valid frame, for those that do."""
        dims = tensordict.batch_size
        bad = {}
        for key in self._state_keys:
            value = tensordict.get(key, None)
            if value is None or not value.is_floating_point():
                continue
            rows = ~value.reshape(*dims, -1).isfinite().all(-1, keepdim=True)
            if valid is not None:
                rows = rows & valid
            bad[key] = rows
        if not bad or not bool(torch.stack([rows.any() for rows in bad.values()]).any()):  # one sync
            return {}
        return {key: rows for key, rows in bad.items() if bool(rows.any())}

    def _raise(self, tensordict: TensorDictBase, bad: dict) -> None:
        parts = []
        for key, rows in bad.items():
            where = ""
            if tensordict.batch_dims:
                index = rows.reshape(tensordict.batch_size).nonzero()
                where = f", batch rows {index.squeeze(-1).tolist() if index.shape[-1] == 1 else index.tolist()}"
            parts.append(f"{key!r} in the acting policy's input{where}")
        raise NonFiniteError(
            f"non-finite {'; '.join(parts)}: the run stops before the action on that state is sent to the env "
            "(on_nonfinite='error'). The env produced it; optim.on_nonfinite=skip (on_nonfinite='skip') acts with "
            "the no-op on such frames instead and counts them."
        )

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        valid = tensordict.get(self.valid_key) if self.valid_key is not None else None
        flag = None
        if self.random:
            action = self.action_spec.rand(tensordict.batch_size)
            tensordict.set(self.action_key, action)
        else:
            bad = self._nonfinite(tensordict, valid) if self.on_nonfinite != "ignore" else {}
            if bad and self.on_nonfinite == "error":
                self._raise(tensordict, bad)
            if bad:  # skip: the policy acts on zeros there (a NaN input can upset it), the no-op is sent
                flag = torch.stack(list(bad.values())).any(0)
                self.nonfinite_states += int(flag.sum())
                states = {key: tensordict.get(key) for key in bad}
                for key, value in states.items():
                    tensordict.set(key, torch.nan_to_num(value, nan=0.0, posinf=0.0, neginf=0.0))
                tensordict = self.policy(tensordict)
                for key, value in states.items():  # the states as the env gave them (the buffer checks them)
                    tensordict.set(key, value)
            else:
                tensordict = self.policy(tensordict)
            action = tensordict.get(self.action_key)
        keep = valid if flag is None else (~flag if valid is None else valid & ~flag)
        if keep is not None:
            tensordict.set(self.action_key, torch.where(keep, action, torch.zeros((), dtype=action.dtype)))
        if self.on_nonfinite != "ignore":
            if flag is None:
                flag = torch.zeros((*tensordict.batch_size, 1), dtype=torch.bool, device=action.device)
            tensordict.set(NONFINITE_STATE, flag)
        return tensordict
