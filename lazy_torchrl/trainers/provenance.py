"""What a run was computed on: the CPU, the accelerator and the package versions, kept with every
checkpoint and summary.

A seeded run is bit-identical to itself only on the same numerics. MuJoCo's releases change
rounding (HalfCheetah-v5's states under mujoco 4.0.1 and 4.2.0 differ in the 16th digit after one
step, and chaos does the rest), and torch's CPU kernels take the code path of the CPU they run on
(its vendor and instruction set), so the same code, seed and versions on another machine give
another run of the same kind. The trainer therefore records :func:`provenance` per *segment* of
a run (``[{"from_frames": 0, "cpu": ..., "mujoco": "4.0.1", ...}, ...]``, a new segment when a
resume finds another one, with a warning that names what changed) in its checkpoints and in
``summary.json``; ``benchmarks/report.py`` lists each run's beside its results. The learner's
precision is part of the record when it is not fp32 (``"precision": "bf16"``, what ``precision=bf16``
or ``precision=auto`` chose; a record without it is fp32): a resume in another precision is a
change of numerics too. So are the learner's torch threads when they are not 1 (``"threads": 2``,
what ``threads=2`` or ``threads=auto`` chose; a record without them is 1 thread): bit for bit is
tested at one thread count.
"""

from __future__ import annotations

import importlib.metadata
import platform
from collections.abc import Mapping, Sequence
from pathlib import Path

import torch

__all__ = ["PACKAGES", "provenance", "provenance_changes", "provenance_text"]

#: the packages whose versions a run records: those that compute it
PACKAGES = ("lazy_torchrl", "torch", "torchrl", "tensordict", "gymnasium", "mujoco", "numpy")

#: what a record without the entry means: the learner's settings a run records only when not these
_UNRECORDED = {"precision": "fp32", "threads": 1}


def _cpu() -> str:
    """The CPU's model name (Linux: ``/proc/cpuinfo``) and the instruction set torch's kernels use."""
    name = ""
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        for line in cpuinfo.read_text(errors="replace").splitlines():
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    name = name or platform.processor() or platform.machine()
    return f"{name} ({torch.backends.cpu.get_cpu_capability()})"


def provenance(
    device: str | torch.device = "cpu",
    packages: Sequence[str] = PACKAGES,
    *,
    precision: str | None = None,
    threads: int | None = None,
) -> dict[str, str | int]:
    """Python's version, the CPU (and the CUDA device a run on one uses), the learner's precision and
    threads, and each installed package's version.

    Args:
        device (str or torch.device): the run's device; a CUDA device adds its name and CUDA's
            version under ``"cuda"``. Defaults to ``"cpu"``.
        packages (sequence of str): distribution names (those not installed are left out).
            Defaults to :data:`PACKAGES`.

    Keyword Args:
        precision (str, optional): the learner's precision (``"fp32"``, ``"bf16"``), recorded as
            ``"precision"``; left out when ``None`` (default) or ``"fp32"`` (a record without it is fp32).
        threads (int, optional): the learner's torch threads, recorded as ``"threads"``; left out when
            ``None`` (default) or 1 (a record without it is one thread).

    Examples:
        >>> import torch
        >>> from lazy_torchrl.trainers.provenance import provenance
        >>> record = provenance()
        >>> record["torch"] == torch.__version__, list(record)[:2]
        (True, ['python', 'cpu'])
        >>> list(provenance(packages=["no-such-package"]))
        ['python', 'cpu']
        >>> provenance(packages=[], precision="bf16")["precision"]
        'bf16'
        >>> provenance(packages=[], threads=2)["threads"]
        2
        >>> "precision" in provenance(packages=[], precision="fp32", threads=1)
        False
    """
    found = {"python": platform.python_version(), "cpu": _cpu()}
    device = torch.device(device)
    if device.type == "cuda":
        found["cuda"] = f"{torch.cuda.get_device_name(device)} (CUDA {torch.version.cuda})"
    for name, value in (("precision", precision), ("threads", threads)):
        if value is not None and value != _UNRECORDED[name]:
            found[name] = value
    for name in packages:
        try:
            found[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    return found


def provenance_changes(saved: Mapping[str, str], here: Mapping[str, str]) -> list[str]:
    """The entries that differ, as ``"name saved there, here"`` (``None``: not recorded there or here).

    Args:
        saved (mapping): a record kept with a run (a segment of its ``"provenance"``; its
            ``"from_frames"`` is where the segment starts, not an entry, and is skipped).
        here (mapping): this process's record (:func:`provenance`). A ``"precision"`` missing from
            either is ``"fp32"`` (a record written before the precision was kept, or of an fp32 run),
            a ``"threads"`` missing from either is ``1``.

    Examples:
        >>> from lazy_torchrl.trainers.provenance import provenance_changes
        >>> provenance_changes({"from_frames": 0, "mujoco": "4.0.1", "torch": "2.13.0"}, {"mujoco": "4.2.0", "torch": "2.13.0"})
        ['mujoco 4.0.1 there, 4.2.0 here']
        >>> provenance_changes({"torch": "2.13.0"}, {"torch": "2.13.0", "threads": 2})
        ['threads 1 there, 2 here']
    """
    names = sorted((saved.keys() | here.keys()) - {"from_frames"})

    def get(record, name):
        return record.get(name, _UNRECORDED.get(name))

    return [f"{n} {get(saved, n)} there, {get(here, n)} here" for n in names if get(saved, n) != get(here, n)]


def provenance_text(record: Mapping[str, str]) -> str:
    """A record as one line, ``"python 3.11.7, cpu ..., torch 2.13.0, ..."`` (``"from_frames"`` left out).

    Examples:
        >>> from lazy_torchrl.trainers.provenance import provenance_text
        >>> provenance_text({"from_frames": 0, "python": "3.11.7", "mujoco": "4.0.1"})
        'python 3.11.7, mujoco 4.0.1'
    """
    return ", ".join(f"{k} {v}" for k, v in record.items() if k != "from_frames")
