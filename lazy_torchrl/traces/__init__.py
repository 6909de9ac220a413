"""Latency traces shipped with the package, for :meth:`~lazy_torchrl.TraceDelay.from_latencies`.

* :func:`wifi_latencies` -- 1000 Wi-Fi round-trip latencies (seconds) drawn from a log-normal
  through the 90th and 99th percentiles (20 ms and 250 ms) reported by Sui et al., "Characterizing
  and Improving WiFi Latency in Large-Scale Operational Networks", MobiSys 2016
  (doi:10.1145/2906388.2906393). The log-normal form is our choice; ``benchmarks/latency_trace.py``
  regenerates the file (seed 0) and ``docs/latency_traces.md`` gives the provenance in full.
"""

from __future__ import annotations

from pathlib import Path

import torch

__all__ = ["WIFI_PERCENTILES_MS", "wifi_latencies"]

#: the published percentiles the Wi-Fi trace is drawn through (Sui et al. 2016, abstract), in ms
WIFI_PERCENTILES_MS = {0.90: 20.0, 0.99: 250.0}


def wifi_latencies() -> torch.Tensor:
    """The shipped Wi-Fi latency trace: ``[1000]`` float64 latencies in seconds.

    Examples:
        >>> from lazy_torchrl import TraceDelay
        >>> from lazy_torchrl.traces import wifi_latencies
        >>> lat = wifi_latencies()
        >>> lat.shape, round(float(lat.quantile(0.9)), 3)   # about the published 20 ms
        (torch.Size([1000]), 0.018)
        >>> d = TraceDelay.from_latencies(lat, dt=0.04)   # InvertedPendulum-v5's control period
        >>> d.o_max, round(float(d.pmf()[1]), 3)           # 94.5% of the states one step late
        (18, 0.945)
    """
    text = (Path(__file__).with_name("wifi_latency_ms.txt")).read_text()
    return torch.tensor([float(v) for v in text.split()], dtype=torch.float64) / 1000.0
