"""Several observation keys travelling as one packet: their bytes side by side.

``RandomDelay(in_keys=["pos", "vel"])`` delays its keys together: one delay per step for all of
them, as one network packet would carry them. The transforms keep their per-row state as one
tensor per buffer, so a packet of several keys, of any shapes and dtypes (an ``uint8`` image
beside a ``float32`` vector), is stored as the bytes of each key one after the other
(``Tensor.view(torch.uint8)``, on any device). A re-timer moves packets whole (by age, held,
zeroed), which bytes allow exactly; :class:`Packing` turns them back into the keys, with their
shapes and dtypes, for the outputs, and into ``float32`` values for the augmented vector.
"""

from __future__ import annotations

import math

import torch

__all__ = ["Packing"]


class Packing:
    """Where each key's bytes lie in a packet.

    Args:
        entries (list of (key, shape, torch.dtype)): the keys, in packet order, with the shape of
            one row's value and its dtype.

    Examples:
        >>> import torch
        >>> from lazy_torchrl.transforms._packets import Packing
        >>> p = Packing([("pos", (2,), torch.float32), ("img", (2, 2), torch.uint8)])
        >>> p.nbytes, p.numel
        (12, 6)
        >>> b = p.pack({"pos": torch.tensor([[0.5, -1.0]]), "img": torch.arange(4, dtype=torch.uint8).reshape(1, 2, 2)})
        >>> values = p.unpack(b)
        >>> values["img"].tolist(), p.floats(values).tolist()
        ([[[0, 1], [2, 3]]], [[0.5, -1.0, 0.0, 1.0, 2.0, 3.0]])
    """

    def __init__(self, entries):
        self.keys, self.shapes, self.dtypes, self.offsets, self.sizes = [], [], [], [], []
        offset = numel = 0
        for key, shape, dtype in entries:
            n = math.prod(shape)
            itemsize = torch.empty((), dtype=dtype).element_size()
            self.keys.append(key)
            self.shapes.append(tuple(shape))
            self.dtypes.append(dtype)
            self.offsets.append(offset)
            self.sizes.append(n * itemsize)
            offset += n * itemsize
            numel += n
        self.nbytes, self.numel = offset, numel

    def pack(self, values: dict) -> torch.Tensor:
        """``{key: [N, *shape]}`` -> bytes ``[N, nbytes]`` (uint8)."""
        n = next(iter(values.values())).shape[0]
        parts = [
            values[key].to(dtype).reshape(n, -1).contiguous().view(torch.uint8)
            for key, dtype in zip(self.keys, self.dtypes)
        ]
        return torch.cat(parts, -1)

    def unpack(self, packed: torch.Tensor) -> dict:
        """bytes ``[..., nbytes]`` -> ``{key: [..., *shape]}`` (fresh tensors)."""
        lead = tuple(packed.shape[:-1])
        return {
            # a fresh 1-D copy (offset 0, stride 1), which a view of another dtype needs
            key: packed[..., start : start + size].flatten().clone().view(dtype).reshape(lead + shape)
            for key, shape, dtype, start, size in zip(self.keys, self.shapes, self.dtypes, self.offsets, self.sizes)
        }

    def floats(self, values: dict, keys=None) -> torch.Tensor:
        """:meth:`unpack`'s ``{key: [..., *shape]}`` -> every key's values (or those of ``keys``, a
        list of the packet's keys) as ``float32``, flattened and side by side in key order ``[..., numel]``."""
        k0 = values[self.keys[0]]
        lead = tuple(k0.shape[: k0.dim() - len(self.shapes[0])])
        keys = self.keys if keys is None else [k for k in self.keys if k in keys]
        return torch.cat([values[k].reshape(lead + (-1,)).to(torch.float32) for k in keys], -1)
