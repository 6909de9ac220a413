"""Collection: :func:`make_collector`, a TorchRL collector that writes the replay buffer, behind the
:class:`~lazy_torchrl.modules.WarmupPolicy` no-op mask (in this process, or in a process of its own),
and :class:`OverlapCollector`, the overlap mode's process collecting the next batch on a fixed schedule."""

from .collector import COLLECTOR_MODES, make_collector
from .overlap import OverlapCollector, policy_weights

__all__ = ["COLLECTOR_MODES", "OverlapCollector", "make_collector", "policy_weights"]
