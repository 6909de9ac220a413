"""``DelayDraws``: the delays of the packets a transform sends, drawn from a delay model.

Shared by :class:`~lazy_torchrl.RandomDelay` (a packet per generated state) and
:class:`~lazy_torchrl.RandomActionDelay` (a packet per sent action). Per batch row it keeps, on the
env's device, the delays of the last ``width`` packets by age (``delays[:, a]``: the packet sent
``a`` steps ago, ``-1`` where none was sent; shifted one age per step, as the arrival mask
``delays == arange(width)`` reads every age anyway), the ``head`` of the subclass's rings (the
slot of the packet sent ``a`` steps ago is ``(head - a) % width``), the packet count of the episode,
the delay model's per-row state and, with ``generator="fork"``, a private generator's state.
I.i.d. delays are drawn ahead in blocks of :attr:`DelayDraws.block_steps` steps (one torch call
per block instead of one per step).

Randomness (the ``generator`` argument): by default (``None``) delays come from torch's global
RNG of the env's device (on the CPU: the one ``torch.manual_seed`` seeds, as TorchRL's own random
transforms do); a :class:`torch.Generator` is used as given, on its own device (a CPU generator
gives the same delays whatever the env's device: its values are copied to the device once per
block). With ``"fork"`` the transform keeps a private generator on the env's device, seeded at
every full reset with one integer drawn from the global CPU RNG, which it draws every delay from
until the next full reset (partial resets continue it): the global stream sees one draw per full
reset whatever the delay model, and ``torch.manual_seed(s)`` before a full reset reproduces the
delays (on one device). The private generator's state is the ``gen_state`` buffer, so
``clone()``, ``state_dict()`` and pickling carry it exactly.
"""

from __future__ import annotations

import torch

from ..delays import DelayDistribution
from ._state import StatefulTransform, full_reset, reset_rows

__all__ = ["DelayDraws", "check_delay"]


def check_delay(delay) -> DelayDistribution:
    """``delay`` if it is a delay model, else a ``TypeError`` naming it."""
    if not isinstance(delay, DelayDistribution):
        raise TypeError(f"delay must be a DelayDistribution (e.g. UniformDelay(5)), got delay={delay!r}.")
    return delay


class DelayDraws(StatefulTransform):
    """Base of the transforms whose packets get a delay from a :class:`~lazy_torchrl.delays.DelayDistribution`.

    A subclass lists :attr:`draw_names` in its ``_state_names`` (and :attr:`draw_extra` in its
    ``_extra_names``), adds :meth:`_draw_buffers` to the buffers it allocates, calls
    :meth:`_reset_rows` at every reset, and at every step advances ``head`` (:meth:`_advance_head`)
    then calls :meth:`_draw` for the new packet.

    Args:
        delay (DelayDistribution): the delay model, e.g. :class:`~lazy_torchrl.UniformDelay`.
        width (int): the ages kept per row (at least ``delay.o_max + 1``).

    Keyword Args:
        generator (torch.Generator, "fork" or None, optional): source of the delays (see the
            module docstring). Defaults to ``None``: torch's global RNG.
        in_keys, out_keys: as for :class:`~torchrl.envs.transforms.Transform`.

    Examples:
        >>> import torch
        >>> from lazy_torchrl import ConstantDelay
        >>> from lazy_torchrl.transforms._draws import DelayDraws
        >>> class Sender(DelayDraws):
        ...     _state_names = DelayDraws.draw_names
        ...     _extra_names = DelayDraws.draw_extra
        ...     _host_names = DelayDraws.draw_host
        >>> s = Sender(ConstantDelay(2), 3)
        >>> s._layout = {"n": 2, "device": None}   # a transform placed in an env records its layout
        >>> rows = s._reset_rows(None)    # the first reset allocates the state
        >>> s._draw(rows)
        >>> s.delays.tolist()             # the newest packet of each row (age 0) gets delay 2
        [[2, -1, -1], [2, -1, -1]]
    """

    #: the per-row buffers of the drawing state (a subclass adds them to its ``_state_names``)
    draw_names = ("delays", "count", "model_state")
    #: its other buffers: the ring's head, the block of i.i.d. delays drawn ahead and its position, the private generator
    draw_extra = ("head", "block", "block_pos", "gen_state")
    #: the host counters among them
    draw_host = ("block_pos", "gen_state")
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
        self.delay = delay
        self.generator = generator
        self.width = int(width)
        super().__init__(**kwargs)

    @property
    def forks(self) -> bool:
        """Whether delays come from a private generator seeded at every full reset (``generator="fork"``)."""
        return isinstance(self.generator, str)

    def _fork(self) -> None:
        """Seed the private generator with one draw from torch's global RNG (``generator="fork"``)."""
        seed = int(torch.randint(0, 2**62, ()))
        self._set_state(gen_state=torch.Generator(device=self.device).manual_seed(seed).get_state())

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
        gen = torch.Generator(device=self.device)
        gen.set_state(self.gen_state)
        out = fn(gen)
        self._set_state(gen_state=gen.get_state())
        return out

    def _draw_buffers(self, n: int) -> dict:
        """The drawing state of ``n`` rows (the model's per-row state drawn from the generator)."""
        device = self.device
        model_state = self._with_generator(lambda g: self.delay.init_state(torch.Size([n]), g, device))
        state = dict(
            delays=torch.full((n, self.width), -1, dtype=torch.int64, device=device),
            count=torch.zeros(n, dtype=torch.int64, device=device),
            model_state=model_state.reshape(n).to(device),
            head=torch.zeros((), dtype=torch.int64, device=device),
            block=torch.zeros((0, n), dtype=torch.int64, device=device),  # i.i.d. delays drawn ahead, one row per step
            block_pos=torch.zeros(1, dtype=torch.int64),
        )
        if not self.forks:  # no private generator: an empty state
            state["gen_state"] = torch.zeros(0, dtype=torch.uint8)
        return state

    def _allocate(self, n: int) -> dict:
        """Every state buffer of ``n`` rows, zeroed (a subclass adds its own to :meth:`_draw_buffers`)."""
        return self._draw_buffers(n)

    # -- the ring -------------------------------------------------------------------------------
    def _ring_length(self) -> int:
        return self.width

    def _advance_head(self, newest: torch.Tensor | None = None, rings: bool = True) -> None:
        """One step: every packet one age older; the rings' newest slot moves on (it held the oldest packet).
        ``newest`` (int64 ``[N]``): the delays of the packets sent now, written at age 0 in the same copy
        (else age 0 is written by the next :meth:`_draw`). ``rings=False``: the subclass keeps no ring
        this step (``head`` stays)."""
        b = self._buffers
        if rings:
            b["head"].add_(1)
            self._moved()
        delays = b["delays"]
        if newest is None:
            delays.copy_(delays.roll(1, 1))
        else:
            delays.copy_(torch.cat([newest.unsqueeze(1), delays[:, :-1]], 1))

    def _reset_rows(self, tensordict) -> torch.Tensor:
        """The rows a reset touches (bool ``[N]``), their delays cleared and packet count zeroed.

        The first reset (or one with a new batch size) allocates the state. A full reset first
        seeds the private generator (``"fork"``; before the model's per-row state is drawn from
        it) and discards the block of delays drawn ahead, so that ``torch.manual_seed`` before it
        reproduces the delays.
        """
        n = self.layout["n"]
        fresh = not self.initialized or self.count.shape[0] != n
        rows = torch.ones(n, dtype=torch.bool, device=self.device) if fresh else reset_rows(tensordict, n, self.device)
        full = fresh or full_reset(tensordict, rows)
        if full and self.forks:
            self._fork()
        if fresh:
            self._set_state(**self._allocate(n))
        if full:
            self.block_pos.fill_(self.block.shape[0])
        self._init_faults(n)
        self.delays.masked_fill_(rows[:, None], -1)
        self.count.masked_fill_(rows, 0)
        return rows

    def _next_delays(self, ahead: int = 0) -> torch.Tensor:
        """The delays ``[N]`` of the packets sent now, from the model: the ``count + ahead``-th of their episode."""
        b = self._buffers
        if self.delay.iid:
            pos = int(b["block_pos"])  # a host counter
            if pos >= b["block"].shape[0]:
                n, device = self.layout["n"], self.device
                fresh = self._with_generator(lambda g: self.delay.sample((self.block_steps, n), generator=g))
                self._set_state(block=fresh.to(device=device, dtype=torch.int64, non_blocking=True).contiguous())
                pos = 0
            b["block_pos"].fill_(pos + 1)
            return b["block"][pos]
        step = b["count"] + ahead if ahead else b["count"]
        old = b["model_state"]
        d, state = self._with_generator(lambda g: self.delay.draw(step, old, g))
        if state is not old:
            self._set_state(model_state=state.reshape(old.shape).to(old.dtype))
        return d.reshape(-1)

    def _draw(self, rows: torch.Tensor | None) -> None:
        """Draw the delay of the newest packet (age 0) of the given rows (bool ``[N]``; None: every row)."""
        if rows is None or self.delay.iid:
            d = self._next_delays()
        else:  # a stateful model: only the given rows' state moves on
            old = self.model_state
            d = self._next_delays()
            self._set_state(model_state=torch.where(rows, self.model_state, old))
        if rows is not None:
            d = torch.where(rows, d, self.delays[:, 0])
        self.delays[:, 0] = d
