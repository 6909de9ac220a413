"""Replay samplers: :class:`WindowSampler`, windows of consecutive frames of one trajectory (DC/AC's batches).

By default every stored frame starts a window with the same probability, a window that reaches
the end of its episode being cut there by a mask; the trajectory id is the per-frame episode id
the trainer writes (:data:`~lazy_torchrl.data.EPISODE_KEY`).

Why not ``SliceSampler(slice_len=K, traj_key=EPISODE_KEY, strict_length=True)``: it is correct
(checked: with a nested ``traj_key`` it cuts the storage wherever the id changes, so the runs of
one episode that are not adjacent in storage, as with several workers, are separate runs and no
slice crosses them), but it first draws a run uniformly and then a start in it, so a frame of a
10-frame run is drawn about 50 times as often as one of a 500-frame run, and with
``strict_length=True`` the last ``K − 1`` frames of every run never start a slice (with
``strict_length=False`` it returns ragged batches instead). It also rewrites
``("next", "truncated")`` to mark slice ends unless ``truncated_key=None``, and recomputes the
boundaries of the whole storage at every sample unless ``cache_values=True`` (meant for static
data); :class:`WindowSampler` recomputes them once per ``extend``.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase, unravel_key
from torchrl.data.replay_buffers.samplers import Sampler

from .replay import EPISODE_KEY

__all__ = ["WindowSampler"]


class WindowSampler(Sampler):
    """Samples windows of ``window`` consecutive stored frames of one trajectory, uniformly.

    A *run* is a maximal block of adjacent storage positions holding the same trajectory id;
    its frames are consecutive steps of one episode as long as they are stored in time order with
    none left out in between (the trainer stores only valid frames, and a re-timer's ``valid``
    flag stays True from the first usable state to the end of the episode). Runs of one id that
    are not adjacent in storage (an episode spread over two collection batches with several
    workers) are separate: no window crosses another id.

    With ``partial=True`` (default) every stored frame starts a window with the same probability
    (as frames are drawn in SAC); a window that reaches the end of its run holds frames of other
    runs after it, which the sampled data's ``mask_key`` entry flags False (the loss cuts the
    sub-trajectory there: bootstrapping stops at a terminated end and goes on at a truncated or
    cut one). With ``partial=False`` only full windows are drawn, uniformly, as rlrd's memory
    keeps them; the last ``window − 1`` frames of every run then never start a window. Windows do
    not wrap around the end of a full circular storage. ``sample(storage, batch_size)`` returns
    ``batch_size // window`` windows, flattened in order (reshape to ``[-1, window]``), drawn with
    replacement from the replay buffer's generator (torch's global RNG by default).

    Args:
        window (int): frames per window (``>= 1``).

    Keyword Args:
        traj_key (NestedKey, optional): the per-frame trajectory id. Defaults to :data:`EPISODE_KEY`.
        partial (bool, optional): also draw windows cut at the end of their run. Defaults to ``True``.
        mask_key (NestedKey, optional): where the sampled data flags the frames of each window's
            own run. Defaults to ``("collector", "mask")`` (the key TorchRL's ``SliceSampler`` uses
            for its padding mask).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> from lazy_torchrl.data import WindowSampler
        >>> rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100), sampler=WindowSampler(3, partial=False), batch_size=6)
        >>> ids = torch.tensor([0, 0, 0, 0, 1, 1, 2, 2, 2])  # full windows start at 0, 1 and 6
        >>> _ = rb.extend(TensorDict({("collector", "episode"): ids, "t": torch.arange(9)}, [9]))
        >>> rb.sampler.starts(rb.storage).tolist()
        [0, 1, 6]
        >>> t = rb.sample()["t"].view(-1, 3)  # 2 windows of 3 consecutive frames
        >>> set(t[:, 0].tolist()) <= {0, 1, 6}, bool((t[:, 1:] - t[:, :-1] == 1).all())
        (True, True)
        >>> rb.sampler.partial = True  # every frame starts a window; the mask cuts it at its run's end
        >>> rb.sampler.starts(rb.storage).tolist() == list(range(9))
        True
    """

    def __init__(self, window: int, *, traj_key=EPISODE_KEY, partial: bool = True, mask_key=("collector", "mask")):
        if isinstance(window, bool) or not isinstance(window, int) or window < 1:
            raise ValueError(f"window must be an integer >= 1, got window={window!r}")
        if not isinstance(partial, bool):
            raise TypeError(f"partial must be a bool, got partial={partial!r}")
        self.window = window
        self.traj_key = unravel_key(traj_key)
        self.partial = partial
        self.mask_key = unravel_key(mask_key)
        self._runs = None

    def extend(self, index) -> None:
        self._runs = None

    def add(self, index) -> None:
        self._runs = None

    def _empty(self) -> None:
        self._runs = None

    def _ids(self, storage) -> torch.Tensor:
        n = len(storage)
        data = getattr(storage, "_storage", None)
        if isinstance(data, TensorDictBase):
            ids = data.get(self.traj_key, None)
            ids = None if ids is None else ids[:n]
        else:
            ids = storage[:n].get(self.traj_key, None) if n else torch.zeros(0, dtype=torch.int64)
        if ids is None:
            raise KeyError(
                f"WindowSampler: the storage holds no {self.traj_key!r}; store the trainer's EPISODE_KEY "
                "(list it in the agent's buffer_keys)"
            )
        return ids.reshape(n, -1)[:, 0] if n else ids.reshape(0)

    def run_ends(self, storage) -> torch.Tensor:
        """For every stored position, the last position of its run (recomputed after every write)."""
        key = (id(storage), len(storage))
        if self._runs is None or self._runs[0] != key:
            ids = self._ids(storage)
            n = ids.shape[0]
            if n == 0:
                ends = torch.zeros(0, dtype=torch.int64)
            else:
                last = torch.cat([ids[1:] != ids[:-1], torch.ones(1, dtype=torch.bool)])  # a run ends here
                run = torch.cat([torch.zeros(1, dtype=torch.int64), last[:-1].long().cumsum(0)])
                ends = torch.nonzero(last).squeeze(-1)[run]
            self._runs = (key, ends)
        return self._runs[1]

    def starts(self, storage) -> torch.Tensor:
        """The storage positions that start a window (all of them with ``partial=True``)."""
        ends = self.run_ends(storage)
        positions = torch.arange(ends.shape[0])
        return positions if self.partial else positions[ends - positions + 1 >= self.window]

    def _sampleable_count(self, storage, batch_size: int) -> int:
        return int(self.starts(storage).numel()) if len(storage) else 0

    def sample(self, storage, batch_size: int) -> tuple[torch.Tensor, dict[str, Any]]:
        if batch_size % self.window:
            raise ValueError(f"batch_size={batch_size} must be a multiple of window={self.window}")
        if len(storage) == 0:
            raise RuntimeError("Cannot sample from an empty storage.")
        starts = self.starts(storage)
        if not starts.numel():
            raise RuntimeError(
                f"WindowSampler: no stored window of {self.window} consecutive frames of one episode yet "
                f"({len(storage)} frames stored); store more frames before sampling (optim.update_after)"
            )
        pick = starts[torch.randint(starts.numel(), (batch_size // self.window,), generator=self._rng)]
        index = pick.unsqueeze(-1) + torch.arange(self.window)
        mask = index <= self.run_ends(storage)[pick].unsqueeze(-1)
        index = index.clamp_max(len(storage) - 1).reshape(-1)
        return index, {self.mask_key: mask.reshape(-1)}

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._runs = None

    def dumps(self, path) -> None:  # everything is derived from the storage
        return None

    def loads(self, path) -> None:
        self._runs = None

    def __repr__(self) -> str:
        return f"{type(self).__name__}(window={self.window}, traj_key={self.traj_key!r}, partial={self.partial})"
