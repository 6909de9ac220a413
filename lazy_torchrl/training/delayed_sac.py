"""Delayed-SAC: SAC on true states, acting on states predicted by a learned forward model.

The baseline of the paper's section 6.1 and Appendix C.3: delayed-Q (Derman et al., 2021) adapted
to continuous control (Kim et al., 2023). Its parts:

* SAC (actor and twin critics on the undelayed ``"observation"``, from
  :func:`~lazy_torchrl.training.make_sac_agent`), trained on true transitions like delay-free SAC;
* a :class:`~lazy_torchrl.modules.ForwardModel` ``f(s, a) → s'`` trained by MSE on the same
  replay batches (``observation``, ``action``, ``("next", "observation")``);
* the acting policy :class:`~lazy_torchrl.modules.ModelRolloutPolicy`: from the re-timed state in
  ``(retiming, "augmented")`` it rolls the model through the stored actions since that state and
  runs the actor on the prediction. ``retiming="ordered"`` vs ``"unordered"`` is the paper's
  Appendix C.3 ablation; ``"lazy"`` always predicts ``o_max`` steps ahead.

Each gradient step (:meth:`DelayedSACAgent.step`) is one SAC update and one model update on the
same batch.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
from torchrl.envs import EnvBase

from ..modules import STREAM_LAYOUTS, ForwardModel, ModelRolloutPolicy
from .agents import Agent, make_sac_agent

__all__ = ["DelayedSACAgent", "make_delayed_sac_agent"]


@dataclass
class DelayedSACAgent(Agent):
    """An :class:`~lazy_torchrl.training.Agent` whose step also trains a forward model.

    Args:
        policy (ModelRolloutPolicy): acts on the model's prediction of the current state.
        loss, updater: SAC on ``"observation"`` (see :class:`~lazy_torchrl.training.Agent`).
        model (ForwardModel): the dynamics model.
        model_optimizer (torch.optim.Optimizer): its optimizer.
        retiming (str): the re-timed stream the policy reads.
    """

    model: ForwardModel | None = None
    model_optimizer: torch.optim.Optimizer | None = None
    retiming: str = "ordered"

    def step(self, batch):
        """One SAC update and one model update on ``batch``; returns the SAC logs and ``loss_model``."""
        state, action = batch.get("observation"), batch.get("action")
        next_state = batch.get(("next", "observation"))
        logs = self.updater.step(batch)
        loss_model = self.model.loss(state, action, next_state)
        self.model_optimizer.zero_grad(set_to_none=True)
        loss_model.backward()
        self.model_optimizer.step()
        logs.set("loss_model", loss_model.detach())
        return logs

    def state_dict(self) -> dict:
        return {**super().state_dict(), "model": self.model.state_dict(), "model_optimizer": self.model_optimizer.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.model.load_state_dict(state["model"])
        self.model_optimizer.load_state_dict(state["model_optimizer"])


def make_delayed_sac_agent(
    env: EnvBase,
    *,
    retiming: str = "ordered",
    model_hidden: Sequence[int] = (256, 256),
    model_lr: float = 3e-4,
    model_normalize: bool = True,
    **sac_kwargs,
) -> DelayedSACAgent:
    """SAC on true states, a forward model, and a policy acting on the model's predictions.

    Args:
        env (EnvBase): an unbatched delayed env with ``"observation"`` and the re-timer
            ``retiming``'s ``(retiming, "augmented")`` (e.g. :func:`~lazy_torchrl.training.make_env`).

    Keyword Args:
        retiming (str): ``"ordered"`` (default), ``"unordered"`` or ``"lazy"``: the stream the
            policy reads.
        model_hidden (sequence of int): the forward model's hidden sizes.
        model_lr (float): Adam learning rate of the model.
        model_normalize (bool): standardize the model's inputs and targets (see :class:`ForwardModel`).
        sac_kwargs: SAC's settings (``hidden``, ``alpha_init``, ``fixed_alpha``, ``target_entropy``,
            ``gamma``, ``lr``, ``target_eps``, ``compile``), passed to
            :func:`~lazy_torchrl.training.make_sac_agent` (a recipe passes ``**sac_kwargs(cfg)``).

    Examples:
        >>> from lazy_torchrl.training import make_env, make_delayed_sac_agent
        >>> env = make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 2}, retiming="ordered")
        >>> agent = make_delayed_sac_agent(env, hidden=(16,), model_hidden=(16,))
        >>> agent.policy.in_keys, agent.policy.num_slots, agent.policy.has_age
        ([('ordered', 'augmented')], 2, True)
        >>> td = agent.policy(env.reset())
        >>> td["action"].shape
        torch.Size([1])
    """
    if retiming not in STREAM_LAYOUTS:
        raise ValueError(f"retiming must be one of {sorted(STREAM_LAYOUTS)}, got retiming={retiming!r}.")
    if isinstance(model_lr, bool) or not isinstance(model_lr, (int, float)) or not model_lr > 0:
        raise ValueError(f"model_lr must be a number > 0, got model_lr={model_lr!r}.")
    specs = env.observation_spec
    aug_key = (retiming, "augmented")
    if aug_key not in specs.keys(True, True):
        raise ValueError(f"retiming={retiming!r}: the env has no {aug_key!r} (is it wrapped in that re-timer?).")
    if "observation" not in specs.keys():
        raise ValueError("env: it has no 'observation' (the true state SAC and the model train on).")
    sac = make_sac_agent(env, actor_key="observation", critic_key="observation", **sac_kwargs)
    state_dim, action_dim = specs["observation"].shape[-1], env.action_spec.shape[-1]
    model = ForwardModel(state_dim, action_dim, hidden=model_hidden, normalize=model_normalize)
    policy = ModelRolloutPolicy.from_stream(model, sac.policy, retiming, specs[aug_key].shape[-1])
    return DelayedSACAgent(
        policy=policy,
        loss=sac.loss,
        updater=sac.updater,
        model=model,
        model_optimizer=torch.optim.Adam(model.parameters(), lr=model_lr),
        retiming=retiming,
    )
