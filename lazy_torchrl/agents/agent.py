"""What a recipe trains: an :class:`Agent` (acting policy, replay keys, update step, checkpoint state).

The agent factories build one (:func:`~lazy_torchrl.agents.make_sac_agent`,
:func:`~lazy_torchrl.agents.make_dcac_agent`, :func:`~lazy_torchrl.agents.make_delayed_sac_agent`);
:func:`store_action` is the ``prepare`` of an agent that stores another action than the sent one, and
:func:`resolve_device` checks the device the networks go to.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase

from ..objectives import BPQLLoss, BPQLUpdater

__all__ = ["Agent", "resolve_device", "store_action"]


def resolve_device(device) -> torch.device:
    """``device`` (``"cpu"``, ``"cuda"``, ``"cuda:1"``, a ``torch.device``) checked to exist here.

    Examples:
        >>> from lazy_torchrl.agents import resolve_device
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
        >>> from lazy_torchrl.agents import store_action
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
    :class:`~lazy_torchrl.trainers.OffPolicyTrainer` as its updater (``step(batch)``,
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
        >>> from lazy_torchrl.agents import make_sac_agent
        >>> from lazy_torchrl.envs import make_env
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
