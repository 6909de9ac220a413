"""Evaluate a trained policy: the run's env and delays, its ``policy.pt``, deterministic episodes.

Rebuilds the run's env (task, env kwargs, delay model, re-timer) from the resolved config saved
with the policy, loads the policy (``torch.load(weights_only=True)``), plays ``episodes``
deterministic episodes (no-ops while the re-timed state is not valid, as the run's evaluations
did), prints each return and their mean ± std, and writes them to ``<run>/evaluate.json``
(``<run>/evaluate_<frames>.json`` for a policy the run kept, ``run=<run>/policies/<frames>.pt``).

    python recipes/evaluate.py run=<run folder>                       # 10 episodes, seed 0
    python recipes/evaluate.py run=<run folder> episodes=20 seed=1 max_steps=500
    python recipes/evaluate.py run=<run folder> video=true            # also record the first episode
    python recipes/evaluate.py run=<delayed-SAC run> true_state=true  # its SAC actor on the true state
    python recipes/evaluate.py run=<run folder>/policies/000500000.pt  # a kept policy (checkpoint.keep_policies)

``video=true`` records the first episode with TorchRL's ``PixelRenderTransform`` and
``VideoRecorder`` into ``<run>/logs/evaluate/videos/episode_0.mp4`` (a ``CSVLogger``), once
MuJoCo is found to render headless (``MUJOCO_GL=egl``, then ``osmesa``); where it cannot, or
where the mp4 encoder (torchcodec) is missing, a one-line message says why and the episodes are
played all the same. ``true_state=true`` (delayed-SAC runs only) plays the same episodes with
the SAC actor on the undelayed state instead of the forward model's prediction: what a perfect
model would score. Every config key is described in ``recipes/config/evaluate.yaml``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import hydra
from omegaconf import DictConfig

import config_schema  # noqa: F401  (registers evaluate.yaml's schema)


def _video_setup(cfg: DictConfig) -> tuple[str | None, str | None]:
    """``(video_format, note)``: the format to record in (``None``: no video) and what to tell the user."""
    from lazy_torchrl.trainers.playback import find_render_backend, mp4_encoder_missing

    video_format = str(cfg.video_format)
    if video_format not in ("mp4", "pt", "memmap"):
        raise SystemExit(f"evaluate.py: video_format must be mp4, pt or memmap, got video_format={video_format!r}")
    backend, why = find_render_backend()
    if backend is None:
        return None, f"video: not recorded: {why}"
    os.environ["MUJOCO_GL"] = backend  # read by gymnasium's renderer when it makes its context (the first render)
    if video_format == "mp4":
        missing = mp4_encoder_missing()
        if missing is not None:
            return (
                "pt",
                f"video: no mp4 encoder: {missing}; saving the frames as a .pt tensor instead (video_format=pt)",
            )
    return video_format, None


@hydra.main(config_path="config", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    if cfg.run is None:
        raise SystemExit(
            "evaluate.py: run=<run folder> is required: the folder of a finished training run, holding policy.pt"
        )
    import torch

    from lazy_torchrl.envs import action_delay_of
    from lazy_torchrl.trainers.checkpoint import write_atomic
    from lazy_torchrl.trainers.playback import load_policy, recording_env, run_episodes

    torch.set_num_threads(int(cfg.threads))

    # 1. The trained policy and the run's config (task, delays, re-timer, network sizes).
    try:
        trained = load_policy(Path(str(cfg.run)).expanduser())
    except (FileNotFoundError, ValueError) as e:
        raise SystemExit(f"evaluate.py: {e}") from None
    run_dir = trained.run_dir
    kept = trained.path.parent != run_dir  # a policy kept at a checkpoint: its own results file
    out = (
        Path(str(cfg.out))
        if cfg.out is not None
        else run_dir / (f"evaluate_{trained.path.stem}.json" if kept else "evaluate.json")
    )
    max_steps = int(cfg.max_steps if cfg.max_steps is not None else trained.config["eval"]["max_steps"])
    true_state = cfg.true_state
    if not isinstance(true_state, bool):  # bool("no") would be True
        raise SystemExit(f"evaluate.py: true_state must be true or false, got true_state={true_state!r}")
    if true_state and trained.recipe != "delayed_sac":
        raise SystemExit(
            f"evaluate.py: true_state=true needs a delayed-SAC run, got {trained.config.get('algorithm')!r}"
        )
    print(
        f"evaluating {trained.describe()}: {trained.path}"
        + (" (its SAC actor on the true state, no forward model)" if true_state else "")
    )

    # 2. The run's env (rendering frames too when a video is recorded: the same episodes either way).
    video_format, note, video_path = (None, None, None)
    if cfg.video:
        video_format, note = _video_setup(cfg)
        if note:
            print(note)
    if video_format is None:
        env = trained.make_env()
    else:
        width, height = (int(v) for v in cfg.video_size)
        env = trained.make_env(render_mode="rgb_array", width=width, height=height)
    policy = trained.acting_policy(env, true_state=true_state)
    first_env = recorder = None
    if video_format is not None:
        from torchrl.record import CSVLogger

        logger = CSVLogger("evaluate", log_dir=str(out.parent / "logs"), video_format=video_format)
        first_env, recorder = recording_env(env, logger, tag="episode")

    # 3. Deterministic episodes; the first one recorded when a video is asked for.
    episodes = run_episodes(env, policy, int(cfg.episodes), max_steps, seed=int(cfg.seed), first_env=first_env)
    if recorder is not None:
        recorder.dump()
        video_path = str(out.parent / "logs" / "evaluate" / "videos" / f"episode_0.{video_format}")
        print(f"video of episode 0 ({episodes.lengths[0] + 1} frames): {video_path}")
    env.close()

    # 4. Report: per-episode returns, mean ± std, written to evaluate.json.
    for i, (ret, steps) in enumerate(zip(episodes.returns, episodes.lengths)):
        print(f"episode {i}: return {ret:.1f} ({steps} steps)")
    print(
        f"return {episodes.mean:.1f} ± {episodes.std:.1f} over {len(episodes.returns)} episodes (seed {cfg.seed}, max_steps {max_steps})"
    )
    result = {
        "run": str(run_dir),
        "policy": str(trained.path),
        "algorithm": trained.config.get("algorithm"),
        "env": trained.config["env"]["name"],
        "delay": trained.config.get("delay") if trained.valid_key is not None else None,
        "action_delay": action_delay_of(trained.config),
        "true_state": true_state,
        "frames": trained.info.get("frames"),
        "updates": trained.info.get("updates"),
        "episodes": len(episodes.returns),
        "seed": int(cfg.seed),
        "max_steps": max_steps,
        "returns": episodes.returns,
        "lengths": episodes.lengths,
        "return_mean": episodes.mean,
        "return_std": episodes.std,
        "video": video_path,
        "video_note": note,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, json.dumps(result, indent=2))  # whole or not at all
    print(f"-> {out}")
    return result


if __name__ == "__main__":
    main()
