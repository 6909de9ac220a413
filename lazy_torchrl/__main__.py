"""``python -m lazy_torchrl``: the paper's Appendix E timeline and a delayed MuJoCo rollout.

Prints, for the delays of the paper's worked example (``s_0..s_6`` delayed 2,1,2,3,1,0,3 with
``o_max = 3``), which state each re-timer uses at every step (the unordered agent in arrival
order, the paper's, and in ``order="latest"``), then runs ``HalfCheetah-v5`` under
``UniformDelay(5)`` with the lazy agent and checks Proposition 5.1 on it: the lazy stream equals
the true states shifted by ``o_max`` steps.
"""

from __future__ import annotations

from functools import partial

import torch
from torchrl.envs import Compose, GymEnv, TransformedEnv

from . import LazyRetiming, NewestRetiming, OrderedRetiming, RandomDelay, TraceDelay, UniformDelay, UnorderedRetiming
from .envs import StepCountingEnv

APPENDIX_E = [2, 1, 2, 3, 1, 0, 3]


def timeline(steps: int = 10) -> str:
    """The Appendix E example as text: arrivals and the state each re-timer uses at each step."""
    retimers = {  # row label -> (re-timer, its prefix)
        "lazy": (LazyRetiming, "lazy"),
        "ordered": (OrderedRetiming, "ordered"),
        "unordered": (UnorderedRetiming, "unordered"),
        "(latest)": (partial(UnorderedRetiming, order="latest"), "unordered"),
        "newest": (NewestRetiming, "newest"),
    }
    rows = {}
    for name, (cls, prefix) in retimers.items():
        env = TransformedEnv(StepCountingEnv(), Compose(RandomDelay(TraceDelay(APPENDIX_E)), cls(del_keys=False)))
        td = env.rollout(steps)
        used = td[prefix, "observation"].squeeze(-1).long().tolist()
        valid = td[prefix, "valid"].squeeze(-1).tolist()
        rows[name] = [f"s{u}" if v else "." for u, v in zip(used, valid)]
        mask = td["delay", "inbox_mask"]
    arrived = [" ".join(f"s{t - k}" for k in range(mask.shape[-1]) if mask[t, k]) or "." for t in range(steps)]
    width = 8
    lines = [
        "step       " + "".join(f"{t:<{width}}" for t in range(steps)),
        "delay o_t  " + "".join(f"{(APPENDIX_E[t % len(APPENDIX_E)]):<{width}}" for t in range(steps)),
        "arrives    " + "".join(f"{a:<{width}}" for a in arrived),
    ]
    for name, r in rows.items():
        lines.append(f"{name:<11}" + "".join(f"{x:<{width}}" for x in r))
    return "\n".join(lines)


def main() -> None:
    print("The delays of Appendix E (0-based steps, o_max = 3): the state each agent uses\n")
    print(timeline())
    o = 5
    env = TransformedEnv(GymEnv("HalfCheetah-v5"), Compose(RandomDelay(UniformDelay(o)), LazyRetiming()))
    torch.manual_seed(0)
    env.set_seed(0)
    td = env.rollout(1000, break_when_any_done=False)
    same = torch.equal(td["lazy", "observation"][o:], td["observation"][:-o])
    print(f"\nHalfCheetah-v5 under UniformDelay({o}), 1000 steps, lazy agent:")
    print(f"  ('lazy', 'augmented') {tuple(td['lazy', 'augmented'].shape)} = |S| 17 + {o} x |A| 6")
    print(
        f"  valid from step {int(td['lazy', 'valid'].squeeze(-1).long().argmax())}; "
        f"lazy state at t == true state at t - {o} for every t: {same}"
    )


if __name__ == "__main__":
    main()
