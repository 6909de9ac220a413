"""The learner's precision: ``"fp32"``, ``"bf16"`` (autocast), or ``"auto"``, chosen by timed probes.

``"bf16"`` runs the updates' matrix products in bfloat16 under :func:`torch.autocast`: the
parameters (the fp32 master weights), the target critics, the optimizer's state, the losses and
their reductions stay fp32. It pays only where the hardware multiplies bf16 natively (CUDA GPUs
with bf16, CPUs with AVX512-BF16 or AMX), and not always there: the bf16 update back-propagates
with autograd, the fp32 one with :class:`~lazy_torchrl.objectives.BPQLUpdater`'s hand-written
gradients. ``"auto"`` decides by measuring, not by a list of CPU names, in two steps:

1. native: :func:`bf16_probe` times a bf16 and an fp32 matrix product at the update's shapes (a
   batch of 256 rows through a 256×256 layer) on the run's device; bf16 is native when it is at
   least :data:`MIN_BF16_SPEEDUP` times faster (on CUDA also only where
   ``torch.cuda.is_bf16_supported()``); otherwise fp32.
2. faster: given the run's updater, :func:`bf16_update_probe` times one whole bf16 update against
   one fp32 update as the run does them (eagerly), on throw-away copies of the updater's loss and
   optimizer and a batch of random data of the run's shapes, and :func:`choose_precision` picks
   bf16 only when that update is at least :data:`MIN_BF16_UPDATE_SPEEDUP` times faster.

The reason, with both probes' timings, goes into the run's log, the choice into the run's
provenance. A probe measures this machine at this moment: on a loaded machine it may decide
otherwise than on an idle one, which is why the choice is recorded (a resume that decides otherwise
is a change of numerics, and warns). ``"fp32"`` and ``"bf16"`` are never probed.
"""

from __future__ import annotations

import copy
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from tensordict import TensorDict
from tensordict.utils import unravel_key
from torch import nn

__all__ = [
    "MIN_BF16_SPEEDUP",
    "MIN_BF16_UPDATE_SPEEDUP",
    "PRECISIONS",
    "PrecisionChoice",
    "autocast",
    "bf16_probe",
    "bf16_update_probe",
    "choose_precision",
]

#: the settings of ``precision``
PRECISIONS = ("auto", "fp32", "bf16")
#: how much faster a bf16 matrix product must be than an fp32 one for ``"auto"`` to pick bf16 (the
#: update also pays for the casts and its fp32 parts, so a bare tie would be a loss)
MIN_BF16_SPEEDUP = 1.3
#: how much faster a whole bf16 update must be than an fp32 one for ``"auto"`` to pick bf16: a tie
#: within the probe's noise stays with fp32, whose numbers are the reference ones
MIN_BF16_UPDATE_SPEEDUP = 1.05


@dataclass(frozen=True)
class PrecisionChoice:
    """What :func:`choose_precision` chose (``"fp32"`` or ``"bf16"``), why, and the probe's timings (if probed)."""

    precision: str
    reason: str
    probe: dict = field(default_factory=dict)


def bf16_probe(device="cpu", *, rows: int = 256, size: int = 256, calls: int = 50, reps: int = 5) -> dict:
    """Seconds per ``[rows, size] @ [size, size]`` matrix product in fp32 and in bf16 on ``device``.

    The two are timed in alternation (``reps`` rounds of ``calls`` products each, after a warm-up;
    medians), so a busy moment of the machine hits both. Takes about ``2 · reps · calls`` products:
    a few milliseconds where bf16 is native, a fraction of a second where it is emulated.

    Returns:
        dict: ``{"fp32_s", "bf16_s", "speedup"}`` (``speedup = fp32_s / bf16_s``), with ``rows`` and ``size``.

    Examples:
        >>> from lazy_torchrl.objectives.precision import bf16_probe
        >>> probe = bf16_probe(calls=2, reps=1)
        >>> sorted(probe), probe["speedup"] > 0
        (['bf16_s', 'fp32_s', 'rows', 'size', 'speedup'], True)
    """
    device = torch.device(device)
    for name, value in (("rows", rows), ("size", size), ("calls", calls), ("reps", reps)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive int, got {name}={value!r}")
    generator = torch.Generator(device=device).manual_seed(0)  # the run's RNG is left alone
    x = torch.randn(rows, size, device=device, generator=generator)
    w = torch.randn(size, size, device=device, generator=generator)
    operands = {"fp32": (x, w), "bf16": (x.bfloat16(), w.bfloat16())}

    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    samples = {name: [] for name in operands}
    for a, b in operands.values():  # warm-up: kernels chosen, caches filled
        for _ in range(3):
            a @ b
    for _ in range(reps):
        for name, (a, b) in operands.items():
            sync()
            t0 = time.perf_counter()
            for _ in range(calls):
                a @ b
            sync()
            samples[name].append((time.perf_counter() - t0) / calls)
    fp32, bf16 = statistics.median(samples["fp32"]), statistics.median(samples["bf16"])
    return {"fp32_s": fp32, "bf16_s": bf16, "speedup": fp32 / bf16, "rows": rows, "size": size}


def _first_linear(module: nn.Module, last: bool = False) -> nn.Linear:
    layers = [m for m in module.modules() if isinstance(m, nn.Linear)]
    if not layers:
        raise ValueError(f"bf16_update_probe: {type(module).__name__} has no nn.Linear layer to read its sizes from")
    return layers[-1] if last else layers[0]


def _probe_batch(loss, rows: int, device: torch.device) -> TensorDict:
    """A batch of ``rows`` random frames with every key ``loss`` reads, at the sizes its networks take."""
    generator = torch.Generator(device=device).manual_seed(0)
    actor_key = unravel_key(loss._actor_keys[0])
    action_key = unravel_key(loss.tensor_keys.action)
    spec = getattr(loss.actor_network, "spec", None)
    if spec is not None and action_key in spec.keys(True, True):
        n_action = spec[action_key].shape[-1]
    else:  # loc and scale from one output
        n_action = _first_linear(loss.actor_network, last=True).out_features // 2
    sizes = {actor_key: _first_linear(loss.actor_network).in_features, action_key: n_action}
    critic_keys = [unravel_key(k) for k in loss._critic_keys]
    unknown = [k for k in critic_keys if k not in sizes]
    if len(unknown) > 1:
        raise ValueError(f"bf16_update_probe: cannot tell the sizes of the critic's inputs {unknown} apart")
    if unknown:
        known = sum(sizes[k] for k in critic_keys if k in sizes)
        sizes[unknown[0]] = _first_linear(loss.qvalue_network).in_features - known
    flags = {unravel_key(getattr(loss.tensor_keys, name)) for name in ("done", "terminated")}
    reward = unravel_key(loss.tensor_keys.reward)
    data = TensorDict({}, batch_size=[rows], device=device)
    for key in loss.in_keys:
        key = unravel_key(key)
        inner = key[1:] if isinstance(key, tuple) and key[0] == "next" else key
        inner = inner[0] if isinstance(inner, tuple) and len(inner) == 1 else inner
        if inner in flags:
            value = torch.rand(rows, 1, device=device, generator=generator) < 0.05
        elif inner == reward:
            value = torch.randn(rows, 1, device=device, generator=generator)
        elif inner in sizes:
            value = torch.randn(rows, sizes[inner], device=device, generator=generator)
            value = value.clamp(-1, 1) if inner == action_key else value
        else:
            raise ValueError(f"bf16_update_probe: the loss reads {key!r}, whose size the networks do not give")
        data.set(key, value)
    return data


def _throwaway_updater(updater, precision: str):
    """A :class:`~lazy_torchrl.objectives.BPQLUpdater` like ``updater`` on a deep copy of its loss, with a
    fresh optimizer of its optimizer's class and settings: stepping it leaves ``updater`` alone."""
    loss = copy.deepcopy(updater.loss_module)
    names = {id(p): name for name, p in updater.loss_module.named_parameters()}
    copied = dict(loss.named_parameters())
    groups = []
    for group in updater.optimizer.param_groups:
        params = [copied[names[id(p)]] for p in group["params"]]
        groups.append({**{k: v for k, v in group.items() if k != "params"}, "params": params})
    optimizer = type(updater.optimizer)(groups, **updater.optimizer.defaults)
    return type(updater)(
        loss,
        optimizer,
        eps=updater.eps,
        fused=updater._fused_arg,
        on_nonfinite=updater.on_nonfinite,
        grad_check_every=updater.grad_check_every,
        precision=precision,
    )


def bf16_update_probe(updater, *, rows: int = 256, warmup: int = 1, reps: int = 5) -> dict:
    """Seconds per update of ``updater`` in fp32 and in bf16, on throw-away copies, as the run does them.

    Two :class:`~lazy_torchrl.objectives.BPQLUpdater` like ``updater`` (its loss deep-copied, a new
    optimizer of its optimizer's class and settings; the same ``fused``, ``eps`` and non-finite
    checks; eager, also where ``updater`` compiles), one fp32 and one bf16, step a batch of ``rows``
    random frames of the loss's keys and sizes on the loss's device: ``warmup`` updates each, then
    ``reps`` rounds of one fp32 and one bf16 update, in alternation so that a busy moment of the
    machine hits both; medians. ``updater``'s parameters, targets, optimizer state and counters are
    not touched, and the global RNG (CPU and CUDA) is restored: the run goes on as if unprobed.
    About ``2 · (warmup + reps)`` updates: a fraction of a second at HalfCheetah sizes on a CPU.

    Args:
        updater (BPQLUpdater): the run's updater.

    Keyword Args:
        rows (int): the batch size of the probe's updates (the recipes' ``batch_size``). Defaults to 256.
        warmup (int): untimed updates of each precision first. Defaults to 1.
        reps (int): timed rounds. Defaults to 5.

    Returns:
        dict: ``{"fp32_s", "bf16_s", "speedup", "rows", "reps"}`` (``speedup = fp32_s / bf16_s``).

    Examples:
        >>> from lazy_torchrl.modules import make_bpql_modules
        >>> from lazy_torchrl.objectives import BPQLLoss, BPQLUpdater
        >>> from lazy_torchrl.objectives.precision import bf16_update_probe
        >>> updater = BPQLUpdater(BPQLLoss(*make_bpql_modules(3, 5, 1, hidden=(8,))))
        >>> probe = bf16_update_probe(updater, rows=8, warmup=1, reps=1)
        >>> sorted(probe), probe["speedup"] > 0, updater.updates
        (['bf16_s', 'fp32_s', 'reps', 'rows', 'speedup'], True, 0)
    """
    from .bpql_updater import BPQLUpdater  # (that module imports this one)

    if not isinstance(updater, BPQLUpdater):
        raise TypeError(f"updater must be a BPQLUpdater, got updater={type(updater).__name__}")
    for name, value in (("rows", rows), ("warmup", warmup), ("reps", reps)):
        if isinstance(value, bool) or not isinstance(value, int) or value < (0 if name == "warmup" else 1):
            raise ValueError(
                f"{name} must be a {'non-negative' if name == 'warmup' else 'positive'} int, got {name}={value!r}"
            )
    device = updater.loss_module.log_alpha.device
    cuda = [device.index if device.index is not None else torch.cuda.current_device()] if device.type == "cuda" else []

    def sync():
        if cuda:
            torch.cuda.synchronize(device)

    with torch.random.fork_rng(devices=cuda):  # the noise the probe's updates draw is not the run's
        torch.manual_seed(0)
        batch = _probe_batch(updater.loss_module, rows, device)
        updaters = {p: _throwaway_updater(updater, p) for p in ("fp32", "bf16")}
        for probe in updaters.values():  # warm-up: workspaces allocated, optimizer state made, kernels chosen
            for _ in range(warmup):
                probe.step(batch)
        samples = {name: [] for name in updaters}
        for _ in range(reps):
            for name, probe in updaters.items():
                sync()
                t0 = time.perf_counter()
                probe.step(batch)
                sync()
                samples[name].append(time.perf_counter() - t0)
    fp32, bf16 = statistics.median(samples["fp32"]), statistics.median(samples["bf16"])
    return {"fp32_s": fp32, "bf16_s": bf16, "speedup": fp32 / bf16, "rows": rows, "reps": reps}


def choose_precision(
    precision: str,
    device="cpu",
    *,
    probe: Callable[..., dict] = bf16_probe,
    min_speedup: float = MIN_BF16_SPEEDUP,
    updater=None,
    update_probe: Callable[..., dict] = bf16_update_probe,
    min_update_speedup: float = MIN_BF16_UPDATE_SPEEDUP,
) -> PrecisionChoice:
    """The learner's precision for ``precision`` (``"auto"``, ``"fp32"`` or ``"bf16"``) on ``device``.

    ``"fp32"`` and ``"bf16"`` are taken as asked (``"bf16"`` on a CUDA device without bf16 is a
    ``ValueError``). ``"auto"`` runs ``probe(device)``: fp32 when its ``speedup`` is below
    ``min_speedup`` (bf16 is not native here). Where it is native and ``updater`` is given,
    ``update_probe(updater)`` times a whole bf16 update against a whole fp32 one: bf16 when its
    ``speedup`` is at least ``min_update_speedup``, fp32 otherwise. Without ``updater`` the matrix
    product alone decides (bf16 where native). The reason gives every timing taken.

    Args:
        precision (str): one of :data:`PRECISIONS`.
        device (str or torch.device): the learner's device. Defaults to ``"cpu"``.

    Keyword Args:
        probe (callable): ``probe(device) -> {"fp32_s", "bf16_s", "speedup", ...}``. Defaults to :func:`bf16_probe`.
        min_speedup (float): the matrix-product speedup that makes bf16 native. Defaults to :data:`MIN_BF16_SPEEDUP`.
        updater (BPQLUpdater, optional): the run's updater, on ``device``; probed, never changed.
        update_probe (callable): ``update_probe(updater) -> {"fp32_s", "bf16_s", "speedup", ...}``.
            Defaults to :func:`bf16_update_probe`.
        min_update_speedup (float): the update speedup ``"auto"`` asks of bf16. Defaults to
            :data:`MIN_BF16_UPDATE_SPEEDUP`.

    Returns:
        PrecisionChoice: its ``probe`` is the matrix product's timings, with the update's under ``"update"``.

    Examples:
        >>> from lazy_torchrl.objectives.precision import choose_precision
        >>> choose_precision("fp32").precision
        'fp32'
        >>> slow = lambda device: {"fp32_s": 1e-5, "bf16_s": 4e-5, "speedup": 0.25, "rows": 256, "size": 256}
        >>> choice = choose_precision("auto", probe=slow)
        >>> choice.precision, choice.reason
        ('fp32', 'auto: a bf16 256x256 matmul takes 0.25x the fp32 speed on cpu (4e-05 s vs 1e-05 s), below 1.3x: bf16 is not native here')
        >>> fast = lambda device: {"fp32_s": 4e-5, "bf16_s": 1e-5, "speedup": 4.0, "rows": 256, "size": 256}
        >>> update = lambda updater: {"fp32_s": 0.014, "bf16_s": 0.02, "speedup": 0.7, "rows": 256, "reps": 5}
        >>> choice = choose_precision("auto", probe=fast, updater=object(), update_probe=update)
        >>> choice.precision, choice.probe["update"]["speedup"]
        ('fp32', 0.7)
        >>> print(choice.reason.split("; ")[1])
        but a bf16 update takes 0.70x the fp32 update's speed (0.02 s vs 0.014 s, median of 5 at 256 rows), below 1.05x: fp32
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got precision={precision!r}")
    device = torch.device(device)
    cuda_bf16 = device.type != "cuda" or torch.cuda.is_bf16_supported()
    if precision == "fp32":
        return PrecisionChoice("fp32", "fp32: asked")
    if precision == "bf16":
        if not cuda_bf16:
            raise ValueError(f"precision='bf16' on {device}, which does not support bf16")
        return PrecisionChoice("bf16", "bf16: asked")
    if not cuda_bf16:
        return PrecisionChoice("fp32", f"auto: {device} does not support bf16")
    result = probe(device)
    shape = f"{result.get('size', '?')}x{result.get('size', '?')}"
    timing = (
        f"a bf16 {shape} matmul takes {result['speedup']:.2f}x the fp32 speed on {device} "
        f"({result['bf16_s']:.2g} s vs {result['fp32_s']:.2g} s)"
    )
    if result["speedup"] < min_speedup:
        return PrecisionChoice("fp32", f"auto: {timing}, below {min_speedup}x: bf16 is not native here", result)
    native = f"auto: {timing}, at least {min_speedup}x: bf16"
    if updater is None:
        return PrecisionChoice("bf16", native, result)
    update = update_probe(updater)
    timing = (
        f"a bf16 update takes {update['speedup']:.2f}x the fp32 update's speed ({update['bf16_s']:.2g} s vs "
        f"{update['fp32_s']:.2g} s, median of {update.get('reps', '?')} at {update.get('rows', '?')} rows)"
    )
    result = {**result, "update": update}
    if update["speedup"] >= min_update_speedup:
        return PrecisionChoice("bf16", f"{native} is native; {timing}, at least {min_update_speedup}x: bf16", result)
    return PrecisionChoice("fp32", f"{native} is native; but {timing}, below {min_update_speedup}x: fp32", result)


def autocast(precision: str, device="cpu"):
    """The context of a ``precision`` (``"fp32"`` or ``"bf16"``) forward pass: :func:`torch.autocast` to
    bfloat16 for ``"bf16"``, a disabled one for ``"fp32"``.

    Examples:
        >>> import torch
        >>> from lazy_torchrl.objectives.precision import autocast
        >>> with autocast("bf16"):
        ...     (torch.ones(2, 3) @ torch.ones(3, 4)).dtype
        torch.bfloat16
        >>> with autocast("fp32"):
        ...     (torch.ones(2, 3) @ torch.ones(3, 4)).dtype
        torch.float32
    """
    if precision not in ("fp32", "bf16"):
        raise ValueError(
            f"precision must be 'fp32' or 'bf16' here (auto is resolved first), got precision={precision!r}"
        )
    return torch.autocast(torch.device(device).type, dtype=torch.bfloat16, enabled=precision == "bf16")
