"""The delay core on a CUDA device: no host synchronisation, outputs on the device, equal to the CPU, timed.

On ``BatchedCountingEnv`` with ``B = 4096`` rows (``obs_dim`` 17, ``action_dim`` 6, episodes of
different lengths, plus a partial ``"_reset"`` of a rotating eighth of the rows every 10 steps):

1. **No synchronisation.** A rollout of the training layout
   (``RandomDelay(UniformDelay(o), inbox=False)`` + ``LazyRetiming()``) and of every re-timer on one
   inbox, with partial resets, runs each transform's step and reset hooks under
   ``torch.cuda.set_sync_debug_mode("error")``: any value read back to the host there raises.
   The whole ``env.step`` / ``env.reset`` (TorchRL's own code and the env included) is tried too
   and reported apart.
2. **On the device.** Every leaf of every step's output is on the CUDA device.
3. **Equal to the CPU.** The same rollout on the CPU, with the delays drawn from the same CPU
   ``torch.Generator`` (a CPU generator gives the same delays on any device), gives the same
   values, bit for bit.
4. **Timed.** Steps per second of the bare env and of the delayed env, in the same loop,
   alternated, medians of ``--reps``; the added cost per ``B``-row step (the goal on an H100:
   at most 100 us).

Without a CUDA device the script says so and exits with status 0. It runs in well under five
minutes on one GPU.

Usage::

    python benchmarks/cuda_delay_check.py            # B = 4096, o_max = 10, 300 steps
    python benchmarks/cuda_delay_check.py --rows 1024 --steps 200 --o-max 5
    python benchmarks/cuda_delay_check.py --device cpu --rows 64 --steps 60   # the script's own dry run
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import sys
import time

import torch


def make_env(device, rows: int, o: int, layout: str):
    """The counting env of ``rows`` rows on ``device`` with the delay transforms of ``layout``."""
    from torchrl.envs import Compose, TransformedEnv

    from lazy_torchrl import (
        LazyRetiming,
        NewestRetiming,
        OrderedRetiming,
        RandomDelay,
        UniformDelay,
        UnorderedRetiming,
    )
    from lazy_torchrl.envs import BatchedCountingEnv

    lengths = [40 + (i * 7) % 61 for i in range(rows)]  # rows end, and are reset, at different steps
    base = BatchedCountingEnv(max_steps=lengths, obs_dim=17, action_dim=6, device=device)
    if layout == "bare":
        return base
    gen = torch.Generator().manual_seed(0)  # the same delays on every device
    if layout == "lazy":
        transforms = [RandomDelay(UniformDelay(o), generator=gen, inbox=False), LazyRetiming()]
    else:  # every re-timer on one inbox
        transforms = [
            RandomDelay(UniformDelay(o), generator=gen),
            LazyRetiming(with_reward=True, del_keys=False),
            OrderedRetiming(with_reward=True, del_keys=False),
            UnorderedRetiming(with_reward=True, del_keys=False),
            NewestRetiming(with_reward=True),
        ]
    return TransformedEnv(base, Compose(*transforms))


@contextlib.contextmanager
def sync_debug(mode: str):
    """``torch.cuda.set_sync_debug_mode(mode)`` for the block (a no-op without CUDA)."""
    if not torch.cuda.is_available():
        yield
        return
    old = torch.cuda.get_sync_debug_mode()
    torch.cuda.set_sync_debug_mode(mode)
    try:
        yield
    finally:
        torch.cuda.set_sync_debug_mode(old)


def guard_hooks(env) -> None:
    """Run every delay transform's ``_step`` and ``_reset`` under sync debug mode "error"."""
    from lazy_torchrl.transforms._state import StatefulTransform, in_order

    for t in in_order(env.transform):
        if not isinstance(t, StatefulTransform):
            continue
        for name in ("_step", "_reset"):
            hook = getattr(t, name)

            def guarded(*args, _hook=hook, **kwargs):
                with sync_debug("error"):
                    return _hook(*args, **kwargs)

            setattr(t, name, guarded)


def rollout(env, steps: int, *, record: bool = True, whole: bool = False):
    """``steps`` steps with actions naming the step, the done rows and a rotating eighth reset.

    Returns the recorded outputs (device tensors, stacked) and whether every leaf stayed on the env's
    device. With ``whole``, the entire step and reset run under sync debug mode "error".
    """
    n = env.batch_size[0]
    device = env.device
    rows = torch.arange(n, device=device)
    out, on_device = [], True
    guard = sync_debug("error") if whole else contextlib.nullcontext()
    td = env.reset()
    with guard:
        for t in range(steps):
            td.set("action", torch.full((n, 6), (t % 17) / 17.0, device=device))
            td = env.step(td)
            nxt = td["next"]
            if record:
                out.append(nxt.exclude("done", "terminated", "truncated").clone())
                on_device &= all(v.device == device for v in nxt.values(True, True))
            reset = nxt["done"].reshape(n)
            if t % 10 == 9:
                reset = reset | (rows % 8 == (t // 10) % 8)
            td = env.reset(nxt.set("_reset", reset.reshape(n, 1))).exclude("_reset")
    return (torch.stack(out, 0) if record else None), on_device


def _sync(device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_steps(env, steps: int) -> float:
    """Seconds per step (and reset) of ``rollout`` without recording, synchronised at both ends."""
    _sync(env.device)
    start = time.perf_counter()
    rollout(env, steps, record=False)
    _sync(env.device)
    return (time.perf_counter() - start) / steps


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=4096)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--o-max", type=int, default=10)
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument(
        "--device", default="cuda", help="cuda (default); cpu runs the same steps on the CPU, a dry run of the script"
    )
    args = parser.parse_args(argv)
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print("cuda_delay_check: no CUDA device here; nothing to check (the CPU tests cover the same code).")
        return 0
    from lazy_torchrl.transforms import check_delay_faults

    if args.device.startswith("cuda"):
        cuda = torch.device(args.device if ":" in args.device else f"cuda:{torch.cuda.current_device()}")
        name = torch.cuda.get_device_name(cuda)
    else:
        cuda, name = torch.device(args.device), f"{args.device} (a dry run: no synchronisation to detect)"
    print(f"device: {name}; B = {args.rows}, o_max = {args.o_max}, {args.steps} steps")
    failed = []
    for layout in ("lazy", "retimers"):
        env = make_env(cuda, args.rows, args.o_max, layout)
        guard_hooks(env)
        try:
            got, on_device = rollout(env, args.steps)
            hooks_ok = True
        except RuntimeError as err:  # a synchronisation inside a delay transform
            hooks_ok, got, on_device = False, None, False
            print(f"[{layout}] FAIL: a transform synchronised with the host: {err}")
        check_delay_faults(env)
        print(f"[{layout}] transform hooks under sync debug 'error': {'ok' if hooks_ok else 'FAIL'}")
        print(f"[{layout}] every output on {cuda}: {'ok' if on_device else 'FAIL'}")
        if not (hooks_ok and on_device):
            failed.append(layout)
            continue
        want, _ = rollout(make_env("cpu", args.rows, args.o_max, layout), args.steps)
        got = got.cpu()
        diff = [k for k in want.keys(True, True) if not torch.equal(got[k], want[k])]
        print(f"[{layout}] equal to the CPU on the same draws: {'ok' if not diff else f'FAIL {diff}'}")
        if diff:
            failed.append(layout)
        whole = make_env(cuda, args.rows, args.o_max, layout)
        try:
            rollout(whole, 50, record=False, whole=True)
            print(f"[{layout}] the whole env.step/env.reset under sync debug 'error': ok")
        except RuntimeError as err:  # TorchRL's or the env's own code (reported, not a failure of the transforms)
            print(f"[{layout}] the whole env.step/env.reset under sync debug 'error': synchronises ({err})")
    bare, lazy = make_env(cuda, args.rows, args.o_max, "bare"), make_env(cuda, args.rows, args.o_max, "lazy")
    time_steps(bare, 20), time_steps(lazy, 20)  # warm-up
    t_bare, t_lazy = [], []
    for _ in range(args.reps):
        t_bare.append(time_steps(bare, args.steps))
        t_lazy.append(time_steps(lazy, args.steps))
    b, d = statistics.median(t_bare), statistics.median(t_lazy)
    print(
        f"timing (medians of {args.reps}, alternated): bare {b * 1e6:.0f} us/step, RandomDelay + LazyRetiming "
        f"{d * 1e6:.0f} us/step: added {(d - b) * 1e6:.0f} us per B = {args.rows} step "
        f"({(d - b) * 1e9 / args.rows:.1f} ns per env-step; goal on an H100: <= 100 us per step)"
    )
    print("FAILED: " + ", ".join(failed) if failed else "all checks passed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
