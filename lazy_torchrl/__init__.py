"""lazy_torchrl: TorchRL components for reinforcement learning with random observation delays.

Delay models (:mod:`lazy_torchrl.delays`) draw a delay for every generated state;
:class:`RandomDelay` turns states into delayed packets; the re-timers :class:`LazyRetiming`,
:class:`OrderedRetiming`, :class:`UnorderedRetiming` and :class:`NewestRetiming` decide which arrived
state an agent uses; :class:`RandomActionDelay` and :class:`LazyActuation` delay the actions.
Losses (:mod:`lazy_torchrl.objectives`): :class:`BPQLLoss` and :class:`DCACLoss`, with their updaters;
networks (:mod:`lazy_torchrl.modules`): the actors and critics, delayed-SAC's :class:`ForwardModel`.
What the recipes (``recipes/*.py``) put together, one package each: the delayed envs
(:mod:`lazy_torchrl.envs`), the replay buffer (:mod:`lazy_torchrl.data`), the collector
(:mod:`lazy_torchrl.collectors`), the agents (:mod:`lazy_torchrl.agents`) and the training loop,
checkpoints, logs and playback (:mod:`lazy_torchrl.trainers`).
"""

from .delays import (
    LOST,
    CategoricalDelay,
    ConstantDelay,
    DelayDistribution,
    LossyDelay,
    MarkovModulatedDelay,
    TraceDelay,
    TruncatedGeometricDelay,
    UniformDelay,
)
from .modules import ForwardModel, ModelRolloutPolicy
from .objectives import BPQLLoss, BPQLUpdater, DCACLoss, DCACUpdater
from .transforms import (
    LazyActuation,
    LazyRetiming,
    NewestRetiming,
    OrderedRetiming,
    RandomActionDelay,
    RandomDelay,
    Retiming,
    UnorderedRetiming,
)

__version__ = "0.1.0"  # the one version source: pyproject.toml reads it ([tool.setuptools.dynamic])

__all__ = [
    "LOST",
    "BPQLLoss",
    "BPQLUpdater",
    "CategoricalDelay",
    "ConstantDelay",
    "DCACLoss",
    "DCACUpdater",
    "DelayDistribution",
    "ForwardModel",
    "LazyActuation",
    "LazyRetiming",
    "LossyDelay",
    "MarkovModulatedDelay",
    "ModelRolloutPolicy",
    "NewestRetiming",
    "OrderedRetiming",
    "RandomActionDelay",
    "RandomDelay",
    "Retiming",
    "TraceDelay",
    "TruncatedGeometricDelay",
    "UniformDelay",
    "UnorderedRetiming",
]
