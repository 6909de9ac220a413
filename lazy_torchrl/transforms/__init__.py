"""TorchRL transforms that delay observations (:class:`RandomDelay`) and re-time them for an agent.

* :class:`RandomDelay` -- packets of state, reward and terminated flag arrive after random delays.
* :class:`LazyRetiming` -- the lazy agent: uses ``s_{t-o_max}`` at every step (constant delay).
* :class:`OrderedRetiming` -- uses arrived states in generation order, one per step.
* :class:`UnorderedRetiming` -- uses the most recently arrived state.
"""
from ._retiming import Retiming
from .lazy import LazyRetiming
from .ordered import OrderedRetiming
from .random_delay import INBOX_KEYS, RandomDelay
from .unordered import UnorderedRetiming

__all__ = ["RandomDelay", "INBOX_KEYS", "Retiming", "LazyRetiming", "OrderedRetiming", "UnorderedRetiming"]
