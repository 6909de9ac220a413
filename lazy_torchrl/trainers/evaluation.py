"""Deterministic evaluation: :func:`play_episodes`, :func:`evaluate` (mean and std of the return) and
:func:`write_learning_curve` (the run's ``learning_curve.png``), shared by the trainer
(:class:`~lazy_torchrl.trainers.OffPolicyTrainer`) and playback (:mod:`lazy_torchrl.trainers.playback`)."""

from __future__ import annotations

import io
from collections.abc import Mapping
from pathlib import Path

import torch
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type

from .checkpoint import write_atomic

__all__ = ["evaluate", "play_episodes", "write_learning_curve"]


def play_episodes(env: EnvBase, policy, episodes: int, max_steps: int, *, first_env: EnvBase | None = None):
    """Returns and lengths of ``episodes`` deterministic episodes (``env.rollout`` each, no grad);
    ``first_env`` (a wrapper of ``env``, e.g. a video recorder) plays the first one."""
    returns, lengths = [], []
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for i in range(episodes):
            player = first_env if (i == 0 and first_env is not None) else env
            td = player.rollout(max_steps, policy, break_when_any_done=True, auto_cast_to_device=True)
            returns.append(float(td["next", "reward"].sum()))
            lengths.append(int(td.shape[-1]))
    return returns, lengths


def evaluate(env: EnvBase, policy, episodes: int, max_steps: int) -> tuple[float, float]:
    """Mean and std of the undiscounted return of ``episodes`` deterministic episodes.

    Examples:
        >>> from torchrl.envs.utils import RandomPolicy
        >>> from lazy_torchrl.envs import StepCountingEnv
        >>> from lazy_torchrl.trainers import evaluate
        >>> env = StepCountingEnv(max_steps=5)  # reward: the step index + 1, done after 5 steps
        >>> evaluate(env, RandomPolicy(env.action_spec), episodes=3, max_steps=100)
        (15.0, 0.0)
    """
    t = torch.tensor(play_episodes(env, policy, episodes, max_steps)[0], dtype=torch.float64)
    return float(t.mean()), float(t.std(unbiased=False))


def write_learning_curve(evals, path: Path, title: str) -> None:
    """The evaluation returns (mean ± std) against frames, as a PNG, written whole or not at all
    (:func:`~lazy_torchrl.trainers.checkpoint.write_atomic`).

    ``evals``: ``(frames, mean, std)`` rows, one curve; or a mapping of labels to such rows, one
    labelled curve each (e.g. ``benchmarks/model_cost.py``'s two ways of playing one policy).

    Examples:
        >>> import tempfile
        >>> from pathlib import Path
        >>> from lazy_torchrl.trainers import write_learning_curve
        >>> path = Path(tempfile.mkdtemp()) / "curve.png"
        >>> write_learning_curve([(1000, 10.0, 2.0), (2000, 30.0, 5.0)], path, "a run")
        >>> path.read_bytes()[:4]
        b'\\x89PNG'
        >>> write_learning_curve({"a": [(1000, 10.0, 2.0)], "b": [(1000, 12.0, 1.0)]}, path, "two ways")
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    curves = evals if isinstance(evals, Mapping) else {None: evals}
    for label, rows in curves.items():
        if rows:
            f, m, s = (torch.tensor([e[i] for e in rows], dtype=torch.float64) for i in range(3))
            ax.plot(f.numpy(), m.numpy(), marker="o", label=label)
            ax.fill_between(f.numpy(), (m - s).numpy(), (m + s).numpy(), alpha=0.25)
    if isinstance(evals, Mapping):
        ax.legend()
    ax.set_xlabel("frames")
    ax.set_ylabel("evaluation return")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    image = io.BytesIO()
    fig.savefig(image, format=Path(path).suffix.lstrip(".") or "png", dpi=100)
    plt.close(fig)
    write_atomic(path, image.getvalue())  # whole or not at all
