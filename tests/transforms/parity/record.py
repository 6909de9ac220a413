"""Record the parity references: what the transforms compute today on every scenario.

Run from the repository root::

    python -m tests.transforms.parity.record                    # every scenario
    python -m tests.transforms.parity.record retimer_lazy ...   # the named ones

It replays each scenario of :data:`~tests.transforms.parity.scenarios.SCENARIOS` on
:class:`~lazy_torchrl.envs.StepCountingEnv` and writes ``references/<name>.pt.gz``: a gzip of
``torch.save({"scenario", "doc", "keys": {name: tensor}, "meta": {...}})``, loaded back with
``torch.load(..., weights_only=True)``. For a reference that exists it prints which keys changed.

When to re-record: **never to make a failing parity test pass.** The references are the
definition of "unchanged": a rewrite of how the transforms compute (the state layer in torch on
the env's device instead of NumPy on the host, fewer copies, batched draws) must reproduce them
bit for bit, and a difference is a bug in the rewrite. Re-record only when a change of the
transforms' *semantics* is intended and reviewed (a new output, a different rule, different
draws), re-recording only the scenarios it changes, and say in the change which references moved
and why. A new scenario is recorded once when it is added. The model scenarios draw their delays
from torch's generators: should a torch release change those streams, the fixed-trace scenarios
still pass and the drawn ones move; re-record those only after checking that this is the cause
(their ``delay/inbox_mask`` differ, the rest follows), and review it the same way.
"""

from __future__ import annotations

import gzip
import io
import sys
from pathlib import Path

import torch

from tests.transforms.parity.scenarios import SCENARIOS, run

__all__ = ["REFERENCES", "changed_keys", "load", "main", "path_of", "record"]

#: where the references are
REFERENCES = Path(__file__).resolve().parent / "references"


def path_of(name: str) -> Path:
    """The reference file of a scenario.

    Args:
        name (str): the scenario's name.

    Examples:
        >>> path_of("retimer_lazy").name
        'retimer_lazy.pt.gz'
    """
    return REFERENCES / f"{name}.pt.gz"


def load(name: str) -> dict:
    """A recorded reference: ``{"scenario", "doc", "keys": {name: tensor}, "meta": {...}}``.

    Args:
        name (str): the scenario's name.

    Examples:
        >>> load("retimer_lazy")["keys"]["next/lazy/valid"].dtype
        torch.bool
    """
    data = gzip.decompress(path_of(name).read_bytes())
    return torch.load(io.BytesIO(data), weights_only=True)


def record(name: str) -> dict:
    """Replay scenario ``name`` with the current transforms and write its reference.

    Args:
        name (str): the scenario's name.

    Returns:
        The reference written.
    """
    scenario = SCENARIOS[name]
    out = run(scenario)
    ref = {"scenario": name, "doc": scenario.doc, "keys": out["keys"], "meta": out["meta"]}
    buf = io.BytesIO()
    torch.save(ref, buf)
    REFERENCES.mkdir(exist_ok=True)
    path_of(name).write_bytes(gzip.compress(buf.getvalue(), compresslevel=9, mtime=0))
    return ref


def changed_keys(old: dict, new: dict) -> list[str]:
    """The keys (and meta entries) whose values, dtypes or shapes differ between two references.

    Args:
        old, new (dict): references as :func:`load` returns them.

    Examples:
        >>> a = {"keys": {"x": torch.zeros(2)}, "meta": {"error": None}}
        >>> changed_keys(a, {"keys": {"x": torch.ones(2)}, "meta": {"error": None}})
        ['x']
    """
    out = []
    for k in sorted(set(old["keys"]) | set(new["keys"])):
        a, b = old["keys"].get(k), new["keys"].get(k)
        if a is None or b is None or a.dtype != b.dtype or a.shape != b.shape or not torch.equal(a, b):
            out.append(k)
    for k in sorted(set(old["meta"]) | set(new["meta"])):
        a, b = old["meta"].get(k), new["meta"].get(k)
        same = torch.equal(a, b) if torch.is_tensor(a) and torch.is_tensor(b) else a == b
        if not same:
            out.append(f"meta:{k}")
    return out


def main(names: list[str]) -> None:
    """Record the named scenarios (all without names) and print a line for each.

    Args:
        names (list of str): scenario names; empty for all.
    """
    unknown = [n for n in names if n not in SCENARIOS]
    if unknown:
        raise SystemExit(f"unknown scenarios {unknown}; known: {list(SCENARIOS)}")
    for name in names or list(SCENARIOS):
        old = load(name) if path_of(name).exists() else None
        ref = record(name)
        size = path_of(name).stat().st_size
        frames = next(iter(ref["keys"].values())).shape[0] if ref["keys"] else 0
        what = "new" if old is None else (", ".join(changed_keys(old, ref)) or "unchanged")
        print(f"{name}: {frames} frames, {len(ref['keys'])} keys, {size} bytes: {what}")


if __name__ == "__main__":
    main(sys.argv[1:])
