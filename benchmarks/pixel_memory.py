"""Replay memory of an image agent: bytes per stored frame with and without the flattened augmented vector.

An image env (``StepCountingEnv(pixels=(3, 84, 84), action_dim=6)``: an 84x84 RGB image, the
Atari size, and a 6-dimensional action, a robot arm's) under ``RandomDelay(UniformDelay(o_max),
in_keys=["pixels"])`` and ``LazyRetiming``. Two ways to give the lazy agent its input:

* ``augmented=True`` (the default): ``("lazy", "augmented")``, the image's values as ``float32``
  followed by the ``o_max`` actions, one flat vector for an MLP;
* ``augmented=False, action_history=True``: the delayed image as it is (``("lazy",
  "observation")``, ``uint8``) for a CNN and the actions as ``("lazy", "actions")``
  ``[o_max, 6]`` for an MLP.

It collects ``--frames`` frames with random actions, keeps the valid ones, stores what an
off-policy agent stores for each (the actor's input at ``t`` and ``t + 1``, the action, the
reward and the terminated flag; ``TensorDictReplayBuffer`` adds its ``int64`` index) in a
``LazyTensorStorage`` of exactly that many rows, and prints
the storage's bytes per stored frame for each way (the true, undelayed state, which a critic may
read, is left out of both).

    python benchmarks/pixel_memory.py                   # o_max 20
    python benchmarks/pixel_memory.py --o-max 5 --frames 500
"""

from __future__ import annotations

import argparse
import warnings

import torch
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose, TransformedEnv

from lazy_torchrl import LazyRetiming, RandomDelay, UniformDelay
from lazy_torchrl.envs import StepCountingEnv

PIXELS = (3, 84, 84)
ACTION_DIM = 6


def stored_bytes(o_max: int, frames: int, **lazy_kwargs) -> tuple[float, int]:
    """(bytes per stored frame, stored frames) of the agent's keys with ``LazyRetiming(**lazy_kwargs)``."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "observation" stays undelayed on purpose (the critic's true state)
        env = TransformedEnv(
            StepCountingEnv(max_steps=1000, action_dim=ACTION_DIM, pixels=PIXELS),
            Compose(RandomDelay(UniformDelay(o_max), in_keys=["pixels"], inbox=False), LazyRetiming(**lazy_kwargs)),
        )
        torch.manual_seed(0)
        td = env.rollout(frames, break_when_any_done=False)
    inputs = (
        [("lazy", "augmented")]
        if lazy_kwargs.get("augmented", True)
        else [("lazy", "observation"), ("lazy", "actions")]
    )
    keys = inputs + [("next", *k) for k in inputs] + ["action", ("next", "reward"), ("next", "terminated")]
    kept = td[td["lazy", "valid"].squeeze(-1)].select(*keys)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(len(kept)))
    rb.extend(kept)
    return rb.storage[: len(rb)].bytes() / len(kept), len(kept)  # the storage holds exactly these rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--o-max", type=int, default=20)
    parser.add_argument("--frames", type=int, default=300)
    args = parser.parse_args(argv)
    flat, n = stored_bytes(args.o_max, args.frames)
    split, _ = stored_bytes(args.o_max, args.frames, augmented=False, action_history=True)
    print(f"# image {PIXELS} uint8, |A| = {ACTION_DIM}, o_max = {args.o_max}, {n} stored frames of {args.frames}")
    print("| agent input | bytes per stored frame |")
    print("| --- | --- |")
    print(f"| ('lazy', 'augmented'): image as float32 + {args.o_max} actions | {flat:,.0f} |")
    print(f"| ('lazy', 'observation') uint8 image + ('lazy', 'actions') [{args.o_max}, {ACTION_DIM}] | {split:,.0f} |")
    print(f"ratio: {flat / split:.2f}x")
    return flat, split


if __name__ == "__main__":
    main()
