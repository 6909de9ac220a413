"""Resume modes of a run folder: start it, continue it from its checkpoint, or skip it when finished.

The recipes' ``resume`` key is one of:

* ``false``: start a new run in the folder (files already there are overwritten);
* ``true``: continue from the newest complete checkpoint (a folder without one is an error);
* ``"auto"`` (the sweeps' mode, ``recipes/train.py``'s default): skip a finished run, continue a
  killed one from its newest complete checkpoint, start a new run in a folder without one.

A run is *finished* when its folder holds ``summary.json`` (the trainer writes it last, after the
final checkpoint and ``policy.pt``) for ``collector.total_frames`` frames. :func:`finished_run`
(with :func:`check_resume`: :func:`finished_summary`, what a recipe checks first) reads that file alone, before any env, network or buffer is built, and checks that the run saved
there is the one asked for (:func:`config_differences`): a sweep that sends two different runs
into one folder stops with the keys that differ instead of reporting one run as the other. A
``summary.json`` that is cut short or does not parse (:func:`read_summary`) is a run that has not
finished: it continues from its checkpoint and writes the file again.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Mapping
from pathlib import Path

from .checkpoint import CheckpointError, find_checkpoint, has_checkpoint

__all__ = [
    "SAME_RUN_IGNORES",
    "check_resume",
    "config_differences",
    "finished_note",
    "finished_run",
    "finished_summary",
    "no_checkpoint_error",
    "read_summary",
    "resume_mode",
    "resumes",
]

#: config keys that change how a run is computed or recorded, not what it computes: two configs that
#: differ only there describe the same run (a sweep relaunched with other threads or another logger)
SAME_RUN_IGNORES = (
    "resume",
    "progress",
    "threads",
    "device",
    "compile",
    "logger",
    "delay_tag",
    "checkpoint.keep_policies",
)


def resume_mode(resume) -> bool | str:
    """``resume`` checked: ``False``, ``True`` or ``"auto"``.

    Examples:
        >>> from lazy_torchrl.trainers.resume import resume_mode
        >>> resume_mode("auto"), resume_mode(False)
        ('auto', False)
        >>> resume_mode("yes")
        Traceback (most recent call last):
        ...
        ValueError: resume must be true, false or auto, got resume='yes'
    """
    if resume is True or resume is False or resume == "auto":
        return resume
    raise ValueError(f"resume must be true, false or auto, got resume={resume!r}")


def _flat(config: Mapping, prefix: str = "") -> dict:
    out = {}
    for key, value in config.items():
        if isinstance(value, Mapping):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _collection_mode(flat: dict) -> dict:
    """``flat`` with a null (or missing) ``collector.mode`` read as the mode it names in the library:
    ``"async"`` with ``collector.async``, else ``"sync"`` (the recipes record the mode they resolved,
    so a null one is a config saved before they did, when the recipes' null meant this too)."""
    if flat.get("collector.mode") is None and any(k.startswith("collector.") for k in flat):
        flat = {**flat, "collector.mode": "async" if flat.get("collector.async") is True else "sync"}
    return flat


def config_differences(saved: Mapping, requested: Mapping, *, ignore=SAME_RUN_IGNORES) -> list[str]:
    """The keys where two resolved run configs differ, as ``"key: saved there, requested here"``.

    Sections and keys named in ``ignore`` are skipped; a key that one config lacks counts as
    ``None`` there (a config saved by an older version of the package, before the key existed). A
    null or missing ``collector.mode`` (in a config with a ``collector`` section) is the mode it
    names in the library, ``"async"`` with ``collector.async`` and ``"sync"`` otherwise: the recipes
    record the mode they run (their ``collector.mode: null`` resolves to ``"overlap"``), so a
    synchronous run saved with a null mode is resumed as one only with ``collector.mode=sync``.

    Args:
        saved (mapping): the config saved with the run (``summary.json``'s or the checkpoint's).
        requested (mapping): the config of the run asked for.

    Keyword Args:
        ignore (sequence of str): dotted keys or sections to skip. Defaults to :data:`SAME_RUN_IGNORES`.

    Examples:
        >>> from lazy_torchrl.trainers.resume import config_differences
        >>> saved = {"seed": 0, "optim": {"lr": 3e-4}, "threads": 1}
        >>> config_differences(saved, {"seed": 0, "optim": {"lr": 1e-3}, "threads": 2, "delay": {"agent_o_max": None}})
        ['optim.lr: 0.0003 there, 0.001 here']
        >>> old = {"collector": {"mode": None, "async": False}}  # a synchronous run, saved with a null mode
        >>> config_differences(old, {"collector": {"mode": "sync", "async": False}})
        []
        >>> config_differences(old, {"collector": {"mode": "overlap", "async": False}})
        ["collector.mode: 'sync' there, 'overlap' here"]
    """
    a, b = _collection_mode(_flat(saved)), _collection_mode(_flat(requested))
    skipped = tuple(ignore)
    diffs = []
    for key in sorted(a.keys() | b.keys()):
        if any(key == k or key.startswith(k + ".") for k in skipped):
            continue
        if a.get(key) != b.get(key):
            diffs.append(f"{key}: {a.get(key)!r} there, {b.get(key)!r} here")
    return diffs


def finished_note(run_dir, frames: int, total_frames: int) -> str:
    """What a run says when its folder already holds the finished run."""
    return (
        f"run folder {run_dir} holds a finished run ({frames} of collector.total_frames={total_frames} frames): "
        "nothing to do, nothing changed; raise collector.total_frames to continue it"
    )


def read_summary(run_dir) -> dict | None:
    """The run's ``summary.json``; ``None`` when there is none, or when it is cut short or unreadable.

    A ``summary.json`` that does not parse as a summary (0 bytes or a part of one: a file cut short
    outside :func:`~lazy_torchrl.trainers.checkpoint.write_atomic`, e.g. copied from a full disk) is
    a run that has not finished: a warning names the file, and the run continues from its
    checkpoint and writes it again.

    Args:
        run_dir (path): the run folder.

    Examples:
        >>> import tempfile, warnings
        >>> from pathlib import Path
        >>> from lazy_torchrl.trainers.resume import read_summary
        >>> run = Path(tempfile.mkdtemp())
        >>> print(read_summary(run))
        None
        >>> _ = (run / "summary.json").write_text('{"frames": 1000}')
        >>> read_summary(run)
        {'frames': 1000}
        >>> _ = (run / "summary.json").write_text('{"fra')
        >>> with warnings.catch_warnings(record=True) as caught:
        ...     warnings.simplefilter("always")
        ...     print(read_summary(run), "cut short or unreadable" in str(caught[0].message))
        None True
    """
    path = Path(run_dir) / "summary.json"
    if not path.exists():
        return None
    try:
        summary = json.loads(path.read_text())
        if not isinstance(summary, dict) or not isinstance(summary.get("frames"), int):
            raise ValueError("no frame count")
    except (OSError, ValueError) as e:  # a JSONDecodeError, a UnicodeDecodeError, no "frames"
        warnings.warn(
            f"{path} is cut short or unreadable ({e}): the run is not finished; it continues from its newest "
            f"checkpoint and writes {path.name} again",
            RuntimeWarning,
            stacklevel=2,
        )
        return None
    return summary


def finished_run(run_dir, run_config: Mapping, *, resume) -> dict | None:
    """The summary of the finished run in ``run_dir`` when ``resume`` is true or ``"auto"``, else ``None``.

    Reads ``run_dir/summary.json`` only (:func:`read_summary`): nothing is built, nothing written. A
    summary for fewer frames than ``collector.total_frames`` is a run to continue (``None``), and so
    is a cut-short or unreadable one (with a warning naming the file); one for more frames is left
    to the trainer, which refuses it.

    Args:
        run_dir (path): the run folder (``logger.dir``).
        run_config (mapping): the resolved config of the run asked for (``collector.total_frames``).

    Keyword Args:
        resume: the ``resume`` key (:func:`resume_mode`).

    Raises:
        ValueError: the folder holds a finished run of another config (the keys that differ are named).

    Examples:
        >>> import json, tempfile
        >>> from pathlib import Path
        >>> from lazy_torchrl.trainers.resume import finished_run
        >>> config = {"seed": 0, "collector": {"total_frames": 1000}}
        >>> run = Path(tempfile.mkdtemp())
        >>> print(finished_run(run, config, resume="auto"))  # nothing there yet
        None
        >>> _ = (run / "summary.json").write_text(json.dumps({"frames": 1000, "config": config}))
        >>> finished_run(run, config, resume="auto")["frames"]  # doctest: +ELLIPSIS
        run folder ... holds a finished run (1000 of collector.total_frames=1000 frames): nothing to do, ...
        1000
        >>> finished_run(run, {**config, "seed": 1}, resume="auto")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: run folder ... holds a finished run of another config (seed: 0 there, 1 here): ...
    """
    if resume_mode(resume) is False:
        return None
    summary = read_summary(run_dir)
    if summary is None:
        return None
    total = int(run_config["collector"]["total_frames"])
    if summary["frames"] != total:
        return None
    diffs = config_differences(summary.get("config", {}), run_config)
    if diffs:
        raise ValueError(
            f"run folder {run_dir} holds a finished run of another config ({'; '.join(diffs)}): give this run a "
            "folder of its own (hydra.sweep.subdir naming the key you sweep, or hydra.run.dir), or resume=false to "
            "overwrite it"
        )
    print(finished_note(run_dir, summary["frames"], total))
    return summary


def no_checkpoint_error(run_dir) -> CheckpointError:
    """The error of ``resume=true`` in a run folder without a checkpoint (one message, whoever finds it).

    Examples:
        >>> from lazy_torchrl.trainers.resume import no_checkpoint_error
        >>> print(no_checkpoint_error("runs/typo"))  # doctest: +ELLIPSIS
        resume=true, but run folder runs/typo holds no checkpoint (no checkpoint, checkpoint.old or complete ...
    """
    run_dir = Path(run_dir)
    return CheckpointError(
        f"resume=true, but run folder {run_dir} holds no checkpoint (no checkpoint, checkpoint.old "
        "or complete checkpoint.tmp): check the folder (hydra.run.dir), or start a new run without resume",
        path=run_dir / "checkpoint",
        run_dir=run_dir,
    )


def check_resume(run_dir, *, resume) -> None:
    """With ``resume=true``, stop at once when ``run_dir`` holds no checkpoint to continue from.

    What a recipe checks before it builds its envs and networks (a mistyped folder would otherwise
    be found only once the trainer starts, seconds to minutes later). It looks at the folder's
    names only (:func:`~lazy_torchrl.trainers.checkpoint.has_checkpoint`); the trainer verifies the
    checkpoint when it loads it. ``resume=false`` and ``"auto"`` pass.

    Args:
        run_dir (path): the run folder.

    Keyword Args:
        resume: the ``resume`` key (:func:`resume_mode`).

    Raises:
        CheckpointError: ``resume=true`` and no checkpoint; the message names the folder.

    Examples:
        >>> import tempfile
        >>> from lazy_torchrl.trainers.resume import check_resume
        >>> check_resume(tempfile.mkdtemp(), resume="auto")  # nothing to continue: a new run
        >>> check_resume("runs/typo", resume=True)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        lazy_torchrl.trainers.checkpoint.CheckpointError: resume=true, but run folder runs/typo holds no checkpoint ...
    """
    if resume_mode(resume) is True and not has_checkpoint(run_dir):
        raise no_checkpoint_error(run_dir)


def finished_summary(run_dir, run_config: Mapping, *, resume) -> dict | None:
    """What a recipe checks first: the summary of a finished run that ``resume`` skips, else ``None``
    once a run to do is checked to have what it needs.

    With ``resume=true`` or ``"auto"``, the finished run already in ``run_dir`` (:func:`finished_run`,
    which reads ``summary.json`` alone, before anything is built): a sweep relaunched over its run
    folders skips the finished ones in a moment. With ``resume=true`` a run to do needs a checkpoint
    to continue from, and a folder without one stops here (:func:`check_resume`).

    Args:
        run_dir (path): the run folder (``logger.dir``).
        run_config (mapping): the resolved config of the run asked for.

    Keyword Args:
        resume: the ``resume`` key (:func:`resume_mode`).

    Raises:
        ValueError: the folder holds a finished run of another config.
        CheckpointError: ``resume=true`` and the folder holds no checkpoint (the message names it).

    Examples:
        >>> import json, tempfile
        >>> from pathlib import Path
        >>> from lazy_torchrl.trainers.resume import finished_summary
        >>> config = {"seed": 0, "collector": {"total_frames": 1000}}
        >>> run = Path(tempfile.mkdtemp())
        >>> print(finished_summary(run, config, resume="auto"))  # a run to do
        None
        >>> finished_summary(run, config, resume=True)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        lazy_torchrl.trainers.checkpoint.CheckpointError: resume=true, but run folder ... holds no checkpoint ...
        >>> _ = (run / "summary.json").write_text(json.dumps({"frames": 1000, "config": config}))
        >>> finished_summary(run, config, resume=True)["frames"]  # doctest: +ELLIPSIS
        run folder ... holds a finished run (1000 of collector.total_frames=1000 frames): nothing to do, ...
        1000
    """
    summary = finished_run(run_dir, run_config, resume=resume)
    if summary is None:
        check_resume(run_dir, resume=resume)
    return summary


def resumes(resume, run_dir) -> bool:
    """Whether the trainer continues from a checkpoint: ``resume=true``; ``"auto"`` when ``run_dir``
    holds a complete one (:func:`~lazy_torchrl.trainers.checkpoint.find_checkpoint`, which raises
    on a damaged one).

    Examples:
        >>> import tempfile
        >>> from lazy_torchrl.trainers.resume import resumes
        >>> resumes("auto", tempfile.mkdtemp()), resumes(True, tempfile.mkdtemp())
        (False, True)
    """
    mode = resume_mode(resume)
    if mode == "auto":
        return find_checkpoint(run_dir) is not None
    return mode
