"""``LazyRetiming``: the paper's lazy agent (section 5.1), with an unknown bound and lost packets.

At every step ``t >= o_max`` the agent uses ``s_{t-o_max}``, whatever that state's real delay
was, so a random-delay MDP becomes a constant-delay one (Proposition 5.1). Outputs:

* ``("lazy", "observation")``: ``s_{t-o_max}``;
* ``("lazy", "augmented")``: ``x_t = [s_{t-o_max}, a_{t-o_max}, ..., a_{t-1}]`` (float32,
  ``|S| + o_max * |A|``, actions oldest first);
* ``("lazy", "valid")``: ``t >= o_max``. Before that the outputs are zeros (warm-up);
* ``("lazy", "missing")`` (with ``on_missing="hold"`` or ``"predict"``): the state due now did
  not arrive in time and was substituted.

Beyond the paper (its stated limitation is that the agent needs ``o_max``):

* ``o_max="auto"`` estimates the bound from the delays seen during a warm-up
  (:func:`~lazy_torchrl.transforms.bound.estimate_bound`), then freezes it;
* ``on_missing`` says what a state that has not arrived by its use (lost, or later than the
  bound) becomes: an error (the default with a fixed bound), the last used state (the default
  with ``o_max="auto"``), or a forward model's prediction; :attr:`LazyRetiming.held_steps`
  counts the substituted states.
"""

from __future__ import annotations

import numbers

import torch
from torchrl.data import Categorical

from ._retiming import Retiming, _both
from .bound import check_bound_args, estimate_bound

__all__ = ["ON_MISSING", "LazyRetiming"]

#: the policies for a state that is due and has not arrived
ON_MISSING = ("error", "hold", "predict")


class LazyRetiming(Retiming):
    """Uses every state exactly ``o_max`` steps after it was generated.

    Its rule: from ``t = o_max`` on, the used state is the one of age ``o_max`` (which has always
    arrived by then when the delays are bounded by ``o_max``). It reads only the inbox of
    :class:`~lazy_torchrl.RandomDelay`, never the undelayed state, and writes no ``age`` (always
    ``o_max``) or ``fresh``.

    **Unknown bound** (``o_max="auto"``): the transform counts the delays of the packets that
    arrive at its resets and first ``warmup`` steps, and the packets at risk of arriving at each
    age (all batch rows pooled), then freezes the bound ``ô = min(q + margin, o_cap)``, ``q`` the
    ``quantile`` of the Kaplan–Meier estimate of the delays (``transforms/bound.py``: a packet a
    reset drops in flight counts as censored, so short episodes do not bias the bound low). The augmented
    vector keeps the fixed size of ``o_cap`` action slots (specs are static); each episode uses the
    bound in force when it starts: ``o_cap`` until the estimate is frozen, ``ô`` after, with the
    first ``o_cap − ô`` action slots zero. Every episode is thus a constant-delay MDP. The count
    and the estimate are buffers (``clone()``, ``state_dict`` and pickling carry them); inside
    ``ParallelEnv`` workers each worker estimates its own bound from its own delays (outside, on
    the batched env, one estimate serves every row). The CDF is that of the delays of the
    packets that arrive within ``o_cap``, so lost packets do not raise the estimate.

    **Missing states**: at step ``t >= o`` (``o`` the row's bound) the agent needs ``s_{t-o}``.
    When it has not arrived (lost, or later than ``o``; a later arrival is never used):

    * ``"error"`` (the default with a fixed bound): a ``RuntimeError`` naming the rows (at the
      step on the CPU; on an accelerator at the next :meth:`check`, see ``strict``);
    * ``"hold"`` (the default with ``o_max="auto"``): the state used at ``t - 1`` is used again,
      flagged in ``("lazy", "missing")``;
    * ``"predict"``: ``forward_model(u_{t-1}, a_{t-o-1})``, the model rolled one step from the
      state used at ``t - 1`` (real or predicted) through the action taken since, so a run of
      missing states is the model's rollout from the last state that arrived.

    The action part of the augmented vector stays ``a_{t-o} ... a_{t-1}``; a substituted state
    carries reward 0 and terminated False (its packet did not arrive). Until the first state of
    an episode is used there is nothing to hold or predict from: ``valid`` stays False (and
    ``missing`` True) until a due state arrives. With either policy ``o_max`` may be below the
    delay model's (packets later than it count as missing).

    **The trade-off under an estimated bound**: a heavy-tailed delay eventually exceeds any
    bound estimated from a warm-up, so ``o_max="auto"`` holds late states by default: the run
    survives the tail, at the price of training on a few stale states (flagged per step in
    ``("lazy", "missing")``, counted in :attr:`held_steps`, which a trainer reports). Pass
    ``on_missing="error"`` to stop at the first late packet instead.

    Args:
        o_max (int or "auto", optional): the agent's delay. Defaults to the delay model's
            ``o_max`` (the inbox width minus one); larger is allowed; smaller is a ``ValueError``
            unless ``on_missing`` is ``"hold"`` or ``"predict"``. ``"auto"``: estimated (needs ``o_cap``).

    Keyword Args:
        o_cap (int, optional): with ``o_max="auto"``, the largest bound the estimate may take; it
            fixes the augmented vector's size and is the bound before the estimate is frozen.
        warmup (int, optional): steps whose arrivals the estimate counts. Defaults to 1000.
        quantile (float, optional): in ``(0, 1]``. Defaults to 0.99.
        margin (int, optional): steps added to the quantile. Defaults to 1.
        estimate (int, optional): with ``o_max="auto"``, a bound estimated beforehand (``0 ...
            o_cap``: by a calibration rollout, or by another env of the same delays), frozen from
            the start: no warm-up. The recipes estimate once and give every env this, so that the
            collection workers and the evaluation env use the same bound
            (:func:`~lazy_torchrl.envs.calibrate_bound`).
        on_missing (str, optional): ``"error"``, ``"hold"`` or ``"predict"``. Defaults to ``"hold"``
            with ``o_max="auto"``, ``"error"`` otherwise.
        forward_model (callable, optional): with ``"predict"``, ``f(state [B, |S|], action [B, |A|])
            -> [B, |S|]``, e.g. a :class:`~lazy_torchrl.modules.ForwardModel`, called under
            ``torch.no_grad()`` on float32 tensors of every batch row, on the env's device, at
            every step (its result is used in the rows whose due state is missing). A module is registered as a submodule (its
            weights are in ``state_dict``; ``clone()`` shares it). Inside ``ParallelEnv`` workers it
            is a pickled copy: train it in the main process only with the transforms outside the
            workers.
        in_prefix (str, optional): where the inbox keys are. Defaults to ``"delay"``.
        out_prefix (str, optional): where the outputs go. Defaults to ``"lazy"``.
        action_key (nested key, optional): the action to record. Defaults to ``"action"``.
        with_reward (bool, optional): also write ``("lazy", "reward")`` (``r_{t-o_max-1}``, the
            reward that produced the used state) and ``("lazy", "terminated")``. Defaults to False.
        del_keys (bool, optional): remove the consumed inbox keys. Defaults to True.
        pending_key (nested key, optional): actions sent and not applied yet (``LazyActuation``'s
            ``("actuator", "pending")``), appended to the augmented vector (see :class:`Retiming`).
        augmented (bool, optional): write ``("lazy", "augmented")``. Defaults to True (see :class:`Retiming`).
        action_history (bool, optional): also write ``("lazy", "actions")`` ``[*B, o, |A|]``. Defaults to False.
        strict (bool, optional): raise a lost or missing state at the step that finds it.
            Defaults to ``None``: at once on the CPU, at the next :meth:`check` on an accelerator.

    Examples:
        >>> from torchrl.envs import Compose, TransformedEnv
        >>> from lazy_torchrl import LazyRetiming, RandomDelay, UniformDelay
        >>> from lazy_torchrl.envs import StepCountingEnv   # observation = step index
        >>> env = TransformedEnv(StepCountingEnv(), Compose(RandomDelay(UniformDelay(3)), LazyRetiming()))
        >>> td = env.rollout(7)
        >>> td["lazy", "observation"].squeeze(-1).tolist()   # s_{t-3} from t = 3 on, whatever the delays
        [0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0]
        >>> td["lazy", "valid"].squeeze(-1).tolist()
        [False, False, False, True, True, True, True]
        >>> td["lazy", "augmented"].shape   # 1 state dim + 3 actions of 1 dim
        torch.Size([7, 4])

        For an image agent, both observations in one packet, the actions as their own key and no
        flattened vector:

        >>> env = TransformedEnv(StepCountingEnv(pixels=(3, 8, 8)), Compose(
        ...     RandomDelay(UniformDelay(3), in_keys=["observation", "pixels"]),
        ...     LazyRetiming(augmented=False, action_history=True)))
        >>> td = env.rollout(7)
        >>> td["lazy", "pixels"].shape, td["lazy", "actions"].shape, ("lazy", "augmented") in td.keys(True)
        (torch.Size([7, 3, 8, 8]), torch.Size([7, 3, 1]), False)
        >>> td["lazy", "pixels"][:, 0, 0, 0].tolist()   # the image of s_{t-3}, as the state
        [0, 0, 0, 0, 1, 2, 3]

        Lost packets held (``s_2`` is lost: ``s_1`` is used again at ``t = 4``):

        >>> from lazy_torchrl import TraceDelay
        >>> trace = TraceDelay([1, 0, 0, 2, 1], lost=[False, False, True, False, False])
        >>> env = TransformedEnv(StepCountingEnv(), Compose(RandomDelay(trace), LazyRetiming(on_missing="hold")))
        >>> td = env.rollout(6)
        >>> td["lazy", "observation"].squeeze(-1).tolist(), td["lazy", "missing"].squeeze(-1).tolist()
        ([0.0, 0.0, 0.0, 1.0, 1.0, 3.0], [False, False, False, False, True, False])

        An estimated bound (here from a 2-step warm-up, which sees ``s_0`` arrive with delay 0 and
        ``s_1`` with delay 1: ``ô = 1 + margin 1``); episodes that start after the warm-up use it:

        >>> lazy = LazyRetiming("auto", o_cap=4, warmup=2)   # on_missing="hold" by default
        >>> env = TransformedEnv(StepCountingEnv(max_steps=3), Compose(RandomDelay(TraceDelay([0, 1, 1, 1])), lazy))
        >>> td = env.rollout(8, break_when_any_done=False)
        >>> lazy.estimate, env.observation_spec["lazy", "augmented"].shape   # 1 + o_cap actions
        (2, torch.Size([5]))
        >>> lazy.held_steps   # states substituted so far (none: every state arrived in time)
        0
    """

    kind = "lazy"
    has_age = False

    def __init__(
        self,
        o_max: int | str | None = None,
        *,
        o_cap: int | None = None,
        warmup: int = 1000,
        quantile: float = 0.99,
        margin: int = 1,
        estimate: int | None = None,
        on_missing: str | None = None,
        forward_model=None,
        in_prefix: str = "delay",
        out_prefix: str | None = None,
        action_key="action",
        with_reward: bool = False,
        del_keys: bool = True,
        pending_key=None,
        augmented: bool = True,
        action_history: bool = False,
        strict: bool | None = None,
    ):
        auto = isinstance(o_max, str)
        if auto and o_max != "auto":
            raise ValueError(f'o_max must be an int, "auto" or None, got o_max={o_max!r}.')
        if on_missing is None:  # an estimated bound must survive the delays beyond it
            on_missing = "hold" if auto else "error"
        if on_missing not in ON_MISSING:
            raise ValueError(f"on_missing must be one of {ON_MISSING}, got on_missing={on_missing!r}.")
        if (on_missing == "predict") != (forward_model is not None):
            raise ValueError(
                'on_missing="predict" needs a forward_model and only it takes one, got '
                f"on_missing={on_missing!r}, forward_model={forward_model!r}."
            )
        if forward_model is not None and not callable(forward_model):
            raise TypeError(
                f"forward_model must be callable f(state, action) -> state, got forward_model={forward_model!r}."
            )
        if auto:
            o_cap, warmup, quantile, margin = check_bound_args(o_cap, warmup, quantile, margin)
        elif o_cap is not None or estimate is not None:
            raise ValueError(
                f'o_cap and estimate are for o_max="auto" only, got o_cap={o_cap!r}, estimate={estimate!r} with o_max={o_max!r}.'
            )
        if estimate is not None and (
            isinstance(estimate, bool) or not isinstance(estimate, numbers.Integral) or not 0 <= int(estimate) <= o_cap
        ):
            raise ValueError(f"estimate must be an int in [0, o_cap={o_cap}], got estimate={estimate!r}.")
        if pending_key is not None and (auto or on_missing != "error"):
            raise ValueError(
                "pending_key (action delays) needs a known bound and no on_missing policy: the total delay "
                f"o_max + a_max must be constant, got o_max={o_max!r}, on_missing={on_missing!r}."
            )
        super().__init__(
            None if auto else o_max,
            in_prefix=in_prefix,
            out_prefix=out_prefix,
            action_key=action_key,
            with_reward=with_reward,
            del_keys=del_keys,
            pending_key=pending_key,
            augmented=augmented,
            action_history=action_history,
            strict=strict,
        )
        self.auto = auto
        self.o_cap, self.warmup, self.quantile, self.margin = o_cap, warmup, quantile, margin
        self.on_missing = on_missing
        self.forward_model = forward_model
        #: the default path (a fixed bound, lost packets an error): the paper's agent, a few flag checks added per step
        self._plain = not auto and on_missing == "error"
        if on_missing != "error":
            self.out_keys = self.out_keys + [(self.out_prefix, "missing")]
            self.register_buffer("held", torch.zeros((), dtype=torch.int64))  # held_steps: the substituted states
        if auto:  # fixed shapes, so that a fresh instance loads them; counts of delays 0..o_cap and "> o_cap"
            self.register_buffer("delay_counts", torch.zeros(o_cap + 2, dtype=torch.int64))
            self.register_buffer("risk_counts", torch.zeros(o_cap + 2, dtype=torch.int64))  # Kaplan-Meier's at-risk
            self.register_buffer("warmup_steps", torch.zeros((), dtype=torch.int64))
            self.register_buffer(
                "frozen_bound", torch.full((), -1 if estimate is None else int(estimate), dtype=torch.int64)
            )

    # per-row: the bound of the row's episode, the last used state, whether the due state is
    # missing, and the action that left the window at the last step (predict's input)
    _state_names = Retiming._state_names + ("bound", "last", "missing", "dropped")
    _fault_kinds = Retiming._fault_kinds + ("missing",)
    #: the warm-up's step count and the frozen estimate: host counters (read at every step and reset)
    _host_names = ("warmup_steps", "frozen_bound")

    # -- layout ---------------------------------------------------------------------------------
    def max_age(self, o):
        return o

    def _agent_o(self, width):
        return self.o_cap if self.auto else super()._agent_o(width)

    def _bound_below_delay_ok(self):
        return not self._plain

    @property
    def rebuildable(self) -> bool:
        return self._plain and super().rebuildable

    @property
    def counting(self) -> bool:
        """Whether the warm-up of ``o_max="auto"`` is under way (its arrivals are counted; a host read)."""
        return self.auto and self.estimate is None

    @property
    def estimate(self) -> int | None:
        """The frozen estimate ``ô`` of ``o_max="auto"`` (None before the warm-up ends, or without "auto")."""
        if not self.auto or int(self.frozen_bound) < 0:
            return None
        return int(self.frozen_bound)

    @property
    def held_steps(self) -> int:
        """How many times a missing state was substituted (held or predicted), summed over batch rows
        and steps since the transform was built (``on_missing="hold"`` or ``"predict"``; 0 otherwise).

        The count is the ``held`` buffer (``state_dict``, ``clone()`` and pickling carry it); reading
        it synchronises with the device. Inside ``ParallelEnv`` workers each worker counts its own:
        count the collected steps where ``(out_prefix, "missing")`` and ``(out_prefix, "valid")``
        are both set instead (``missing`` alone also flags the warm-up steps where nothing could
        stand in yet).
        """
        held = self._buffers.get("held")
        return 0 if held is None else int(held)

    @property
    def bounds(self) -> torch.Tensor:
        """The bound each batch row's current episode uses (int64, the env's batch shape); before the
        first reset, the bound the first episodes will use."""
        L = self.layout
        if self._plain or not self.initialized:
            return torch.full(L["batch"], L["o"] if self.estimate is None else self.estimate, dtype=torch.int64)
        return self.bound.clone().reshape(L["batch"])

    def _masks_slots(self):
        return self.auto  # a frozen estimate below o_cap leaves the first o_cap - ô slots zero

    def _extra_specs(self):
        L = self._layout
        dims = (getattr(self.forward_model, "state_dim", None), getattr(self.forward_model, "action_dim", None))
        if self.forward_model is not None and L["packing"] is not None:
            raise ValueError(
                'on_missing="predict" needs one delayed state key (a forward model of a packet of several keys is not built).'
            )
        if self.forward_model is not None and dims != (None, None) and dims != (L["d"], L["act_dim"]):
            raise ValueError(
                f"forward_model maps |S|={dims[0]}, |A|={dims[1]}, but the env has |S|={L['d']}, |A|={L['act_dim']}."
            )
        if self.on_missing == "error":
            return {}
        return {"missing": Categorical(2, shape=L["batch"] + (1,), dtype=torch.bool, device=L["device"])}

    # -- state ----------------------------------------------------------------------------------
    def _allocate(self, n):
        state = super()._allocate(n)
        L, device = self.layout, self.device
        state.update(
            bound=torch.full((n,), L["o"], dtype=torch.int64, device=device),
            last=torch.zeros((n, L["d"]), dtype=L["obs_dtype"], device=device),
            missing=torch.zeros(n, dtype=torch.bool, device=device),
            dropped=torch.zeros((n, L["act_dim"]), dtype=torch.float32, device=device),
        )
        for name in ("delay_counts", "risk_counts", "held"):  # created in __init__, on the CPU
            if self._buffers.get(name) is not None:
                self._buffers[name] = self._buffers[name].to(device)
        return state

    def _restart(self, rows):
        if not self._plain:
            self.bound.masked_fill_(rows, self.layout["o"] if self.estimate is None else self.estimate)

    def _advance(self, action, **inputs):
        if not self._plain:  # a_{t-slots-1} leaves the window now (with no slots: the action itself)
            s = self.layout["slots"]
            oldest = self.actions.index_select(0, ((self.head + 1) % s).reshape(1))[0] if s else action
            self.dropped.copy_(oldest)
        super()._advance(action, **inputs)

    def _absorb(self, rows, inbox):
        counting = self.counting
        if counting:  # the packets of ages 0..K-1 that have not arrived before now are at risk of arriving now
            k = min(self.o_cap + 2, self.layout["width"])
            at_risk = (self.steps.unsqueeze(-1) >= self._ages(k)) & ~self.by_age("arrived", k)
            if rows is not None:
                at_risk &= rows.unsqueeze(-1)
            self.risk_counts[:k] += at_risk.sum(0)
        arriving = super()._absorb(rows, inbox)
        if counting:
            per_age = arriving.sum(0)
            cap = self.o_cap
            self.delay_counts[: min(per_age.shape[0], cap + 1)] += per_age[: cap + 1]
            self.delay_counts[cap + 1] += per_age[cap + 1 :].sum()
        return arriving

    def _check(self):
        if self._plain:
            super()._check()
            return
        missing = (self.steps >= self.bound) & ~self._at("arrived", self.bound)
        if self.on_missing == "error":
            super()._check()
            self._fault("missing", missing)
        self.missing.copy_(missing)

    def _fault_message(self, kind, rows):
        if kind == "missing":
            bound = self.bound[torch.tensor(rows, dtype=torch.int64, device=self.bound.device)].tolist()
            return (
                f"LazyRetiming: the state due now (generated {bound} steps ago) has not arrived "
                f"(lost packet, or later than the bound) in batch rows {rows}; "
                'use on_missing="hold" or "predict" to substitute it.'
            )
        return super()._fault_message(kind, rows)

    def _used_age(self):
        return self.layout["o"] if self._plain else None  # every valid row of the paper's agent uses age o

    def _choose(self, rows, arriving):
        if self._plain:
            o = self.layout["o"]
            ages = self._cached(("full", o), lambda: torch.full((self.layout["n"],), o, device=self.device))
            return _both(rows, self._due(o)), ages  # the used state is always o steps old
        # a missing state needs a previous one to stand in for it (valid is still the last step's)
        usable = ~self.missing | self.valid
        return _both(rows, (self.steps >= self.bound) & usable), self.bound

    def _use(self, rows, arriving):
        if self._plain:  # Retiming._use with the rule's constant age, in fewer ops
            o, b = self.layout["o"], self._buffers
            switch = _both(rows, self._due(o))
            b["age"].masked_fill_(switch, o)
            b["valid"].logical_or_(switch)
            return
        switch, bound = self._choose(rows, arriving)
        self.age.copy_(bound)  # read only where valid: the used state is always `bound` steps old
        self.valid.logical_or_(switch)
        valid = _both(rows, self.valid)
        sub = valid & self.missing
        due = self._at("obs", bound)
        stand_in = self._predict() if self.on_missing == "predict" else self.last
        used = torch.where(sub.unsqueeze(-1), stand_in, due)
        self._put("obs", bound, used)  # the outputs read the used state from its slot
        self.last.copy_(torch.where(valid.unsqueeze(-1), used, self.last))
        if self.on_missing != "error":
            self.held.add_(sub.sum())

    def _predict(self) -> torch.Tensor:
        """``f(u_{t-1}, a_{t-o-1})`` for every row (used where the due state is missing)."""
        acts, bound = self._actions_in_order(), self.bound
        window = torch.cat([self.dropped.unsqueeze(1), acts], 1)  # a_{t-slots-1} ... a_{t-1}
        index = (acts.shape[1] - bound).reshape(-1, 1, 1).expand(-1, 1, window.shape[-1])
        action = window.gather(1, index).squeeze(1)  # a_{t-o-1}
        state = self.last.to(torch.float32)
        with torch.no_grad():
            pred = self.forward_model(state, action)
        if not torch.is_tensor(pred) or pred.shape != state.shape:
            raise RuntimeError(
                f"LazyRetiming: forward_model returned {type(pred).__name__} of shape "
                f"{tuple(getattr(pred, 'shape', ()))}, expected a tensor of shape {tuple(state.shape)}."
            )
        return pred.detach().to(device=self.last.device, dtype=self.last.dtype)

    def _extra_outputs(self):
        if self.on_missing == "error":
            return {}
        return {"missing": self.missing.clone().reshape(self.layout["batch"] + (1,))}

    def _step(self, tensordict, next_tensordict):
        counting = self.counting
        out = super()._step(tensordict, next_tensordict)
        if counting:
            self.warmup_steps += 1  # a host counter
            if int(self.warmup_steps) >= self.warmup:  # once per run: the counts are read back
                self.frozen_bound.fill_(
                    estimate_bound(self.delay_counts, self.quantile, self.margin, self.o_cap, at_risk=self.risk_counts)
                )
        return out

    def __repr__(self) -> str:
        o = "'auto'" if self.auto else self.o_max
        extra = f", o_cap={self.o_cap}, warmup={self.warmup}" if self.auto else ""
        extra += f", estimate={self.estimate}" if self.auto and self.estimate is not None else ""
        extra += f", on_missing={self.on_missing!r}" if self.on_missing != "error" else ""
        return f"LazyRetiming(o_max={o}{extra}, in_prefix={self.in_prefix!r}, out_prefix={self.out_prefix!r})"
