"""Checkpoints of a run folder: atomic, verified, only the stored replay rows, and the final policy.

A checkpoint is a folder ``<run>/checkpoint`` holding

* ``state.pt``: what the trainer hands over (networks, targets, temperature, optimisers,
  counters, RNG states), written with :func:`torch.save` and read with
  ``torch.load(weights_only=True)``;
* ``buffer.pt``: the replay buffer's *stored rows* only (:func:`buffer_state_dict`), with its
  writer cursor, sampler state and capacity, restored into a buffer of the configured capacity
  (:func:`load_buffer_state_dict`);
* ``manifest.json``, written **last**: the size and sha256 of every other file and the progress
  counters the checkpoint records (``frames``, ``updates``, ``checkpoints``).

:func:`save_checkpoint` first checks the free space (the bytes to write are known), writes
``checkpoint.tmp`` with ordinary buffered I/O (a full disk raises ``OSError``, never SIGBUS as
memory-mapped writes do), then swaps it in: ``checkpoint`` becomes ``checkpoint.old``, the new
folder becomes ``checkpoint``, the old one is renamed to a ``checkpoint.trash-*`` name and removed.
Every failure before the swap leaves the previous checkpoint as it was. :func:`find_checkpoint`
returns the newest *complete* checkpoint (manifest present and every file verified), whichever of
``checkpoint``, ``checkpoint.old`` or ``checkpoint.tmp`` holds it (a kill during the swap can leave
the newest one in ``checkpoint.tmp``), ordered by the progress it records. A ``checkpoint.tmp``
without a manifest is an interrupted write and is skipped; anything else that does not verify (no
manifest in ``checkpoint``/``checkpoint.old``, a missing, truncated or altered file) raises
:class:`CheckpointError` naming the file and the run folder, and nothing is written.

What ``torchrl.checkpoint`` (TorchRL 0.14.1) gives and what is used of it:

* :class:`torchrl.checkpoint.GlobalRNGState` (Python, NumPy, torch CPU and accelerator RNGs):
  the trainer checkpoints the RNGs with it. :class:`torchrl.checkpoint.CheckpointError` is the base
  class of this module's :class:`CheckpointError`, so code catching TorchRL's error catches ours.
* Not used: ``Checkpoint.save`` stages and publishes atomically, but its manifest lists files
  without sizes or hashes and ``load`` reads whatever is there (flipped bytes load); a kill
  between its two renames leaves the checkpoint under hidden ``.<name>.stage-*``/``.backup-*``
  names that nothing looks for; its replay-buffer adapter (``DumpLoadCheckpointAdapter``) calls
  ``buffer.dumps``, which memory-maps the whole capacity (the SIGBUS on a full disk, and 120 MB
  for 699 stored frames). ``CheckpointRotation`` keeps ``keep_last`` folders named by step and
  silently skips one whose manifest does not read, where a damaged checkpoint must be an error.
  Hence the small writer/verifier here, with the trainer's folder names kept.

:func:`save_policy` writes ``policy.pt``: the acting policy's ``state_dict`` with its keys and the
run's resolved config, loadable with ``torch.load(weights_only=True)``.

:func:`write_atomic` is how every file of a run folder is written (``summary.json``, ``eval.csv``,
``learning_curve.png``, ``policy.pt``, a checkpoint's manifest): a temporary file in the same folder,
fsynced, then renamed over the file, so that a kill or a full disk never leaves a part of it; a
failed write raises an ``OSError`` naming the file. :func:`remove_trash` removes the
``checkpoint.trash-*`` folders a kill during a swap's cleanup can leave (the trainer calls it when a
run starts or resumes).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import shutil
import uuid
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, BinaryIO

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.checkpoint import CheckpointError as _TorchRLCheckpointError

__all__ = [
    "CheckpointError",
    "RunCheckpoint",
    "buffer_state_dict",
    "find_checkpoint",
    "has_checkpoint",
    "load_buffer_state_dict",
    "remove_trash",
    "save_checkpoint",
    "save_policy",
    "verify_checkpoint",
    "write_atomic",
]

MANIFEST = "manifest.json"
STATE = "state.pt"
BUFFER = "buffer.pt"
POLICY = "policy.pt"
#: the folder of a run's kept policies (``TrainerConfig.keep_policies``): ``<frames, 9 digits>.pt`` each
POLICIES = "policies"
_FORMAT = "lazy_torchrl.checkpoint"
_POLICY_FORMAT = "lazy_torchrl.policy"
#: the folders a checkpoint can be in, oldest first (the rank breaks ties of equal progress)
_FOLDERS = ("checkpoint.old", "checkpoint", "checkpoint.tmp")
#: free space asked for beyond the payload's bytes: the pickled structure and zip headers
_SLACK_BYTES = 1 << 20


class CheckpointError(_TorchRLCheckpointError):
    """A checkpoint cannot be written, found or read; the message names the file and the run folder.

    A subclass of :class:`torchrl.checkpoint.CheckpointError` (itself a ``RuntimeError``).

    Args:
        message (str): what went wrong and what was kept.

    Keyword Args:
        path (path, optional): the file or folder concerned.
        run_dir (path, optional): the run folder.

    Examples:
        >>> from lazy_torchrl.trainers.checkpoint import CheckpointError
        >>> err = CheckpointError("state.pt is truncated", path="run/checkpoint/state.pt", run_dir="run")
        >>> isinstance(err, RuntimeError), err.run_dir.name
        (True, 'run')
    """

    def __init__(self, message: str, *, path=None, run_dir=None):
        super().__init__(message)
        self.path = None if path is None else Path(path)
        self.run_dir = None if run_dir is None else Path(run_dir)


# -- the replay buffer: only the stored rows ------------------------------------------------------
def buffer_state_dict(buffer) -> dict[str, Any]:
    """The state of a ``TensorDictReplayBuffer`` over a ``LazyTensorStorage``, stored rows only.

    Holds the first ``len(buffer)`` storage rows (copies, so that saving them does not write the
    whole capacity), the storage's capacity, the writer's state (cursor, write count), the
    sampler's ``state_dict()`` and the buffer's own generator state, if it has one. For a
    :class:`~lazy_torchrl.data.HistoryStorage` (a storage with ``history_state_dict``) it also
    holds, under ``"history"``, the states and actions those rows are rebuilt from.

    Args:
        buffer (TensorDictReplayBuffer): the buffer.

    Returns:
        dict: plain tensors, ints and dicts (loads with ``torch.load(weights_only=True)``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> from lazy_torchrl.trainers.checkpoint import buffer_state_dict
        >>> rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1000))
        >>> _ = rb.extend(TensorDict({"x": torch.arange(6.0)}, [6]))
        >>> state = buffer_state_dict(rb)
        >>> state["rows"]["x"].shape, state["capacity"], state["writer"]["_cursor"]
        (torch.Size([6]), 1000, 6)
    """
    storage = buffer.storage
    n = len(storage)
    rows = {}
    if n:
        data = storage._storage  # the storage's TensorDict, of the full capacity
        if not isinstance(data, TensorDictBase):
            raise TypeError(f"buffer_state_dict needs a TensorDict storage, got {type(data).__name__}")
        rows = data[:n].clone().to_dict()  # a copy: a saved view would carry the whole capacity
    rng = getattr(buffer, "_rng", None)
    state = {
        "rows": rows,
        "len": n,
        "capacity": int(storage.max_size),
        "writer": buffer._writer.state_dict(),
        "sampler": buffer._sampler.state_dict(),
        "rng": None if rng is None else rng.get_state(),
    }
    history = getattr(storage, "history_state_dict", None)
    if history is not None:
        state["history"] = history()
    return state


def load_buffer_state_dict(buffer, state: Mapping[str, Any]) -> None:
    """Restore :func:`buffer_state_dict` into an empty buffer of the same capacity.

    The rows go back to their storage positions (the storage allocates its configured capacity),
    then the writer's cursor, the sampler's state and the generator are restored, so that the
    buffer samples exactly as the saved one would have.

    Args:
        buffer (TensorDictReplayBuffer): an empty buffer over a ``LazyTensorStorage`` of
            ``state["capacity"]`` rows, with the same kind of sampler.
        state (dict): from :func:`buffer_state_dict`.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> from lazy_torchrl.trainers.checkpoint import buffer_state_dict, load_buffer_state_dict
        >>> rb = TensorDictReplayBuffer(storage=LazyTensorStorage(4))
        >>> _ = rb.extend(TensorDict({"x": torch.arange(6.0)}, [6]))  # wraps around: 4, 5, 2, 3
        >>> other = TensorDictReplayBuffer(storage=LazyTensorStorage(4))
        >>> load_buffer_state_dict(other, buffer_state_dict(rb))
        >>> other.storage[:4]["x"].tolist(), other._writer._cursor
        ([4.0, 5.0, 2.0, 3.0], 2)
    """
    storage = buffer.storage
    if int(storage.max_size) != int(state["capacity"]):
        raise ValueError(
            f"the saved replay buffer has capacity {state['capacity']}, this one {storage.max_size} "
            "(optim.buffer_size must stay the same across a resume)"
        )
    if len(storage):
        raise ValueError(f"load_buffer_state_dict needs an empty buffer, this one holds {len(storage)} rows")
    load_history = getattr(storage, "load_history_state_dict", None)
    if (load_history is not None) != ("history" in state):
        saved = "a HistoryStorage (rows and history)" if "history" in state else "a storage without a history"
        raise ValueError(
            f"the saved replay buffer has {saved}, this one a {type(storage).__name__}: "
            "build the buffer with the same storage type to resume"
        )
    n = int(state["len"])
    if n:
        rows = TensorDict(state["rows"], batch_size=[n])
        storage.set(torch.arange(n), rows)
        storage._len = n
    if load_history is not None:
        load_history(state["history"])
    buffer._writer.load_state_dict(state["writer"])
    buffer._sampler.load_state_dict(state["sampler"])
    if state.get("rng") is not None:
        generator = torch.Generator()
        generator.set_state(state["rng"])
        buffer.set_rng(generator)


# -- writing --------------------------------------------------------------------------------------
def _nbytes(obj) -> int:
    if isinstance(obj, torch.Tensor):
        return obj.untyped_storage().nbytes()
    if isinstance(obj, Mapping):
        return sum(_nbytes(v) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return sum(_nbytes(v) for v in obj)
    return 0


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 22), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(path, data: bytes | str | Callable[[BinaryIO], object]) -> Path:
    """Write a run file whole or not at all: a temporary file in the same folder, then ``os.replace``.

    The content goes to ``<path>.part`` (ordinary buffered I/O: a full disk raises ``OSError``),
    which is flushed and fsynced, renamed over ``path`` and its folder fsynced, as the
    checkpoints' files are: a crash, a kill or a full disk leaves the previous file or the new
    one, never a part of it. On a failure the temporary file is removed. Every file a run
    writes into its folder (``summary.json``, ``eval.csv``, ``learning_curve.png``,
    ``policy.pt``, the manifest of a checkpoint, the logs cut back at a resume) is written
    through it.

    Args:
        path (path): the file; its folder must exist.
        data (bytes, str or callable): the content (a ``str`` is written as UTF-8), or a function
            that writes it into the binary file object it is given (e.g. ``lambda f: torch.save(obj, f)``).

    Returns:
        Path: ``path``.

    Raises:
        OSError: the write failed; the errno is the failure's (``ENOSPC``: the disk is full),
            ``filename`` and the message name ``path``.

    Examples:
        >>> import json, tempfile
        >>> from pathlib import Path
        >>> from lazy_torchrl.trainers.checkpoint import write_atomic
        >>> run = Path(tempfile.mkdtemp())
        >>> write_atomic(run / "summary.json", json.dumps({"frames": 1000})).read_text()
        '{"frames": 1000}'
        >>> try:
        ...     write_atomic(run / "no_such_folder" / "eval.csv", "frames\\n")
        ... except OSError as e:
        ...     print(e.errno, Path(e.filename).name)
        2 eval.csv
    """
    path = Path(path)
    part = path.with_name(path.name + ".part")
    try:
        with open(part, "wb") as f:
            if callable(data):
                data(f)
            else:
                f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(part, path)
        _fsync_dir(path.parent)
    except BaseException as e:
        with contextlib.suppress(OSError):
            part.unlink(missing_ok=True)
        if isinstance(e, OSError):
            why = e.strerror or str(e)
            raise OSError(e.errno, f"{why} (writing {path.name}: no partial file is left)", str(path)) from e
        raise
    return path


def _write(obj, path: Path) -> dict:
    """``torch.save`` through an ordinary file object (ENOSPC raises OSError), fsync, size and hash."""
    with open(path, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    return {"size": path.stat().st_size, "sha256": _sha256(path)}


def _discard(path: Path) -> None:
    """Remove a checkpoint folder atomically: renamed to a trash name first, then deleted."""
    if path.exists():
        trash = path.with_name(f"checkpoint.trash-{uuid.uuid4().hex[:8]}")
        os.replace(path, trash)
        shutil.rmtree(trash, ignore_errors=True)


def remove_trash(run_dir) -> None:
    """Remove the ``checkpoint.trash-*`` folders of a run folder: old checkpoints on their way out.

    :func:`save_checkpoint` renames a checkpoint it replaces to a trash name, then deletes it; a
    kill during the deletion leaves the folder behind. Nothing reads these folders.

    Args:
        run_dir (path): the run folder (need not exist).

    Examples:
        >>> import tempfile
        >>> from pathlib import Path
        >>> from lazy_torchrl.trainers.checkpoint import remove_trash
        >>> run = Path(tempfile.mkdtemp())
        >>> (run / "checkpoint.trash-0123abcd").mkdir()
        >>> remove_trash(run)
        >>> list(run.iterdir())
        []
    """
    for trash in Path(run_dir).glob("checkpoint.trash-*"):
        shutil.rmtree(trash, ignore_errors=True)


def _finish_interrupted_swap(run_dir: Path) -> None:
    """A kill during the swap can leave the newest complete checkpoint in ``checkpoint.tmp``: swap it in."""
    tmp, final, old = (run_dir / n for n in ("checkpoint.tmp", "checkpoint", "checkpoint.old"))
    if (tmp / MANIFEST).exists():
        if final.exists():
            _discard(old)
            os.replace(final, old)
        os.replace(tmp, final)


def save_checkpoint(run_dir, state: Mapping[str, Any], buffer=None, *, progress: Mapping[str, int]) -> Path:
    """Write ``run_dir/checkpoint`` atomically: free space checked, files hashed, manifest last.

    Args:
        run_dir (path): the run folder.
        state (dict): what to save in ``state.pt`` (tensors, numbers, strings, containers).
        buffer (TensorDictReplayBuffer, optional): its stored rows go to ``buffer.pt``.

    Keyword Args:
        progress (dict of int): the counters recorded in the manifest; ``"frames"`` is required and
            orders checkpoints (then ``"updates"``, ``"checkpoints"``).

    Returns:
        Path: the new ``run_dir/checkpoint``.

    Raises:
        CheckpointError: not enough free space, or a write failed (e.g. the disk filled up);
            the previous checkpoint is kept and the partial ``checkpoint.tmp`` removed.

    Examples:
        >>> import tempfile, torch
        >>> from lazy_torchrl.trainers.checkpoint import find_checkpoint, save_checkpoint
        >>> with tempfile.TemporaryDirectory() as run:
        ...     path = save_checkpoint(run, {"w": torch.ones(3)}, progress={"frames": 100})
        ...     ckpt = find_checkpoint(run)
        ...     print(path.name, ckpt.progress["frames"], ckpt.load()["w"].tolist())
        checkpoint 100 [1.0, 1.0, 1.0]
    """
    run_dir = Path(run_dir)
    if "frames" not in progress:
        raise ValueError(f"progress must hold 'frames', got {sorted(progress)}")
    run_dir.mkdir(parents=True, exist_ok=True)
    tmp, final, old = (run_dir / n for n in ("checkpoint.tmp", "checkpoint", "checkpoint.old"))
    _finish_interrupted_swap(run_dir)
    _discard(tmp)
    remove_trash(run_dir)
    kept = f"the last complete checkpoint {final} is kept" if final.exists() else "no earlier checkpoint exists"
    buffer_state = None if buffer is None else buffer_state_dict(buffer)
    need = _nbytes(state) + _nbytes(buffer_state) + _SLACK_BYTES
    free = shutil.disk_usage(run_dir).free
    if free < need:
        raise CheckpointError(
            f"not enough free space to write a checkpoint in run folder {run_dir}: {tmp} needs about "
            f"{need / 2**20:.1f} MiB, {free / 2**20:.1f} MiB are free; {kept}",
            path=tmp,
            run_dir=run_dir,
        )
    files, target = {}, tmp
    try:
        tmp.mkdir()
        target = tmp / STATE
        files[STATE] = _write(dict(state), target)
        if buffer_state is not None:
            target = tmp / BUFFER
            files[BUFFER] = _write(buffer_state, target)
            del buffer_state
        manifest = {
            "format": _FORMAT,
            "version": 1,
            "progress": {k: int(v) for k, v in progress.items()},
            "files": files,
        }
        target = tmp / MANIFEST
        write_atomic(target, json.dumps(manifest, indent=2))  # the checkpoint is complete from here on
    except OSError as e:
        shutil.rmtree(tmp, ignore_errors=True)
        why = "the disk is full" if e.errno in (errno.ENOSPC, errno.EDQUOT) else "the write failed"
        raise CheckpointError(
            f"writing {target} in run folder {run_dir} failed ({why}: {e}); {kept}", path=target, run_dir=run_dir
        ) from e
    _discard(old)
    if final.exists():
        os.replace(final, old)
    os.replace(tmp, final)
    _discard(old)
    _fsync_dir(run_dir)
    return final


# -- finding and reading --------------------------------------------------------------------------
class RunCheckpoint:
    """A verified checkpoint folder: its manifest, and :meth:`load`.

    Made by :func:`verify_checkpoint` (and :func:`find_checkpoint`) once every file listed in the
    manifest has its recorded size and sha256.

    Args:
        path (path): the checkpoint folder.
        manifest (dict): its parsed, verified ``manifest.json``.

    Examples:
        >>> import tempfile, torch
        >>> from lazy_torchrl.trainers.checkpoint import save_checkpoint, verify_checkpoint
        >>> with tempfile.TemporaryDirectory() as run:
        ...     ckpt = verify_checkpoint(save_checkpoint(run, {"step": 7}, progress={"frames": 7, "updates": 3}))
        ...     print(sorted(ckpt.files), ckpt.progress, ckpt.load())
        ['state.pt'] {'frames': 7, 'updates': 3} {'step': 7}
    """

    def __init__(self, path, manifest: dict):
        self.path = Path(path)
        self.manifest = manifest

    @property
    def run_dir(self) -> Path:
        """The run folder holding the checkpoint."""
        return self.path.parent

    @property
    def progress(self) -> dict:
        """The counters the checkpoint records (``frames``, ...)."""
        return dict(self.manifest["progress"])

    @property
    def files(self) -> dict:
        """File name -> ``{"size", "sha256"}``."""
        return dict(self.manifest["files"])

    def _order(self) -> tuple:
        p = self.manifest["progress"]
        return (p["frames"], p.get("updates", 0), p.get("checkpoints", 0), _FOLDERS.index(self.path.name))

    def _load(self, name: str):
        path = self.path / name
        try:
            return torch.load(path, weights_only=True)
        except Exception as e:  # verified bytes that do not unpickle: written by something else
            raise CheckpointError(
                f"{path} in run folder {self.run_dir} does not load: {e}", path=path, run_dir=self.run_dir
            ) from e

    def load(self, buffer=None) -> dict:
        """Read ``state.pt``; with ``buffer``, restore the stored rows into it (see :func:`load_buffer_state_dict`).

        Args:
            buffer (TensorDictReplayBuffer, optional): an empty buffer of the saved capacity.

        Returns:
            dict: the state given to :func:`save_checkpoint`.
        """
        state = self._load(STATE)
        if buffer is not None:
            if BUFFER not in self.manifest["files"]:
                path = self.path / BUFFER
                raise CheckpointError(
                    f"{path} is not part of the checkpoint in run folder {self.run_dir} (saved without a replay buffer)",
                    path=path,
                    run_dir=self.run_dir,
                )
            try:
                load_buffer_state_dict(buffer, self._load(BUFFER))
            except ValueError as e:
                path = self.path / BUFFER
                raise CheckpointError(
                    f"{path} in run folder {self.run_dir}: {e}", path=path, run_dir=self.run_dir
                ) from e
        return state

    def __repr__(self) -> str:
        return f"{type(self).__name__}(path={str(self.path)!r}, progress={self.manifest['progress']})"


def verify_checkpoint(path) -> RunCheckpoint:
    """Check a checkpoint folder against its manifest: every file present, of its size and sha256.

    Args:
        path (path): a checkpoint folder (``<run>/checkpoint``).

    Returns:
        RunCheckpoint: the verified checkpoint.

    Raises:
        CheckpointError: no or unreadable manifest, or a file missing, truncated or altered; the
            message names the file and the run folder.

    Examples:
        >>> import tempfile, torch
        >>> from pathlib import Path
        >>> from lazy_torchrl.trainers.checkpoint import CheckpointError, save_checkpoint, verify_checkpoint
        >>> with tempfile.TemporaryDirectory() as run:
        ...     path = save_checkpoint(run, {"w": torch.zeros(100)}, progress={"frames": 1})
        ...     state = path / "state.pt"
        ...     data = bytearray(state.read_bytes()); data[-100] ^= 0xFF; _ = state.write_bytes(bytes(data))
        ...     try:
        ...         verify_checkpoint(path)
        ...     except CheckpointError as e:
        ...         print(str(e).split(":")[0].endswith("state.pt has been altered"))
        True
    """
    path = Path(path)
    run_dir = path.parent

    def fail(file: Path, what: str):
        raise CheckpointError(
            f"{file} {what}; run folder {run_dir} (nothing was changed: move the damaged folder "
            "away to resume from an older checkpoint, if any)",
            path=file,
            run_dir=run_dir,
        )

    manifest_path = path / MANIFEST
    if not manifest_path.is_file():
        fail(manifest_path, "is missing: the checkpoint is incomplete or was written by an older lazy_torchrl")
    try:
        manifest = json.loads(manifest_path.read_text())
        files, progress = manifest["files"], manifest["progress"]
        ok = manifest.get("format") == _FORMAT and isinstance(files, dict) and isinstance(progress.get("frames"), int)
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        ok = False
    if not ok:
        fail(manifest_path, "is not a lazy_torchrl checkpoint manifest")
    if STATE not in files:
        fail(path / STATE, "is not listed in the manifest")
    for name, record in files.items():
        file = path / name
        if Path(name).name != name:
            fail(manifest_path, f"lists a file outside the folder ({name!r})")
        if not file.is_file():
            fail(file, "is missing")
        size = file.stat().st_size
        if size != record["size"]:
            fail(file, f"has {size} bytes, the manifest records {record['size']} (truncated or overwritten)")
        if _sha256(file) != record["sha256"]:
            fail(file, "has been altered: its sha256 differs from the manifest's")
    return RunCheckpoint(path, manifest)


def has_checkpoint(run_dir) -> bool:
    """Whether a run folder holds a checkpoint to resume from, by its names alone (nothing is read).

    True when :func:`find_checkpoint` has a folder to look at: ``checkpoint`` or ``checkpoint.old``,
    or a ``checkpoint.tmp`` with its manifest; whether that checkpoint verifies is
    :func:`find_checkpoint`'s to say.

    Args:
        run_dir (path): the run folder (need not exist).

    Examples:
        >>> import tempfile
        >>> from lazy_torchrl.trainers.checkpoint import has_checkpoint, save_checkpoint
        >>> run = tempfile.mkdtemp()
        >>> has_checkpoint(run), has_checkpoint(save_checkpoint(run, {}, progress={"frames": 1}).parent)
        (False, True)
    """
    run_dir = Path(run_dir)
    return (
        (run_dir / "checkpoint").exists()
        or (run_dir / "checkpoint.old").exists()
        or (run_dir / "checkpoint.tmp" / MANIFEST).exists()
    )


def find_checkpoint(run_dir) -> RunCheckpoint | None:
    """The newest complete checkpoint of a run folder, verified; ``None`` if there is none.

    Looks at ``checkpoint``, ``checkpoint.old`` and ``checkpoint.tmp`` and orders the complete ones
    by the progress they record. A ``checkpoint.tmp`` without a manifest (a write cut short) is
    skipped; every other folder there must verify.

    Args:
        run_dir (path): the run folder.

    Raises:
        CheckpointError: a checkpoint folder is damaged (see :func:`verify_checkpoint`).

    Examples:
        >>> import os, tempfile
        >>> from pathlib import Path
        >>> from lazy_torchrl.trainers.checkpoint import find_checkpoint, save_checkpoint
        >>> with tempfile.TemporaryDirectory() as run:
        ...     print(find_checkpoint(run))
        ...     _ = save_checkpoint(run, {}, progress={"frames": 100})
        ...     _ = save_checkpoint(run, {}, progress={"frames": 200})
        ...     os.rename(Path(run, "checkpoint"), Path(run, "checkpoint.tmp"))  # as a kill during a swap can leave it
        ...     print(find_checkpoint(run).path.name, find_checkpoint(run).progress["frames"])
        None
        checkpoint.tmp 200
    """
    run_dir = Path(run_dir)
    found = []
    for name in _FOLDERS:
        path = run_dir / name
        if not path.exists():
            continue
        if name == "checkpoint.tmp" and not (path / MANIFEST).exists():
            continue  # an interrupted write: the manifest comes last
        found.append(verify_checkpoint(path))
    return max(found, key=RunCheckpoint._order) if found else None


# -- the trained policy ---------------------------------------------------------------------------
def save_policy(path, policy: torch.nn.Module, *, config: Mapping | None = None, **info) -> Path:
    """Write ``policy.pt``: the acting policy's ``state_dict``, its keys and the run's resolved config.

    Written with :func:`write_atomic`, so the file is whole or absent. It loads with
    ``torch.load(weights_only=True)``; :func:`~lazy_torchrl.trainers.playback.load_policy` rebuilds
    the policy from ``config`` with the recipe's agent factory and loads ``saved["state_dict"]``.

    Args:
        path (path): the file (``<run>/policy.pt``, or ``<run>/policies/<frames>.pt``); its folder is made if missing.
        policy (nn.Module): the acting policy (e.g. a ``ProbabilisticActor``).

    Keyword Args:
        config (dict, optional): the resolved run config (plain values).
        **info: further plain values to record (e.g. ``frames=``, ``updates=``).

    Examples:
        >>> import tempfile, torch
        >>> from pathlib import Path
        >>> from tensordict.nn import TensorDictModule
        >>> from lazy_torchrl.trainers.checkpoint import save_policy
        >>> net = TensorDictModule(torch.nn.Linear(3, 1), in_keys=[("lazy", "augmented")], out_keys=["action"])
        >>> with tempfile.TemporaryDirectory() as run:
        ...     saved = torch.load(save_policy(Path(run, "policy.pt"), net, config={"seed": 0}, frames=10), weights_only=True)
        >>> saved["in_keys"], saved["config"], sorted(saved["state_dict"])
        ([('lazy', 'augmented')], {'seed': 0}, ['module.bias', 'module.weight'])
    """
    path = Path(path)
    payload = {
        "format": _POLICY_FORMAT,
        "version": 1,
        "policy_class": type(policy).__name__,
        "in_keys": list(getattr(policy, "in_keys", [])),
        "out_keys": list(getattr(policy, "out_keys", [])),
        "state_dict": {k: v.detach().cpu() for k, v in policy.state_dict().items()},
        "config": dict(config or {}),
        **info,
    }
    try:
        path.parent.mkdir(parents=True, exist_ok=True)  # <run>/policies/ for a kept policy
        write_atomic(path, lambda f: torch.save(payload, f))
    except OSError as e:
        raise CheckpointError(
            f"writing {path} in run folder {path.parent} failed: {e}", path=path, run_dir=path.parent
        ) from e
    return path
