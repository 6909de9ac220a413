"""Regenerate the shipped Wi-Fi latency trace, ``lazy_torchrl/traces/wifi_latency_ms.txt``.

Source: K. Sui, M. Zhou, D. Liu, M. Ma, D. Pei, Y. Zhao, Z. Li and T. Moscibroda, "Characterizing
and Improving WiFi Latency in Large-Scale Operational Networks", MobiSys 2016 (the 14th Annual
International Conference on Mobile Systems, Applications, and Services), doi:10.1145/2906388.2906393.
Its abstract reports, for the WiFi-hop round-trip latency of more than 47,000 devices on the
Tsinghua campus network (measured with their ``ping2`` tool), a long-tailed distribution whose
90th percentile is about 20 ms and 99th percentile about 250 ms.

The paper gives percentiles, not a parametric fit. Our choice of form is a log-normal
``exp(N(mu, sigma^2))`` (in ms) through those two percentiles:
``sigma = ln(250 / 20) / (z_0.99 - z_0.90)`` and ``mu = ln 20 - z_0.90 * sigma`` (``z_p`` the standard
normal quantiles), i.e. ``mu = -0.1023``, ``sigma = 2.4174`` (median 0.90 ms, which is ours, not a
published number). The trace is ``N = 1000`` independent draws from it with NumPy's legacy
``RandomState(0)`` (a stream NumPy keeps frozen across versions), written in milliseconds with 6
significant digits, one per line. Independent draws: the paper's percentiles say nothing about
how latencies follow each other, so the trace has no bursts beyond those of chance.

    python benchmarks/latency_trace.py            # rewrite the file
    python benchmarks/latency_trace.py --check    # exit 1 if the shipped file differs
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from statistics import NormalDist

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PATH = ROOT / "lazy_torchrl" / "traces" / "wifi_latency_ms.txt"

#: Sui et al. (MobiSys 2016), abstract: the 90th and 99th percentiles of WiFi latency, in ms
PERCENTILES_MS = {0.90: 20.0, 0.99: 250.0}
SEED = 0
N = 1000


def lognormal_parameters() -> tuple[float, float]:
    """``(mu, sigma)`` of the log-normal (in ms) through the two published percentiles."""
    (p1, x1), (p2, x2) = sorted(PERCENTILES_MS.items())
    z1, z2 = NormalDist().inv_cdf(p1), NormalDist().inv_cdf(p2)
    sigma = (math.log(x2) - math.log(x1)) / (z2 - z1)
    return math.log(x1) - z1 * sigma, sigma


def trace_text() -> str:
    mu, sigma = lognormal_parameters()
    x = np.random.RandomState(SEED).lognormal(mu, sigma, N)
    return "".join(f"{v:.6g}\n" for v in x)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--check", action="store_true", help="compare with the shipped file instead of writing it")
    args = p.parse_args(argv)
    text = trace_text()
    if args.check:
        same = PATH.read_text() == text
        print(f"{PATH.relative_to(ROOT)}: {'identical' if same else 'DIFFERS'}")
        return 0 if same else 1
    PATH.write_text(text)
    mu, sigma = lognormal_parameters()
    print(f"wrote {N} latencies (mu={mu:.4f}, sigma={sigma:.4f}, seed {SEED}) to {PATH.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
