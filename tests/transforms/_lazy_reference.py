"""A plain-Python reference of the lazy agent with missing states, shared by ``test_lazy_missing.py``
and ``test_lazy_auto.py``; written from the definition, independently of the package code.

At step ``t >= o`` the agent needs ``s_{t-o}``. If it arrived (not lost, delay ``<= o``) it is used;
else ``"hold"`` uses the state used at ``t - 1`` and ``"predict"`` ``f(u_{t-1}, a_{t-o-1})`` with
``f(s, a) = s + 100 a_0`` (:class:`ShiftModel`); with no state used yet in the episode nothing is
valid. On ``StepCountingEnv`` the state ``s_n`` is ``n``.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["KEYS", "ShiftModel", "reference"]

#: the lazy outputs compared
KEYS = ("observation", "augmented", "valid", "missing")


class ShiftModel(nn.Module):
    """A hand-made forward model ``f(s, a) = s + 100 a_0`` (module-level: it pickles)."""

    def forward(self, state, action):
        return state + 100 * action[..., :1]


def reference(trace, lost, o, max_steps, frames, actions, mode, slots=None):
    """Per-frame lazy outputs of ``StepCountingEnv(max_steps).rollout(frames, break_when_any_done=False)``.

    ``trace`` / ``lost``: the delays and losses of ``s_0, s_1, ...`` of every episode (cycled);
    ``actions[k]``: the action of frame ``k``; ``mode``: ``"hold"`` or ``"predict"`` (with
    :class:`ShiftModel`); ``slots``: the action slots of the augmented vector (``o`` by default;
    more for an estimated bound below ``o_cap``: the first ``slots - o`` are zeros). Returns
    ``{"root": {key: [...]}, "next": {key: [...]}}`` for the keys :data:`KEYS`.
    """
    slots = o if slots is None else slots
    act_dim = len(actions[0])
    out = {part: {k: [] for k in KEYS} for part in ("root", "next")}
    length = len(trace)
    for k in range(frames):
        e, t0 = divmod(k, max_steps)
        ep_actions = actions[e * max_steps : (e + 1) * max_steps]
        ep_actions = ep_actions + [[0.0] * act_dim] * (max_steps - len(ep_actions))  # (past the rollout: unused)
        used = []  # u_0 .. u_max_steps of this episode (None: nothing valid)
        for t in range(max_steps + 1):
            m = t - o
            prev = used[-1] if used else None
            arrived = m >= 0 and not lost[m % length] and trace[m % length] <= o
            if m < 0:
                used.append(None)
            elif arrived:
                used.append(torch.tensor([float(m)]))
            elif prev is None:
                used.append(None)
            elif mode == "hold":
                used.append(prev)
            else:  # the same float32 ops as the model
                used.append(prev + 100 * torch.tensor(ep_actions[t - o - 1][:1], dtype=torch.float32))
        for part, t in (("root", t0), ("next", t0 + 1)):
            u, d = used[t], out[part]
            m = t - o
            d["missing"].append([m >= 0 and not (not lost[m % length] and trace[m % length] <= o)])
            d["valid"].append([u is not None])
            s = u if u is not None else torch.zeros(1)
            d["observation"].append(s.tolist())
            acts = [0.0] * act_dim * (slots - o)
            for j in range(t - o, t):
                acts += list(ep_actions[j]) if (u is not None and j >= 0) else [0.0] * act_dim
            d["augmented"].append(s.tolist() + acts)
    return out
