"""Delayed-SAC: SAC on true states, acting on states predicted by a learned forward model.

The baseline of the paper's section 6.1 and Appendix C.3: delayed-Q (Derman et al., 2021) adapted
to continuous control (Kim et al., 2023). Its parts:

* SAC (actor and twin critics on the undelayed ``"observation"``, from
  :func:`~lazy_torchrl.agents.make_sac_agent`), trained on true transitions like delay-free SAC;
* a :class:`~lazy_torchrl.modules.ForwardModel` ``f(s, a) → s'`` trained by MSE on the same
  replay batches (``observation``, ``action``, ``("next", "observation")``);
* the acting policy :class:`~lazy_torchrl.modules.ModelRolloutPolicy`: from the re-timed state in
  ``(retiming, "augmented")`` it rolls the model through the stored actions since that state and
  runs the actor on the prediction. ``retiming="ordered"`` vs ``"unordered"`` is the paper's
  Appendix C.3 ablation; ``"lazy"`` always predicts ``o_max`` steps ahead.

Each gradient step (:meth:`DelayedSACAgent.step`) is one SAC update and one model update on the
same batch; a non-finite loss or gradient in either stops both (``on_nonfinite``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDict
from torchrl.envs import EnvBase

from ..modules import STREAM_LAYOUTS, ForwardModel, ModelRolloutPolicy
from ..objectives.nonfinite import NONFINITE_SKIPPED, NonFiniteError, all_finite, nonfinite_report, optimizer_grads
from .agent import Agent
from .sac import make_sac_agent

__all__ = ["DelayedSACAgent", "make_delayed_sac_agent"]


@dataclass
class DelayedSACAgent(Agent):
    """An :class:`~lazy_torchrl.agents.Agent` whose step also trains a forward model.

    Args:
        policy (ModelRolloutPolicy): acts on the model's prediction of the current state.
        loss, updater: SAC on ``"observation"`` (see :class:`~lazy_torchrl.agents.Agent`).
        model (ForwardModel): the dynamics model.
        model_optimizer (torch.optim.Optimizer): its optimizer.
        retiming (str): the re-timed stream the policy reads.

    Examples:
        >>> import torch
        >>> from lazy_torchrl.agents import make_delayed_sac_agent
        >>> from lazy_torchrl.envs import make_env
        >>> env = make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 2}, retiming="ordered")
        >>> agent = make_delayed_sac_agent(env, hidden=(16,), model_hidden=(16,))
        >>> batch = env.rollout(20, break_when_any_done=False).select(*agent.buffer_keys)
        >>> before = [p.detach().clone() for p in agent.model.parameters()]
        >>> logs = agent.step(batch)
        >>> sorted(k for k in logs.keys() if k.startswith("loss_"))
        ['loss_actor', 'loss_alpha', 'loss_model', 'loss_qvalue']
        >>> any(not torch.equal(a, p) for a, p in zip(before, agent.model.parameters()))
        True
    """

    model: ForwardModel | None = None
    model_optimizer: torch.optim.Optimizer | None = None
    retiming: str = "ordered"

    def step(self, batch):
        """One SAC update and one model update on ``batch``; returns the SAC logs and ``loss_model``.

        The model's loss and gradients are checked as the SAC updater checks its own, with its
        ``on_nonfinite``, before either optimizer steps: ``"error"`` raises
        :class:`~lazy_torchrl.objectives.NonFiniteError` with neither stepped; ``"skip"`` drops
        both updates and returns logs with ``nonfinite_skipped=True``, counted once in the
        updater's ``nonfinite_updates``. Either way the model's running statistics, which the
        batch has already updated, are restored.
        """
        mode = self.updater.on_nonfinite
        state, action = batch.get("observation"), batch.get("action")
        next_state = batch.get(("next", "observation"))
        statistics = None if mode == "ignore" else [b.clone() for b in self.model.buffers()]
        loss_model = self.model.loss(state, action, next_state)  # no randomness: its order with SAC's is free
        self.model_optimizer.zero_grad(set_to_none=True)
        loss_model.backward()
        loss_model = loss_model.detach()
        if mode == "ignore" or all_finite([loss_model, *optimizer_grads(self.model_optimizer)]):
            try:
                logs = self.updater.step(batch)  # checks (and may skip) the SAC update itself
            except NonFiniteError:
                self._restore(statistics)
                raise
        elif mode == "error":
            self._restore(statistics)
            raise NonFiniteError(
                f"DelayedSACAgent: non-finite forward-model loss or gradient in update {self.updater.updates} "
                f"(counted from 0 since the agent was built): {nonfinite_report({'loss_model': loss_model}, self.model_optimizer)}. "
                "Neither SAC nor the model was stepped; on_nonfinite='skip' drops such updates."
            )
        else:  # the SAC update is dropped with the model's: one skipped update of the agent
            self.updater.updates += 1
            self.updater.nonfinite_updates += 1
            logs = TensorDict({NONFINITE_SKIPPED: torch.tensor(True)}, batch_size=[])
        if NONFINITE_SKIPPED in logs.keys():
            self.model_optimizer.zero_grad(set_to_none=True)
            self._restore(statistics)
        else:
            self.model_optimizer.step()
        logs.set("loss_model", loss_model)
        return logs

    @torch.no_grad()
    def _restore(self, statistics: list) -> None:
        """Put back the model's buffers (its running statistics) saved before the batch."""
        for buffer, saved in zip(self.model.buffers(), statistics):
            buffer.copy_(saved)

    def state_dict(self) -> dict:
        return {
            **super().state_dict(),
            "model": self.model.state_dict(),
            "model_optimizer": self.model_optimizer.state_dict(),
        }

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
            ``retiming``'s ``(retiming, "augmented")`` (e.g. :func:`~lazy_torchrl.envs.make_env`).

    Keyword Args:
        retiming (str): ``"ordered"`` (default), ``"unordered"`` or ``"lazy"``: the stream the
            policy reads.
        model_hidden (sequence of int): the forward model's hidden sizes.
        model_lr (float): Adam learning rate of the model.
        model_normalize (bool): standardize the model's inputs and targets (see :class:`ForwardModel`).
        sac_kwargs: SAC's settings (``hidden``, ``alpha_init``, ``fixed_alpha``, ``target_entropy``,
            ``gamma``, ``lr``, ``target_eps``, ``compile``, ``on_nonfinite``, which the model update
            follows too), passed to :func:`~lazy_torchrl.agents.make_sac_agent` (a recipe passes ``**sac_kwargs(cfg)``).

    Examples:
        >>> from lazy_torchrl.agents import make_delayed_sac_agent
        >>> from lazy_torchrl.envs import make_env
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
    model.to(next(sac.loss.parameters()).device)  # where make_sac_agent put the networks (sac_kwargs' device)
    policy = ModelRolloutPolicy.from_stream(model, sac.policy, retiming, specs[aug_key].shape[-1])
    return DelayedSACAgent(
        policy=policy,
        loss=sac.loss,
        updater=sac.updater,
        model=model,
        model_optimizer=torch.optim.Adam(model.parameters(), lr=model_lr),
        retiming=retiming,
    )
