"""The DC/AC agent (Bouteiller et al., ICLR 2021) for the shared trainer: :func:`make_dcac_agent`.

DC/AC (:class:`~lazy_torchrl.objectives.DCACLoss`) learns from windows of ``K`` consecutive frames
of one episode (``K = o_max`` on the ordered stream), which a
:class:`~lazy_torchrl.data.WindowSampler` draws from the trainer's replay buffer using the
per-frame episode id the trainer writes (:data:`~lazy_torchrl.data.EPISODE_KEY`);
:class:`DCACAgent` is what the trainer drives (``policy``, ``buffer_keys``, ``sampler``,
``slice_len``, ``step``, ``state_dict``/``load_state_dict``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.utils import unravel_key
from torchrl.envs import EnvBase

from ..data.replay import EPISODE_KEY
from ..data.samplers import WindowSampler
from ..envs.factories import ACTION_AGE_KEY
from ..modules.actors import make_dcac_modules
from ..objectives import DCACLoss, DCACUpdater
from .agent import Agent, resolve_device

__all__ = ["DCAC_RETIMINGS", "DCACAgent", "make_dcac_agent"]

#: the re-timed streams DC/AC can read (they have an age and a fresh flag); "newest" is rlrd's own
DCAC_RETIMINGS = ("newest", "ordered", "unordered")


@dataclass
class DCACAgent(Agent):
    """An :class:`~lazy_torchrl.agents.Agent` for DC/AC: it learns from windows of frames.

    Its ``sampler`` is a :class:`~lazy_torchrl.data.WindowSampler`, whose window is :attr:`slice_len` (the trainer
    samples ``batch_size * slice_len`` frames), and :meth:`step` reshapes the flat sample into
    ``[-1, slice_len]`` windows for the :class:`~lazy_torchrl.objectives.DCACUpdater`. The stored
    keys (``stored_keys``) are the loss's in-keys and the trainer's per-frame episode id.

    Args:
        policy (ProbabilisticActor): the acting actor ``π(a|x)`` (reads only the augmented state).
        loss (DCACLoss): the loss (networks, targets, temperature).
        updater (DCACUpdater): one gradient step per :meth:`step`.
        stored_keys (list of nested keys): what the replay buffer stores.
        sampler (WindowSampler): the replay buffer's sampler.

    Examples:
        >>> from lazy_torchrl.agents import make_dcac_agent
        >>> from lazy_torchrl.envs import make_env
        >>> env = make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 2}, retiming="ordered", with_reward=True)
        >>> agent = make_dcac_agent(env, hidden=(8,))
        >>> agent.slice_len, ("collector", "episode") in agent.buffer_keys
        (2, True)
    """

    @property
    def slice_len(self) -> int:
        """Frames per sampled window: the trainer samples ``batch_size * slice_len`` frames."""
        return self.sampler.window

    def step(self, batch: TensorDictBase):
        """One gradient step on a flat sample of windows (reshaped to ``[-1, slice_len]``)."""
        return self.updater.step(batch.reshape(-1, self.slice_len))


def make_dcac_agent(
    env: EnvBase,
    *,
    retiming: str = "ordered",
    hidden: Sequence[int] = (256, 256),
    gamma: float = 0.99,
    lr: float = 3e-4,
    target_eps: float = 0.995,
    alpha_init: float = 0.2,
    fixed_alpha: bool = True,
    target_entropy="auto",
    actor_weight: float = 0.2,
    reward_scale: float = 1.0,
    age_one_hot: bool = True,
    full_windows: bool = False,
    compile: bool = False,
    on_nonfinite: str = "error",
    device="cpu",
) -> DCACAgent:
    """DC/AC on a re-timed stream: actor ``π(a|x)``, twin critics ``V(x)``, windows of ``K`` frames.

    ``K`` is the number of action slots of the stream (``o_max`` for ``"newest"`` and ``"ordered"``,
    ``2·o_max`` for ``"unordered"``), at least its largest age. The networks read only
    ``(retiming, "augmented")``. When the stream carries each state's action age
    (``(retiming, *ACTION_AGE_KEY)``: :func:`~lazy_torchrl.envs.make_env`'s ``sent_action_delay``,
    rlrd's setting), the loss uses the total delay ``age + β`` (``DCACLoss``'s ``action_age`` key)
    and the networks one-hot encode both delay columns.

    Args:
        env (EnvBase): an unbatched env with the re-timer's keys, built with ``with_reward=True``
            (e.g. ``make_env(..., retiming="ordered", with_reward=True)``); its specs give the sizes.

    Keyword Args:
        retiming (str): the stream of ``env``: ``"ordered"`` (default), ``"newest"`` (rlrd's
            observation model, the newest-generated state that has arrived with the rewards of the
            states it skips summed: ``recipes/dcac.py``'s default) or ``"unordered"``. See
            :mod:`lazy_torchrl.objectives.dcac`.
        hidden (sequence of int): MLP hidden sizes of the actor and the critics (rlrd: 256-256).
        gamma (float): discount. lr (float): Adam learning rate. target_eps (float): SoftUpdate decay.
        alpha_init, fixed_alpha, target_entropy: the temperature (see ``DCACLoss``; default
            ``α = 0.2`` fixed, rlrd's ``entropy_scale / reward_scale``).
        actor_weight (float): rlrd's ``loss_alpha``, the actor's weight in the total loss.
        reward_scale (float): multiplies the stream's rewards in the critic target.
        age_one_hot (bool): one-hot encode the age for the networks.
        full_windows (bool): sample only full windows of ``K`` frames of one episode (rlrd's
            trajectory memory, which keeps a window only once it is full and clears it at every
            episode end): ``WindowSampler(partial=False)``. Defaults to False: every stored frame
            starts a window, cut by a mask at its episode's end.
        compile (bool): ``torch.compile`` the loss (off by default: ~30 s to compile here, one graph
            break at the window's horizon; not measured to pay on CPU).
        on_nonfinite (str): ``"error"`` (default), ``"skip"`` or ``"ignore"``: what an update with a
            non-finite loss or gradient does (``DCACUpdater(on_nonfinite=...)``).
        device: where the networks live and the updates run (``"cpu"``, default, or ``"cuda"``).

    Examples:
        >>> from lazy_torchrl.agents import make_dcac_agent
        >>> from lazy_torchrl.envs import make_env
        >>> env = make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 3}, retiming="ordered", with_reward=True)
        >>> agent = make_dcac_agent(env, hidden=(16, 16))
        >>> agent.policy.in_keys, agent.slice_len, agent.sampler.partial
        ([('ordered', 'augmented')], 3, True)
        >>> make_dcac_agent(env, hidden=(16, 16), full_windows=True).sampler.partial  # rlrd's full windows only
        False
        >>> rlrd = make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 3}, retiming="newest",
        ...                 with_reward=True, sent_action_delay={"kind": "uniform", "a_min": 1, "a_max": 2})
        >>> agent = make_dcac_agent(rlrd, retiming="newest", hidden=(16, 16))
        >>> agent.slice_len, agent.loss.tensor_keys.action_age   # K = o_max + a_max; the total delay age + β
        (5, ('newest', 'actuator', 'age'))
    """
    if not isinstance(full_windows, bool):
        raise TypeError(f"full_windows must be a bool, got full_windows={full_windows!r}")
    if retiming not in DCAC_RETIMINGS:
        raise ValueError(f"retiming must be one of {DCAC_RETIMINGS} (a stream with an age), got retiming={retiming!r}")
    if not isinstance(env, EnvBase):
        raise TypeError(f"env must be a TorchRL EnvBase, got {type(env).__name__}")
    specs = env.observation_spec
    have = set(specs.keys(True, True))
    keys = {name: (retiming, name) for name in ("augmented", "age", "reward", "fresh")}
    missing = [k for k in keys.values() if k not in have]
    if missing:
        raise ValueError(
            f"env: missing {missing}; build it with retiming={retiming!r} and with_reward=True "
            "(DC/AC needs the reward carried by the used state)"
        )
    # under action delays (rlrd's setting) each state carries its action age: the total delay is age + β
    action_age = unravel_key((retiming, *ACTION_AGE_KEY))
    action_age = action_age if action_age in have else None
    # the action slots of the augmented vector [state, slots x |A|, age (, β)]: o_max (2 o_max unordered)
    state_dim = specs[(retiming, "observation")].shape[-1]
    delay_columns = 1 if action_age is None else 2
    num_slots = (specs[keys["augmented"]].shape[-1] - state_dim - delay_columns) // env.action_spec.shape[-1]
    if num_slots < 1:
        raise ValueError(
            "env: DC/AC needs o_max >= 1 here (with o_max = 0 the undelayed action shapes every next reward, "
            f"so a state-value critic learns nothing from resampled actions); the env's largest age is {num_slots}"
        )
    actor, value = make_dcac_modules(
        specs[keys["augmented"]].shape[-1],
        env.action_spec,
        num_slots,
        hidden=tuple(hidden),
        augmented_key=keys["augmented"],
        age_one_hot=age_one_hot,
        action_age=action_age is not None,
    )
    loss = DCACLoss(
        actor,
        value,
        num_slots=num_slots,
        gamma=gamma,
        alpha_init=alpha_init,
        fixed_alpha=fixed_alpha,
        target_entropy=target_entropy,
        actor_weight=actor_weight,
        reward_scale=reward_scale,
    )
    loss.set_keys(**keys, action_age=action_age)
    loss.to(resolve_device(device))  # before the updater builds its optimizer
    updater = DCACUpdater(loss, eps=target_eps, lr=lr, on_nonfinite=on_nonfinite)
    if compile:
        updater.loss_module = torch.compile(loss)
    return DCACAgent(
        policy=actor,
        loss=loss,
        updater=updater,
        stored_keys=list(loss.in_keys) + [EPISODE_KEY],
        sampler=WindowSampler(num_slots, traj_key=EPISODE_KEY, partial=not full_windows),
    )
