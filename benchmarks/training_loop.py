"""Training-loop speed: our loop in each collection mode against the updater's own rate, against a
plain loop in the official BPQL code's structure, and against the machine's floor.

HalfCheetah-v5, a constant observation delay of 5 (``delay.kind=constant``: BPQL's setting), UTD
1, 256-256 networks, batch 256; the phases (:data:`PHASES`: mode, learner threads, compile) run one
after another in one process, ``--reps`` rounds, medians reported, so a slow phase of the shared
machine hits every variant:

- ``updater``: ``agent.step(replay_buffer.sample())`` alone, on the buffer a sync run filled: the
  rate the loop would reach if collection cost nothing; also from a plain ``LazyTensorStorage``
  of the same rows, alternating (what the state-once ``HistoryStorage`` costs an update);
- ``sync``: ``OffPolicyTrainer`` in ``collector.mode=sync`` (collect ``frames_per_batch`` frames,
  store, update), 2 ``ParallelEnv`` workers;
- ``overlap``, ``overlap_2threads``: ``collector.mode=overlap`` (a collector process of its own
  steps the 2 envs in turn and collects batch k+1 with the weights of after batch k-1's updates
  while the learner updates on batch k), 1 or 2 learner threads; :data:`FASTEST` is the fastest
  arrangement on 2 cores and the recipes' default there;
- ``async``: ``collector.mode=async`` (the collector free-running, weights copied every
  ``sync_every`` updates); ``async_compiled``: with ``compile=true`` (compiled before the timed part);
- ``plain``, ``plain_2threads``: one gymnasium env stepped inline in the learner's process, a queue
  of the last ``d`` observations and actions building the augmented state, a plain tensor ring
  buffer, one plain-PyTorch update (``update_speed.PlainBPQL``, the same networks) per env step:
  the official code's structure, at 1 thread and at torch's 2 (the official code sets none).

A phase's rate is env frames per second from the first update on (after ``--warmup`` random
frames) to its last update, so a loop that ends with owed updates pays for them. The floor is the
recipes' update's matrix products alone at their shapes (``update_speed.matmul_floor``, timed on
the first synchronous phase's buffer at 1 and 2 threads), as frames/s at UTD 1: what no loop can
pass. Ratios: each loop against ``updater`` and against the faster ``plain`` (goal for
:data:`FASTEST`: >= 2). ``--seeds K`` also times ``K`` seeds trained in one run against ``K``
single runs one after another (:func:`seeds_vs_singles`; goal >= 1.4).

Usage::

    python benchmarks/training_loop.py                     # table, every phase
    python benchmarks/training_loop.py --phases sync,overlap_2threads,plain,plain_2threads --seeds 3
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
#: name -> (mode, learner threads, compile); "plain" is the official code's structure
PHASES = {
    "sync": ("sync", 1, False),
    "async": ("async", 1, False),
    "async_compiled": ("async", 1, True),
    "overlap": ("overlap", 1, False),
    "overlap_2threads": ("overlap", 2, False),
    "plain": ("plain", 1, False),
    "plain_2threads": ("plain", 2, False),
}
#: the fastest arrangement on 2 cores and the recipes' default there (``collector.mode`` null is
#: overlap, ``threads: auto`` is 2), the end-to-end goal's
FASTEST = "overlap_2threads"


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


def make_trainer(cfg, *, collector, replay_buffer, agent, eval_env, run_dir):
    """``OffPolicyTrainer(cfg, ...)`` on a recipe's pieces, ``agent`` its updater and policy, quiet."""
    from lazy_torchrl.trainers import OffPolicyTrainer

    return OffPolicyTrainer(
        cfg,
        collector=collector,
        replay_buffer=replay_buffer,
        updater=agent,
        policy=agent.policy,
        eval_env=eval_env,
        run_dir=run_dir,
        progress=False,
    )


def train_once(cfg, *, collector, replay_buffer, agent, eval_env):
    """``OffPolicyTrainer(cfg, ...)`` trained once in a temporary run folder, as the benchmarks time a
    recipe's loop: ``(trainer, summary)`` (the trainer keeps its ``batch_times``)."""
    with tempfile.TemporaryDirectory() as tmp:
        trainer = make_trainer(
            cfg, collector=collector, replay_buffer=replay_buffer, agent=agent, eval_env=eval_env, run_dir=tmp
        )
        return trainer, trainer.train()


def pipeline(mode: str, frames: int, warmup: int, frames_per_batch: int, sync_every: int, workers: int, **agent_kwargs):
    """The recipe's pieces from the package's factories for one run in ``mode``: ``(cfg, collector,
    replay buffer, agent, eval env)`` (``sync``: ``workers`` ``ParallelEnv`` workers; the other modes:
    the envs stepped in turn in the collector's process)."""
    from lazy_torchrl.agents import make_sac_agent
    from lazy_torchrl.collectors import make_collector
    from lazy_torchrl.data import make_replay_buffer
    from lazy_torchrl.envs import make_env, make_parallel_env, make_serial_env
    from lazy_torchrl.trainers import TrainerConfig

    delay = {"kind": "constant", "o_max": DELAY}
    train_env = (
        make_parallel_env(workers, TASK, {}, delay, "lazy", num_threads=1)
        if mode == "sync"
        else functools.partial(make_serial_env, workers, TASK, {}, delay, "lazy")
    )
    eval_env = make_env(TASK, {}, delay, "lazy")
    agent = make_sac_agent(eval_env, **agent_kwargs)
    rb = make_replay_buffer(agent.buffer_keys, 1_000_000, 256, env=eval_env)
    collector = make_collector(
        train_env,
        agent.policy,
        rb,
        frames_per_batch=frames_per_batch,
        total_frames=frames,
        init_random_frames=warmup,
        mode=mode,
    )
    cfg = TrainerConfig(
        total_frames=frames,
        frames_per_batch=frames_per_batch,
        update_after=warmup // 2,
        eval_every=frames,
        eval_episodes=1,
        eval_max_steps=10,
        checkpoint_every=0,
        mode=mode,
        sync_every=sync_every,
    )
    return cfg, collector, rb, agent, eval_env


def seeds_vs_singles(seeds: int, frames: int, warmup: int, frames_per_batch: int, workers: int) -> dict:
    """Wall time of ``seeds`` synchronous runs one after another against one run training them
    together (:func:`~lazy_torchrl.trainers.train_seeds`: the recipes' ``seeds=[...]``), each clock
    started at ``train()`` (the pieces built before): ``{"singles_s", "together_s", "ratio"}``."""
    from lazy_torchrl.trainers import train_seeds

    singles = 0.0
    for seed in range(seeds):
        torch.manual_seed(seed)
        cfg, collector, rb, agent, eval_env = pipeline("sync", frames, warmup, frames_per_batch, 50, workers)
        t0 = time.perf_counter()
        train_once(cfg, collector=collector, replay_buffer=rb, agent=agent, eval_env=eval_env)
        singles += time.perf_counter() - t0
        eval_env.close()
    trainers, agents = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(seeds):
            torch.manual_seed(seed)
            cfg, collector, rb, agent, eval_env = pipeline("sync", frames, warmup, frames_per_batch, 50, workers)
            run_dir = os.path.join(tmp, str(seed))
            trainers.append(
                make_trainer(
                    cfg, collector=collector, replay_buffer=rb, agent=agent, eval_env=eval_env, run_dir=run_dir
                )
            )
            agents.append(agent)
        t0 = time.perf_counter()
        train_seeds(trainers, agents)
        together = time.perf_counter() - t0
    return {"singles_s": singles, "together_s": together, "ratio": singles / together}


def ours(
    mode: str,
    frames: int,
    warmup: int,
    frames_per_batch: int,
    sync_every: int,
    workers: int,
    compile: bool = False,
    *,
    floors: bool = False,
):
    """Our loop on the recipe's factories in ``mode`` at the current thread count; returns (frames/s,
    updater-alone updates/s on its buffer (``sync`` only), update steps/s inside the loop, and with
    ``floors`` the update's matrix-product floor at 1 and 2 threads on its buffer's batches)."""
    cfg, collector, rb, agent, eval_env = pipeline(
        mode, frames, warmup, frames_per_batch, sync_every, workers, compile=compile
    )
    stamps = []
    _stamp(agent, stamps, lambda: rb.counts)
    train_once(cfg, collector=collector, replay_buffer=rb, agent=agent, eval_env=eval_env)
    steady = [s for s in stamps if s[1] > warmup]
    fps, inner = _rate(steady), _inner_rate(steady)
    ups = updater_alone(agent, rb) if mode == "sync" else None
    found = {}
    if floors:
        sys.path.insert(0, HERE)
        from update_speed import matmul_floor

        threads = torch.get_num_threads()
        try:
            for t in (1, 2):
                torch.set_num_threads(t)
                found[t] = matmul_floor(lambda: agent.step(rb.sample()))
        finally:
            torch.set_num_threads(threads)
    eval_env.close()
    return fps, ups, inner, found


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
    phases: tuple = tuple(PHASES),
    seeds: int = 0,
) -> dict:
    """Median frames/s of each of :data:`PHASES` named in ``phases`` over ``reps`` rounds in turn,
    with the ratios against the updater alone and against the faster of the plain loops, and the
    floor: the recipes' update's matrix products alone at its shapes (``update_speed.matmul_floor``,
    timed in the first synchronous phase, at 1 and 2 threads), as frames/s at UTD 1. With ``seeds``
    (>= 2), each round also times :func:`seeds_vs_singles` (1 thread)."""
    unknown = [p for p in phases if p not in PHASES]
    if unknown or not (phases or seeds >= 2):
        raise ValueError(f"phases must be among {list(PHASES)} (none only with seeds >= 2), got phases={phases!r}")
    if frames - warmup < 2 * max(frames_per_batch, async_batch):
        raise ValueError(
            f"frames={frames} leaves fewer than 2 batches of {max(frames_per_batch, async_batch)} after "
            f"warmup={warmup}: a rate needs two batches' updates"
        )
    threads = torch.get_num_threads()
    samples = {name: [] for name in phases}
    extra = collections.defaultdict(list)
    floors = {}
    load = [os.getloadavg()[0]]
    try:
        for _ in range(reps):
            for name in phases:
                mode, learner_threads, compile = PHASES[name]
                torch.set_num_threads(learner_threads)
                if mode == "plain":
                    samples[name].append(plain(frames, warmup))
                    continue
                batch = frames_per_batch if mode != "async" else async_batch
                fps, ups, inner, agent_floors = ours(
                    mode, frames, warmup, batch, sync_every, workers, compile, floors=not floors
                )
                samples[name].append(fps)
                extra[f"inner_{name}"].append(inner)
                if ups is not None:
                    extra["updater"].append(ups["history"])
                    extra["updater_tensor"].append(ups["tensor"])
                floors = floors or agent_floors
            if seeds >= 2:
                torch.set_num_threads(1)
                extra["seeds"].append(seeds_vs_singles(seeds, frames, warmup, frames_per_batch, workers)["ratio"])
            load.append(os.getloadavg()[0])
    finally:
        torch.set_num_threads(threads)
    med = {k: statistics.median(v) for k, v in {**samples, **extra}.items()}
    plains = [med[p] for p in phases if PHASES[p][0] == "plain"]
    best_plain = max(plains) if plains else None
    loops = [p for p in phases if PHASES[p][0] != "plain"]
    out = {
        "frames_per_s": {k: round(med[k], 1) for k in phases},
        "update_steps_per_s_inside": {k: round(med[f"inner_{k}"], 1) for k in loops},
        "vs_plain": {k: round(med[k] / best_plain, 3) for k in loops} if best_plain else {},
        "floor": {
            t: {"floor_ms": round(f["floor_ms"], 3), "frames_per_s": round(1e3 / f["floor_ms"], 1), "gflop": f["gflop"]}
            for t, f in floors.items()
        },
        "samples": {k: [round(x, 1) for x in v] for k, v in samples.items()},
        "settings": {
            "task": TASK,
            "delay": DELAY,
            "frames": frames,
            "warmup": warmup,
            "reps": reps,
            "frames_per_batch": {"sync/overlap": frames_per_batch, "async": async_batch},
            "sync_every": sync_every,
            "workers": workers,
            "phases": {k: dict(zip(("mode", "learner_threads", "compile"), PHASES[k])) for k in phases},
        },
        "loadavg_1min": load,
    }
    if "updater" in med:
        out["updater_updates_per_s"] = round(med["updater"], 1)
        out["updater_updates_per_s_tensor_storage"] = round(med["updater_tensor"], 1)
        out["vs_updater"] = {k: round(med[k] / med["updater"], 3) for k in loops}
    if seeds >= 2:
        out["seeds"] = {
            "seeds": seeds,
            "ratio": round(med["seeds"], 3),
            "samples": [round(x, 3) for x in extra["seeds"]],
        }
        out.setdefault("goal", {})["seeds_vs_singles"] = (out["seeds"]["ratio"], 1.4)
    if FASTEST in phases and best_plain:
        out.setdefault("goal", {})["fastest_vs_plain"] = (out["vs_plain"][FASTEST], 2.0)
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=4000, help="env frames per phase")
    parser.add_argument("--warmup", type=int, default=1000, help="random frames before the timed part")
    parser.add_argument("--reps", type=int, default=2, help="rounds of the phases (medians reported)")
    parser.add_argument("--frames-per-batch", type=int, default=1000, help="frames_per_batch of sync and overlap")
    parser.add_argument("--async-batch", type=int, default=100, help="frames_per_batch of the asynchronous collector")
    parser.add_argument("--sync-every", type=int, default=50)
    parser.add_argument("--phases", default=",".join(PHASES), help=f"comma-separated, among {','.join(PHASES)}")
    parser.add_argument("--seeds", type=int, default=0, help="K >= 2: also time K seeds in one run against K singles")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    phases = tuple(p for p in args.phases.split(",") if p)
    r = run(
        args.frames,
        args.warmup,
        args.reps,
        frames_per_batch=args.frames_per_batch,
        async_batch=args.async_batch,
        sync_every=args.sync_every,
        phases=phases,
        seeds=args.seeds,
    )
    if args.json:
        print(json.dumps(r))
        return r
    print(
        f"# training loop, {TASK}, constant delay {DELAY}, UTD 1, 256-256, batch 256; {args.reps} rounds, medians; "
        f"1-min load average {r['loadavg_1min']} (other work may be running on this machine: the load shows it)"
    )
    if "updater_updates_per_s" in r:
        print(
            f"updater alone (sample + step, 1 thread): {r['updater_updates_per_s']:.1f} updates/s from the history "
            f"storage, {r['updater_updates_per_s_tensor_storage']:.1f} from a plain LazyTensorStorage of the same rows"
        )
    for t, f in r["floor"].items():
        print(
            f"floor, {t} thread(s): the update's matrix products alone {f['floor_ms']:.2f} ms "
            f"({f['gflop']:.3f} GFLOP) = {f['frames_per_s']:.1f} frames/s at UTD 1"
        )
    inside = r["update_steps_per_s_inside"]
    print("update steps alone while the loop runs: " + ", ".join(f"{v:.1f}/s ({k})" for k, v in inside.items()))
    for k in phases:
        mode, th, comp = PHASES[k]
        parts = [
            f"{mode}, {th} learner thread(s)"
            + (", compiled" if comp else "")
            + (" (the recipes' default)" if k == FASTEST else "")
        ]
        if k in r.get("vs_updater", {}):
            parts.append(f"x{r['vs_updater'][k]:.2f} of the updater")
        if k in r["vs_plain"]:
            parts.append(f"x{r['vs_plain'][k]:.2f} of the faster plain loop")
        print(f"{k:<18}{r['frames_per_s'][k]:>8.1f} frames/s  " + "; ".join(parts))
    if "seeds" in r:
        print(
            f"{r['seeds']['seeds']} seeds in one process (seeds=[...], sync, 1 thread) against as many single sync "
            f"runs one after another: x{r['seeds']['ratio']:.2f} (rounds: {r['seeds']['samples']})"
        )
    names = {
        "fastest_vs_plain": "the default against the official code's structure",
        "seeds_vs_singles": "K seeds in one run against K single runs",
    }
    for key, (value, goal) in r.get("goal", {}).items():
        print(f"goal: {names[key]} x{value:.2f} (goal >= {goal}x): {'met' if value >= goal else 'NOT met'}")
    return r


if __name__ == "__main__":
    main(sys.argv[1:])
