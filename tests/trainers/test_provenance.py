"""``lazy_torchrl.trainers.provenance``: what a run records of its machine and software, and how two records differ."""

from __future__ import annotations

import importlib.metadata
import platform

import torch

from lazy_torchrl.trainers.provenance import PACKAGES, provenance, provenance_changes, provenance_text


def test_the_record_is_python_the_cpu_and_the_installed_distributions():
    record = provenance()
    assert record["python"] == platform.python_version()
    assert record["cpu"].endswith(f" ({torch.backends.cpu.get_cpu_capability()})") and len(record["cpu"]) > 8
    for name in ("torch", "torchrl", "tensordict", "gymnasium", "mujoco", "numpy", "lazy_torchrl"):
        assert name in PACKAGES and record[name] == importlib.metadata.version(name)
    assert list(record) == ["python", "cpu", *PACKAGES]  # a fixed order: records compare and print alike


def test_a_package_not_installed_is_left_out():
    record = provenance(packages=["torch", "no-such-distribution"])
    assert list(record) == ["python", "cpu", "torch"] and record["torch"] == importlib.metadata.version("torch")


def test_a_cpu_run_records_no_accelerator():
    assert "cuda" not in provenance("cpu") and "cuda" not in provenance(torch.device("cpu"))


def test_changes_name_each_entry_that_differs_appears_or_disappears():
    saved = {
        "from_frames": 50_000,
        "python": "3.11.7",
        "cpu": "A (AVX2)",
        "mujoco": "4.0.1",
        "torch": "2.13.0",
        "numpy": "2.4.6",
    }
    here = {"python": "3.11.7", "cpu": "B (AVX512)", "mujoco": "4.2.0", "torch": "2.13.0", "tensordict": "0.14.3"}
    assert provenance_changes(saved, here) == [
        "cpu A (AVX2) there, B (AVX512) here",
        "mujoco 4.0.1 there, 4.2.0 here",
        "numpy 2.4.6 there, None here",
        "tensordict None there, 0.14.3 here",
    ]
    assert provenance_changes(saved, {k: v for k, v in saved.items() if k != "from_frames"}) == []


def test_the_text_lists_the_entries_in_order_without_the_segment_start():
    assert provenance_text({"from_frames": 10, "python": "3.11.7", "torch": "2.13.0"}) == "python 3.11.7, torch 2.13.0"
