"""Shared plumbing of the stateful delay transforms.

:class:`StatefulTransform` keeps a transform's per-row state in registered buffers that are
created at the first reset (their shapes depend on the env's batch), replaced -- never mutated
in place -- at every step, deep-copied by :meth:`clone`, saved by ``state_dict`` and restored by
``load_state_dict`` into a fresh instance, and carried by pickling (which ``ParallelEnv`` uses
to ship transforms to its spawned workers). Replacing the buffers instead of writing into them
means the tensors a step hands to the tensordict can be views of the state with no clone: no
later step can change them.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs.transforms import Transform

__all__ = ["StatefulTransform", "reset_mask", "check_key"]


def check_key(name: str, key):
    """Validate a nested key argument (a string or a tuple of strings)."""
    if isinstance(key, str):
        return key
    if isinstance(key, tuple) and key and all(isinstance(k, str) for k in key):
        return key if len(key) > 1 else key[0]
    raise TypeError(f"{name} must be a string or a tuple of strings, got {name}={key!r}.")


def reset_mask(tensordict: TensorDictBase | None, batch_size: torch.Size, device) -> torch.Tensor:
    """The rows a reset touches, as a bool tensor of ``batch_size`` (all rows if no ``"_reset"``)."""
    reset = None if tensordict is None else tensordict.get("_reset", None)
    if reset is None:
        return torch.ones(batch_size, dtype=torch.bool, device=device)
    if reset.ndim > len(batch_size):
        reset = reset.flatten(len(batch_size), -1).any(-1)
    return reset.reshape(batch_size).to(device)


class StatefulTransform(Transform):
    """A :class:`~torchrl.envs.transforms.Transform` whose state lives in lazily created buffers.

    Subclasses list their buffer names in ``_state_names`` and call :meth:`_set_state`.

    Args:
        in_keys, out_keys: as for :class:`~torchrl.envs.transforms.Transform`.

    Examples:
        >>> import torch
        >>> from lazy_torchrl.transforms._state import StatefulTransform
        >>> class Counter(StatefulTransform):
        ...     _state_names = ("count",)
        >>> t = Counter()
        >>> t.initialized
        False
        >>> t._set_state(count=torch.zeros(3))
        >>> c = t.clone()
        >>> c.count is t.count, torch.equal(c.count, t.count)
        (False, True)
    """

    _state_names: tuple[str, ...] = ()

    def __init__(self, in_keys=None, out_keys=None):
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        for name in self._state_names:
            self.register_buffer(name, None)

    @property
    def initialized(self) -> bool:
        return all(self._buffers.get(n) is not None for n in self._state_names)

    def _set_state(self, **tensors: torch.Tensor) -> None:
        for name, value in tensors.items():
            self._buffers[name] = value

    def _require_state(self) -> None:
        if not self.initialized:
            raise RuntimeError(
                f"{type(self).__name__}: the env was stepped before it was reset; call env.reset() first."
            )

    def clone(self):
        copy = super().clone()
        copy._buffers = {k: (None if v is None else v.clone()) for k, v in self._buffers.items()}
        return copy

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs):
        # buffers created at the first reset do not exist yet in a fresh instance: adopt them
        for name in self._state_names:
            key = prefix + name
            if key in state_dict:
                self._buffers[name] = state_dict[key].clone()
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs)

    def forward(self, tensordict):
        raise RuntimeError(
            f"{type(self).__name__} is stateful across steps and only works inside an environment "
            "(TransformedEnv step / reset), not on stored data."
        )
