"""``benchmarks/stream_ages.py`` measures what each stream's age does (a short rollout)."""

from __future__ import annotations

import csv
import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("stream_ages", ROOT / "benchmarks" / "stream_ages.py")
stream_ages = importlib.util.module_from_spec(spec)
spec.loader.exec_module(stream_ages)


def test_stream_ages_bounds_and_order(capsys):
    stats = stream_ages.main(["--env", "HalfCheetah-v5", "--o-max", "4", "--steps", "400"])
    assert "| ordered |" in capsys.readouterr().out
    o = 4
    assert stats["ordered"]["max"] <= o and not stats["ordered"]["decreases"]  # eq. 5: never younger
    assert stats["newest"]["max"] <= o and stats["newest"]["decreases"]  # it skips ahead
    assert o < stats["unordered"]["max"] <= 2 * o - 1 and stats["unordered"]["decreases"]
    assert stats["unordered (latest)"]["max"] <= 2 * o - 1
    assert stats["newest"]["mean"] < stats["unordered"]["mean"] < stats["ordered"]["mean"]
    # the arrival-order agent takes a new state nearly every step; newest and latest skip states
    assert stats["unordered"]["fresh"] > 0.9 > stats["unordered (latest)"]["fresh"] > stats["newest"]["fresh"]
    # the uninformed agent uses the same states and believes an age of at most o_max; scrambled arrivals make it wrong
    u = stats["unordered (uninformed)"]
    assert u["fresh"] == stats["unordered"]["fresh"] and u["max"] <= o
    assert 0 < u["wrong"] < 1 and u["error"] > 0


def test_stream_ages_csv(tmp_path):
    out = tmp_path / "ages.csv"
    for _ in range(2):
        stream_ages.main(["--env", "HalfCheetah-v5", "--o-max", "3", "--steps", "100", "--csv", str(out)])
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 2 * 5 and rows[0]["env"] == "HalfCheetah-v5" and rows[0]["o_max"] == "3"
    uninformed = [r for r in rows if r["stream"] == "unordered (uninformed)"]
    assert float(uninformed[0]["wrong"]) > 0 and rows[0]["wrong"] == ""  # the others have no belief to be wrong
