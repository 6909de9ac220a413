"""SAC and BPQL agents: :func:`make_sac_agent`, and the SAC baselines of the paper as data.

:func:`make_sac_agent` builds an actor ``π(a | x)`` on ``actor_key`` and twin critics
``Q(s, a)`` on ``critic_key``, trained by :class:`~lazy_torchrl.objectives.BPQLLoss`. With
``actor_key=("lazy", "augmented")`` and ``critic_key="observation"`` that is BPQL (the beta critic
sees the true state); with both keys equal it is plain SAC on that input (delay-free SAC on
``"observation"``, lazy-augmented SAC on ``("lazy", "augmented")``), since BPQL's equations
reduce to SAC's when the critic and the actor read the same input. Under action delays the loss
learns from another stream than the policy acts on (``loss_actor_key``) and the critic from the
applied action (``stored_action_key``; ``docs/action_delays.md``).

The SAC baselines (:data:`SAC_VARIANTS`, :func:`make_sac_variant_agent`): what each agent sees,
when it acts, what it learns from. Each variant is plain SAC (:func:`~lazy_torchrl.agents.make_sac_agent` with the actor and the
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

from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial

from tensordict import TensorDictBase
from torchrl.envs import EnvBase

from ..modules.actors import make_bpql_modules
from ..objectives import BPQLLoss, BPQLUpdater
from .agent import Agent, resolve_device, store_action

__all__ = ["SAC_VARIANTS", "SACVariant", "fresh_reward", "make_sac_agent", "make_sac_variant_agent", "sac_variant"]


def make_sac_agent(
    env: EnvBase,
    *,
    actor_key=("lazy", "augmented"),
    critic_key="observation",
    hidden: Sequence[int] = (256, 256),
    alpha_init: float | None = None,
    fixed_alpha: bool = False,
    target_entropy="auto",
    gamma: float = 0.99,
    lr: float = 3e-4,
    target_eps: float = 0.995,
    compile: bool = False,
    on_nonfinite: str = "error",
    device="cpu",
    loss_actor_key=None,
    stored_action_key="action",
) -> Agent:
    """Actor on ``actor_key``, twin critics on ``critic_key``, BPQL/SAC loss, one-call update.

    Args:
        env (EnvBase): an unbatched env with the keys (its specs give the sizes).

    Keyword Args:
        actor_key, critic_key (nested key): the actor's and critics' state inputs.
        hidden (sequence of int): MLP hidden sizes (paper: 256-256).
        alpha_init, fixed_alpha, target_entropy: the temperature (see ``BPQLLoss``): tuned to
            ``target_entropy`` from ``alpha_init`` (default 1.0), or with ``fixed_alpha=True`` kept
            at ``alpha_init`` (default 0.2, the paper's).
        gamma (float): discount. lr (float): Adam learning rate. target_eps (float): SoftUpdate decay.
        compile (bool): ``torch.compile`` the update's hand-written gradients
            (``BPQLUpdater(compile=True)``): about 10 s to compile on the first update, then about
            10% faster at HalfCheetah sizes on this 2-core CPU (``benchmarks/update_speed.py``);
            off by default, since the default job's updates are a fraction of its time.
        on_nonfinite (str): ``"error"`` (default), ``"skip"`` or ``"ignore"``: what an update with a
            non-finite loss or gradient does (``BPQLUpdater(on_nonfinite=...)``).
        device: where the networks, targets, temperature and optimizer state live and the
            updates run (``"cpu"``, default, or ``"cuda"``): :func:`resolve_device`.
        loss_actor_key (nested key, optional): where the loss reads the actor's input
            (``loss.set_keys(augmented=...)``), an observation of ``actor_key``'s size. Defaults to
            ``actor_key``. Under action delays the policy acts on ``("lazy", "augmented")`` and the
            loss learns from ``("total", "augmented")``.
        stored_action_key (nested key, optional): the action the critic learns from: stored under
            ``"action"`` by :attr:`Agent.prepare` (:func:`store_action`). Defaults to ``"action"``
            (the policy's); under action delays ``("actuator", "action")``, the applied one.

    Examples:
        >>> from lazy_torchrl.agents import make_sac_agent
        >>> from lazy_torchrl.envs import make_env
        >>> env = make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 2})
        >>> agent = make_sac_agent(env, hidden=(32, 32))
        >>> agent.updater.uses_fused, ("next", "lazy", "augmented") in agent.buffer_keys
        (True, True)
    """
    specs = env.observation_spec
    loss_actor_key = actor_key if loss_actor_key is None else loss_actor_key
    for name, key in (("actor_key", actor_key), ("critic_key", critic_key), ("loss_actor_key", loss_actor_key)):
        if key not in specs.keys(True, True):
            raise ValueError(f"{name}: {key!r} is not an observation of the env.")
    if specs[loss_actor_key].shape[-1] != specs[actor_key].shape[-1]:
        raise ValueError(
            f"loss_actor_key: {loss_actor_key!r} has {specs[loss_actor_key].shape[-1]} values, actor_key {actor_key!r} "
            f"{specs[actor_key].shape[-1]}: the actor reads both."
        )
    if stored_action_key != "action" and stored_action_key not in specs.keys(True, True):
        raise ValueError(f"stored_action_key: {stored_action_key!r} is not an observation of the env.")
    actor, qvalue = make_bpql_modules(
        specs[critic_key].shape[-1],
        specs[actor_key].shape[-1],
        env.action_spec,
        hidden=tuple(hidden),
        augmented_key=actor_key,
        observation_key=critic_key,
    )
    loss = BPQLLoss(actor, qvalue, alpha_init=alpha_init, fixed_alpha=fixed_alpha, target_entropy=target_entropy)
    if loss_actor_key != actor_key:
        loss.set_keys(augmented=loss_actor_key)
    loss.make_value_estimator(gamma=gamma)
    loss.to(resolve_device(device))  # before the updater builds its optimizer and fast-path plan
    updater = BPQLUpdater(loss, eps=target_eps, lr=lr, compile=bool(compile), on_nonfinite=on_nonfinite)
    prepare = None if stored_action_key == "action" else partial(store_action, stored_action_key)
    return Agent(policy=actor, loss=loss, updater=updater, prepare=prepare)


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
        >>> from lazy_torchrl.agents import SAC_VARIANTS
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
        >>> from lazy_torchrl.agents import sac_variant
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
        >>> from lazy_torchrl.agents.sac import fresh_reward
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
        >>> from lazy_torchrl.agents import make_sac_variant_agent
        >>> from lazy_torchrl.envs import make_env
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
