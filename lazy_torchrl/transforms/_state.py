"""Shared plumbing of the stateful delay transforms.

:class:`StatefulTransform` keeps a transform's per-row state in registered buffers created at the
first reset (their shapes depend on the env's batch). The buffers are CPU tensors with the batch
flattened to one leading dimension ``N``; the per-step arithmetic runs on zero-copy NumPy views of
them, because a NumPy operation on these small arrays costs about a fifth of a torch operation
and a re-timer needs a few dozen of them per step (see ``benchmarks/throughput.py``). Every
tensor handed to a tensordict is a fresh array, never a view of the state, so updating the state
in place cannot alter data already collected.

The buffers are deep-copied by :meth:`clone`, saved by ``state_dict`` and adopted by
``load_state_dict`` even in a fresh instance, and carried by pickling (which ``ParallelEnv``
uses to ship transforms to its spawned workers).
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs.transforms import Compose, Transform

__all__ = [
    "StatefulTransform",
    "check_key",
    "fast_get",
    "fast_set",
    "in_order",
    "reset_rows",
    "sub_tensordict",
    "to_numpy",
    "to_torch",
]


def in_order(transform):
    """The transforms of ``transform`` (nested ``Compose`` flattened) in the order they run."""
    if isinstance(transform, Compose):
        for t in transform.transforms:
            yield from in_order(t)
    else:
        yield transform


def check_key(name: str, key):
    """Validate a nested key argument (a string or a tuple of strings)."""
    if isinstance(key, str):
        return key
    if isinstance(key, tuple) and key and all(isinstance(k, str) for k in key):
        return key if len(key) > 1 else key[0]
    raise TypeError(f"{name} must be a string or a tuple of strings, got {name}={key!r}.")


def to_numpy(t: torch.Tensor, shape) -> np.ndarray:
    """A tensor reshaped to ``shape`` as a NumPy array (zero-copy for contiguous CPU tensors)."""
    try:
        a = t.numpy()
    except (TypeError, RuntimeError):  # on an accelerator, or requires grad
        a = t.detach().cpu().numpy()
    return a.reshape(shape)


def to_torch(a: np.ndarray, shape, device) -> torch.Tensor:
    """A NumPy array as a tensor of ``shape`` on ``device``, never sharing memory with a view.

    Arrays that own their data are fresh results and are wrapped without a copy; views (for
    instance of a state buffer) are copied, so later in-place state updates cannot reach the
    tensordict.
    """
    if a.base is not None or not a.flags.c_contiguous:
        a = a.copy()
    out = torch.from_numpy(a.reshape(shape))
    return out if device is None or device.type == "cpu" else out.to(device)


def fast_get(td: TensorDictBase, key):
    """``td.get(key, None)`` for a string or a tuple key, through tensordict's unchecked lookup.

    The public ``get`` re-parses the key on every call (~5 us here); the transforms look up a
    handful of fixed keys per step. Falls back to the public API for tensordict types without
    the private method.
    """
    for k in (key,) if isinstance(key, str) else key:
        getter = getattr(td, "_get_str", None)
        td = td.get(k, None) if getter is None else getter(k, None)
        if td is None:
            return None
    return td


def fast_set(td: TensorDictBase, key: str, value) -> None:
    """``td.set(key, value)`` for a string key whose value the caller has just built and checked."""
    setter = getattr(td, "_set_str", None)
    if setter is None:
        td.set(key, value)
    else:
        setter(key, value, validated=True, inplace=False, non_blocking=False)


def sub_tensordict(entries: dict, batch_size, device) -> TensorDict:
    """A tensordict of already validated tensors (``TensorDict._new_unsafe``: no per-entry checks).

    The transforms build their outputs from arrays whose shapes they have just set, so the
    per-entry validation of the public constructor (about half the cost of a step's writes) is
    skipped; ``td.set`` still validates the sub-tensordict as a whole.
    """
    return TensorDict._new_unsafe(entries, batch_size=batch_size, device=device)


def reset_rows(tensordict: TensorDictBase | None, n: int) -> np.ndarray:
    """The rows a reset touches, as a bool array ``[N]`` (all rows if there is no ``"_reset"``)."""
    reset = None if tensordict is None else tensordict.get("_reset", None)
    if reset is None:
        return np.ones(n, dtype=bool)
    return reset.detach().cpu().reshape(n, -1).any(-1).numpy()


class StatefulTransform(Transform):
    """A :class:`~torchrl.envs.transforms.Transform` whose state lives in lazily created buffers.

    Subclasses list their buffer names in ``_state_names``, create them with :meth:`_set_state`
    and read them as NumPy arrays with :meth:`_np`. What is derived and kept between calls (the
    ``__dict__`` entries named in ``_caches``: the buffers' views ``_views``, and a subclass's own, such
    as a re-timer's link to its ``RandomDelay``) is dropped by pickling and :meth:`clone`: it is
    rebuilt on use, and a copy must not read the original's.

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
        >>> t._np("count")[1] = 5.0       # in-place, through a zero-copy view
        >>> c = t.clone()
        >>> c.count is t.count, c.count.tolist()
        (False, [0.0, 5.0, 0.0])
    """

    _state_names: tuple[str, ...] = ()
    #: derived ``__dict__`` entries (rebuilt on use), never pickled or cloned
    _caches: tuple[str, ...] = ("_views",)

    def __init__(self, in_keys=None, out_keys=None):
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        for name in self._state_names:
            self.register_buffer(name, None)
        self._layout = None  # shapes and dtypes, recorded by transform_output_spec

    @property
    def layout(self) -> dict:
        """Shapes and dtypes of the data, recorded when the env's specs are built."""
        if self._layout is None:
            if self.parent is None:
                raise NotImplementedError(f"{type(self).__name__} must be used inside a TransformedEnv.")
            self.transform_output_spec(self.parent.output_spec.clone())
        return self._layout

    @property
    def initialized(self) -> bool:
        return all(self._buffers.get(n) is not None for n in self._state_names)

    def _set_state(self, **tensors: torch.Tensor) -> None:
        for name, value in tensors.items():
            self._buffers[name] = value

    def _np(self, name: str) -> np.ndarray:
        """Zero-copy NumPy view of a state buffer (cached: ``Tensor.numpy()`` costs ~1 us a call)."""
        tensor = self._buffers[name]
        views = self.__dict__.setdefault("_views", {})
        hit = views.get(name)
        if hit is None or hit[0] is not tensor:
            hit = views[name] = (tensor, tensor.numpy())
        return hit[1]

    def _require_state(self) -> None:
        if self._buffers.get(self._state_names[0]) is None:
            raise RuntimeError(
                f"{type(self).__name__}: the env was stepped before it was reset; call env.reset() first."
            )

    def __getstate__(self):
        state = super().__getstate__()
        for name in self._caches:
            state.pop(name, None)
        return state

    def clone(self):
        copy = super().clone()
        for name in self._caches:
            copy.__dict__.pop(name, None)
        copy._buffers = {k: (None if v is None else v.clone()) for k, v in self._buffers.items()}
        return copy

    def _load_from_state_dict(
        self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
    ):
        # buffers created at the first reset do not exist yet in a fresh instance: adopt them
        for name in self._state_names:
            key = prefix + name
            if key in state_dict and (
                self._buffers.get(name) is None or self._buffers[name].shape != state_dict[key].shape
            ):
                self._buffers[name] = state_dict[key].detach().clone().cpu()
        super()._load_from_state_dict(
            state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
        )

    def forward(self, tensordict):
        # NotImplementedError, as TorchRL's env-only transforms raise from forward()
        raise NotImplementedError(
            f"{type(self).__name__} is stateful across steps and only works inside an environment "
            "(TransformedEnv step / reset), not on stored data."
        )

    # TorchRL applies a transform to data outside an env through ``_call`` (e.g. in a replay
    # buffer or a Compose called directly): the same clear error as ``forward``, not TorchRL's
    # generic "_apply_transform is not coded"
    _call = forward
