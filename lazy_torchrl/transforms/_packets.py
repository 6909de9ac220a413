"""Several observation keys travelling as one packet: their bytes side by side.

``RandomDelay(in_keys=["pos", "vel"])`` delays its keys together: one delay per step for all of
them, as one network packet would carry them. The transforms keep their per-row state as one
NumPy array per buffer, so a packet of several keys, of any shapes and dtypes (an ``uint8`` image
beside a ``float32`` vector), is stored as the bytes of each key one after the other. A re-timer
moves packets whole (by age, held, zeroed), which bytes allow exactly; :class:`Packing` turns
them back into the keys, with their shapes and dtypes, for the outputs, and into ``float32``
values for the augmented vector.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["Packing"]


class Packing:
    """Where each key's bytes lie in a packet.

    Args:
        entries (list of (key, shape, torch.dtype)): the keys, in packet order, with the shape of
            one row's value and its dtype.

    Examples:
        >>> import numpy as np, torch
        >>> from lazy_torchrl.transforms._packets import Packing
        >>> p = Packing([("pos", (2,), torch.float32), ("img", (2, 2), torch.uint8)])
        >>> p.nbytes, p.numel
        (12, 6)
        >>> b = p.pack({"pos": np.array([[0.5, -1.0]], np.float32), "img": np.arange(4, dtype=np.uint8).reshape(1, 2, 2)})
        >>> values = p.unpack(b)
        >>> values["img"].tolist(), p.floats(values).tolist()
        ([[[0, 1], [2, 3]]], [[0.5, -1.0, 0.0, 1.0, 2.0, 3.0]])
    """

    def __init__(self, entries):
        self.keys, self.shapes, self.dtypes, self.offsets, self.sizes = [], [], [], [], []
        offset = numel = 0
        for key, shape, dtype in entries:
            np_dtype = torch.empty((), dtype=dtype).numpy().dtype
            n = int(np.prod(shape, dtype=np.int64))
            self.keys.append(key)
            self.shapes.append(tuple(shape))
            self.dtypes.append(np_dtype)
            self.offsets.append(offset)
            self.sizes.append(n * np_dtype.itemsize)
            offset += n * np_dtype.itemsize
            numel += n
        self.nbytes, self.numel = offset, numel

    def pack(self, values: dict) -> np.ndarray:
        """``{key: [N, *shape]}`` -> bytes ``[N, nbytes]``."""
        n = len(next(iter(values.values())))
        out = np.empty((n, self.nbytes), dtype=np.uint8)
        for key, dtype, start, size in zip(self.keys, self.dtypes, self.offsets, self.sizes):
            a = np.ascontiguousarray(values[key], dtype=dtype).reshape(n, -1)
            out[:, start : start + size] = a.view(np.uint8)
        return out

    def unpack(self, packed: np.ndarray) -> dict:
        """bytes ``[..., nbytes]`` -> ``{key: [..., *shape]}`` (fresh arrays)."""
        lead = packed.shape[:-1]
        return {
            key: packed[..., start : start + size].copy().view(dtype).reshape(lead + shape)  # a copy: canonical strides
            for key, shape, dtype, start, size in zip(self.keys, self.shapes, self.dtypes, self.offsets, self.sizes)
        }

    def floats(self, values: dict) -> np.ndarray:
        """:meth:`unpack`'s ``{key: [..., *shape]}`` -> every key's values as ``float32``, flattened and
        side by side in key order ``[..., numel]``."""
        lead = values[self.keys[0]].shape[: -len(self.shapes[0]) or None]
        return np.concatenate([values[k].reshape(lead + (-1,)).astype(np.float32) for k in self.keys], -1)
