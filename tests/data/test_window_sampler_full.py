"""``WindowSampler(partial=False)``, rlrd's full windows: every window holds ``window`` consecutive frames
of one episode; none crosses an episode end (the windows are cleared there) and an episode shorter than
the window gives none; ``partial=True`` (the default) starts a window at every frame instead."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from lazy_torchrl.data import EPISODE_KEY, WindowSampler

#: episodes of 5, 2, 7 and 3 frames, stored in order; "t" is the storage position
EPISODES = [5, 2, 7, 3]


def _buffer(window: int, partial: bool, batch_windows: int = 64) -> TensorDictReplayBuffer:
    ids = torch.cat([torch.full((n,), i) for i, n in enumerate(EPISODES)])
    rb = TensorDictReplayBuffer(
        storage=LazyTensorStorage(100),
        sampler=WindowSampler(window, partial=partial),
        batch_size=window * batch_windows,
    )
    rb.extend(TensorDict({EPISODE_KEY: ids, "t": torch.arange(ids.numel())}, [ids.numel()]))
    return rb


def test_full_windows_start_only_where_a_whole_window_fits_in_the_episode():
    rb = _buffer(3, partial=False)
    # episode 0: positions 0-4 -> starts 0, 1, 2; episode 1 (2 frames): none; episode 2: 7-13 -> 7..11; 3: 14-16 -> 14
    assert rb.sampler.starts(rb.storage).tolist() == [0, 1, 2, 7, 8, 9, 10, 11, 14]


@pytest.mark.parametrize("window", [2, 3, 5])
def test_no_full_window_crosses_an_episode_end(window):
    torch.manual_seed(0)
    rb = _buffer(window, partial=False)
    sample = rb.sample()
    episodes = sample[EPISODE_KEY].view(-1, window)
    t = sample["t"].view(-1, window)
    assert bool((episodes == episodes[:, :1]).all())  # one episode per window
    assert bool((t[:, 1:] - t[:, :-1] == 1).all())  # consecutive frames
    assert bool(sample["collector", "mask"].all())  # full: nothing masked
    lengths = torch.tensor(EPISODES)[episodes[:, 0]]
    assert bool((lengths >= window).all())  # an episode shorter than the window gives none


def test_partial_windows_start_everywhere_and_are_masked_at_the_episode_end():
    torch.manual_seed(0)
    rb = _buffer(3, partial=True)
    assert rb.sampler.starts(rb.storage).tolist() == list(range(sum(EPISODES)))
    sample = rb.sample()
    episodes, mask = sample[EPISODE_KEY].view(-1, 3), sample["collector", "mask"].view(-1, 3)
    t = sample["t"].view(-1, 3)
    own = (episodes == episodes[:, :1]) & (t == t[:, :1] + torch.arange(3))  # the window's own next frames
    assert bool((mask == own).all())  # the mask flags them (the storage's end repeats its last frame)
    assert not bool(mask.all())  # some windows were cut at their episode's end


def test_no_full_window_yet_is_an_error_naming_the_window():
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10), sampler=WindowSampler(4, partial=False), batch_size=8)
    rb.extend(TensorDict({EPISODE_KEY: torch.tensor([0, 0, 1, 1, 1]), "t": torch.arange(5)}, [5]))
    with pytest.raises(RuntimeError, match="no stored window of 4 consecutive frames"):
        rb.sample()
