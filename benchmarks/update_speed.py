"""Update steps per second of BPQL: ``BPQLUpdater`` against a plain-PyTorch update and stock SACLoss.

One update = the losses on a batch, their backward pass(es), the optimizer step(s) of the actor,
the critics and the temperature, and the soft target update. Variants, all at HalfCheetah sizes
(``|S| = 17``, ``|A| = 6``, ``o_max = 5`` so the actor reads 47 numbers; 256-256 ReLU MLPs;
batch 256) and timed on the same fixed batch (replay-buffer sampling is not timed):

- ``plain``: eqs. 9-10 written in plain PyTorch below, shaped like the official BPQL code: two
  separate critic ``nn.Sequential``, the critic step, then the actor and temperature steps, each
  with its own backward pass and its own ``torch.optim.Adam`` (defaults), then the soft update;
- ``bpql``: :class:`lazy_torchrl.objectives.BPQLUpdater` on :class:`BPQLLoss`, the exact code a
  recipe runs: the updater's fast path (stacked critics, gradients written by hand, no autograd);
- ``bpql_autograd``: the same with ``BPQLUpdater(fused=False)``: ``BPQLLoss.forward`` (TorchRL's
  SACLoss machinery, vmapped critics) back-propagated by autograd, once, with fused Adam (it
  separates what the hand-written gradients gain from what the single backward and fused Adam gain);
- ``bpql_compiled``: ``BPQLUpdater(compile=True)``, the hand-written gradients compiled with
  ``torch.compile`` (what a recipe runs with ``compile=true``; compiled during the warm-up, which
  is not timed);
- ``bpql_unchecked``, ``bpql_autograd_unchecked``: ``bpql`` and ``bpql_autograd`` with
  ``on_nonfinite="ignore"``: without the check of the losses and gradients for NaN/inf that every
  update runs by default (``on_nonfinite="error"``); the pairs give the check's cost;
- ``bpql_bf16``, ``bpql_bf16_compiled`` (``run(bf16=True)``, the command line's default; ``--no-bf16``
  leaves them out): the
  recipe's ``precision=bf16``, ``BPQLUpdater(precision="bf16")`` (autocast to bfloat16 through
  autograd, fp32 weights, optimizer state and losses) and the same with ``compile=True`` (the
  loss's forward compiled), timed only where :func:`~lazy_torchrl.objectives.choose_precision`'s
  probe finds bf16 native (what ``precision=auto`` would pick); elsewhere they are reported as
  unsupported, with the probe's reason;
- ``sac``: stock ``SACLoss(actor, qvalue, num_qvalue_nets=2, loss_function="l2")`` (actor on the
  augmented key, Q on ``["observation", "action"]``) updated as TorchRL's SAC recipe does: one
  backward of the summed losses, three default Adams grouped, ``SoftUpdate(eps=0.995)``.

``--seeds K`` times instead the updates of ``K`` seeds of one config (:class:`~lazy_torchrl.objectives.MultiSeedBPQLUpdater`,
every layer of every seed one batched product) against ``K`` single-seed ``BPQLUpdater`` stepped one
after another (what ``K`` single runs spend on updates), each seed on its own batch, in alternation
(:func:`run_seeds`); ``--hidden`` and ``--batch`` set the sizes.

Variants run in alternation in one process (``reps`` rounds of ``updates`` updates each) and the
medians are compared, so slow phases of a shared machine hit all alike; ratios are against
``plain``. The run sets torch's thread count (default 1: with torch's default of 2 threads on a
shared 2-core machine a 256x256 matmul was 30x slower) and records the load average before and
after, since other work on the machine slows every variant and makes the ratios noisier.

Usage::

    python benchmarks/update_speed.py            # table
    python benchmarks/update_speed.py --json     # one JSON object
    python benchmarks/update_speed.py --reps 9 --updates 100
    python benchmarks/update_speed.py --seeds 3 --hidden 64,64   # 3 seeds stacked against 3 single updaters
"""

from __future__ import annotations

import argparse
import copy
import itertools
import json
import math
import os
import statistics
import time
import warnings

import torch
from torch import nn

OBS_DIM, ACTION_DIM, O_MAX, BATCH, HIDDEN = 17, 6, 5, 256, (256, 256)
VARIANTS = ("plain", "bpql", "bpql_autograd", "bpql_compiled", "bpql_unchecked", "bpql_autograd_unchecked", "sac")
#: the bf16 variants, timed where bf16 is native (``run(bf16=True)``)
BF16_VARIANTS = ("bpql_bf16", "bpql_bf16_compiled")
#: variant -> the variant with the same path without the non-finite check (its cost is their ratio)
UNCHECKED = {"bpql": "bpql_unchecked", "bpql_autograd": "bpql_autograd_unchecked"}


def make_batch(batch: int = BATCH, obs_dim: int = OBS_DIM, action_dim: int = ACTION_DIM, o_max: int = O_MAX):
    """A random batch with the keys the BPQL recipe stores (1 frame per row)."""
    from tensordict import TensorDict

    aug_dim = obs_dim + o_max * action_dim

    def frame():
        return {"observation": torch.randn(batch, obs_dim), ("lazy", "augmented"): torch.randn(batch, aug_dim)}

    flags = {k: torch.zeros(batch, 1, dtype=torch.bool) for k in ("terminated", "truncated", "done")}
    nxt = {**frame(), **flags, "reward": torch.randn(batch, 1)}
    return TensorDict({**frame(), "action": torch.rand(batch, action_dim) * 2 - 1, "next": nxt}, [batch])


class PlainBPQL:
    """Eqs. 9-10 in plain PyTorch, organised like the official BPQL code (``bpql.py::BPQLAgent.train``).

    Same parametrisation as ``make_bpql_modules``: ``loc, scale = chunk(actor(x))`` with TorchRL's
    biased softplus scale, a TanhNormal log-probability, target entropy ``-|A|``, ``γ = 0.99``.
    """

    def __init__(self, obs_dim, aug_dim, action_dim, hidden=HIDDEN, lr=3e-4, gamma=0.99, tau=0.005):
        def mlp(n_in, n_out):
            sizes = [n_in, *hidden]
            layers = []
            for a, b in itertools.pairwise(sizes):
                layers += [nn.Linear(a, b), nn.ReLU()]
            return nn.Sequential(*layers, nn.Linear(sizes[-1], n_out))

        self.actor = mlp(aug_dim, 2 * action_dim)
        self.q1, self.q2 = mlp(obs_dim + action_dim, 1), mlp(obs_dim + action_dim, 1)
        self.q1_target, self.q2_target = copy.deepcopy(self.q1), copy.deepcopy(self.q2)
        for p in [*self.q1_target.parameters(), *self.q2_target.parameters()]:
            p.requires_grad_(False)
        self.log_alpha = torch.zeros(1, requires_grad=True)
        self.target_entropy = -float(action_dim)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=lr)
        self.critic_optimizer = torch.optim.Adam([*self.q1.parameters(), *self.q2.parameters()], lr=lr)
        self.alpha_optimizer = torch.optim.Adam([self.log_alpha], lr=lr)
        self.gamma, self.tau = gamma, tau
        self.scale_bias = math.log(math.expm1(1.0 - 0.01))  # NormalParamExtractor's "biased_softplus_1.0"

    def sample(self, x):
        loc, raw_scale = self.actor(x).chunk(2, -1)
        scale = (nn.functional.softplus(raw_scale + self.scale_bias) + 0.01).clamp_min(1e-4)
        normal = torch.distributions.Normal(loc, scale)
        u = normal.rsample()
        log_prob = normal.log_prob(u) - 2.0 * (math.log(2.0) - u - nn.functional.softplus(-2.0 * u))
        return torch.tanh(u), log_prob.sum(-1, keepdim=True)

    def train(self, x, s, a, r, terminated, x_next, s_next):
        # critic (eq. 9)
        with torch.no_grad():
            a_next, log_prob_next = self.sample(x_next)
            sa_next = torch.cat([s_next, a_next], -1)
            q_next = torch.min(self.q1_target(sa_next), self.q2_target(sa_next)) - self.log_alpha.exp() * log_prob_next
            y = r + (1 - terminated.float()) * self.gamma * q_next
        sa = torch.cat([s, a], -1)
        critic_loss = ((self.q1(sa) - y) ** 2).mean() + ((self.q2(sa) - y) ** 2).mean()
        self.critic_optimizer.zero_grad()
        critic_loss.backward()
        self.critic_optimizer.step()
        # actor (eq. 10) and temperature
        actions, log_prob = self.sample(x)
        sa_pi = torch.cat([s, actions], -1)
        actor_loss = (self.log_alpha.exp().detach() * log_prob - torch.min(self.q1(sa_pi), self.q2(sa_pi))).mean()
        self.actor_optimizer.zero_grad()
        actor_loss.backward()
        self.actor_optimizer.step()
        alpha_loss = -(self.log_alpha * (log_prob + self.target_entropy).detach()).mean()
        self.alpha_optimizer.zero_grad()
        alpha_loss.backward()
        self.alpha_optimizer.step()
        # target critics
        with torch.no_grad():
            for net, target in ((self.q1, self.q1_target), (self.q2, self.q2_target)):
                for p, p_target in zip(net.parameters(), target.parameters()):
                    p_target.copy_(p_target * (1.0 - self.tau) + p * self.tau)


def _variants(batch_td, obs_dim, aug_dim, action_dim, hidden):
    """{name: zero-argument update function}."""
    from torchrl.objectives import SACLoss, SoftUpdate, group_optimizers

    from lazy_torchrl.modules import make_bpql_modules
    from lazy_torchrl.objectives import BPQLLoss, BPQLUpdater

    out = {}
    plain = PlainBPQL(obs_dim, aug_dim, action_dim, hidden)
    tensors = [
        batch_td.get(k)
        for k in (
            ("lazy", "augmented"),
            "observation",
            "action",
            ("next", "reward"),
            ("next", "terminated"),
            ("next", "lazy", "augmented"),
            ("next", "observation"),
        )
    ]
    out["plain"] = lambda: plain.train(*tensors)

    for name, fused, compile, check in (
        ("bpql", True, False, "error"),
        ("bpql_autograd", False, False, "error"),
        ("bpql_compiled", True, True, "error"),
        ("bpql_unchecked", True, False, "ignore"),
        ("bpql_autograd_unchecked", False, False, "ignore"),
    ):
        loss = BPQLLoss(*make_bpql_modules(obs_dim, aug_dim, action_dim, hidden=hidden))
        loss.make_value_estimator(gamma=0.99)
        updater = BPQLUpdater(loss, fused=fused, compile=compile, on_nonfinite=check)
        out[name] = (lambda u: lambda: u.step(batch_td))(updater)

    actor, qvalue = make_bpql_modules(obs_dim, aug_dim, action_dim, hidden=hidden)
    sac = SACLoss(actor, qvalue, num_qvalue_nets=2, loss_function="l2")
    sac.make_value_estimator(gamma=0.99)
    sac_target = SoftUpdate(sac, eps=0.995)
    sac_optimizer = group_optimizers(
        torch.optim.Adam(sac.actor_network_params.values(True, True), lr=3e-4),
        torch.optim.Adam(sac.qvalue_network_params.values(True, True), lr=3e-4),
        torch.optim.Adam([sac.log_alpha], lr=3e-4),
    )

    def sac_update():
        losses = sac(batch_td)
        (losses["loss_actor"] + losses["loss_qvalue"] + losses["loss_alpha"]).backward()
        sac_optimizer.step()
        sac_optimizer.zero_grad(set_to_none=True)
        sac_target.step()

    out["sac"] = sac_update
    return out


def _bf16_variants(batch_td, obs_dim, aug_dim, action_dim, hidden):
    """{name: zero-argument update function} of :data:`BF16_VARIANTS`."""
    from lazy_torchrl.modules import make_bpql_modules
    from lazy_torchrl.objectives import BPQLLoss, BPQLUpdater

    out = {}
    for name in BF16_VARIANTS:
        compile = name.endswith("_compiled")
        loss = BPQLLoss(*make_bpql_modules(obs_dim, aug_dim, action_dim, hidden=hidden))
        loss.make_value_estimator(gamma=0.99)
        updater = BPQLUpdater(loss, compile=compile, precision="bf16")
        out[name] = (lambda u: lambda: u.step(batch_td))(updater)
    return out


def alternate(fns: dict, *, reps: int, updates: int, warmup: int = 5, sync=None) -> dict:
    """Time zero-argument functions in alternation: ``warmup`` calls of each first (caches, lazy
    buffers, optimizer state), then ``reps`` rounds in which each runs ``updates`` times in turn;
    ``sync`` (e.g. ``torch.cuda.synchronize``) is called before each timing ends. Returns
    ``{name: [calls per second of each round]}``."""
    sync = sync or (lambda: None)
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    sync()
    samples = {name: [] for name in fns}
    for _ in range(reps):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            for _ in range(updates):
                fn()
            sync()
            samples[name].append(updates / (time.perf_counter() - t0))
    return samples


#: the matrix-product ops whose time is the update's floor (leaf ops: ``matmul``/``linear`` call these)
MATMUL_OPS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm")


def matmul_shapes(fn) -> list:
    """The matrix products one call of ``fn`` computes, as ``(op, shapes of its two factors)``, read
    with ``torch.profiler`` (``record_shapes``): the update's own shapes, in its order."""
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU], record_shapes=True) as prof:
        fn()
    out = []
    for event in prof.events():
        if event.name in MATMUL_OPS:
            shapes = event.input_shapes
            first = 1 if event.name in ("aten::addmm", "aten::baddbmm") else 0  # after the added term
            out.append((event.name, tuple(tuple(s) for s in shapes[first : first + 2])))
    return out


def _flop(a: tuple, b: tuple) -> int:
    """2 m k n (times the batch for a batched product)."""
    return 2 * math.prod(a) * b[-1]


def matmul_floor(fn, *, reps: int = 7, calls: int = 20) -> dict:
    """The update's floor on this machine: the time its matrix products alone take at its shapes.

    ``fn``'s products (:func:`matmul_shapes`) are re-run as plain ``torch.mm``/``torch.bmm`` on
    contiguous random factors of the same shapes, ``calls`` times each per round, ``reps`` rounds,
    at the current thread count; the floor is the sum over the update's products of each shape's
    median time. Returns ``{"floor_ms", "gflop" (one update's), "gflop_per_s" (the rate at these
    shapes), "products", "shapes": {shape: count}}``."""
    shapes = matmul_shapes(fn)
    counts = {}
    for _, (a, b) in shapes:
        counts[(a, b)] = counts.get((a, b), 0) + 1
    factors = {(a, b): (torch.randn(a), torch.randn(b)) for a, b in counts}
    products = {(a, b): (torch.bmm if len(a) == 3 else torch.mm) for a, b in counts}
    times = {key: [] for key in counts}
    for key in counts:  # warm-up
        products[key](*factors[key])
    for _ in range(reps):
        for key in counts:
            t0 = time.perf_counter()
            for _ in range(calls):
                products[key](*factors[key])
            times[key].append((time.perf_counter() - t0) / calls)
    floor = sum(n * statistics.median(times[key]) for key, n in counts.items())
    gflop = sum(n * _flop(a, b) for (a, b), n in counts.items()) / 1e9
    return {
        "floor_ms": floor * 1e3,
        "gflop": gflop,
        "gflop_per_s": gflop / floor,
        "products": len(shapes),
        "shapes": {f"{'x'.join(map(str, a))} @ {'x'.join(map(str, b))}": n for (a, b), n in counts.items()},
    }


def run(
    reps: int = 7,
    threads: int = 1,
    *,
    updates: int = 50,
    batch: int = BATCH,
    obs_dim: int = OBS_DIM,
    action_dim: int = ACTION_DIM,
    o_max: int = O_MAX,
    hidden: tuple = HIDDEN,
    variants: tuple = VARIANTS,
    bf16: bool = False,
) -> dict:
    """Median update steps/s of each variant and the ratios against ``plain``.

    The floor (:func:`matmul_floor`, timed in the same run after the variants) is the time the
    recipes' update's matrix products take alone at its shapes; ``vs_floor`` is that over each
    variant's time per update (1.0: nothing but the products).

    Returns ``{"updates_per_s": {...}, "ratio_vs_plain": {...}, "floor", "vs_floor", "samples": {...}, "loadavg_before",
    "loadavg_after", "threads", "config"}``; with ``bf16``, also ``"bf16"``: ``{"precision_auto",
    "reason", "probe", "variants": {name: {"supported": True, "updates_per_s", "ratio_vs_bpql"} or
    {"supported": False, "why"}}}`` for :data:`BF16_VARIANTS` (timed with the others where the probe
    finds bf16 native). Restores torch's thread count and RNG state afterwards.
    """
    if reps < 1 or updates < 1:
        raise ValueError(f"reps and updates must be >= 1, got reps={reps}, updates={updates}")
    unknown = set(variants) - set(VARIANTS)
    if unknown or "plain" not in variants:
        raise ValueError(f"variants must include 'plain' and be among {VARIANTS}, got {variants}")
    previous_threads, rng_state = torch.get_num_threads(), torch.get_rng_state()
    torch.set_num_threads(threads)
    try:
        load_before = os.getloadavg()
        torch.manual_seed(0)
        aug_dim = obs_dim + o_max * action_dim
        batch_td = make_batch(batch, obs_dim, action_dim, o_max)
        choice = None
        if bf16:
            from lazy_torchrl.objectives import choose_precision

            choice = choose_precision("auto", "cpu")  # the probe, at this thread count
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fns = _variants(batch_td, obs_dim, aug_dim, action_dim, tuple(hidden))
            fns = {k: fns[k] for k in VARIANTS if k in variants}
            if choice is not None and choice.precision == "bf16":
                fns.update(_bf16_variants(batch_td, obs_dim, aug_dim, action_dim, tuple(hidden)))
            samples = alternate(fns, reps=reps, updates=updates)
            floor = matmul_floor(fns["bpql"] if "bpql" in fns else fns["plain"], reps=reps)
        load_after = os.getloadavg()
    finally:
        torch.set_num_threads(previous_threads)
        torch.set_rng_state(rng_state)
    speed = {name: statistics.median(v) for name, v in samples.items()}
    # the non-finite check's cost: 1 - rate(checked) / rate(unchecked), median over the rounds
    check_cost = {
        name: statistics.median(1 - a / b for a, b in zip(samples[name], samples[other]))
        for name, other in UNCHECKED.items()
        if name in samples and other in samples
    }
    out = {
        "updates_per_s": speed,
        "ratio_vs_plain": {name: v / speed["plain"] for name, v in speed.items()},
        "nonfinite_check_cost": check_cost,
        "floor": floor,
        # the share of the floor each variant reaches: the products' time over the whole update's
        "vs_floor": {name: floor["floor_ms"] * v / 1e3 for name, v in speed.items()},
        "samples": samples,
        "loadavg_before": load_before,
        "loadavg_after": load_after,
        "threads": threads,
        "config": {
            "obs_dim": obs_dim,
            "action_dim": action_dim,
            "o_max": o_max,
            "batch": batch,
            "hidden": list(hidden),
            "updates": updates,
            "reps": reps,
            "cpu_count": os.cpu_count(),
        },
    }
    if choice is not None:
        native = choice.precision == "bf16"
        out["bf16"] = {
            "precision_auto": choice.precision,
            "reason": choice.reason,
            "probe": choice.probe,
            "variants": {
                name: {"supported": True, "updates_per_s": speed[name], "ratio_vs_bpql": speed[name] / speed["bpql"]}
                if native and "bpql" in speed
                else {"supported": True, "updates_per_s": speed[name]}
                if native
                else {"supported": False, "why": f"bf16 is not native here ({choice.reason})"}
                for name in BF16_VARIANTS
            },
        }
    return out


def run_seeds(
    seeds: int = 3,
    reps: int = 7,
    threads: int = 1,
    *,
    updates: int = 50,
    batch: int = BATCH,
    obs_dim: int = OBS_DIM,
    action_dim: int = ACTION_DIM,
    o_max: int = O_MAX,
    hidden: tuple = HIDDEN,
    device: str = "cpu",
) -> dict:
    """Updates/s of ``seeds`` seeds stacked (one ``MultiSeedBPQLUpdater.step``) and of as many single
    ``BPQLUpdater`` stepped one after another, each seed on its own batch, timed in alternation.

    Both rates count one update of every seed (``seeds`` seed-updates) as one; ``ratio`` is stacked
    over singles (medians of ``reps`` rounds of ``updates`` updates). The stacked step's time includes
    stacking the ``seeds`` batches' tensors. On a ``device`` other than the CPU the networks, batches
    and noise generators are there and each round ends with a synchronisation. Returns ``{"updates_per_s": {"singles", "stacked"},
    "ratio", "ratios" (per round), "samples", "loadavg_before", "loadavg_after", "threads", "config"}``;
    restores torch's thread count and RNG state.
    """
    from lazy_torchrl.modules import make_bpql_modules
    from lazy_torchrl.objectives import BPQLLoss, BPQLUpdater, MultiSeedBPQLUpdater

    if seeds < 1 or reps < 1 or updates < 1:
        raise ValueError(f"seeds, reps and updates must be >= 1, got seeds={seeds}, reps={reps}, updates={updates}")
    previous_threads, rng_state = torch.get_num_threads(), torch.get_rng_state()
    torch.set_num_threads(threads)
    try:
        load_before = os.getloadavg()
        aug_dim = obs_dim + o_max * action_dim
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            losses = []
            for seed in range(seeds):
                torch.manual_seed(seed)
                loss = BPQLLoss(*make_bpql_modules(obs_dim, aug_dim, action_dim, hidden=tuple(hidden), device=device))
                loss.make_value_estimator(gamma=0.99)
                losses.append(loss)
            singles = [BPQLUpdater(loss) for loss in losses]
            stacked = MultiSeedBPQLUpdater(
                [copy.deepcopy(loss) for loss in losses],
                generators=[torch.Generator(device).manual_seed(seed) for seed in range(seeds)],
            )
            batches = [make_batch(batch, obs_dim, action_dim, o_max).to(device) for _ in range(seeds)]
            sync = torch.cuda.synchronize if torch.device(device).type == "cuda" else (lambda: None)

            def step_singles():
                for updater, b in zip(singles, batches):
                    updater.step(b)

            fns = {"singles": step_singles, "stacked": lambda: stacked.step(batches)}
            samples = alternate(fns, reps=reps, updates=updates, sync=sync)
        load_after = os.getloadavg()
    finally:
        torch.set_num_threads(previous_threads)
        torch.set_rng_state(rng_state)
    ratios = [b / a for a, b in zip(samples["singles"], samples["stacked"])]
    return {
        "updates_per_s": {name: statistics.median(v) for name, v in samples.items()},
        "ratio": statistics.median(ratios),
        "ratios": ratios,
        "samples": samples,
        "loadavg_before": load_before,
        "loadavg_after": load_after,
        "threads": threads,
        "config": {
            "seeds": seeds,
            "obs_dim": obs_dim,
            "action_dim": action_dim,
            "o_max": o_max,
            "batch": batch,
            "hidden": list(hidden),
            "updates": updates,
            "reps": reps,
            "cpu_count": os.cpu_count(),
            "device": str(device),
        },
    }


def check_time(reps: int = 5, calls: int = 2000, threads: int = 1, updates: int = 100) -> dict:
    """The non-finite check alone, against a ``BPQLUpdater``'s own step at HalfCheetah sizes.

    Times, over ``calls`` calls each, in alternation with ``updates`` update steps (medians of
    ``reps`` rounds): ``losses_finite`` over the three losses (what every update runs), ``all_finite``
    over the losses and every gradient (what every ``grad_check_every``-th update adds, and what every
    update ran when each checked its gradients), and returns each as a fraction of an update, with
    the schedule's average ``(losses + gradients / grad_check_every) / update``. The A/B of whole
    updates (``bpql`` vs ``bpql_unchecked``) cannot resolve a cost this small on a shared machine:
    its round-to-round noise is a few percent."""
    from torchrl.data import Bounded

    from lazy_torchrl.modules import make_bpql_modules
    from lazy_torchrl.objectives import BPQLLoss, BPQLUpdater
    from lazy_torchrl.objectives.nonfinite import all_finite, losses_finite, optimizer_grads

    previous_threads, rng_state = torch.get_num_threads(), torch.get_rng_state()
    torch.set_num_threads(threads)
    try:
        torch.manual_seed(0)
        batch = make_batch()
        actor, qvalue = make_bpql_modules(
            OBS_DIM, OBS_DIM + O_MAX * ACTION_DIM, Bounded(-1.0, 1.0, shape=(ACTION_DIM,))
        )
        loss = BPQLLoss(actor, qvalue)
        loss.make_value_estimator(gamma=0.99)
        updater = BPQLUpdater(loss, on_nonfinite="ignore")  # its step alone; the checks are timed apart
        for _ in range(10):
            out = updater.step(batch)
        losses = [out[k] for k in ("loss_actor", "loss_qvalue", "loss_alpha")]
        checked = losses + optimizer_grads(updater.optimizer)
        timed = {"losses": lambda: losses_finite(losses), "gradients": lambda: all_finite(checked)}
        samples = {name: [] for name in (*timed, "update")}
        for _ in range(reps):
            for name, fn in timed.items():
                t0 = time.perf_counter()
                for _ in range(calls):
                    fn()
                samples[name].append((time.perf_counter() - t0) / calls)
            t0 = time.perf_counter()
            for _ in range(updates):
                updater.step(batch)
            samples["update"].append((time.perf_counter() - t0) / updates)
        every = BPQLUpdater(loss).grad_check_every
    finally:
        torch.set_num_threads(previous_threads)
        torch.set_rng_state(rng_state)
    c, g, u = (statistics.median(samples[k]) for k in ("losses", "gradients", "update"))
    return {
        "check_us": (c + g / every) * 1e6,  # per update, on average over the schedule
        "losses_us": c * 1e6,
        "gradients_us": g * 1e6,
        "update_ms": u * 1e3,
        "grad_check_every": every,
        "fraction": (c + g / every) / u,
        "fraction_every_update": g / u,
        "tensors": len(checked),
        "entries": sum(t.numel() for t in checked),
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=7)
    parser.add_argument("--updates", type=int, default=50)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--batch", type=int, default=BATCH)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--no-bf16", dest="bf16", action="store_false", help="leave out bpql_bf16, bpql_bf16_compiled and their probe"
    )
    parser.add_argument(
        "--seeds", type=int, default=0, help="time K seeds stacked against K single updaters instead (run_seeds)"
    )
    parser.add_argument("--hidden", default=",".join(map(str, HIDDEN)), help="hidden sizes, e.g. 256,256")
    parser.add_argument("--device", default="cpu", help="where --seeds runs (cpu, cuda)")
    args = parser.parse_args(argv)
    hidden = tuple(int(h) for h in args.hidden.split(","))
    if args.seeds:
        _main_seeds(args, hidden)
        return
    result = run(args.reps, args.threads, updates=args.updates, batch=args.batch, bf16=args.bf16)
    if args.json:
        print(json.dumps(result))
        return
    print(
        f"BPQL update steps/s, batch {args.batch}, |S|={OBS_DIM} |A|={ACTION_DIM} o_max={O_MAX}, "
        f"{args.threads} thread(s), median of {args.reps} x {args.updates} updates"
    )
    print(f"{'variant':<24}{'updates/s':>10}{'ms/update':>11}{'vs plain':>10}{'of floor':>10}")
    for name, ups in result["updates_per_s"].items():
        print(
            f"{name:<24}{ups:>10.1f}{1e3 / ups:>11.2f}{result['ratio_vs_plain'][name]:>9.2f}x"
            f"{100 * result['vs_floor'][name]:>9.0f}%"
        )
    fl = result["floor"]
    print(
        f"floor: the update's {fl['products']} matrix products alone at its shapes (torch.mm/bmm, contiguous), "
        f"{fl['gflop']:.3f} GFLOP in {fl['floor_ms']:.2f} ms = {fl['gflop_per_s']:.1f} GFLOP/s; "
        f"goal: bpql >= 80% of it"
    )
    if "bf16" in result:
        print(f"precision=auto would pick {result['bf16']['precision_auto']}: {result['bf16']['reason']}")
        for name, entry in result["bf16"]["variants"].items():
            if not entry["supported"]:
                print(f"{name:<24}unsupported: {entry['why']}")
    for name, cost in result["nonfinite_check_cost"].items():
        print(f"non-finite check, {name}: {100 * cost:+.2f}% of an update (median over rounds vs {UNCHECKED[name]})")
    c = check_time(threads=args.threads)
    print(
        f"non-finite check alone, per update of {c['update_ms']:.2f} ms: the losses {c['losses_us']:.1f} us (every "
        f"update), every gradient {c['gradients_us']:.1f} us ({c['tensors']} tensors, {c['entries']} entries; every "
        f"{c['grad_check_every']}th update): {100 * c['fraction']:.2f}% on average "
        f"({100 * c['fraction_every_update']:.2f}% if every update checked its gradients)"
    )
    print(
        "load average (1, 5, 15 min) before: {:.2f} {:.2f} {:.2f}".format(*result["loadavg_before"]),
        " after: {:.2f} {:.2f} {:.2f}".format(*result["loadavg_after"]),
        f" on {os.cpu_count()} CPUs",
    )


def _main_seeds(args, hidden: tuple) -> None:
    r = run_seeds(
        args.seeds, args.reps, args.threads, updates=args.updates, batch=args.batch, hidden=hidden, device=args.device
    )
    if args.json:
        print(json.dumps(r))
        return
    print(
        f"{args.seeds} seeds: one stacked update against {args.seeds} single BPQLUpdater one after another; batch "
        f"{args.batch}, hidden {hidden}, on {args.device}, |S|={OBS_DIM} |A|={ACTION_DIM} o_max={O_MAX}, {args.threads} thread(s), "
        f"median of {args.reps} x {args.updates} updates (of every seed)"
    )
    for name, ups in r["updates_per_s"].items():
        print(f"{name:<10}{ups:>10.1f} updates of every seed/s{1e3 / ups:>9.2f} ms")
    print(f"stacked / singles: {r['ratio']:.2f}x (rounds: {', '.join(f'{x:.2f}' for x in r['ratios'])})")
    print(
        "load average (1, 5, 15 min) before: {:.2f} {:.2f} {:.2f}".format(*r["loadavg_before"]),
        " after: {:.2f} {:.2f} {:.2f}".format(*r["loadavg_after"]),
        f" on {os.cpu_count()} CPUs (other work was running on this machine)",
    )


if __name__ == "__main__":
    main()
