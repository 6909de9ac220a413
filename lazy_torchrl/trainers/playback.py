"""Play back a trained policy: load ``policy.pt``, rebuild the run's env, run deterministic episodes.

A finished run folder holds ``policy.pt`` (:func:`~lazy_torchrl.trainers.checkpoint.save_policy`):
the acting policy's weights and the run's resolved config. :func:`load_policy` reads it with
``torch.load(weights_only=True)``, rebuilds the acting policy of the run's recipe with the
package's own agent factories and loads the weights into it (a :class:`TrainedPolicy`);
:func:`make_eval_env` rebuilds the run's env (task, env kwargs, delay model, re-timer);
:func:`run_episodes` runs deterministic episodes as the trainer's evaluation does
(:func:`~lazy_torchrl.trainers.evaluate`: no-ops while the re-timed state is not valid).
:func:`find_render_backend`, :func:`mp4_encoder_missing` and :func:`recording_env` record an episode with TorchRL's
``VideoRecorder`` where MuJoCo can render headless. ``recipes/evaluate.py`` puts them together.

The algorithm is read from the config's ``algorithm``, looked up in the agent registry
(:func:`~lazy_torchrl.agents.spec_of`): the stream it acts on, its valid key, the config keys that
shape its policy and its agent builder.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torchrl.envs import Compose, EnvBase, TransformedEnv

from ..agents.registry import config_value, spec_of
from ..envs.calibrate import with_calibrated_bound
from ..envs.factories import action_delay_of, make_env
from ..modules.warmup import WarmupPolicy
from .checkpoint import POLICIES, POLICY
from .evaluation import play_episodes

__all__ = [
    "Episodes",
    "TrainedPolicy",
    "find_render_backend",
    "load_policy",
    "make_eval_env",
    "mp4_encoder_missing",
    "recording_env",
    "run_episodes",
]

_POLICY_FORMAT = "lazy_torchrl.policy"
#: MuJoCo's headless OpenGL backends, in the order tried
_HEADLESS = ("egl", "osmesa")


def make_eval_env(config: Mapping, **gym_kwargs) -> TransformedEnv:
    """The run's env, as its recipe built its evaluation env: task, env kwargs, delay model, re-timer.

    Args:
        config (mapping): the run's resolved config (``env.name``, ``env.kwargs``, ``delay``,
            ``action_delay`` (lazy-BPQL), ``algorithm`` and the recipe's keys, e.g. lazy-BPQL's ``lazy``
            group; with ``delay.agent_o_max: auto`` the run's estimated bound, recomputed from its
            ``seed`` by :func:`~lazy_torchrl.envs.calibrate_bound`).

    Keyword Args:
        gym_kwargs: more keyword arguments of ``gymnasium.make``, over the run's ``env.kwargs``
            (e.g. ``render_mode="rgb_array", width=240, height=240`` to record a video).

    Returns:
        TransformedEnv: from :func:`~lazy_torchrl.envs.make_env` (the delay-free env for
        ``sac_delay_free``).

    Examples:
        >>> from lazy_torchrl.trainers.playback import make_eval_env
        >>> config = {"algorithm": "dcac_newest", "dcac": {"retiming": "newest"},
        ...           "env": {"name": "InvertedPendulum-v5", "kwargs": {}}, "delay": {"kind": "uniform", "o_max": 2}}
        >>> env = make_eval_env(config)
        >>> env.rollout(3)["newest", "augmented"].shape
        torch.Size([3, 7])
    """
    env_kwargs = spec_of(config).env_kwargs(config)  # the algorithm's stream, its `lazy` group and action delays
    gym_kwargs = {**dict(config_value(config, "env.kwargs") or {}), **gym_kwargs}
    delay = None if env_kwargs["retiming"] is None else dict(config_value(config, "delay"))
    # an estimated bound: the one the run trained with (the same calibration, from the run's seed)
    env_kwargs["retiming_kwargs"] = with_calibrated_bound(
        delay, env_kwargs["retiming_kwargs"], seed=lambda: int(config_value(config, "seed"))
    )
    return make_env(config_value(config, "env.name"), gym_kwargs, delay, **env_kwargs)


@dataclass
class TrainedPolicy:
    """A trained acting policy with what is needed to play it back (made by :func:`load_policy`).

    Args:
        policy (nn.Module): the acting policy (e.g. a ``ProbabilisticActor``) with the saved
            weights, in eval mode; it reads only re-timed keys.
        config (dict): the run's resolved config.
        recipe (str): the recipe that trained it, one of :data:`~lazy_torchrl.agents.RECIPES`.
        valid_key (nested key or None): where the policy acts (no-ops elsewhere); ``None``: always.
        path (Path): the policy file.
        info (dict): the other entries of the file (``frames``, ``updates``, ``in_keys``, ...).

    Examples:
        :func:`load_policy` makes them from a run folder; by hand:

        >>> import torch
        >>> from pathlib import Path
        >>> from lazy_torchrl.trainers.playback import TrainedPolicy
        >>> config = {"algorithm": "lazy_bpql", "env": {"name": "InvertedPendulum-v5", "kwargs": {}},
        ...           "delay": {"kind": "uniform", "o_max": 5}}
        >>> trained = TrainedPolicy(torch.nn.Identity(), config, "lazy_bpql", ("lazy", "valid"), Path("run/policy.pt"), {"frames": 1000})
        >>> trained.describe()
        'lazy_bpql on InvertedPendulum-v5, uniform delays, o_max=5 (1000 frames)'
        >>> trained.make_env().observation_spec["lazy", "augmented"].shape  # |S| + o_max |A| = 4 + 5
        torch.Size([9])
        >>> kept = TrainedPolicy(torch.nn.Identity(), config, "lazy_bpql", ("lazy", "valid"), Path("run/policies/000001000.pt"))
        >>> str(trained.run_dir), str(kept.run_dir)  # a policy the run kept at a checkpoint: the same run folder
        ('run', 'run')
    """

    policy: torch.nn.Module
    config: dict
    recipe: str
    valid_key: Any
    path: Path
    info: dict = field(default_factory=dict)

    @property
    def run_dir(self) -> Path:
        """The run folder: the policy file's folder, or its parent for a policy the run kept at a
        checkpoint (``<run>/policies/<frames>.pt``, ``checkpoint.keep_policies``)."""
        folder = self.path.parent
        return folder.parent if folder.name == POLICIES else folder

    def make_env(self, **gym_kwargs) -> TransformedEnv:
        """The run's env (:func:`make_eval_env` of :attr:`config`)."""
        return make_eval_env(self.config, **gym_kwargs)

    def acting_policy(self, env: EnvBase, *, true_state: bool = False) -> WarmupPolicy:
        """:attr:`policy` behind the trainer's :class:`~lazy_torchrl.modules.WarmupPolicy`: a no-op
        (zeros) wherever :attr:`valid_key` is False, as in the run's evaluations.

        ``true_state=True`` (delayed-SAC only) is a diagnostic, not a delayed agent: the SAC actor
        acts on the env's undelayed ``"observation"`` instead of the forward model's prediction,
        at the same steps (the same no-ops). Its return is what a perfect model would score; the
        gap to the default is what the model's errors cost.
        """
        if not isinstance(true_state, bool):
            raise TypeError(f"true_state must be a bool, got true_state={true_state!r}.")
        policy = self.policy
        if true_state:
            if self.recipe != "delayed_sac":
                raise ValueError(
                    f"true_state=True: only a delayed-SAC policy has an actor on true states, "
                    f"this one is {self.config.get('algorithm')!r} (recipe {self.recipe!r})."
                )
            policy = self.policy.actor  # ModelRolloutPolicy's SAC actor, on "observation"
        return WarmupPolicy(policy, env.action_spec, valid_key=self.valid_key)

    def describe(self) -> str:
        """One line: the algorithm, task, delays and training progress."""
        c = self.config
        delay = c.get("delay") or {}
        delays = "no delays" if self.valid_key is None else f"{delay.get('kind')} delays, o_max={delay.get('o_max')}"
        action_delay = action_delay_of(c)
        if action_delay is not None:
            delays += f", {action_delay['kind']} action delays, a_max={action_delay['a_max']}"
        trained = ", ".join(f"{self.info[k]} {k}" for k in ("frames", "updates") if k in self.info)
        return f"{c.get('algorithm')} on {c.get('env', {}).get('name')}, {delays}" + (
            f" ({trained})" if trained else ""
        )


def load_policy(path) -> TrainedPolicy:
    """Rebuild a run's trained acting policy from its ``policy.pt``.

    Reads the file with ``torch.load(weights_only=True, map_location="cpu")``, finds the algorithm
    in the agent registry (:func:`~lazy_torchrl.agents.spec_of`), rebuilds the run's env
    (:func:`make_eval_env`) for its specs and the algorithm's agent with its builder
    (:meth:`AgentSpec.build <lazy_torchrl.agents.AgentSpec.build>`: ``make_sac_agent``,
    ``make_sac_variant_agent``, ``make_delayed_sac_agent``, ``make_dcac_agent``), then loads the saved
    weights into its policy (strictly: every key, every shape). Only the settings that shape the
    acting policy are read (:attr:`AgentSpec.policy_keys <lazy_torchrl.agents.AgentSpec.policy_keys>`:
    ``network.hidden``; ``model.hidden`` and ``model.normalize`` for delayed-SAC;
    ``dcac.age_one_hot`` for DC/AC); the temperature, discount and learning rates do not touch it.
    The caller's torch RNG is left as it was (the fresh networks' initialisation draws are undone).

    Args:
        path (path): a run folder (holding ``policy.pt``) or a policy file.

    Returns:
        TrainedPolicy: the policy (CPU, eval mode), the run's config, its recipe and valid key.

    Raises:
        FileNotFoundError: no such folder or file (the message names it).
        ValueError: a damaged or foreign file, a config without what the recipe needs, an
            unknown algorithm, or weights that do not fit the rebuilt policy (the message names the file).

    Examples:
        >>> import tempfile, torch
        >>> from pathlib import Path
        >>> from lazy_torchrl.agents import make_sac_agent
        >>> from lazy_torchrl.trainers.checkpoint import save_policy
        >>> from lazy_torchrl.trainers.playback import load_policy, make_eval_env, run_episodes
        >>> config = {"algorithm": "lazy_bpql", "env": {"name": "InvertedPendulum-v5", "kwargs": {}},
        ...           "delay": {"kind": "uniform", "o_max": 2}, "network": {"hidden": [8]}}
        >>> trained = make_sac_agent(make_eval_env(config), hidden=[8]).policy
        >>> with tempfile.TemporaryDirectory() as run:
        ...     _ = save_policy(Path(run, "policy.pt"), trained, config=config, frames=0)
        ...     loaded = load_policy(run)
        >>> loaded.recipe, loaded.valid_key, loaded.policy.in_keys
        ('lazy_bpql', ('lazy', 'valid'), [('lazy', 'augmented')])
        >>> all(torch.equal(a, b) for a, b in zip(trained.parameters(), loaded.policy.parameters()))
        True
        >>> env = loaded.make_env()
        >>> episodes = run_episodes(env, loaded.acting_policy(env), 2, max_steps=20, seed=0)
        >>> len(episodes.returns), episodes.lengths[0] <= 20
        (2, True)
        >>> load_policy(Path(tempfile.gettempdir(), "no-such-run"))
        Traceback (most recent call last):
        ...
        FileNotFoundError: run folder or policy file ... does not exist
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"run folder or policy file {path} does not exist")
    if path.is_dir():
        run_dir, path = path, path / POLICY
        if not path.is_file():
            raise FileNotFoundError(
                f"{path} not found: run folder {run_dir} holds no trained policy (a run writes {POLICY} when it "
                "finishes; a killed run can be finished with resume=true)"
            )
    try:
        saved = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as e:  # a truncated or altered zip, a pickle with foreign objects, ...
        raise ValueError(
            f"{path} does not load with torch.load(weights_only=True) (damaged or not a policy file): {e}"
        ) from e
    if not isinstance(saved, dict) or saved.get("format") != _POLICY_FORMAT:
        raise ValueError(
            f"{path} is not a lazy_torchrl policy file (no format {_POLICY_FORMAT!r}; written by save_policy)"
        )
    config = saved.get("config") or {}
    spec = spec_of(config, where=str(path))
    kwargs = spec.policy_kwargs(config, where=str(path))  # e.g. network.hidden: what shapes the acting policy
    env = make_eval_env(config)
    try:
        with torch.random.fork_rng(devices=[]):  # initialising the networks must not move the caller's RNG
            policy = spec.build(env, **kwargs).policy
    finally:
        env.close()
    try:
        policy.load_state_dict(saved["state_dict"])
    except (RuntimeError, KeyError, TypeError) as e:
        raise ValueError(
            f"{path}: the saved weights do not fit the {spec.recipe} policy rebuilt from its config: {e}"
        ) from e
    policy.eval()
    info = {k: v for k, v in saved.items() if k not in ("state_dict", "config", "format")}
    return TrainedPolicy(
        policy=policy, config=dict(config), recipe=spec.recipe, valid_key=spec.valid_key, path=path, info=info
    )


@dataclass
class Episodes:
    """The undiscounted returns and lengths (steps) of played episodes (from :func:`run_episodes`).

    Args:
        returns (list of float): one per episode.
        lengths (list of int): steps of each episode.

    Examples:
        >>> from lazy_torchrl.trainers.playback import Episodes
        >>> e = Episodes([1.0, 3.0], [10, 30])
        >>> e.mean, e.std
        (2.0, 1.0)
    """

    returns: list
    lengths: list

    @property
    def mean(self) -> float:
        """The mean return."""
        return float(torch.tensor(self.returns, dtype=torch.float64).mean())

    @property
    def std(self) -> float:
        """The standard deviation of the returns (over the episodes played, as the trainer's ``evaluate``)."""
        return float(torch.tensor(self.returns, dtype=torch.float64).std(unbiased=False))


def run_episodes(
    env: EnvBase, policy, episodes: int, max_steps: int, *, seed: int | None = None, first_env: EnvBase | None = None
) -> Episodes:
    """Play ``episodes`` deterministic episodes, as the trainer's :func:`~lazy_torchrl.trainers.evaluate`.

    Each episode is ``env.rollout(max_steps, policy, break_when_any_done=True)`` under
    ``torch.no_grad()`` and ``ExplorationType.DETERMINISTIC``; its return is the sum of
    ``("next", "reward")`` (the env's reward, not a re-timed one).

    Args:
        env (EnvBase): the env (e.g. :meth:`TrainedPolicy.make_env`).
        policy: the acting policy (e.g. :meth:`TrainedPolicy.acting_policy`, which applies no-ops
            while the re-timed state is not valid).
        episodes (int): how many episodes.
        max_steps (int): step limit of an episode.

    Keyword Args:
        seed (int, optional): ``torch.manual_seed(seed); env.set_seed(seed)`` first, so that the same
            seed plays the same episodes (delays included). Defaults to none (continue as is).
        first_env (EnvBase, optional): plays the first episode instead of ``env``: a wrapper of
            ``env`` (e.g. :func:`recording_env`), so the episodes are those ``env`` alone would play.

    Returns:
        Episodes: the returns and lengths.

    Examples:
        >>> from lazy_torchrl.envs import make_env
        >>> from lazy_torchrl.trainers.playback import run_episodes
        >>> env = make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 2})
        >>> zeros = lambda td: td.set("action", env.action_spec.zero())
        >>> a = run_episodes(env, zeros, 3, max_steps=50, seed=1)
        >>> a.returns == run_episodes(env, zeros, 3, max_steps=50, seed=1).returns, len(a.lengths)  # same seed, same episodes
        (True, 3)
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive int, got episodes={episodes!r}.")
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
        raise ValueError(f"max_steps must be a positive int, got max_steps={max_steps!r}.")
    if seed is not None:
        torch.manual_seed(seed)
        env.set_seed(seed)
    return Episodes(*play_episodes(env, policy, episodes, max_steps, first_env=first_env))


# -- video ----------------------------------------------------------------------------------------
_PROBE = """
import mujoco
ctx = mujoco.GLContext(16, 16)
ctx.make_current()
model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
ctx.free()
"""


def _probe(backend: str, timeout: float) -> str | None:
    """``None`` if MuJoCo makes an OpenGL context with ``MUJOCO_GL=backend`` (in a child process), else why not."""
    env = {**os.environ, "MUJOCO_GL": backend}
    env.pop("PYOPENGL_PLATFORM", None)  # mujoco's egl/osmesa modules set it to their own platform
    try:
        out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return f"no context within {timeout:.0f} s"
    if out.returncode == 0:
        return None
    lines = [line.strip() for line in (out.stderr or "").strip().splitlines() if line.strip()]
    return lines[-1] if lines else f"exit status {out.returncode}"


def find_render_backend(*, timeout: float = 60.0) -> tuple[str | None, str]:
    """A headless OpenGL backend MuJoCo can render with here, tried in a child process.

    ``MUJOCO_GL`` as set by the user, else ``egl`` (a GPU driver's or Mesa's libEGL), then
    ``osmesa`` (Mesa's software renderer, libOSMesa).

    Keyword Args:
        timeout (float): seconds each try may take.

    Returns:
        ``(backend, message)``: the backend to set as ``MUJOCO_GL`` and an empty message, or
        ``None`` and one line saying why each try failed and what to install.

    Examples:
        >>> from lazy_torchrl.trainers.playback import find_render_backend
        >>> backend, why = find_render_backend()
        >>> backend in ("egl", "osmesa") or why.startswith("MuJoCo cannot render headless")
        True
    """
    user = os.environ.get("MUJOCO_GL")
    tried = []
    for backend in [user] if user else _HEADLESS:
        why = _probe(backend, timeout)
        if why is None:
            return backend, ""
        tried.append(f"MUJOCO_GL={backend}: {why}")
    hint = (
        "unset MUJOCO_GL or set it to egl or osmesa"
        if user
        else "install EGL (a GPU driver's libEGL, or Mesa's: apt-get install libegl1 libgl1-mesa-dri) or "
        "OSMesa (apt-get install libosmesa6)"
    )
    return None, f"MuJoCo cannot render headless here ({'; '.join(tried)}): {hint}"


def mp4_encoder_missing() -> str | None:
    """``None`` if TorchRL can write mp4 videos here (``torchcodec``'s ``VideoEncoder``), else why not and where to get it.

    Examples:
        >>> from lazy_torchrl.trainers.playback import mp4_encoder_missing
        >>> mp4_encoder_missing() is None or "torchcodec" in mp4_encoder_missing()
        True
    """
    try:
        from torchcodec.encoders import VideoEncoder  # noqa: F401  (TorchRL's mp4 writer)
    except ImportError as e:
        return (
            f"TorchRL writes mp4 with torchcodec, which does not import here ({e}): pip install 'torchcodec>=0.10.0' "
            "(it needs FFmpeg's shared libraries, e.g. apt-get install ffmpeg)"
        )
    return None


def _contiguous(frame: np.ndarray) -> np.ndarray:
    """MuJoCo's frames are flipped views (negative strides) that a tensor cannot hold."""
    return np.ascontiguousarray(frame)


def recording_env(env: TransformedEnv, logger, *, tag: str = "episode", fps: int | None = None):
    """``env`` wrapped to record what it renders with TorchRL's ``PixelRenderTransform`` and ``VideoRecorder``.

    The wrapper shares ``env`` (its state, seeds and delays): play the recorded episode through
    the wrapper and the others through ``env`` (``run_episodes(..., first_env=wrapper)``), then
    ``recorder.dump()`` writes the video through ``logger`` (e.g. a ``CSVLogger`` with
    ``video_format="mp4"``). ``env`` must render frames (``render_mode="rgb_array"``) and MuJoCo
    needs a headless backend (:func:`find_render_backend`, set as ``MUJOCO_GL`` before the first
    render). The wrapper's specs are computed here, which resets ``env`` once: seed after this.

    Args:
        env (TransformedEnv): the env to record, e.g. ``make_eval_env(config, render_mode="rgb_array")``.
        logger (Logger): where ``VideoRecorder`` writes the video.

    Keyword Args:
        tag (str): the video's name in the logger (``<tag>_0.mp4`` with a ``CSVLogger``).
        fps (int, optional): frames per second; defaults to the env's ``render_fps`` metadata (real time).

    Returns:
        ``(wrapper, recorder)``: the recording env and its ``VideoRecorder``.

    Examples:
        >>> import tempfile, torch
        >>> from pathlib import Path
        >>> from torchrl.record import CSVLogger
        >>> from lazy_torchrl.envs import make_env
        >>> from lazy_torchrl.trainers.playback import recording_env
        >>> frames = torch.zeros(16, 16, 3, dtype=torch.uint8).numpy()
        >>> env = make_env("InvertedPendulum-v5")
        >>> env.base_env.render = lambda: frames  # a stand-in for MuJoCo's headless renderer
        >>> with tempfile.TemporaryDirectory() as out:
        ...     wrapper, recorder = recording_env(env, CSVLogger("video", log_dir=out, video_format="pt"), fps=25)
        ...     steps = wrapper.rollout(5, lambda td: td.set("action", torch.zeros(1))).shape[0]  # upright 5 steps
        ...     recorder.dump()
        ...     video = torch.load(Path(out, "video", "videos", "episode_0.pt"))
        >>> video.shape  # [1, reset + steps, 3, H, W]
        torch.Size([1, 6, 3, 16, 16])
    """
    from torchrl.record import PixelRenderTransform, VideoRecorder

    if fps is None:
        metadata = getattr(getattr(env.base_env, "_env", None), "metadata", None) or {}
        fps = round(metadata.get("render_fps", 30))
    recorder = VideoRecorder(logger, tag=tag, in_keys=["pixels"], skip=1, fps=fps)
    wrapper = TransformedEnv(
        env, Compose(PixelRenderTransform(out_keys=["pixels"], preproc=_contiguous), recorder), auto_unwrap=False
    )
    _ = wrapper.observation_spec  # PixelRenderTransform resets and renders once for its spec: now, not mid-evaluation
    recorder.obs.clear()
    recorder.count = 0
    return wrapper, recorder
