"""The SAC baselines of the paper as data: what each agent sees, when it acts, what it learns from.

Each variant is plain SAC (:func:`~lazy_torchrl.training.make_sac_agent` with the actor and the
critics on the same input); the variants differ only in the stream they read:

* ``delay_free``: no delay at all, actor and critics on ``"observation"`` (the paper's
  "Delay-free SAC", used to normalise scores);
* ``normal``: the naive agent of section 6.1 on the ordered stream. It observes
  ``("ordered", "observation")``, acts only when ``("ordered", "fresh")`` (a state it has not used
  before) and applies no-ops otherwise, and treats the delayed stream as if it were Markov: a
  transition runs from a fresh state to the next step's state, and its reward and terminated
  flag are the ones carried by the packet it uses at that next step (reward 0 if no new state
  arrives): it bootstraps on ``("next", "ordered", "terminated")``, never on the env's
  ``("next", "terminated")``, a flag about ``s_{t+1}``, which it has not seen. Only its own
  decisions (fresh steps) are stored;
* ``lazy_augmented``: actor and critics on ``("lazy", "augmented")`` (App. C.1's
  "lazy-augmented-SAC", which shows the state-space explosion that BPQL avoids).
"""

from __future__ import annotations

from dataclasses import dataclass

from tensordict import TensorDictBase
from torchrl.envs import EnvBase

from .agents import Agent, make_sac_agent

__all__ = ["SAC_VARIANTS", "SACVariant", "fresh_reward", "make_sac_variant_agent", "sac_variant"]

#: the normal agent's reward key (under ``"next"``), derived by :func:`fresh_reward`
FRESH_REWARD_KEY = ("ordered", "fresh_reward")
#: the normal agent's terminated key (under ``"next"``): the flag of the packet it uses
STREAM_TERMINATED_KEY = ("ordered", "terminated")


@dataclass(frozen=True)
class SACVariant:
    """What one SAC baseline sees and when it acts.

    Args:
        name (str): the config name (``variant=``).
        retiming (str or None): the re-timer of its env; ``None``: the delay-free env.
        state_key (nested key): the actor's and critics' input.
        valid_key (nested key or None): the flag under which it acts and stores frames (no-ops
            otherwise); ``None``: always.
        with_reward (bool): its env's re-timer writes the reward and terminated flag carried by
            the used state, and it learns from them (:func:`fresh_reward`, and the stream's
            ``terminated``) instead of the env's.

    Examples:
        >>> from lazy_torchrl.training import SAC_VARIANTS
        >>> SAC_VARIANTS["normal"].valid_key
        ('ordered', 'fresh')
    """

    name: str
    retiming: str | None
    state_key: object
    valid_key: object
    with_reward: bool = False


#: the variants of ``recipes/sac.py`` by name
SAC_VARIANTS = {
    v.name: v
    for v in (
        SACVariant("delay_free", None, "observation", None),
        SACVariant("normal", "ordered", ("ordered", "observation"), ("ordered", "fresh"), with_reward=True),
        SACVariant("lazy_augmented", "lazy", ("lazy", "augmented"), ("lazy", "valid")),
    )
}


def sac_variant(name: str) -> SACVariant:
    """The variant called ``name``; a ``ValueError`` naming the choices otherwise.

    Examples:
        >>> from lazy_torchrl.training import sac_variant
        >>> sac_variant("lazy_augmented").state_key
        ('lazy', 'augmented')
    """
    if name not in SAC_VARIANTS:
        raise ValueError(f"variant must be one of {sorted(SAC_VARIANTS)}, got variant={name!r}.")
    return SAC_VARIANTS[name]


def fresh_reward(batch: TensorDictBase) -> TensorDictBase:
    """The normal agent's reward: the packet reward of the state first used at the next step.

    Writes ``("next", "ordered", "fresh_reward")`` = ``("next", "ordered", "reward")`` where
    ``("next", "ordered", "fresh")`` is set, else 0 (the re-timer holds the last packet's reward
    while no new state arrives; the naive agent receives nothing then).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from lazy_torchrl.training.sac_variants import fresh_reward
        >>> td = TensorDict({("next", "ordered", "reward"): torch.tensor([[2.0], [3.0]]),
        ...                  ("next", "ordered", "fresh"): torch.tensor([[True], [False]])}, [2])
        >>> fresh_reward(td)["next", "ordered", "fresh_reward"].squeeze(-1).tolist()
        [2.0, 0.0]
    """
    reward = batch.get(("next", "ordered", "reward"))
    fresh = batch.get(("next", "ordered", "fresh"))
    batch.set(("next", *FRESH_REWARD_KEY), reward * fresh)
    return batch


def make_sac_variant_agent(variant: str | SACVariant, env: EnvBase, **sac_kwargs) -> Agent:
    """The SAC agent of ``variant`` (see :data:`SAC_VARIANTS`) for an env built for it.

    Args:
        variant (str or SACVariant): ``"delay_free"``, ``"normal"`` or ``"lazy_augmented"``.
        env (EnvBase): an unbatched env with the variant's re-timer (``make_env(..., variant.retiming,
            with_reward=variant.with_reward)``).

    Keyword Args:
        sac_kwargs: passed to :func:`make_sac_agent` (``hidden``, ``alpha_init``, ``gamma``, ...).

    Examples:
        >>> from lazy_torchrl.training import make_env, make_sac_variant_agent
        >>> env = make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 3}, retiming="ordered", with_reward=True)
        >>> agent = make_sac_variant_agent("normal", env, hidden=(16,))
        >>> ("next", "ordered", "fresh_reward") in agent.buffer_keys, "observation" in agent.buffer_keys
        (True, False)
        >>> agent.loss.tensor_keys.terminated, ("next", "terminated") in agent.buffer_keys
        (('ordered', 'terminated'), False)
    """
    if isinstance(variant, str):
        variant = sac_variant(variant)
    agent = make_sac_agent(env, actor_key=variant.state_key, critic_key=variant.state_key, **sac_kwargs)
    if variant.with_reward:
        agent.loss.set_keys(reward=FRESH_REWARD_KEY, terminated=STREAM_TERMINATED_KEY)
        agent.prepare = fresh_reward
    return agent
