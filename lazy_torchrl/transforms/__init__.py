"""TorchRL transforms that delay observations (:class:`RandomDelay`) and re-time them for an agent.

* :class:`RandomDelay` -- packets of state, reward and terminated flag arrive after random delays.
* :class:`Retiming` -- the core of the re-timers: received packets kept by age, one rule choosing.
* :class:`LazyRetiming` -- the lazy agent: uses ``s_{t-o_max}`` at every step (constant delay);
  with ``o_max="auto"`` it estimates the bound (:mod:`~lazy_torchrl.transforms.bound`), with
  ``on_missing`` it holds or predicts the states that did not arrive in time.
* :class:`OrderedRetiming` -- uses arrived states in generation order, one per step.
* :class:`UnorderedRetiming` -- uses arrived states in arrival order (or the latest arrival).
* :class:`NewestRetiming` -- uses the newest-generated state that has arrived (rlrd, DC/AC).
* :class:`RandomActionDelay` -- actions reach the actuator after random delays; it applies the newest.
* :class:`LazyActuation` -- applies every action exactly ``a_max`` steps after it was sent.
* :class:`HoldTerminal`, :class:`DelayedDone` -- rlrd's delayed ``done``: the episode ends when the
  re-timed stream shows the terminal state.
* :func:`check_delay_faults` -- raise the faults (lost packets) that the transforms deferred on an accelerator.

The state of every transform lives in torch buffers on the env's device (``docs/device_core.md``).
"""

from ._retiming import Retiming
from ._state import check_delay_faults
from .action_delay import RandomActionDelay
from .delayed_done import DelayedDone, HoldTerminal
from .lazy import ON_MISSING, LazyRetiming
from .lazy_actuation import ACTUATOR_KEYS, LazyActuation
from .newest import NewestRetiming
from .ordered import OrderedRetiming
from .random_delay import INBOX_KEYS, RandomDelay
from .unordered import UNORDERED_ORDERS, UnorderedRetiming

__all__ = [
    "ACTUATOR_KEYS",
    "INBOX_KEYS",
    "ON_MISSING",
    "UNORDERED_ORDERS",
    "DelayedDone",
    "HoldTerminal",
    "LazyActuation",
    "LazyRetiming",
    "NewestRetiming",
    "OrderedRetiming",
    "RandomActionDelay",
    "RandomDelay",
    "Retiming",
    "UnorderedRetiming",
    "check_delay_faults",
]
