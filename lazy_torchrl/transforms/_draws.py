"""``DelayDraws``: the delays of the packets a transform sends, drawn from a delay model.

Shared by :class:`~lazy_torchrl.RandomDelay` (a packet per generated state) and
:class:`~lazy_torchrl.RandomActionDelay` (a packet per sent action). Per batch row it keeps the
delays of the last ``width`` packets by age (slot ``k``: the packet sent ``k`` steps ago, ``-1``
where none was sent), the packet count of the episode, the delay model's per-row state and, with
``generator="fork"``, a private generator's state. I.i.d. delays are drawn ahead in blocks of
:attr:`DelayDraws.block_steps` steps (one torch call per block instead of one per step).

Randomness (the ``generator`` argument): by default (``None``) delays come from torch's global
RNG, as TorchRL's own random transforms do; a :class:`torch.Generator` is used as given. With
``"fork"`` the transform keeps a private generator, seeded at every full reset with one integer
drawn from the global RNG, which it draws every delay from until the next full reset (partial
resets continue it): the global stream sees one draw per full reset whatever the delay model, and
``torch.manual_seed(s)`` before a full reset reproduces the delays. The private generator's state
is the ``gen_state`` buffer, so ``clone()``, ``state_dict()`` and pickling carry it exactly.
"""

from __future__ import annotations

import numpy as np
import torch

from ..delays import DelayDistribution
from ._state import StatefulTransform, reset_rows, to_numpy

__all__ = ["DelayDraws", "check_delay"]


def check_delay(delay) -> DelayDistribution:
    """``delay`` if it is a delay model, else a ``TypeError`` naming it."""
    if not isinstance(delay, DelayDistribution):
        raise TypeError(f"delay must be a DelayDistribution (e.g. UniformDelay(5)), got delay={delay!r}.")
    return delay


class DelayDraws(StatefulTransform):
    """Base of the transforms whose packets get a delay from a :class:`~lazy_torchrl.delays.DelayDistribution`.

    A subclass lists :attr:`draw_names` in its ``_state_names``, adds :meth:`_draw_buffers` to the
    buffers it allocates, calls :meth:`_reset_rows` at every reset and :meth:`_draw` for every
    packet it sends (after shifting ``delays`` one age older).

    Args:
        delay (DelayDistribution): the delay model, e.g. :class:`~lazy_torchrl.UniformDelay`.
        width (int): the ages kept per row (at least ``delay.o_max + 1``).

    Keyword Args:
        generator (torch.Generator, "fork" or None, optional): source of the delays (see the
            module docstring). Defaults to ``None``: torch's global RNG.
        in_keys, out_keys: as for :class:`~torchrl.envs.transforms.Transform`.

    Examples:
        >>> import numpy as np, torch
        >>> from lazy_torchrl import ConstantDelay
        >>> from lazy_torchrl.transforms._draws import DelayDraws
        >>> class Sender(DelayDraws):
        ...     _state_names = DelayDraws.draw_names
        >>> s = Sender(ConstantDelay(2), 3)
        >>> s._layout = {"n": 2}          # a transform placed in an env records its layout
        >>> rows = s._reset_rows(None)    # the first reset allocates the state
        >>> s._draw(rows)
        >>> s.delays.tolist()             # the newest packet of each row (slot 0) gets delay 2
        [[2, -1, -1], [2, -1, -1]]
    """

    #: the buffers of the drawing state (a subclass adds them to its ``_state_names``)
    draw_names = ("delays", "count", "model_state", "block", "block_pos", "gen_state")
    #: steps of i.i.d. delays drawn at once (one torch call per block instead of one per step)
    block_steps = 256

    def __init__(
        self, delay: DelayDistribution, width: int, *, generator: torch.Generator | str | None = None, **kwargs
    ):
        check_delay(delay)
        if isinstance(generator, str):
            if generator != "fork":
                raise ValueError(f'generator must be a torch.Generator, "fork" or None, got generator={generator!r}.')
        elif generator is not None and not isinstance(generator, torch.Generator):
            raise TypeError(f'generator must be a torch.Generator, "fork" or None, got generator={generator!r}.')
        elif generator is not None and generator.device.type != "cpu":
            raise ValueError(
                f"generator must be a CPU generator (delays are drawn on the CPU), got generator on {generator.device}."
            )
        self.delay = delay
        self.generator = generator
        self.width = int(width)
        super().__init__(**kwargs)
        self._ages = np.arange(self.width)

    @property
    def forks(self) -> bool:
        """Whether delays come from a private generator seeded at every full reset (``generator="fork"``)."""
        return isinstance(self.generator, str)

    def _fork(self) -> None:
        """Seed the private generator with one draw from torch's global RNG (``generator="fork"``)."""
        seed = int(torch.randint(0, 2**62, ()))
        self._set_state(gen_state=torch.Generator().manual_seed(seed).get_state())

    def _with_generator(self, fn):
        """``fn(generator)`` with the generator delays come from; a private one's state is kept in
        the ``gen_state`` buffer (the canonical copy: loaded before the draw, stored after)."""
        if not self.forks:
            return fn(self.generator)
        if self.gen_state is None or self.gen_state.numel() == 0:
            raise RuntimeError(
                f'{type(self).__name__}(generator="fork") has no private generator state (gen_state is empty: the '
                f'state was loaded from a {type(self).__name__} without generator="fork"); reset the env to seed it.'
            )
        gen = torch.Generator()
        gen.set_state(self.gen_state)
        out = fn(gen)
        self._set_state(gen_state=gen.get_state())
        return out

    def _draw_buffers(self, n: int) -> dict:
        """The drawing state of ``n`` rows (the model's per-row state drawn from the generator)."""
        state = dict(
            delays=torch.full((n, self.width), -1, dtype=torch.int64),
            count=torch.zeros(n, dtype=torch.int64),
            model_state=self._with_generator(lambda g: self.delay.init_state(torch.Size([n]), g)).reshape(n).cpu(),
            block=torch.zeros((0, n), dtype=torch.int64),  # i.i.d. delays drawn ahead, one row per step
            block_pos=torch.zeros(1, dtype=torch.int64),
        )
        if not self.forks:  # no private generator: an empty state
            state["gen_state"] = torch.zeros(0, dtype=torch.uint8)
        return state

    def _allocate(self, n: int) -> dict:
        """Every state buffer of ``n`` rows, zeroed (a subclass adds its own to :meth:`_draw_buffers`)."""
        return self._draw_buffers(n)

    def _reset_rows(self, tensordict) -> np.ndarray:
        """The rows a reset touches (bool ``[N]``), their delays cleared and packet count zeroed.

        The first reset (or one with a new batch size) allocates the state. A full reset first
        seeds the private generator (``"fork"``; before the model's per-row state is drawn from
        it) and discards the block of delays drawn ahead, so that ``torch.manual_seed`` before it
        reproduces the delays.
        """
        n = self.layout["n"]
        fresh = not self.initialized or self.count.shape[0] != n
        rows = np.ones(n, dtype=bool) if fresh else reset_rows(tensordict, n)
        full = bool(rows.all())
        if full and self.forks:
            self._fork()
        if fresh:
            self._set_state(**self._allocate(n))
        if full:
            self._np("block_pos")[0] = self._np("block").shape[0]
        self._np("delays")[rows] = -1
        self._np("count")[rows] = 0
        return rows

    def _draw(self, rows) -> None:
        """Draw the delay of the newest packet (slot 0) of the given rows (the ``count``-th of their episode)."""
        if self.delay.iid:
            pos = self._np("block_pos")
            block = self._np("block")
            if pos[0] >= block.shape[0]:
                n = self.layout["n"]
                fresh = self._with_generator(lambda g: self.delay.sample((self.block_steps, n), generator=g))
                self._set_state(block=fresh.to(torch.int64).cpu().contiguous())
                block, pos = self._np("block"), self._np("block_pos")
                pos[0] = 0
            self._np("delays")[rows, 0] = block[pos[0]][rows]
            pos[0] += 1
            return
        old = self.model_state
        d, state = self._with_generator(lambda g: self.delay.draw(self.count, old, g))
        self._np("delays")[rows, 0] = to_numpy(d, -1)[rows]
        if state is not old:
            self._np("model_state")[rows] = to_numpy(state, -1)[rows]
