"""Fixtures shared across the test folders."""

from __future__ import annotations

import multiprocessing

import pytest
import torch

from tests._launcher import PRELOAD

# Worker processes (ParallelEnv's, the collectors') start from a fork server that imported torch, TorchRL and
# MuJoCo once, instead of a fresh interpreter each ("spawn", TorchRL's default): the same pickled env factories and
# transforms reach them, without 3-5 s of imports per worker. TorchRL uses a start method set this way.
multiprocessing.set_forkserver_preload(PRELOAD)
multiprocessing.set_start_method("forkserver", force=True)


class _OneThreadPerWorker:
    """Every test of an xdist worker (``-n 2``), doctests too, starts on one torch thread: two workers of two
    threads each on the 2-core machine make every small matmul far slower (``one_thread`` for every test).
    Set again before each test: closing a ``ParallelEnv`` gives this process its threads back."""

    @pytest.hookimpl(tryfirst=True)
    def pytest_runtest_setup(self, item):
        if torch.get_num_threads() != 1:
            torch.set_num_threads(1)


def pytest_configure(config):
    if hasattr(config, "workerinput"):  # an xdist worker
        config.pluginmanager.register(_OneThreadPerWorker(), "one_thread_per_xdist_worker")


@pytest.fixture
def one_thread():
    """One torch thread: two threads on this shared 2-core machine make small matmuls far slower."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
