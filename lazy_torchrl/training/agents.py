"""Agent factories: the networks, loss and update step a recipe trains.

:func:`make_sac_agent` builds an actor ``π(a | x)`` on ``actor_key`` and twin critics
``Q(s, a)`` on ``critic_key``, trained by :class:`~lazy_torchrl.objectives.BPQLLoss`. With
``actor_key=("lazy", "augmented")`` and ``critic_key="observation"`` that is BPQL (the beta critic
sees the true state); with both keys equal it is plain SAC on that input (delay-free SAC on
``"observation"``, lazy-augmented SAC on ``("lazy", "augmented")``), since BPQL's equations
reduce to SAC's when the critic and the actor read the same input. Under action delays the loss
learns from another stream than the policy acts on (``loss_actor_key``) and the critic from the
applied action (``stored_action_key``; ``docs/action_delays.md``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase

from ..objectives import BPQLLoss, BPQLUpdater, make_bpql_modules

__all__ = ["Agent", "make_sac_agent", "resolve_device", "store_action"]


def resolve_device(device) -> torch.device:
    """``device`` (``"cpu"``, ``"cuda"``, ``"cuda:1"``, a ``torch.device``) checked to exist here.

    Examples:
        >>> from lazy_torchrl.training import resolve_device
        >>> resolve_device("cpu")
        device(type='cpu')
        >>> resolve_device("gpu")
        Traceback (most recent call last):
        ...
        ValueError: device must be cpu, cuda or cuda:<index>, got device='gpu'
    """
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError):
        raise ValueError(f"device must be cpu, cuda or cuda:<index>, got device={device!r}") from None
    if dev.type not in ("cpu", "cuda"):
        raise ValueError(f"device must be cpu, cuda or cuda:<index>, got device={device!r}")
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(
                f"device={device!r}, but CUDA is not available on this machine (torch {torch.__version__})"
            )
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ValueError(f"device={device!r}, but this machine has {torch.cuda.device_count()} CUDA device(s)")
    return dev


def store_action(key, batch: TensorDictBase, *, action_key="action") -> TensorDictBase:
    """``batch`` (a shallow copy) with ``action_key`` replaced by ``batch[key]``.

    An :attr:`Agent.prepare`: under action delays the frames are stored with the action the env
    applied at their step (``("actuator", "action")``), which the critic pairs with the state,
    instead of the action the policy sent then.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from lazy_torchrl.training import store_action
        >>> batch = TensorDict({"action": torch.ones(2, 1), ("actuator", "action"): torch.zeros(2, 1)}, [2])
        >>> store_action(("actuator", "action"), batch)["action"].tolist(), batch["action"].tolist()
        ([[0.0], [0.0]], [[1.0], [1.0]])
    """
    out = batch.clone(False)
    out.set(action_key, batch.get(key))
    return out


@dataclass
class Agent:
    """What the trainer needs from an algorithm: a policy, an update step, state to checkpoint.

    A recipe hands ``policy`` to the collector and the trainer, ``buffer_keys`` (and, where
    present, ``sampler`` and ``prepare(batch)``) to the replay buffer, and the agent itself to
    :class:`~lazy_torchrl.training.OffPolicyTrainer` as its updater (``step(batch)``,
    ``state_dict()``/``load_state_dict()``). Other algorithms provide the same attributes.

    Args:
        policy: the stochastic acting policy (deterministic under ``ExplorationType.DETERMINISTIC``).
        loss (BPQLLoss): the loss module (networks, targets, temperature).
        updater (BPQLUpdater): one gradient step per call of :meth:`step`.
        prepare (callable, optional): applied to every collected batch before it is stored, to
            derive keys the loss reads (e.g. the normal SAC agent's reward). Defaults to none.
        stored_keys (sequence of nested keys, optional): the keys to store; defaults to the
            loss's ``in_keys``.
        sampler (Sampler, optional): the replay buffer's sampler; defaults to uniform frames.

    Examples:
        >>> from lazy_torchrl.training import make_env, make_sac_agent
        >>> agent = make_sac_agent(make_env("InvertedPendulum-v5"), actor_key="observation", hidden=(8,))
        >>> sorted(k for k in agent.buffer_keys if isinstance(k, str))
        ['action', 'observation']
    """

    policy: torch.nn.Module
    loss: BPQLLoss
    updater: BPQLUpdater
    prepare: Callable | None = None
    stored_keys: Sequence | None = None
    sampler: object = None

    @property
    def buffer_keys(self) -> list:
        """The keys the loss reads: the only ones the replay buffer stores."""
        return list(self.loss.in_keys if self.stored_keys is None else self.stored_keys)

    def step(self, batch):
        return self.updater.step(batch)

    def state_dict(self) -> dict:
        return {"loss": self.loss.state_dict(), "updater": self.updater.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.loss.load_state_dict(state["loss"])
        self.updater.load_state_dict(state["updater"])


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
        >>> from lazy_torchrl.training import make_env, make_sac_agent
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
