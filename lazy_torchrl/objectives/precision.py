"""The learner's precision: ``"fp32"``, ``"bf16"`` (autocast), or ``"auto"``, chosen by a timed probe.

``"bf16"`` runs the updates' matrix products in bfloat16 under :func:`torch.autocast`: the
parameters (the fp32 master weights), the target critics, the optimizer's state, the losses and
their reductions stay fp32. It pays where the hardware multiplies bf16 natively (CUDA GPUs with
bf16, CPUs with AVX512-BF16 or AMX); elsewhere torch emulates it, slower than fp32. ``"auto"``
decides by measuring, not by a list of CPU names: :func:`bf16_probe` times a bf16 and an fp32
matrix product at the update's shapes (a batch of 256 rows through a 256×256 layer) on the run's
device, and :func:`choose_precision` picks bf16 when it is at least :data:`MIN_BF16_SPEEDUP`
times faster (on CUDA also only where ``torch.cuda.is_bf16_supported()``), fp32 otherwise; its
reason, with the timings, goes into the run's log, the choice into the run's provenance.

A probe measures this machine at this moment: on a loaded machine it may decide otherwise than on
an idle one, which is why the choice is recorded (a resume that decides otherwise is a change of
numerics, and warns). ``"fp32"`` and ``"bf16"`` are never probed.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import torch

__all__ = ["MIN_BF16_SPEEDUP", "PRECISIONS", "PrecisionChoice", "autocast", "bf16_probe", "choose_precision"]

#: the settings of ``precision``
PRECISIONS = ("auto", "fp32", "bf16")
#: how much faster a bf16 matrix product must be than an fp32 one for ``"auto"`` to pick bf16 (the
#: update also pays for the casts and its fp32 parts, so a bare tie would be a loss)
MIN_BF16_SPEEDUP = 1.3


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


def choose_precision(
    precision: str, device="cpu", *, probe: Callable[..., dict] = bf16_probe, min_speedup: float = MIN_BF16_SPEEDUP
) -> PrecisionChoice:
    """The learner's precision for ``precision`` (``"auto"``, ``"fp32"`` or ``"bf16"``) on ``device``.

    ``"fp32"`` and ``"bf16"`` are taken as asked (``"bf16"`` on a CUDA device without bf16 is a
    ``ValueError``); ``"auto"`` runs ``probe(device)`` and picks bf16 when its ``speedup`` is at
    least ``min_speedup``.

    Args:
        precision (str): one of :data:`PRECISIONS`.
        device (str or torch.device): the learner's device. Defaults to ``"cpu"``.

    Keyword Args:
        probe (callable): ``probe(device) -> {"fp32_s", "bf16_s", "speedup", ...}``. Defaults to :func:`bf16_probe`.
        min_speedup (float): the speedup ``"auto"`` asks of bf16. Defaults to :data:`MIN_BF16_SPEEDUP`.

    Examples:
        >>> from lazy_torchrl.objectives.precision import choose_precision
        >>> choose_precision("fp32").precision
        'fp32'
        >>> slow = lambda device: {"fp32_s": 1e-5, "bf16_s": 4e-5, "speedup": 0.25, "rows": 256, "size": 256}
        >>> choice = choose_precision("auto", probe=slow)
        >>> choice.precision, choice.reason
        ('fp32', 'auto: a bf16 256x256 matmul takes 0.25x the fp32 speed on cpu (4e-05 s vs 1e-05 s), below 1.3x: bf16 is not native here')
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
    if result["speedup"] >= min_speedup:
        return PrecisionChoice("bf16", f"auto: {timing}, at least {min_speedup}x: bf16", result)
    return PrecisionChoice("fp32", f"auto: {timing}, below {min_speedup}x: bf16 is not native here", result)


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
