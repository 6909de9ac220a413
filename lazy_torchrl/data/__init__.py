"""Replay storage for delayed-RL frames: each state and action stored once.

* :class:`HistoryStorage`: a TorchRL ``LazyTensorStorage`` written with whole collected batches
  (:meth:`HistoryStorage.extend_frames`) that rebuilds states, actions and the re-timed vectors
  (``("lazy", "augmented")`` and the other streams') of every sampled row from a per-worker
  history of states and actions, bit for bit.
* :class:`Stream`: the layout of one re-timed stream (prefix, ``o_max``, action slots, age).
* :class:`FrameHistory` (:mod:`lazy_torchrl.data.history`): the per-worker rings behind it.
"""

from .history import FrameHistory
from .storage import HistoryStorage
from .streams import Stream

__all__ = ["FrameHistory", "HistoryStorage", "Stream"]
