"""Packaging: one version source, the MIT LICENSE, ``py.typed`` shipped, the optional extras."""

from __future__ import annotations

import importlib.metadata
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import tomllib

import lazy_torchrl

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_version_is_the_installed_metadata_version():
    assert lazy_torchrl.__version__ == importlib.metadata.version("lazy_torchrl")


def test_pyproject_reads_the_version_from_the_package():
    project = PYPROJECT["project"]
    assert "version" not in project and "version" in project["dynamic"]
    assert PYPROJECT["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "lazy_torchrl.__version__"}


def test_license_is_mit_as_pyproject_says():
    assert PYPROJECT["project"]["license"] == {"text": "MIT"}
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License\n")
    assert "Copyright (c) 2026 lazy_torchrl developers" in text
    assert 'THE SOFTWARE IS PROVIDED "AS IS", WITHOUT WARRANTY OF ANY KIND' in text


def test_package_is_marked_typed():
    assert (Path(lazy_torchrl.__file__).parent / "py.typed").is_file()
    assert "py.typed" in PYPROJECT["tool"]["setuptools"]["package-data"]["lazy_torchrl"]


def test_slow_marker_is_registered():
    markers = PYPROJECT["tool"]["pytest"]["ini_options"]["markers"]
    assert any(m.startswith("slow:") for m in markers)


@pytest.mark.slow
def test_wheel_ships_py_typed_license_version_and_extras(tmp_path):
    """Build a wheel from a copy of the sources (no network: the installed setuptools)."""
    src = tmp_path / "src"
    for package in ("lazy_torchrl", "hydra_plugins"):
        shutil.copytree(ROOT / package, src / package, ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, src / name)
    dist = tmp_path / "dist"
    code = f"import setuptools.build_meta as b; print(b.build_wheel({str(dist)!r}))"
    out = subprocess.run([sys.executable, "-c", code], cwd=src, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    (wheel,) = dist.glob("*.whl")
    with zipfile.ZipFile(wheel) as zf:
        names = zf.namelist()
        (metadata,) = [n for n in names if n.endswith(".dist-info/METADATA")]
        meta = zf.read(metadata).decode()
    assert "lazy_torchrl/py.typed" in names
    assert "lazy_torchrl/traces/wifi_latency_ms.txt" in names  # package data of lazy_torchrl.traces
    assert "hydra_plugins/lazy_torchrl_ray_launcher/ray_launcher.py" in names  # the ray_tasks launcher
    assert "hydra_plugins/__init__.py" not in names  # a namespace shared with Hydra's other plugins
    assert any(n.endswith(".dist-info/licenses/LICENSE") or n.endswith(".dist-info/LICENSE") for n in names), names
    assert f"\nVersion: {lazy_torchrl.__version__}\n" in meta
    for extra in ("tensorboard", "wandb", "mlflow", "recipes", "sweep", "ray", "slurm", "report", "test"):
        assert f"\nProvides-Extra: {extra}\n" in meta, extra


def test_the_test_extra_installs_what_the_sweep_and_report_tests_import():
    """CI installs ``.[test]`` only: the Ray launcher's test needs ray, the joblib launcher's the
    Hydra plugin, the report's rliable; each launcher also has an extra of its own."""
    extras = PYPROJECT["project"]["optional-dependencies"]
    names = {req.split(">")[0].split("[")[0] for req in extras["test"]}
    assert {"ray", "rliable", "hydra-joblib-launcher", "hydra-core"} <= names
    assert [r for r in extras["sweep"] if "joblib" in r] and [r for r in extras["ray"] if r.startswith("ray")]
    assert [r for r in extras["slurm"] if "submitit" in r] and [r for r in extras["report"] if "rliable" in r]


def test_the_results_constraints_pin_versions_the_requirements_allow():
    """``benchmarks/constraints.txt`` (the committed results' software) installs with ``-c``: every pin
    is exact and inside the range ``pyproject.toml`` asks for, and torch is the CPU build's version."""
    from packaging.requirements import Requirement

    lines = (ROOT / "benchmarks" / "constraints.txt").read_text().splitlines()
    pins = {r.name: r for r in (Requirement(line) for line in lines if line and not line.startswith("#"))}
    assert set(pins) == {"torch", "torchrl", "tensordict", "gymnasium", "mujoco"}
    wanted = {r.name: r for r in map(Requirement, PYPROJECT["project"]["dependencies"])}
    for name, pin in pins.items():
        (spec,) = pin.specifier
        assert spec.operator == "==", pin
        assert wanted[name].specifier.contains(spec.version), (pin, wanted[name])
    assert str(pins["torch"].specifier) == "==2.13.0"  # the CPU build on this machine's disk (.ci/run)


def test_ci_runs_exactly_the_readme_test_command():
    readme = (ROOT / "README.md").read_text().splitlines()
    ci = (ROOT / ".ci" / "run").read_text().strip().splitlines()
    quick = [line for line in readme if line.startswith("pip install torch==2.13.0") and "pytest" in line]
    assert len(quick) == 1, quick
    install, _, tests = quick[0].partition(" && python -m pytest")
    assert ci[-1] == "python -m pytest" + tests  # the same pytest invocations, in the same order
    extras = install.split('pip install -e ".[')[1].split("]")[0]
    assert f'pip install -q -e ".[{extras}]"' in "\n".join(ci)  # CI installs what the README installs
