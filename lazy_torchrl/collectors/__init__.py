"""Collection: :func:`make_collector`, a TorchRL collector that writes the replay buffer, behind the
:class:`~lazy_torchrl.modules.WarmupPolicy` no-op mask (in this process, or in a process of its own)."""

from .collector import make_collector

__all__ = ["make_collector"]
