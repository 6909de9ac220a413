"""Run a recipe script as a command, from a process that has already imported the package.

The recipe tests start ``python recipes/<script>.py ...`` dozens of times; a fresh interpreter spends
3-5 s of each start importing torch, TorchRL, MuJoCo and Hydra. :func:`run` and :class:`Started` give the
same process semantics -- a separate process with its own pid and session, its own file descriptors 1
and 2 (captured), ``sys.argv``, working directory and exit status, killable with ``SIGKILL`` together
with its ``ParallelEnv`` workers -- but fork it from a ``multiprocessing`` fork server that imported
those modules once (``set_forkserver_preload``). A command that is not ``<this python> <script>.py``
runs through :mod:`subprocess` unchanged, and so does everything when ``LAZY_TORCHRL_TESTS_FRESH=1``
(a fresh interpreter per start, as a user's shell gives). ``tests/test_packaging.py`` starts the
README's commands in fresh interpreters either way.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import runpy
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["Started", "run"]

#: what the fork server imports once; each forked run finds them in ``sys.modules``
PRELOAD = [
    "torch",
    "tensordict",
    "torchrl.envs",
    "torchrl.collectors",
    "torchrl.data",
    "torchrl.objectives",
    "gymnasium.envs.mujoco",
    "hydra",
    "omegaconf",
    "lazy_torchrl",
    "lazy_torchrl.agents",
    "lazy_torchrl.trainers",
    "lazy_torchrl.collectors",
]

_CONTEXT = None


def _fresh() -> bool:
    return os.environ.get("LAZY_TORCHRL_TESTS_FRESH", "") == "1"


def _context():
    global _CONTEXT
    if _CONTEXT is None:
        _CONTEXT = multiprocessing.get_context("forkserver")
        _CONTEXT.set_forkserver_preload(PRELOAD)
    return _CONTEXT


def _forkable(command) -> bool:
    command = [str(c) for c in command]
    return not _fresh() and len(command) >= 2 and command[0] == sys.executable and command[1].endswith(".py")


def _main(script: str, args: list[str], cwd: str, env: dict | None, out: str, err: str) -> None:
    """The forked child: a new session, fds 1 and 2 on ``out``/``err``, then ``script`` as ``__main__``."""
    os.setsid()
    for fd, path in ((1, out), (2, err)):
        f = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
        os.dup2(f, fd)
        os.close(f)
    if env is not None:
        os.environ.clear()
        os.environ.update(env)
    os.chdir(cwd)
    sys.argv = [script, *args]
    sys.path.insert(0, str(Path(script).parent))  # as `python script.py` does
    try:
        runpy.run_path(script, run_name="__main__")
    finally:
        sys.stdout.flush()
        sys.stderr.flush()


class Started:
    """A started command: ``poll()``, ``wait()``, ``kill_group()``, ``returncode``, and its outputs once it ended.

    Args:
        command: ``[sys.executable, script, *args]`` (forked from the fork server) or any other command
            (:class:`subprocess.Popen`).
        cwd: its working directory.
        env: its environment (``None``: this process's).
    """

    def __init__(self, command, cwd, env=None):
        command = [str(c) for c in command]
        self._dir = tempfile.TemporaryDirectory(prefix="launch_")
        self._out, self._err = (os.path.join(self._dir.name, n) for n in ("stdout", "stderr"))
        self._proc = self._popen = None
        if _forkable(command):
            self._proc = _context().Process(
                target=_main, args=(command[1], command[2:], str(cwd), env, self._out, self._err), daemon=False
            )
            self._proc.start()
            self.pid = self._proc.pid
        else:
            with open(self._out, "wb") as out, open(self._err, "wb") as err:
                self._popen = subprocess.Popen(
                    command, cwd=cwd, env=env, stdout=out, stderr=err, start_new_session=True
                )
            self.pid = self._popen.pid

    @property
    def returncode(self) -> int | None:
        """The exit status (negative: killed by that signal), ``None`` while it runs."""
        if self._proc is not None:
            return self._proc.exitcode
        return self._popen.poll()

    def poll(self) -> int | None:
        """:attr:`returncode`."""
        return self.returncode

    def wait(self, timeout: float) -> int:
        """Wait at most ``timeout`` seconds for it to end; on timeout kill it and raise ``TimeoutExpired``."""
        if self._proc is not None:
            self._proc.join(timeout)
        else:
            with contextlib.suppress(subprocess.TimeoutExpired):
                self._popen.wait(timeout)
        if self.returncode is None:
            self.kill_group()
            raise subprocess.TimeoutExpired(str(self.pid), timeout)
        return self.returncode

    def kill_group(self) -> None:
        """SIGKILL it and the processes it started (its session's process group)."""
        try:
            os.killpg(self.pid, signal.SIGKILL)
        except ProcessLookupError:
            return
        deadline = time.time() + 30
        while self.returncode is None and time.time() < deadline:
            time.sleep(0.01)

    @property
    def stdout(self) -> str:
        """What it wrote to fd 1 so far."""
        return Path(self._out).read_text(errors="replace")

    @property
    def stderr(self) -> str:
        """What it wrote to fd 2 so far."""
        return Path(self._err).read_text(errors="replace")


def run(command, *, cwd, timeout: float = 300, env: dict | None = None) -> subprocess.CompletedProcess:
    """``subprocess.run(command, capture_output=True, text=True, timeout=timeout, cwd=cwd, env=env)``, a recipe
    script forked from the fork server (see the module docstring)."""
    started = Started(command, cwd, env)
    code = started.wait(timeout)
    return subprocess.CompletedProcess([str(c) for c in command], code, started.stdout, started.stderr)
