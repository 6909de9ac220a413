"""``lazy_torchrl.traces``: the shipped Wi-Fi trace is the one ``benchmarks/latency_trace.py``
generates (seed 0), it is shipped as package data, and its percentiles are near the published ones."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import tomllib
import torch

from lazy_torchrl.traces import WIFI_PERCENTILES_MS, wifi_latencies

ROOT = Path(__file__).resolve().parents[1]


def _generator():
    spec = importlib.util.spec_from_file_location("latency_trace", ROOT / "benchmarks" / "latency_trace.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_shipped_file_is_the_generated_one():
    gen = _generator()
    assert gen.PATH.read_text() == gen.trace_text()
    assert gen.main(["--check"]) == 0
    assert gen.PERCENTILES_MS == WIFI_PERCENTILES_MS
    assert gen.PATH.stat().st_size < 10_000  # a few kB


def test_latencies_in_seconds_near_the_published_percentiles():
    lat = wifi_latencies()
    assert lat.shape == (1000,) and lat.dtype == torch.float64 and (lat > 0).all()
    # 1000 draws: the empirical 90th / 99th percentiles are within about 15% / 40% of the model's
    p90, p99 = (float(lat.quantile(q)) * 1000 for q in (0.90, 0.99))
    assert abs(p90 / WIFI_PERCENTILES_MS[0.90] - 1) < 0.15, p90
    assert abs(p99 / WIFI_PERCENTILES_MS[0.99] - 1) < 0.40, p99


def test_the_trace_is_package_data():
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["lazy_torchrl"]
    assert "traces/*.txt" in data
