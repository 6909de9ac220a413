"""``benchmarks/replay_memory.py`` runs with tiny sizes and reports identical samples, fewer bytes."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("replay_memory", ROOT / "benchmarks" / "replay_memory.py")
replay_memory = importlib.util.module_from_spec(spec)
spec.loader.exec_module(replay_memory)


def test_replay_memory_tiny(capsys, one_thread):
    results = replay_memory.main(
        [
            "--configs",
            "InvertedPendulum-v5:3",
            "--frames",
            "300",
            "--reps",
            "3",
            "--batch-size",
            "16",
            "--rounds",
            "2",
            "--updates",
            "2",
        ]
    )
    out = capsys.readouterr().out
    assert "load average before" in out and "| InvertedPendulum-v5 | 3 |" in out
    (r,) = results
    assert r["same_sample"] and r["stored"] > 0
    assert r["history_bytes_per_frame"] < r["plain_bytes_per_frame"]
    assert r["plain_sample_ms"] > 0 and r["history_sample_ms"] > 0
    assert r["plain_updates_per_s"] > 0 and r["history_updates_per_s"] > 0 and r["update_speed_ratio"] > 0
    assert "history / plain" in out
