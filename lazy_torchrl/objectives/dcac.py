"""DC/AC: the delay-correcting actor-critic of Bouteiller et al. (ICLR 2021), a baseline of §6.1.

DC/AC learns a state-value critic ``V(x)`` (twin networks, their minimum, target copies) and an
actor ``π(a | x)`` on the augmented state ``x`` (the used state, the actions taken since it was
generated, its delay), from sub-trajectories ``x_0, …, x_K`` of the replay buffer. The actions of
the sub-trajectory are **resampled** from the current policy, ``ã_i ~ π(·|x̃_i)``, and written
into the action buffers of the later augmented states ``x̃_{i+1}``; as long as a reward that
arrives along the sub-trajectory was produced by an action taken *before* it (which the delays
tell), that reward is also what the resampled actions would have received, so the multi-step
estimate below is an on-policy one built from off-policy data.

- :func:`multistep_length`: for each sub-trajectory, the number ``L`` of rewards the resampled
  actions did not influence (from the ages of ``x_1, …, x_K`` and the termination flags).
- :func:`resample_trajectory`: the resampled actions, their log-probabilities and the rebuilt
  augmented states ``x̃_0, …, x̃_H``.
- :class:`DCACLoss`: the losses (a TorchRL ``LossModule``); :class:`DCACUpdater`: one update step.

The actor and the state-value critic are :func:`~lazy_torchrl.modules.make_dcac_modules`'s, with
:class:`~lazy_torchrl.modules.AgeOneHot` as their input encoding (the age, and under action delays the
action age, as one-hot vectors, as rlrd encodes its delays).

**Our setting and its mapping to rlrd** (``rmst/rlrd``, ``rlrd/dcac.py``, ``rlrd/wrappers_rd.py``,
``rlrd/memory.py``), as read from that code:

* *Stream.* rlrd's wrapper gives the agent, among the observations that have arrived, the most
  recently *generated* one, and as reward the difference of the cumulated rewards carried by that
  observation and by the previous used one: the rewards of the transitions between the two used
  states, each counted once, 0 when the same state is used again. That is
  :class:`~lazy_torchrl.NewestRetiming` (``with_reward=True``), ``recipes/dcac.py``'s default:
  ``x_t = [s_m, a_m … a_{t-1} right-aligned in o_max slots, age t − m]``, and the age can drop when
  it skips ahead. The loss reads ``ρ_t = fresh_t · (prefix, "reward")_t``; on the newest stream the
  reward is already 0 on steps that are not fresh. On the ordered stream
  (:class:`~lazy_torchrl.OrderedRetiming`), which uses every state once in generation order,
  ``ρ_t = r_{m-1}`` is the same cumulated-reward difference for an agent that never skips (the
  re-timer repeats the held reward on the steps that are not fresh: they count 0 here). The
  unordered stream can go back to an older state, which this reward convention cannot express
  (its rewards do not add up to the return); it is supported for the comparison.
* *Delays.* rlrd's ``α + β`` (its observation's ``obs_del`` and ``act_del``, ``rlrd/wrappers_rd.py``)
  is the index, in the action buffer (newest first, index 0 = the last action sent), of the last
  action that influenced the observation: ``s_m`` was produced by the action applied at step
  ``m − 1``, ``u_{m-1} = a_{m-1-β}``, sent ``β`` steps before it was applied; it sits at index
  ``t − m + β = age + β`` of ``x_t``'s buffer. The *total delay* of ``x_t`` is therefore
  ``age + β``. Without an action delay (our default env) the action acts at once: ``β = 0``, the
  total delay is the age, and it can be 0. rlrd's wrapper adds one step of action delay, so its
  ``α + β ≥ 1``: rlrd's setting is ours with a ``RandomActionDelay`` of ``a_min = 1``
  (``make_env(sent_action_delay=...)``, the preset ``algo=dcac_rlrd``), whose states carry their
  ``β`` (``RandomActionDelay(age_key=...)``, delayed with the state by ``RandomDelay``, the
  re-timer's ``(prefix, "actuator", "age")``; :class:`DCACLoss` reads it as its ``action_age``
  key). rlrd counts the first state of an episode as produced by an initial action sent one step
  earlier (``beta = 1``); so does ``RandomActionDelay``.
* *Which actions are replaced.* In window time (``x_0`` first), the state and the reward that
  arrive at ``x_j`` were produced by ``a_{j-1-D_j}``, ``D_j = age_j + β_j`` the total delay of
  ``x_j``. The window's actions ``a_0 … a_{j-1}`` sit in the last ``min(j, D_j)`` slots of ``x_j``
  (the re-timer keeps the last ``D_j`` slots: the actions sent after the one that produced its
  state); those slots are overwritten by ``ã_0 … ã_{j-1}``. rlrd keeps every slot and overwrites
  the window's ``j`` actions: for the states the estimate uses (``j ≤ L``, where ``D_j ≥ j``) the
  same ``j`` slots.
* *n.* ``x_j`` is the first state influenced by a resampled action when ``D_j < j`` (rlrd's
  test ``obs_del + act_del <= i`` with ``j = i + 1``). ``L`` is that ``j`` minus 1 (``K`` if there
  is none), capped after a terminated transition: the rewards ``ρ_0 … ρ_{L-1}`` are kept and the
  bootstrap is ``V̄(x̃_L)``. rlrd's ``nstep_len`` is ``L − 1``: rlrd always has ``L ≥ 1``; here
  ``L = 0`` when ``x_1`` has total delay 0 (the undelayed ``a_0`` already shaped ``ρ_0``). Such
  samples carry nothing a state-value critic can learn from and are left out of the losses
  (masked means). On the ordered stream the age never decreases within an episode, so without an
  action delay this only happens at the start of an episode whose first states arrive undelayed;
  with ``o_max = 0`` and no action delay it is every sample.
* *Window.* rlrd samples ``K + 1`` consecutive augmented states with ``K`` its action-buffer
  length (the largest total delay); here a window is ``K`` consecutive frames of one episode,
  ``K = num_slots`` (``o_max`` on the ordered stream, its largest age; ``o_max + a_max`` under
  action delays, the largest total delay), each frame holding
  ``x_i`` and ``x_{i+1}``: the same ``K + 1`` states. A window may be cut at the end of its
  episode (the ``mask`` key, written by :class:`~lazy_torchrl.data.WindowSampler`):
  ``L`` is then at most the number of frames before the cut.
* *Losses* (``c`` the reward scale, ``α`` the temperature, ``term`` the ``("next", "terminated")``
  flag of transition ``L − 1``; all log-probabilities are of the resampled actions):

  - target ``G = Σ_{i<L} γ^i (c ρ_i − α log π(ã_i|x̃_i)) + γ^L (1 − term) min_k V̄_k(x̃_L)``, no gradient;
  - ``loss_value = (1 − w) Σ_k mean((V_k(x_0) − G)²)``;
  - ``loss_actor = −w · mean(Σ_{i<L} γ^i (−α log π(ã_i|x̃_i)) + γ^L (1 − term) min_k V_k(x̃_L))`` with the
    critics' parameters held fixed: the gradient reaches the actor through the reparametrised
    ``ã_i`` in the buffers of ``x̃_{i+1} … x̃_L`` and through the log-probabilities;
  - ``loss_alpha = mean(−log α (log π(ã_0|x_0) + H̄))`` when the temperature is tuned.

  ``w`` is ``actor_weight``, rlrd's ``loss_alpha`` (its total loss is
  ``loss_alpha · L_π + (1 − loss_alpha) · L_V`` under one Adam; TorchRL's ``loss_alpha`` is the
  temperature loss, hence the other name). The actor and the critics share no parameter and Adam
  is invariant to a constant scale of a parameter's gradient (up to its ``eps``), so ``w`` barely
  matters; it is kept for fidelity. rlrd's temperature is fixed: ``reward_scale=5`` with
  ``entropy_scale=1``, the same objective as ``α = 0.2`` with values 5 times larger; the
  defaults here are ``α = 0.2`` fixed and ``reward_scale=1`` (``fixed_alpha=False`` tunes ``α``
  to the target entropy ``−|A|`` as our BPQL does).

Where this differs from rlrd's code, on purpose:

* rlrd's backward loop over ``i = max_n … 0`` does not clear the running value of a sample whose
  own ``n`` is below the batch maximum before discounting it in, so such a sample's target (and
  actor objective) carries one extra term ``γ (r_{n+1} − α log π_{n+1})``; here every sample gets
  exactly its own ``L``-step sum.
* rlrd multiplies the bootstrap by the terminal flag of the *last* state of the window even when
  the bootstrap state comes earlier; here the flag is that of the last kept transition (windows
  never cross an episode end, so only a window's last frame can be terminated).
* rlrd drops windows that end at a time-limit truncation; here they bootstrap (truncation never
  stops bootstrapping).
* rlrd's memory holds only full windows, so the last ``K`` states of an episode never start one:
  their values are never regressed, yet they are the bootstrap states of the windows before them,
  and only one window per episode sees its termination. With the short episodes of a task still
  being learnt this made the value overshoot the return and the critic diverge in our
  InvertedPendulum runs (even with a frozen actor). By default every stored frame starts a window
  here (uniformly, as frames are drawn in SAC), cut at the end of its episode.
* Episodes end when the base env ends (docs/concepts.md, section "Data flow": no drain phase): the
  last ``age`` rewards of a terminated episode never reach the stream, and termination is read from
  the env's ``("next", "terminated")``, since the terminal state itself is not used before the end.
* rlrd's networks one-hot encode two delays of the observation, ``obs_del`` and the action delay it
  names ``kappa`` (``alpha + kappa`` indexes the action applied *on* the state, at the step after
  the one that produced it; ``rlrd/dcac_models.py`` reads the observation's third and fourth
  entries), each over its ``K`` buffer slots, while its n-step test reads ``beta`` (``alpha + beta``
  indexes the action that *produced* the state).
  Here the age column is one-hot encoded (:class:`~lazy_torchrl.modules.AgeOneHot`,
  ``num_slots + 1`` classes) and, with an action delay, the ``β`` column too (the same classes:
  the networks see both delays DC/AC reads, ``β`` for rlrd's ``kappa``); the rest of ``x`` is fed
  as it is.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModule
from tensordict.utils import NestedKey, unravel_key
from torch import nn
from torchrl.data import Bounded, TensorSpec
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules.distributions.utils import rsample_and_log_prob
from torchrl.objectives import LossModule, SoftUpdate

from ._checks import is_count as _is_count
from ._checks import is_real as _is_real
from ._state import UpdaterState, trainable
from .nonfinite import GRAD_CHECK_EVERY, NONFINITE_SKIPPED

__all__ = [
    "DCACLoss",
    "DCACUpdater",
    "multistep_length",
    "resample_trajectory",
]


def _squeeze_last(t: torch.Tensor, name: str, ndim: int) -> torch.Tensor:
    """``t`` with a trailing singleton dimension removed, checked to have ``ndim`` dimensions."""
    if t.ndim == ndim + 1 and t.shape[-1] == 1:
        t = t.squeeze(-1)
    if t.ndim != ndim:
        raise ValueError(f"{name} must have shape [batch, time] or [batch, time, 1], got {tuple(t.shape)}")
    return t


def multistep_length(
    next_age: torch.Tensor, terminated: torch.Tensor | None = None, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """``L``: how many rewards of each sub-trajectory the resampled actions did not influence.

    Frame ``i`` of a sub-trajectory holds the transition ``x_i → x_{i+1}``; ``next_age[:, i]`` is
    the total delay of ``x_{i+1}``: its age, plus its action age ``β`` under action delays (see the
    module docstring). The state and reward arriving at ``x_j`` were produced by the action of
    window step ``j − 1 − age_j``, so ``x_j`` is the first state shaped by a resampled action when
    ``age_j < j``; ``L`` is that ``j`` minus 1, or the window length ``K`` if there is none, at
    most one past the first terminated transition, and at most the number of leading frames that
    belong to the sub-trajectory (``mask``). rlrd's ``nstep_len`` is ``L − 1``.

    Args:
        next_age (Tensor): ``[B, K]`` (or ``[B, K, 1]``) integer total delays of ``x_1 … x_K``
            (their ages without action delays).
        terminated (Tensor, optional): ``[B, K]`` (or ``[B, K, 1]``) bool, transition ``i`` ended
            the episode. Defaults to no termination.
        mask (Tensor, optional): ``[B, K]`` (or ``[B, K, 1]``) bool, frame ``i`` belongs to the
            sub-trajectory (a window cut at the end of its episode is False after it). Defaults to
            all frames.

    Returns:
        An int64 tensor ``[B]`` with values in ``0 … K``.

    Examples:
        >>> import torch
        >>> from lazy_torchrl.objectives import multistep_length
        >>> ages = torch.tensor([[3, 3, 3], [1, 1, 2], [0, 1, 1], [2, 2, 2]])
        >>> terminated = torch.tensor([[False] * 3, [False] * 3, [False] * 3, [False, True, False]])
        >>> multistep_length(ages, terminated).tolist()
        [3, 1, 0, 2]

        Under action delays the test reads the total delay, age + β (rlrd's ``obs_del + act_del``):

        >>> age, beta = torch.tensor([[0, 1, 1]]), torch.tensor([[1, 1, 1]])
        >>> multistep_length(age, None).tolist(), multistep_length(age + beta, None).tolist()
        ([0], [2])
    """
    if not torch.is_tensor(next_age) or next_age.is_floating_point() or next_age.dtype == torch.bool:
        raise TypeError(f"next_age must be an integer tensor, got {next_age!r}")
    age = _squeeze_last(next_age, "next_age", 2)
    K = age.shape[-1]
    j = torch.arange(1, K + 1, device=age.device)
    influenced = age < j
    length = torch.where(influenced.any(-1), influenced.int().argmax(-1), K)
    if terminated is not None:
        term = _window_flags(terminated, "terminated", age)
        length = torch.minimum(length, torch.where(term.any(-1), term.int().argmax(-1) + 1, K))
    if mask is not None:
        inside = _window_flags(mask, "mask", age)
        length = torch.minimum(length, inside.long().cumprod(-1).sum(-1))
    return length.long()


def _window_flags(flags, name: str, age: torch.Tensor) -> torch.Tensor:
    """``flags`` (bool ``[B, K]`` or ``[B, K, 1]``) as ``[B, K]``, checked against ``age``'s shape."""
    if not torch.is_tensor(flags) or flags.dtype != torch.bool:
        raise TypeError(f"{name} must be a bool tensor, got {flags!r}")
    out = _squeeze_last(flags, name, 2)
    if out.shape != age.shape:
        raise ValueError(f"{name} has shape {tuple(out.shape)}, next_age {tuple(age.shape)}")
    return out


def resample_trajectory(
    actor: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]],
    x0: torch.Tensor,
    next_augmented: torch.Tensor,
    next_age: torch.Tensor,
    *,
    num_slots: int,
    action_dim: int,
    horizon: int | None = None,
    delay_columns: int = 1,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Resample the actions of sub-trajectories from ``actor`` and rebuild their augmented states.

    ``x̃_0 = x_0``; for ``i = 0 … H − 1``: ``ã_i, log π(ã_i|x̃_i) = actor(x̃_i)``, and ``x̃_{i+1}`` is
    ``x_{i+1}`` whose last ``min(i + 1, D_{i+1})`` action slots (the window's actions
    ``a_{i+1-m} … a_i`` still in its buffer; ``D`` the total delay, the age without action delays)
    hold ``ã_{i+1-m} … ã_i`` instead. The augmented layout is ``[state (d), num_slots × action_dim
    slots (newest last), delays]`` with ``delay_columns`` delay columns (the age; the age and the
    action age under action delays); the state part and the delays are kept.

    Args:
        actor (callable): ``x [B, D] -> (action [B, A], log_prob [B])``, e.g. a reparametrised draw.
        x0 (Tensor): ``[B, D]``, the first augmented state.
        next_augmented (Tensor): ``[B, K, D]``, ``x_1 … x_K`` as stored.
        next_age (Tensor): ``[B, K]`` (or ``[B, K, 1]``), their total delays (their ages without
            action delays): how many of their last slots hold actions sent after the one that
            produced their state.

    Keyword Args:
        num_slots (int): action slots of the augmented vector.
        action_dim (int): ``|A|``.
        horizon (int, optional): ``H``, how many actions to draw (``1 … K``). Defaults to ``K``.
        delay_columns (int, optional): the delay columns that end the augmented vector: 1 (the
            age, default) or 2 (the age and the action age ``β``).

    Returns:
        ``(states [B, H + 1, D], actions [B, H, A], log_probs [B, H])``: ``x̃_0 … x̃_H``, ``ã_0 …
        ã_{H-1}`` and their log-probabilities, differentiable through ``actor``.

    Examples:
        >>> import torch
        >>> from lazy_torchrl.objectives import resample_trajectory
        >>> # state size 1, 2 slots, |A| = 1, then the age: x = [s, slot0, slot1, age]
        >>> x0 = torch.tensor([[5.0, 1.0, 2.0, 2.0]])
        >>> x_next = torch.tensor([[[6.0, 2.0, 3.0, 2.0], [7.0, 3.0, 4.0, 2.0]]])
        >>> age = torch.tensor([[2, 2]])
        >>> actor = lambda x: (10 * x[:, :1], torch.zeros(x.shape[0]))  # ã = 10 s
        >>> states, actions, _ = resample_trajectory(actor, x0, x_next, age, num_slots=2, action_dim=1)
        >>> actions.squeeze(-1).tolist(), states[0, 1].tolist(), states[0, 2].tolist()
        ([[50.0, 60.0]], [6.0, 2.0, 50.0, 2.0], [7.0, 50.0, 60.0, 2.0])

        With the action age as a second delay column, x = [s, slot0, slot1, age, β]; the slots
        replaced follow the total delay age + β (here 0 + 1: only the newest slot of x_1):

        >>> x0 = torch.tensor([[5.0, 0.0, 0.0, 0.0, 1.0]])
        >>> x_next = torch.tensor([[[6.0, 0.0, 3.0, 0.0, 1.0]]])
        >>> states, _, _ = resample_trajectory(actor, x0, x_next, torch.tensor([[1]]), num_slots=2, action_dim=1,
        ...                                    delay_columns=2)
        >>> states[0, 1].tolist()
        [6.0, 0.0, 50.0, 0.0, 1.0]
    """
    if not _is_count(num_slots, 1):
        raise ValueError(f"num_slots must be an integer >= 1, got {num_slots!r}")
    if not _is_count(action_dim, 1):
        raise ValueError(f"action_dim must be an integer >= 1, got {action_dim!r}")
    if delay_columns not in (1, 2) or isinstance(delay_columns, bool):
        raise ValueError(f"delay_columns must be 1 (the age) or 2 (the age and the action age), got {delay_columns!r}")
    if (
        x0.ndim != 2
        or next_augmented.ndim != 3
        or next_augmented.shape[0] != x0.shape[0]
        or next_augmented.shape[-1] != x0.shape[-1]
    ):
        raise ValueError(
            f"x0 must be [B, D] and next_augmented [B, K, D], got {tuple(x0.shape)} and {tuple(next_augmented.shape)}"
        )
    B, K, D = next_augmented.shape
    age = _squeeze_last(next_age, "next_age", 2)
    if age.shape != (B, K):
        raise ValueError(f"next_age must be [B, K] = {[B, K]}, got {tuple(age.shape)}")
    horizon = K if horizon is None else horizon
    if not _is_count(horizon, 1) or horizon > K:
        raise ValueError(f"horizon must be an integer in 1 … {K}, got {horizon!r}")
    d = D - num_slots * action_dim - delay_columns
    if d < 0:
        raise ValueError(
            f"augmented size {D} is below num_slots * action_dim + delay_columns = {num_slots * action_dim + delay_columns}"
        )
    slot = torch.arange(num_slots, device=x0.device)
    recent = x0.new_zeros(B, num_slots, action_dim)  # the resampled actions, right-aligned, newest last
    states, actions, log_probs = [x0], [], []
    x = x0
    for i in range(horizon):
        a, lp = actor(x)
        actions.append(a)
        log_probs.append(lp)
        recent = torch.cat([recent[:, 1:], a.unsqueeze(1)], 1)
        nxt = next_augmented[:, i]
        replaced = torch.clamp(age[:, i], max=i + 1)  # the window's actions still in x_{i+1}'s kept slots
        mask = (slot >= num_slots - replaced.unsqueeze(-1)).unsqueeze(-1)  # [B, slots, 1]
        old = nxt[:, d : d + num_slots * action_dim].reshape(B, num_slots, action_dim)
        new_slots = torch.where(mask, recent, old).reshape(B, num_slots * action_dim)
        x = torch.cat([nxt[:, :d], new_slots, nxt[:, d + num_slots * action_dim :]], -1)
        states.append(x)
    return torch.stack(states, 1), torch.stack(actions, 1), torch.stack(log_probs, 1)


class DCACLoss(LossModule):
    """DC/AC losses on sub-trajectories: multi-step state-value target with partial resampling.

    The input is a ``[B, K]`` tensordict of ``B`` windows of ``K`` consecutive frames of one
    episode (more leading dims are flattened); frame ``i`` holds ``x_i`` (``augmented``), and under
    ``"next"``: ``x_{i+1}``, its ``age``, the stream's ``reward`` and ``fresh`` flag (the reward
    counts only on fresh steps) and the env's ``terminated`` flag; an optional per-frame ``mask``
    (False after the end of the window's episode) cuts a window. Under action delays
    (``set_keys(action_age=...)``) it also holds ``x_{i+1}``'s action age ``β`` under ``"next"``;
    the total delay ``age + β`` then replaces the age below (rlrd's ``obs_del + act_del``) and the
    augmented layout ends with ``β`` after the age. Per window, :func:`multistep_length` gives
    ``L``, :func:`resample_trajectory` the resampled actions ``ã_i`` and states ``x̃_i``, and (see
    the module docstring for the mapping to rlrd)

    - ``G = Σ_{i<L} γ^i (c ρ_i − α log π(ã_i|x̃_i)) + γ^L (1 − term_{L-1}) min_k V̄_k(x̃_L)``;
    - ``loss_value = (1 − w) Σ_k mean((V_k(x_0) − G)²)``;
    - ``loss_actor = −w · mean(Σ_{i<L} −γ^i α log π(ã_i|x̃_i) + γ^L (1 − term_{L-1}) min_k V_k(x̃_L))``,
      gradients to the actor only;
    - ``loss_alpha = mean(−log α (log π(ã_0|x_0) + H̄))``, present only when ``α`` is tuned.

    Means run over the windows with ``L ≥ 1`` (``loss_alpha`` over all). Each loss reaches only its
    own parameters, so one backward of their sum gives each network its gradient. ``V̄`` is the
    target copy of the ``num_value_nets`` critics, updated by ``SoftUpdate(loss, eps=0.995)``
    (:class:`DCACUpdater` does it). The output also holds ``alpha``, ``entropy``
    (``−mean log π(ã_0|x_0)``) and ``multistep_len`` (the mean ``L``).

    Args:
        actor_network (ProbabilisticTensorDictSequential): ``π(a|x)`` reading one key (the augmented
            state), e.g. from :func:`~lazy_torchrl.modules.make_dcac_modules`.
        value_network (TensorDictModule): ``V(x)`` reading one key and writing ``state_value``; its
            parameters are copied ``num_value_nets`` times (resampled, as ``SACLoss`` does).

    Keyword Args:
        num_slots (int): action slots of the augmented vector (``o_max`` on the ordered stream);
            the augmented layout is ``[state, num_slots·|A| slots, age]`` (``[state, slots, age, β]``
            with the ``action_age`` key).
        num_value_nets (int, optional): critics whose minimum is used. Defaults to ``2``.
        gamma (float, optional): discount in ``[0, 1]``. Defaults to ``0.99``.
        alpha_init (float, optional): the (initial) temperature, ``> 0``. Defaults to ``0.2``.
        fixed_alpha (bool, optional): keep ``α = alpha_init`` (no ``loss_alpha``). Defaults to
            ``True`` (DC/AC's fixed temperature).
        target_entropy (float or "auto", optional): the target entropy when tuned; ``"auto"`` is ``−|A|``.
        action_spec (TensorSpec, optional): the action spec; defaults to the actor's.
        actor_weight (float, optional): ``w`` in ``(0, 1)``, rlrd's ``loss_alpha``. Defaults to ``0.2``.
        reward_scale (float, optional): ``c > 0``. Defaults to ``1.0`` (rlrd: 5 with ``α = 1``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from lazy_torchrl.modules import make_dcac_modules
        >>> from lazy_torchrl.objectives import DCACLoss, DCACUpdater
        >>> _ = torch.manual_seed(0)
        >>> S, A, o_max, B = 3, 1, 2, 4
        >>> D = S + o_max * A + 1
        >>> loss = DCACLoss(*make_dcac_modules(D, A, o_max, hidden=(8,)), num_slots=o_max)
        >>> def aug(age):
        ...     return torch.cat([torch.randn(B, o_max, S + o_max * A), age.float()], -1)
        >>> age = torch.full((B, o_max, 1), o_max)
        >>> data = TensorDict({("ordered", "augmented"): aug(age), "next": {
        ...     ("ordered", "augmented"): aug(age), ("ordered", "age"): age,
        ...     ("ordered", "reward"): torch.ones(B, o_max, 1), ("ordered", "fresh"): torch.ones(B, o_max, 1, dtype=torch.bool),
        ...     "terminated": torch.zeros(B, o_max, 1, dtype=torch.bool)}}, [B, o_max])
        >>> out = DCACUpdater(loss).step(data)
        >>> sorted(out.keys())
        ['alpha', 'entropy', 'loss_actor', 'loss_value', 'multistep_len']
        >>> out["multistep_len"].item()  # age o_max everywhere: all o_max rewards are kept
        2.0
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys (``set_keys``).

        Attributes:
            augmented (NestedKey): the augmented state ``x`` (and its ``"next"`` version).
                Defaults to ``("ordered", "augmented")``.
            age (NestedKey): the age of ``x`` (read under ``"next"``). Defaults to ``("ordered", "age")``.
            reward (NestedKey): the reward carried by the used state (under ``"next"``). Defaults
                to ``("ordered", "reward")``.
            fresh (NestedKey): whether the used state is new this step (under ``"next"``); the
                reward counts only then. Defaults to ``("ordered", "fresh")``.
            terminated (NestedKey): the env's termination flag (under ``"next"``). Defaults to
                ``"terminated"``.
            value (NestedKey): the critic's output. Defaults to ``"state_value"``.
            mask (NestedKey): optional, which frames of a window belong to its sub-trajectory
                (written by :class:`~lazy_torchrl.data.WindowSampler` for windows cut at
                the end of an episode; TorchRL's ``SliceSampler`` uses the same key for padding).
                Absent: every frame. Defaults to ``("collector", "mask")``.
            action_age (NestedKey or None): the action age ``β`` of ``x`` (read under ``"next"``),
                with action delays: the re-timer's ``(prefix, "actuator", "age")`` in
                :func:`~lazy_torchrl.envs.make_env`'s ``sent_action_delay`` env. When set, the loss
                uses the total delay ``age + β`` (:func:`multistep_length`, the slots
                :func:`resample_trajectory` replaces) and the augmented vector ends with ``[age, β]``.
                Defaults to ``None``: no action delay (the total delay is the age).
        """

        augmented: NestedKey = ("ordered", "augmented")
        age: NestedKey = ("ordered", "age")
        reward: NestedKey = ("ordered", "reward")
        fresh: NestedKey = ("ordered", "fresh")
        terminated: NestedKey = "terminated"
        value: NestedKey = "state_value"
        mask: NestedKey = ("collector", "mask")
        action_age: NestedKey | None = None

    default_keys = _AcceptedKeys
    actor_network: TensorDictModule
    value_network: TensorDictModule
    actor_network_params: TensorDictParams
    value_network_params: TensorDictParams
    target_actor_network_params: TensorDictParams
    target_value_network_params: TensorDictParams

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        value_network: TensorDictModule,
        *,
        num_slots: int,
        num_value_nets: int = 2,
        gamma: float = 0.99,
        alpha_init: float = 0.2,
        fixed_alpha: bool = True,
        target_entropy: float | str = "auto",
        action_spec: TensorSpec | None = None,
        actor_weight: float = 0.2,
        reward_scale: float = 1.0,
    ) -> None:
        if not isinstance(actor_network, ProbabilisticTensorDictSequential):
            raise TypeError(
                "actor_network must be a ProbabilisticTensorDictSequential (e.g. a ProbabilisticActor), "
                f"got {type(actor_network).__name__}"
            )
        if not isinstance(value_network, TensorDictModule):
            raise TypeError(f"value_network must be a TensorDictModule, got {type(value_network).__name__}")
        for name, net in (("actor_network", actor_network), ("value_network", value_network)):
            if len(net.in_keys) != 1:
                raise ValueError(f"{name} must read exactly one key (the augmented state), got in_keys={net.in_keys}")
        if not _is_count(num_slots, 1):
            raise ValueError(f"num_slots must be an integer >= 1, got {num_slots!r}")
        if not _is_count(num_value_nets, 1):
            raise ValueError(f"num_value_nets must be an integer >= 1, got {num_value_nets!r}")
        if not (_is_real(gamma) and 0.0 <= gamma <= 1.0):
            raise ValueError(f"gamma must be a number in [0, 1], got {gamma!r}")
        if not (_is_real(alpha_init) and math.isfinite(alpha_init) and alpha_init > 0):
            raise ValueError(f"alpha_init must be a finite number > 0, got {alpha_init!r}")
        if not isinstance(fixed_alpha, bool):
            raise TypeError(f"fixed_alpha must be a bool, got {fixed_alpha!r}")
        if target_entropy != "auto" and not (_is_real(target_entropy) and math.isfinite(target_entropy)):
            raise ValueError(f"target_entropy must be 'auto' or a finite number, got {target_entropy!r}")
        if not (_is_real(actor_weight) and 0.0 < actor_weight < 1.0):
            raise ValueError(f"actor_weight must be a number in (0, 1), got {actor_weight!r}")
        if not (_is_real(reward_scale) and math.isfinite(reward_scale) and reward_scale > 0):
            raise ValueError(f"reward_scale must be a finite number > 0, got {reward_scale!r}")
        super().__init__()
        spec = action_spec if action_spec is not None else getattr(actor_network, "spec", None)
        if spec is not None and not isinstance(spec, Bounded):
            action_key = actor_network.out_keys[-1] if actor_network.out_keys else "action"
            try:
                spec = spec[action_key]
            except (KeyError, TypeError):
                spec = None
        if spec is None or len(spec.shape) < 1:
            raise ValueError("action_spec: the actor has no action spec; pass action_spec=")
        self.action_dim = int(spec.shape[-1])
        self.num_slots = num_slots
        self.num_value_nets = num_value_nets
        self.actor_weight = float(actor_weight)
        self.reward_scale = float(reward_scale)
        self.fixed_alpha = fixed_alpha
        self.convert_to_functional(actor_network, "actor_network")
        self.convert_to_functional(
            value_network,
            "value_network",
            num_value_nets,
            create_target_params=True,
            compare_against=list(actor_network.parameters()),
        )
        self.register_buffer("gamma", torch.tensor(float(gamma)))
        log_alpha = torch.tensor(math.log(alpha_init))
        if fixed_alpha:
            self.register_buffer("log_alpha", log_alpha)
        else:
            self.log_alpha = nn.Parameter(log_alpha)
        entropy = -float(self.action_dim) if target_entropy == "auto" else float(target_entropy)
        self.register_buffer("target_entropy", torch.tensor(entropy))
        # V_k(x) for every critic k at once: the stacked parameters swapped into the one network, under vmap
        self._vmap_value = torch.vmap(self._value_with, (None, 0), randomness="error")
        self._set_in_keys()

    # ----------------------------------------------------------------------------------- keys
    def _set_in_keys(self) -> None:
        tk = self.tensor_keys
        keys = [tk.augmented] + [("next", k) for k in (tk.augmented, tk.age, tk.reward, tk.fresh, tk.terminated)]
        if tk.action_age is not None:
            keys.append(("next", tk.action_age))
        self._in_keys = list(dict.fromkeys(unravel_key(k) for k in keys))

    @property
    def in_keys(self) -> list:
        """Every key the loss reads (what a replay buffer must store)."""
        return list(self._in_keys)

    @in_keys.setter
    def in_keys(self, value) -> None:  # LossModule/TensorDictModuleBase may assign it
        self._in_keys = list(value)

    @property
    def out_keys(self) -> list:
        keys = ["loss_actor", "loss_value", "alpha", "entropy", "multistep_len"]
        return keys if self.fixed_alpha else keys[:2] + ["loss_alpha"] + keys[2:]

    @out_keys.setter
    def out_keys(self, value) -> None:
        pass

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        self._set_in_keys()

    def make_value_estimator(self, value_type=None, **hyperparams):
        """Set the discount, ``loss.make_value_estimator(gamma=0.99)``; the estimator itself is DC/AC's own."""
        if value_type is not None:
            raise ValueError(f"value_type: DC/AC uses its own multi-step estimate, got value_type={value_type!r}")
        unknown = set(hyperparams) - {"gamma", "device"}
        if unknown:
            raise ValueError(f"make_value_estimator accepts gamma only, got {sorted(unknown)}")
        gamma = hyperparams.get("gamma")
        if gamma is not None:
            if not (_is_real(gamma) and 0.0 <= gamma <= 1.0):
                raise ValueError(f"gamma must be a number in [0, 1], got {gamma!r}")
            self.gamma.fill_(float(gamma))
        return self

    # ------------------------------------------------------------------------------ the loss
    @property
    def alpha(self) -> torch.Tensor:
        """The temperature ``α = exp(log α)`` (no gradient)."""
        return self.log_alpha.detach().exp()

    def _get(self, td: TensorDictBase, key, what: str) -> torch.Tensor:
        value = td.get(key, None)
        if value is None:
            raise KeyError(f"DCACLoss reads {key!r} ({what}), which is missing from the data")
        return value

    def _values(self, x: torch.Tensor, params) -> torch.Tensor:
        """``V_k(x)`` for every critic ``k``: ``[num_value_nets, B]``."""
        td = TensorDict({self.value_network.in_keys[0]: x}, batch_size=x.shape[:1])
        out = self._vmap_value(td, params).get(self.value_network.out_keys[0])
        return out.squeeze(-1)

    def _value_with(self, td: TensorDictBase, params: TensorDictBase) -> TensorDictBase:
        """The value network on ``td`` with the parameters ``params`` (one critic's, inside the vmap)."""
        with params.to_module(self.value_network, preserve_module_state=False):
            return self.value_network(td)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The losses of a batch of ``[B, K]`` windows (see the class docstring)."""
        if not isinstance(tensordict, TensorDictBase):
            raise TypeError(f"tensordict must be a TensorDictBase, got {type(tensordict).__name__}")
        if tensordict.batch_dims < 2:
            raise ValueError(
                f"DCACLoss needs [batch, time] windows of consecutive frames, got batch_size={tuple(tensordict.batch_size)}"
            )
        td = tensordict.reshape(-1, tensordict.shape[-1])
        B, K = td.shape
        tk = self.tensor_keys
        x = self._get(td, tk.augmented, "the augmented state")

        def flat(key):
            return unravel_key(("next", key))

        x_next = self._get(td, flat(tk.augmented), "the next augmented state")
        age = self._get(td, flat(tk.age), "the age of the next state").reshape(B, K)
        fresh = self._get(td, flat(tk.fresh), "whether the next state is new").reshape(B, K)
        reward = self._get(td, flat(tk.reward), "the stream's reward").reshape(B, K)
        terminated = self._get(td, flat(tk.terminated), "the env's termination").reshape(B, K)
        delay_columns = 1
        if tk.action_age is not None:  # the total delay age + β; the augmented vector ends with [age, β]
            beta = self._get(td, flat(tk.action_age), "the action age of the next state").reshape(B, K)
            age = age + beta.to(age.dtype)
            delay_columns = 2
        expected = x.shape[-1] - self.num_slots * self.action_dim - delay_columns
        if expected < 0:
            raise ValueError(
                f"the augmented state has size {x.shape[-1]}, below num_slots * |A| + {delay_columns} = "
                f"{self.num_slots * self.action_dim + delay_columns}"
            )
        reward = reward.to(x.dtype) * fresh.to(x.dtype)
        mask = td.get(tk.mask, None)
        length = multistep_length(age, terminated, None if mask is None else mask.reshape(B, K).bool())  # [B]
        horizon = max(int(length.max()), 1)
        gamma, alpha = self.gamma.to(x.dtype), self.alpha.to(x.dtype)

        actor, actor_key = self.actor_network, self.actor_network.in_keys[0]

        def policy(state):
            dist = actor.get_dist(TensorDict({actor_key: state}, batch_size=state.shape[:1]))
            return rsample_and_log_prob(dist)

        with set_exploration_type(ExplorationType.RANDOM), self.actor_network_params.to_module(actor):
            states, _, log_prob = resample_trajectory(
                policy,
                x[:, 0],
                x_next[:, :horizon],
                age[:, :horizon],
                num_slots=self.num_slots,
                action_dim=self.action_dim,
                horizon=horizon,
                delay_columns=delay_columns,
            )
        steps = torch.arange(horizon, device=x.device)
        kept = (steps < length.unsqueeze(-1)).to(x.dtype)  # [B, H]
        discount = gamma ** steps.to(x.dtype)
        entropy_sum = (kept * discount * log_prob).sum(-1)
        reward_sum = (kept * discount * reward[:, :horizon]).sum(-1)
        rows = torch.arange(B, device=x.device)
        x_boot = states[rows, length]
        alive = ~terminated[rows, (length - 1).clamp_min(0)]
        boot_discount = gamma ** length.to(x.dtype) * alive.to(x.dtype)
        with torch.no_grad():
            v_boot = self._values(x_boot.detach(), self.target_value_network_params).min(0)[0]
            target = self.reward_scale * reward_sum - alpha * entropy_sum.detach() + boot_discount * v_boot
        valid = (length > 0).to(x.dtype)
        count = valid.sum().clamp_min(1.0)
        values = self._values(x[:, 0], self.value_network_params)  # [N, B]
        loss_value = (((values - target) ** 2 * valid).sum(-1) / count).sum()
        v_actor = self._values(x_boot, self.value_network_params.detach()).min(0)[0]
        objective = -alpha * entropy_sum + boot_discount * v_actor
        loss_actor = -(objective * valid).sum() / count
        log_prob0 = log_prob[:, 0].detach()
        out = {
            "loss_actor": self.actor_weight * loss_actor,
            "loss_value": (1.0 - self.actor_weight) * loss_value,
        }
        if not self.fixed_alpha:
            out["loss_alpha"] = (-self.log_alpha * (log_prob0 + self.target_entropy)).mean()
        out.update(alpha=alpha.detach(), entropy=-log_prob0.mean(), multistep_len=length.to(x.dtype).mean())
        return TensorDict(out, batch_size=[])


class DCACUpdater(UpdaterState):
    """One DC/AC update step: losses, one backward of their sum, Adam, the target update.

    ``step(batch)`` computes ``loss_module(batch)``, back-propagates the sum of its ``loss_*``
    entries once (each reaches only its own parameters), steps ``optimizer`` and then the target
    critics, ``θ̄ ← eps·θ̄ + (1 − eps)·θ`` (``SoftUpdate(loss_module, eps=eps)``, rlrd's
    ``target_update = 1 − eps = 0.005``). Building it copies the critics into their targets:
    build the updater before loading a checkpoint.

    Args:
        loss_module (DCACLoss): the loss.
        optimizer (torch.optim.Optimizer, optional): defaults to one Adam with a group per network
            (``"actor"``, ``"value"``, ``"alpha"`` when tuned), learning rate ``lr``.

    Keyword Args:
        eps (float, optional): the SoftUpdate decay in ``[0, 1]``. Defaults to ``0.995``.
        lr (float, optional): learning rate of the default optimizer. Defaults to ``3e-4``.
        on_nonfinite (str, optional): what :meth:`step` does when a loss or a gradient is NaN or
            infinite (checked before the optimizer step, as :class:`BPQLUpdater` does): ``"error"``
            (default) raises :class:`~lazy_torchrl.objectives.NonFiniteError` naming the update;
            ``"skip"`` drops the update (no optimizer step, no target update), counts it in
            :attr:`nonfinite_updates` and returns its losses with ``nonfinite_skipped=True``;
            ``"ignore"`` does not check. The losses are checked at every update, the gradients
            at every ``grad_check_every``-th (as :class:`BPQLUpdater`'s).
        grad_check_every (int, optional): every how many updates the gradients are checked too
            (1: every update). Defaults to :data:`~lazy_torchrl.objectives.GRAD_CHECK_EVERY` (10).

    Examples:
        >>> from lazy_torchrl.modules import make_dcac_modules
        >>> from lazy_torchrl.objectives import DCACLoss, DCACUpdater
        >>> loss = DCACLoss(*make_dcac_modules(6, 1, 2, hidden=(8,)), num_slots=2, fixed_alpha=False)
        >>> [g["name"] for g in DCACUpdater(loss).optimizer.param_groups]
        ['actor', 'value', 'alpha']
        >>> DCACUpdater(loss, on_nonfinite="skip").on_nonfinite
        'skip'
    """

    def __init__(
        self,
        loss_module: DCACLoss,
        optimizer: torch.optim.Optimizer | None = None,
        *,
        eps: float = 0.995,
        lr: float = 3e-4,
        on_nonfinite: str = "error",
        grad_check_every: int = GRAD_CHECK_EVERY,
    ):
        self._init_nonfinite(on_nonfinite, grad_check_every)
        if not isinstance(loss_module, DCACLoss):
            raise TypeError(f"loss_module must be a DCACLoss, got {type(loss_module).__name__}")
        if not (_is_real(eps) and 0.0 <= eps <= 1.0):
            raise ValueError(f"eps must be a number in [0, 1], got {eps!r}")
        if not (_is_real(lr) and math.isfinite(lr) and lr > 0):
            raise ValueError(f"lr must be a finite number > 0, got {lr!r}")
        if optimizer is not None and not isinstance(optimizer, torch.optim.Optimizer):
            raise TypeError(f"optimizer must be a torch.optim.Optimizer, got {type(optimizer).__name__}")
        self.loss_module = loss_module
        if optimizer is None:
            groups = [
                {"params": trainable(loss_module.actor_network_params), "name": "actor"},
                {"params": trainable(loss_module.value_network_params), "name": "value"},
            ]
            if isinstance(loss_module.log_alpha, nn.Parameter):
                groups.append({"params": [loss_module.log_alpha], "name": "alpha"})
            optimizer = torch.optim.Adam(groups, lr=lr)
        self.optimizer = optimizer
        self.eps = eps
        self.target_updater = SoftUpdate(loss_module, eps=eps)

    def step(self, batch: TensorDictBase) -> TensorDictBase:
        """One update on ``batch`` (``[B, K]`` windows); returns the detached loss tensordict.

        A non-finite loss or gradient is handled as ``on_nonfinite`` says, before the optimizer step.
        """
        losses = self.loss_module(batch)
        terms = {k: v for k, v in losses.items() if k.startswith("loss_")}
        total = sum(terms.values())
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        if self._skip_nonfinite({k: v.detach() for k, v in terms.items()}):
            losses = losses.detach()
            losses.set(NONFINITE_SKIPPED, torch.tensor(True))
            return losses
        self.optimizer.step()
        self.target_updater.step()
        self.updates += 1
        return losses.detach()

    __call__ = step
