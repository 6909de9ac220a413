"""lazy_torchrl: TorchRL components for reinforcement learning with random observation delays.

Delay models (:mod:`lazy_torchrl.delays`) draw a delay for every generated state;
:class:`RandomDelay` turns states into delayed packets; the re-timers :class:`LazyRetiming`,
:class:`OrderedRetiming` and :class:`UnorderedRetiming` decide which arrived state an agent uses.
"""
from .delays import (
    CategoricalDelay,
    ConstantDelay,
    DelayDistribution,
    MarkovModulatedDelay,
    TraceDelay,
    TruncatedGeometricDelay,
    UniformDelay,
)
from .transforms import LazyRetiming, OrderedRetiming, RandomDelay, Retiming, UnorderedRetiming

__version__ = "0.1.0"

__all__ = [
    "DelayDistribution",
    "ConstantDelay",
    "UniformDelay",
    "CategoricalDelay",
    "TruncatedGeometricDelay",
    "TraceDelay",
    "MarkovModulatedDelay",
    "RandomDelay",
    "Retiming",
    "LazyRetiming",
    "OrderedRetiming",
    "UnorderedRetiming",
]
