"""Replay data for delayed-RL frames: the buffer, its storage (each state and action stored once), samplers.

* :func:`make_replay_buffer` (``replay``): a :class:`DelayReplayBuffer` that stores only the valid
  frames' loss keys, checked finite, counted in :class:`StoreCounts`, with a per-frame
  :data:`EPISODE_KEY`;
* :class:`HistoryStorage`: a TorchRL ``LazyTensorStorage`` written with whole collected batches
  (:meth:`HistoryStorage.extend_frames`) that rebuilds states, actions and the re-timed vectors
  (``("lazy", "augmented")`` and the other streams') of every sampled row from a per-worker
  history of states and actions, bit for bit.
* :class:`Stream`: the layout of one re-timed stream (prefix, ``o_max``, action slots, age).
* :class:`FrameHistory` (:mod:`lazy_torchrl.data.history`): the per-worker rings behind it.
* :class:`WindowSampler` (``samplers``): windows of consecutive frames of one episode (DC/AC).
"""

from .history import FrameHistory
from .replay import EPISODE_KEY, DelayReplayBuffer, StoreCounts, make_replay_buffer
from .samplers import WindowSampler
from .storage import HistoryStorage
from .streams import Stream

__all__ = [
    "EPISODE_KEY",
    "DelayReplayBuffer",
    "FrameHistory",
    "HistoryStorage",
    "StoreCounts",
    "Stream",
    "WindowSampler",
    "make_replay_buffer",
]
