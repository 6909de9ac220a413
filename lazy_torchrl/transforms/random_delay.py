"""``RandomDelay``: turn an env's states into delayed packets that arrive in an inbox.

At every step ``t`` the transform writes the packets that arrive exactly at ``t``:

* ``("delay", "inbox")`` ``[*B, o_max + 1, *obs]``: slot ``k`` holds ``s_{t-k}`` if it arrives
  now (its delay is ``k``), zeros otherwise;
* ``("delay", "inbox_mask")`` ``[*B, o_max + 1]`` bool: which slots hold a packet;
* ``("delay", "inbox_reward")`` ``[*B, o_max + 1, 1]``: the reward ``r_{t-k-1}`` that produced
  ``s_{t-k}`` (0 for ``s_0``);
* ``("delay", "inbox_terminated")`` ``[*B, o_max + 1, 1]`` bool: that state's terminated flag.

``"observation"`` itself is left untouched: it stays the true, undelayed (privileged) state.

Several keys (``in_keys=["pos", "vel"]``, any shapes and dtypes) travel as one packet: one delay
per step for all of them. Their inbox is then ``("delay", "inbox", <key>)`` ``[*B, o_max + 1,
*shape]`` for each key, and the re-timers write each delayed key under their prefix
(``("lazy", "pos")``, ...). An observation of the env left out of ``in_keys`` gives a warning:
an agent that reads it sees the present.

Randomness (the ``generator`` argument, see :mod:`lazy_torchrl.transforms._draws`): by default
(``None``) delays come from torch's global RNG, as TorchRL's own random transforms do; a
:class:`torch.Generator` is used as given. With ``generator="fork"`` the transform keeps a private
generator, seeded at every full reset with one integer drawn from the global RNG: the global stream
that the policy's actions come from sees exactly one draw per full reset, whatever the delay model
(a ``ConstantDelay`` included). That is what makes a lazy agent's whole training run the same under
any delay bounded by ``o_max`` as under the constant delay ``o_max`` (Prop. 5.1).
"""

from __future__ import annotations

import warnings

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Unbounded

from ..delays import DelayDistribution
from ._draws import DelayDraws, check_delay
from ._packets import Packing
from ._state import cast, check_key, in_order, masked

__all__ = ["INBOX_KEYS", "RandomDelay"]

#: the leaf names RandomDelay writes under its prefix
INBOX_KEYS = ("inbox", "inbox_mask", "inbox_reward", "inbox_terminated")


def _path(key) -> tuple:
    """A nested key as a tuple of strings."""
    return key if isinstance(key, tuple) else (key,)


class RandomDelay(DelayDraws):
    """Delays each generated state by a random number of steps drawn from ``delay``.

    The state ``s_n`` (with its reward ``r_{n-1}`` and terminated flag, a *packet*) gets a delay
    ``o_n`` from the delay model and arrives at step ``n + o_n``. The transform keeps the last
    ``o_max + 1`` packets of every batch row and writes, at each step, those that arrive then.
    A reset drops the packets still in flight for the rows it resets. The state is a ring of the
    last ``o_max + 1`` packets per row on the env's device, written one slot per step; work is
    torch ops vectorised over the batch, with no value read back to the host; memory is
    ``O(batch * (o_max + 1) * |S|)``. With ``inbox=False`` the re-timers keep the packets: the
    rings have no slot, and the state is the delays of the packets in flight.

    A re-timer placed after this transform consumes the inbox and, by default (``del_keys=True``),
    removes it from the output, as TorchRL's ``CatTensors`` does with its inputs. With
    ``inbox=False`` the inbox is not written at all: the re-timers after this transform in the
    same ``Compose`` read its packets directly, without the per-step tensordict work (the
    factories of :mod:`lazy_torchrl.envs` build it so). The output and its specs are the same.

    Args:
        delay (DelayDistribution): the delay model, e.g. :class:`~lazy_torchrl.UniformDelay`.
        in_keys (list of nested keys, optional): the state to delay: one key, or several that
            travel together as one packet. Defaults to ``["observation"]``.

    Keyword Args:
        out_prefix (str, optional): the sub-tensordict the inbox keys go to; the transform owns
            it and rewrites it whole at every step. Defaults to ``"delay"``.
        reward_key (nested key, optional): the reward travelling with each state. Defaults to ``"reward"``.
        terminated_key (nested key, optional): the flag travelling with each state. Defaults to
            ``"terminated"``.
        generator (torch.Generator, "fork" or None, optional): source of the delays.

            * ``None`` (default): torch's global RNG, which ``ParallelEnv.set_seed`` seeds per
              worker. The number of global draws then depends on the delay model (none for a
              ``ConstantDelay``).
            * a :class:`torch.Generator`: used as given (shared with whoever else holds it), on
              its device (a CPU generator gives the same delays whatever the env's device).
            * ``"fork"``: a private generator, seeded at every full reset with one integer drawn
              from the global RNG; partial resets continue it. The global stream sees exactly one
              draw per full reset for every delay model, so actions drawn from it do not depend on
              the delays; ``torch.manual_seed(s)`` before a full reset reproduces them, and
              ``ParallelEnv.set_seed`` gives each worker its own. Its state is the ``gen_state``
              buffer: ``clone()``, ``state_dict()`` / ``load_state_dict()`` and pickling carry it.
        inbox (bool, optional): write the inbox keys into the tensordict. Defaults to True. False:
            only the re-timers in the same ``Compose`` (after this transform, ``in_prefix`` equal
            to ``out_prefix``) receive the packets, without the per-step tensordict work; a
            re-timer elsewhere (e.g. outside the ``ParallelEnv`` workers this transform runs in)
            then finds no inbox and raises. True is for inspecting the inbox.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from lazy_torchrl import RandomDelay, TraceDelay
        >>> from lazy_torchrl.envs import StepCountingEnv   # observation = step index
        >>> env = TransformedEnv(StepCountingEnv(), RandomDelay(TraceDelay([2, 1, 2, 3, 1, 0, 3])))
        >>> td = env.rollout(4)
        >>> td["delay", "inbox"].shape   # [time, o_max + 1 slots, obs]
        torch.Size([4, 4, 1])
        >>> td["delay", "inbox_mask"][2].tolist()   # at t=2: s_1 (delay 1) in slot 1, s_0 (delay 2) in slot 2
        [False, True, True, False]
        >>> td["delay", "inbox"][2].squeeze(-1).tolist()
        [0.0, 1.0, 0.0, 0.0]

        With ``generator="fork"`` the global RNG gives one seed per full reset, whatever the delay
        model, and ``torch.manual_seed`` before the reset reproduces the delays:

        >>> import torch
        >>> from lazy_torchrl import ConstantDelay, UniformDelay
        >>> def run(delay, seed=0):
        ...     env = TransformedEnv(StepCountingEnv(), RandomDelay(delay, generator="fork"))
        ...     torch.manual_seed(seed)
        ...     td = env.rollout(50)
        ...     return td["next", "delay", "inbox_mask"], torch.rand(1)  # the delays, the next global draw
        >>> (m1, r1), (m2, r2), (m3, r3) = run(UniformDelay(3)), run(UniformDelay(3)), run(ConstantDelay(3))
        >>> torch.equal(m1, m2), torch.equal(m1, m3)   # reproducible; random, not constant
        (True, False)
        >>> torch.equal(r1, r3)   # the global stream is the same under both models
        True

        Two keys, an image and a vector, as one packet; the re-timer writes both, delayed alike:

        >>> from torchrl.envs import Compose
        >>> from lazy_torchrl import LazyRetiming
        >>> env = TransformedEnv(StepCountingEnv(pixels=(2, 2)), Compose(
        ...     RandomDelay(TraceDelay([2, 1, 2, 3, 1, 0, 3]), in_keys=["observation", "pixels"]), LazyRetiming()))
        >>> td = env.rollout(6)
        >>> td["lazy", "observation"].squeeze(-1).tolist(), td["lazy", "pixels"][:, 0, 0].tolist()
        ([0.0, 0.0, 0.0, 0.0, 1.0, 2.0], [0, 0, 0, 0, 1, 2])
    """

    _state_names = ("obs_hist", "rew_hist", "term_hist") + DelayDraws.draw_names
    _ring_names = ("obs_hist", "rew_hist", "term_hist")  # [W, N, ...]: slot (head - a) % W holds age a
    _extra_names = DelayDraws.draw_extra
    _host_names = DelayDraws.draw_host
    # packets(): this step's packets, rewritten every step; whether their readers take the rewards (inbox=False)
    _caches = DelayDraws._caches + ("_packets", "_rewards")

    def __init__(
        self,
        delay: DelayDistribution,
        in_keys=None,
        *,
        out_prefix: str = "delay",
        reward_key="reward",
        terminated_key="terminated",
        generator: torch.Generator | str | None = None,
        inbox: bool = True,
    ):
        check_delay(delay)  # before its o_max is read
        if not isinstance(inbox, bool):
            raise TypeError(f"inbox must be a bool, got inbox={inbox!r}.")
        self.inbox = inbox
        if in_keys is None:
            in_keys = ["observation"]
        if isinstance(in_keys, (str, tuple)):
            in_keys = [in_keys]
        in_keys = [check_key(f"in_keys[{i}]", k) for i, k in enumerate(in_keys)]
        if not in_keys or len(set(in_keys)) != len(in_keys):
            raise ValueError(f"in_keys must name one or more distinct state keys, got in_keys={in_keys}.")
        if not isinstance(out_prefix, str) or not out_prefix:
            raise ValueError(f"out_prefix must be a non-empty string, got out_prefix={out_prefix!r}.")
        self.o_max = delay.o_max
        self.out_prefix = out_prefix
        self.reward_key = check_key("reward_key", reward_key)
        self.terminated_key = check_key("terminated_key", terminated_key)
        super().__init__(
            delay, delay.o_max + 1, generator=generator, in_keys=in_keys, out_keys=[(out_prefix, k) for k in INBOX_KEYS]
        )

    # -- specs --------------------------------------------------------------------------------
    def transform_output_spec(self, output_spec):
        output_spec = output_spec.clone()
        obs_specs = output_spec["full_observation_spec"]
        present = list(obs_specs.keys(True, True))
        for key in self.in_keys:
            if key not in present:
                raise ValueError(f"in_keys: {key!r} is not an observation of the env (observations: {present}).")
        self._warn_undelayed()
        reward_specs = output_spec["full_reward_spec"]
        if self.reward_key not in reward_specs.keys(True, True):
            raise ValueError(f"reward_key: {self.reward_key!r} is not a reward key of the env.")
        if self.terminated_key not in output_spec["full_done_spec"].keys(True, True):
            raise ValueError(f"terminated_key: {self.terminated_key!r} is not a done key of the env.")
        batch = obs_specs.shape
        nb = len(batch)
        obs_spec, rew_spec = obs_specs[self.in_keys[0]], reward_specs[self.reward_key]
        obs_shape, rew_shape = obs_spec.shape[nb:], rew_spec.shape[nb:]
        obs_dtype, packing = obs_spec.dtype, None
        if len(self.in_keys) > 1:  # one packet of bytes (_packets.py)
            # sorted by key, as the re-timers, which see only the inbox's keys, sort them
            packing = Packing(
                sorted(
                    ((k, obs_specs[k].shape[nb:], obs_specs[k].dtype) for k in self.in_keys), key=lambda e: _path(e[0])
                )
            )
            obs_shape, obs_dtype = torch.Size([packing.nbytes]), torch.uint8
        self._set_layout(
            dict(
                batch=batch,
                n=batch.numel(),
                obs_shape=obs_shape,
                obs_dtype=obs_dtype,
                packing=packing,
                rew_shape=rew_shape,
                rew_dtype=rew_spec.dtype,
                device=obs_spec.device,
            )
        )
        device, w = obs_spec.device, (self.width,)
        p = self.out_prefix
        if packing is None:
            obs_specs[(p, "inbox")] = Unbounded(shape=batch + w + obs_shape, dtype=obs_spec.dtype, device=device)
        else:
            for k in self.in_keys:
                spec = obs_specs[k]
                obs_specs[(p, "inbox", *_path(k))] = Unbounded(
                    shape=batch + w + spec.shape[nb:], dtype=spec.dtype, device=device
                )
        obs_specs[(p, "inbox_mask")] = Categorical(2, shape=batch + w, dtype=torch.bool, device=device)
        obs_specs[(p, "inbox_reward")] = Unbounded(shape=batch + w + rew_shape, dtype=rew_spec.dtype, device=device)
        obs_specs[(p, "inbox_terminated")] = Categorical(2, shape=batch + w + (1,), dtype=torch.bool, device=device)
        return super().transform_output_spec(output_spec)

    def _env(self):
        """The env this transform is in, or None."""
        try:
            return self.container
        except AttributeError:  # "transform parent uninitialized"
            return None

    def _check_consumed(self) -> None:
        """``inbox=False`` writes no inbox: a re-timer after this transform, in its env, must take the
        packets (and drop the inbox specs), else the env would declare keys it never writes
        (``ParallelEnv`` would hand zeros to a re-timer outside its workers). Checked at every reset,
        in the env being reset (``transform_output_spec`` also runs in the partial copies of the env
        that TorchRL builds for the transforms after this one). Records whether the re-timers reading
        the packets take their rewards and terminated flags (``with_reward``; until known: they do)."""
        env = self._env()
        if env is None:  # not in an env yet: checked again when it is
            return
        after = consumed = rewards = False
        for t in in_order(env.transform):
            if t is self:
                after = True
            elif after and getattr(t, "in_prefix", None) == self.out_prefix:  # a re-timer reading the packets
                consumed = consumed or getattr(t, "del_keys", False)
                rewards = rewards or getattr(t, "with_reward", True)
        self.__dict__["_rewards"] = rewards
        if consumed:
            return
        raise ValueError(
            f"RandomDelay(inbox=False, out_prefix={self.out_prefix!r}) writes no inbox, and no re-timer after it in its "
            f"env reads its packets (in_prefix={self.out_prefix!r}, the last with del_keys=True): put the re-timer in the "
            "same Compose, or give inbox=True to write the inbox keys for a re-timer elsewhere."
        )

    def _warn_undelayed(self) -> None:
        """Warn about the env's own observations (its base env's) that are not delayed."""
        env = self._env()
        if env is None:
            return
        left = [k for k in env.base_env.observation_spec.keys(True, True) if k not in self.in_keys]
        if left:
            warnings.warn(
                f"RandomDelay(in_keys={self.in_keys}): the observations {left} of the env are not delayed; an agent "
                "that reads them sees the present (add them to in_keys to delay them in the same packet).",
                stacklevel=2,
            )

    # -- state --------------------------------------------------------------------------------
    def _allocate(self, n: int) -> dict:
        L, device = self.layout, self.device
        w = self.width if self.inbox else 0  # inbox=False: the re-timers keep the packets, the rings have no slot
        return dict(
            obs_hist=torch.zeros((w, n, L["obs_shape"].numel()), dtype=L["obs_dtype"], device=device),
            rew_hist=torch.zeros((w, n, max(L["rew_shape"].numel(), 1)), dtype=L["rew_dtype"], device=device),
            term_hist=torch.zeros((w, n), dtype=torch.bool, device=device),
            **self._draw_buffers(n),
        )

    def _newest(self, td: TensorDictBase, first: bool) -> tuple:
        """The newest packet (from ``td``), in the rings' dtypes on the state's device: state ``[N, |S|]``,
        reward ``[N, R]``, terminated ``[N]`` (without the inbox, when no re-timer reads them: None)."""
        L, b = self.layout, self._buffers
        n, packing = L["n"], L["packing"]
        device = b["delays"].device
        if packing is None:
            obs = cast(td.get(self.in_keys[0]).reshape(n, -1), L["obs_dtype"], device)
        else:
            obs = packing.pack({k: td.get(k).reshape(n, -1) for k in self.in_keys}).to(device)
        if not (self.inbox or self.__dict__.get("_rewards", True)):
            return obs, None, None
        rew = None if first else td.get(self.reward_key, None)
        r, rew_dtype = b["rew_hist"].shape[-1], L["rew_dtype"]
        rew = (
            torch.zeros((n, r), dtype=rew_dtype, device=device)
            if rew is None
            else cast(rew.reshape(n, r), rew_dtype, device)
        )
        term = td.get(self.terminated_key, None)
        if term is None:
            term = torch.zeros(n, dtype=torch.bool, device=device)
        else:
            term = term.reshape(n) if term.numel() == n else term.reshape(n, -1)[:, 0]
            term = cast(term, torch.bool, device)
        return obs, rew, term

    def _store(self, values: tuple, rows) -> None:
        """Write the newest packet (``_newest``'s values) into the newest slot of the given rows (None: all)."""
        slot = self._slot()
        for name, value in zip(("obs_hist", "rew_hist", "term_hist"), values):
            ring = self._buffers[name]
            if rows is not None:
                value = torch.where(
                    rows.reshape((-1,) + (1,) * (value.dim() - 1)), value, ring.index_select(0, slot)[0]
                )
            ring.index_put_((slot,), value)

    def packets(self) -> dict:
        """The packets of this step, over the flattened batch ``N`` and the inbox slots ``W`` (by age):
        ``mask`` ``[N, W]`` (arriving now), and the newest packet ``obs`` ``[N, |S|]``, ``rew``
        ``[N, R]``, ``term`` ``[N]`` (generated now, arrived or not; ``rew`` and ``term`` None when
        none of the re-timers after it takes rewards, ``with_reward=False``). What a re-timer reads when
        ``inbox=False``: it keeps each generated packet and uses it once ``mask`` says it arrived
        (valid from this transform's reset or step until its next one)."""
        if "_packets" not in self.__dict__:
            self._require_state()
        return self.__dict__["_packets"]

    def _packets_now(self, newest: tuple) -> dict:
        """This step's packets: the arrival ``mask`` ``[N, W]`` by age and, without the inbox, the
        newest packet (``obs``, ``rew``, ``term``: ``newest``, which the re-timers copy); with it, the
        inbox tensors by age."""
        mask = self._buffers["delays"] == self._ages(self.width)  # once per step, for every reader
        if not self.inbox:  # the re-timers read packets() directly
            obs, rew, term = newest
            return dict(mask=mask, obs=obs, rew=rew, term=term)
        slots = self._slots()
        m = mask.unsqueeze(-1)
        return dict(
            mask=mask,
            inbox=masked(self.obs_hist.index_select(0, slots).transpose(0, 1), m),
            inbox_reward=masked(self.rew_hist.index_select(0, slots).transpose(0, 1), m),
            inbox_terminated=self.term_hist.index_select(0, slots).transpose(0, 1) & mask,
        )

    def _write(self, td: TensorDictBase, packets: dict) -> TensorDictBase:
        self.__dict__["_packets"] = packets
        if not self.inbox:
            return td
        L, w, p = self.layout, (self.width,), self.out_prefix
        batch = L["batch"]
        packed = packets["inbox"]
        if L["packing"] is None:
            box = packed.reshape(batch + w + L["obs_shape"])
        else:  # one inbox entry per key, in its shape and dtype
            box = {k: v.reshape(batch + w + v.shape[2:]) for k, v in L["packing"].unpack(packed).items()}
        inbox = {
            "inbox": box,
            "inbox_mask": packets["mask"].reshape(batch + w),
            "inbox_reward": packets["inbox_reward"].reshape(batch + w + L["rew_shape"]),
            "inbox_terminated": packets["inbox_terminated"].reshape(batch + w + (1,)),
        }
        # one sub-tensordict set costs less than four nested-key sets
        td.set(p, TensorDict(inbox, batch_size=batch, device=td.device))
        return td

    def _step_kernel(self, obs: torch.Tensor, rew: torch.Tensor, term: torch.Tensor, delay: torch.Tensor) -> dict:
        """One step of the state, in torch ops only, with no value read back to the host (what
        ``torch.compile(fullgraph=True)`` compiles into one graph): every packet one age older, the
        newest (``obs`` ``[N, |S|]``, ``rew`` ``[N, R]``, ``term`` ``[N]``, in the rings' dtypes; ``rew``
        and ``term`` None when no re-timer reads them) sent with its ``delay`` ``[N]``; returns this
        step's packets (see :meth:`_packets_now`). The rings are written one slot per step, in place."""
        self._advance_head(delay, rings=self.inbox)  # (inbox=False: the rings have no slot, head stays)
        self._buffers["count"].add_(1)
        newest = (obs, rew, term)
        if self.inbox:  # (without it the re-timers keep the packets)
            self._store(newest, None)
        return self._packets_now(newest)

    # -- hooks --------------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        if not self.inbox:
            self._check_consumed()
        # a full reset draws new delays: torch.manual_seed before it reproduces them
        rows = self._reset_rows(tensordict)
        newest = self._newest(tensordict_reset, first=True)
        if self.inbox:
            self._zero_rows(rows, ("obs_hist", "rew_hist", "term_hist"))
            self._store(newest, rows)
        self._draw(rows)
        return self._write(tensordict_reset, self._packets_now(newest))

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        self._require_state()
        obs, rew, term = self._newest(next_tensordict, first=False)
        delay = self._next_delays(1)  # the packet's index in its episode: one more than sent so far
        return self._write(next_tensordict, self._step_kernel(obs, rew, term, delay))

    def __repr__(self) -> str:
        gen = f", generator={self.generator!r}" if self.forks else ""
        inbox = "" if self.inbox else ", inbox=False"
        return f"RandomDelay(delay={self.delay!r}, in_keys={self.in_keys}, out_prefix={self.out_prefix!r}{gen}{inbox})"
