"""Training-loop speed: our loop (synchronous and asynchronous) against the updater's own rate and
against a plain loop in the official BPQL code's structure.

HalfCheetah-v5, a constant observation delay of 5 (``delay.kind=constant``: BPQL's setting), UTD
1, 256-256 networks, batch 256, one learner thread; phases run one after another in one process,
``--reps`` rounds, medians reported, so a slow phase of the shared machine hits every variant:

- ``updater``: ``agent.step(replay_buffer.sample())`` alone, on the buffer a sync run filled: the
  rate the loop would reach if collection cost nothing; also from a plain ``LazyTensorStorage``
  of the same rows, alternating (what the state-once ``HistoryStorage`` costs an update);
- ``sync``: ``OffPolicyTrainer`` with ``collector.async=false`` (collect ``frames_per_batch``
  frames, store, update), 2 ``ParallelEnv`` workers, as ``recipes/lazy_bpql.py`` runs;
- ``async``: the same with ``collector.async=true`` (a collector process of its own, the 2 envs
  stepped in turn there, collects the next batch while the learner stores and updates; weights
  copied every ``sync_every`` updates);
- ``async_compiled``: ``async`` with ``compile=true`` (the update's hand-written gradients
  compiled; compiling happens before the timed part);
- ``plain``: one gymnasium env stepped inline in the learner's process, a queue of the last
  ``d`` observations and actions building the augmented state, a plain tensor ring buffer, one
  plain-PyTorch update (``update_speed.PlainBPQL``, the same networks) per env step: the
  official code's structure.

A phase's rate is env frames per second from the first update on (after ``--warmup`` random
frames) to its last update, so a loop that ends with owed updates pays for them. Ratios:
``sync``/``async`` against ``updater`` (goal >= 0.9) and against ``plain`` (goal >= 1.5).

Usage::

    python benchmarks/training_loop.py                     # table
    python benchmarks/training_loop.py --frames 3000 --reps 2 --json
"""

from __future__ import annotations

import argparse
import collections
import functools
import json
import os
import statistics
import sys
import tempfile
import time

import torch

HERE = os.path.dirname(os.path.abspath(__file__))
TASK, DELAY = "HalfCheetah-v5", 5
PHASES = ("sync", "async", "async_compiled", "plain")


def _stamp(agent, stamps, counts):
    """Record (end time, frames collected, seconds in the step) at every update of ``agent``."""
    step = agent.step

    def timed(batch):
        t0 = time.perf_counter()
        out = step(batch)
        t1 = time.perf_counter()
        stamps.append((t1, counts().frames, t1 - t0))
        return out

    agent.step = timed


def _rate(stamps) -> float:
    """Frames/s between the last update made at the first frame count and the last update made at
    the last one (the updates a batch owes end a cycle of collect + store + update)."""
    last = {}
    for t, f, _ in stamps:
        last[f] = t
    frames = sorted(last)
    return (frames[-1] - frames[0]) / (last[frames[-1]] - last[frames[0]])


def _inner_rate(stamps) -> float:
    """Updates/s counting the time inside the update steps only (what collection beside them costs an update)."""
    return len(stamps) / sum(s[2] for s in stamps)


def train_once(cfg, *, collector, replay_buffer, agent, eval_env):
    """``OffPolicyTrainer(cfg, ...)`` trained once in a temporary run folder, as the benchmarks time a
    recipe's loop: ``(trainer, summary)`` (the trainer keeps its ``batch_times``)."""
    from lazy_torchrl.trainers import OffPolicyTrainer

    with tempfile.TemporaryDirectory() as tmp:
        trainer = OffPolicyTrainer(
            cfg,
            collector=collector,
            replay_buffer=replay_buffer,
            updater=agent,
            policy=agent.policy,
            eval_env=eval_env,
            run_dir=tmp,
            progress=False,
        )
        return trainer, trainer.train()


def ours(
    asynchronous: bool,
    frames: int,
    warmup: int,
    frames_per_batch: int,
    sync_every: int,
    workers: int,
    compile: bool = False,
):
    """Our loop on the recipe's factories; returns (frames/s, updater-alone updates/s on its buffer)."""
    from lazy_torchrl.agents import make_sac_agent
    from lazy_torchrl.collectors import make_collector
    from lazy_torchrl.data import make_replay_buffer
    from lazy_torchrl.envs import make_env, make_parallel_env, make_serial_env
    from lazy_torchrl.trainers import TrainerConfig

    delay = {"kind": "constant", "o_max": DELAY}
    train_env = (
        functools.partial(make_serial_env, workers, TASK, {}, delay, "lazy")
        if asynchronous
        else make_parallel_env(workers, TASK, {}, delay, "lazy", num_threads=1)
    )
    eval_env = make_env(TASK, {}, delay, "lazy")
    agent = make_sac_agent(eval_env, compile=compile)
    rb = make_replay_buffer(agent.buffer_keys, 1_000_000, 256, env=eval_env)
    collector = make_collector(
        train_env,
        agent.policy,
        rb,
        frames_per_batch=frames_per_batch,
        total_frames=frames,
        init_random_frames=warmup,
        asynchronous=asynchronous,
    )
    cfg = TrainerConfig(
        total_frames=frames,
        frames_per_batch=frames_per_batch,
        update_after=warmup // 2,
        eval_every=frames,
        eval_episodes=1,
        eval_max_steps=10,
        checkpoint_every=0,
        asynchronous=asynchronous,
        sync_every=sync_every,
    )
    stamps = []
    _stamp(agent, stamps, lambda: rb.counts)
    train_once(cfg, collector=collector, replay_buffer=rb, agent=agent, eval_env=eval_env)
    steady = [s for s in stamps if s[1] > warmup]
    fps, inner = _rate(steady), _inner_rate(steady)
    ups = updater_alone(agent, rb) if not asynchronous else None
    eval_env.close()
    return fps, ups, inner


def updater_alone(agent, rb, rounds: int = 6, n: int = 50) -> dict:
    """``agent.step(rb.sample())`` updates/s on ``rb`` (a history storage) and on a plain
    ``LazyTensorStorage`` holding the same rows, alternating ``rounds`` x ``n`` updates; medians."""
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    plain_rb = TensorDictReplayBuffer(storage=LazyTensorStorage(len(rb)), batch_size=rb.batch_size)
    plain_rb.extend(rb.storage[: len(rb)].exclude("index"))
    times = {"history": [], "tensor": []}
    for _ in range(rounds):
        for name, buffer in (("history", rb), ("tensor", plain_rb)):
            t0 = time.perf_counter()
            for _ in range(n):
                agent.step(buffer.sample())
            times[name].append(n / (time.perf_counter() - t0))
    return {k: statistics.median(v) for k, v in times.items()}


def plain(frames: int, warmup: int):
    """The official code's structure: inline env, delayed-observation queue, one update per step."""
    import gymnasium as gym

    sys.path.insert(0, HERE)
    from update_speed import PlainBPQL

    env = gym.make(TASK)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    aug_dim = obs_dim + DELAY * act_dim
    agent = PlainBPQL(obs_dim, aug_dim, act_dim)
    cap = frames
    buf = {
        k: torch.zeros(cap, n)
        for k, n in (
            ("x", aug_dim),
            ("s", obs_dim),
            ("a", act_dim),
            ("r", 1),
            ("t", 1),
            ("x2", aug_dim),
            ("s2", obs_dim),
        )
    }
    size, stamps = 0, []
    torch.manual_seed(0)
    s, _ = env.reset(seed=0)
    obs_q = collections.deque([s], maxlen=DELAY + 1)  # the last d+1 true states; the agent sees the oldest
    act_q = collections.deque(maxlen=DELAY)  # the actions taken since it

    def augmented():
        return torch.as_tensor(next(iter(obs_q)), dtype=torch.float32), [
            torch.as_tensor(a, dtype=torch.float32) for a in act_q
        ]

    for frame in range(frames):
        ready = len(obs_q) == DELAY + 1
        x = torch.cat([augmented()[0], *augmented()[1]]) if ready else None
        if frame < warmup or not ready:
            a = env.action_space.sample() if ready else env.action_space.sample() * 0.0
        else:
            with torch.no_grad():
                a = agent.sample(x.unsqueeze(0))[0][0].numpy()
        s2, r, term, trunc, _ = env.step(a)
        act_q.append(a)
        obs_q.append(s2)
        if ready:
            x2 = torch.cat([augmented()[0], *augmented()[1]])
            i = size % cap
            for k, v in (("x", x), ("s", s), ("a", a), ("r", [r]), ("t", [float(term)]), ("x2", x2), ("s2", s2)):
                buf[k][i] = torch.as_tensor(v, dtype=torch.float32)
            size += 1
        s = s2
        if term or trunc:
            s, _ = env.reset()
            obs_q.clear()
            obs_q.append(s)
            act_q.clear()
        if frame >= warmup // 2 and size >= 256:
            idx = torch.randint(0, min(size, cap), (256,))
            agent.train(*(buf[k][idx] for k in ("x", "s", "a", "r", "t", "x2", "s2")))
            stamps.append((time.perf_counter(), frame + 1, 0.0))
    env.close()
    return _rate([st for st in stamps if st[1] > warmup])


def run(
    frames: int = 4000,
    warmup: int = 1000,
    reps: int = 2,
    frames_per_batch: int = 1000,
    async_batch: int = 100,
    sync_every: int = 50,
    workers: int = 2,
) -> dict:
    torch.set_num_threads(1)
    samples = {
        name: [] for name in (*PHASES, "updater", "updater_tensor", "inner_sync", "inner_async", "inner_async_compiled")
    }
    load = [os.getloadavg()[0]]
    for _ in range(reps):
        fps, ups, inner = ours(False, frames, warmup, frames_per_batch, sync_every, workers)
        samples["sync"].append(fps)
        samples["inner_sync"].append(inner)
        samples["updater"].append(ups["history"])
        samples["updater_tensor"].append(ups["tensor"])
        fps, _, inner = ours(True, frames, warmup, async_batch, sync_every, workers)
        samples["async"].append(fps)
        samples["inner_async"].append(inner)
        fps, _, inner = ours(True, frames, warmup, async_batch, sync_every, workers, compile=True)
        samples["async_compiled"].append(fps)
        samples["inner_async_compiled"].append(inner)
        samples["plain"].append(plain(frames, warmup))
        load.append(os.getloadavg()[0])
    med = {k: statistics.median(v) for k, v in samples.items()}
    return {
        "frames_per_s": {k: round(med[k], 1) for k in PHASES},
        "updater_updates_per_s": round(med["updater"], 1),
        "updater_updates_per_s_tensor_storage": round(med["updater_tensor"], 1),
        "update_steps_per_s_inside": {k: round(med[f"inner_{k}"], 1) for k in ("sync", "async", "async_compiled")},
        "vs_updater": {k: round(med[k] / med["updater"], 3) for k in ("sync", "async", "async_compiled")},
        "vs_plain": {k: round(med[k] / med["plain"], 3) for k in ("sync", "async", "async_compiled")},
        "samples": {k: [round(x, 1) for x in v] for k, v in samples.items()},
        "settings": {
            "task": TASK,
            "delay": DELAY,
            "frames": frames,
            "warmup": warmup,
            "reps": reps,
            "frames_per_batch": {"sync": frames_per_batch, "async": async_batch},
            "sync_every": sync_every,
            "workers": workers,
            "learner_threads": 1,
        },
        "loadavg_1min": load,
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=4000, help="env frames per phase")
    parser.add_argument("--warmup", type=int, default=1000, help="random frames before the timed part")
    parser.add_argument("--reps", type=int, default=2, help="rounds of the phases (medians reported)")
    parser.add_argument("--async-batch", type=int, default=100, help="frames_per_batch of the asynchronous collector")
    parser.add_argument("--sync-every", type=int, default=50)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    r = run(args.frames, args.warmup, args.reps, async_batch=args.async_batch, sync_every=args.sync_every)
    if args.json:
        print(json.dumps(r))
        return r
    print(
        f"# training loop, {TASK}, constant delay {DELAY}, UTD 1, 256-256, batch 256, 1 learner thread; "
        f"{args.reps} rounds, medians; 1-min load average {r['loadavg_1min']}"
    )
    print(
        f"updater alone (sample + step): {r['updater_updates_per_s']:.1f} updates/s from the history storage, "
        f"{r['updater_updates_per_s_tensor_storage']:.1f} from a plain LazyTensorStorage of the same rows"
    )
    inside = r["update_steps_per_s_inside"]
    print("update steps alone while the loop runs: " + ", ".join(f"{v:.1f}/s ({k})" for k, v in inside.items()))
    for k in PHASES:
        extra = "" if k == "plain" else f"  x{r['vs_updater'][k]:.2f} of the updater, x{r['vs_plain'][k]:.2f} of plain"
        print(f"{k:<15}{r['frames_per_s'][k]:>8.1f} frames/s{extra}")
    return r


if __name__ == "__main__":
    main(sys.argv[1:])
