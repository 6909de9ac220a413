"""The README and the guides stay true: their examples run and show what their comments say, and the
README's Appendix E timeline is what ``python -m lazy_torchrl`` prints.

Each example is the first fenced block after its ``## `` heading in the file that holds it."""

from __future__ import annotations

import re
from pathlib import Path

import torch

from lazy_torchrl.__main__ import main, timeline

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"


def _block(path: Path, heading: str, lang: str) -> str:
    """The first ```lang block after the line that starts with ``heading`` in ``path``."""
    text = path.read_text()
    start = re.compile(rf"^{re.escape(heading)}", re.M).search(text)
    assert start, f"{path.name} has no heading {heading!r}"
    match = re.compile(rf"```{lang}\n(.*?)```", re.S).search(text, start.end())
    return match.group(1)


def test_composition_example_runs_and_shows_a_constant_delay():
    code = _block(README, "## Composition", "python")
    lines = code.strip().splitlines()
    namespace: dict = {}
    exec("\n".join(lines[:-3]), namespace)  # everything up to the three inspected expressions
    td = namespace["td"]
    assert tuple(td["lazy", "augmented"].shape) == (1000, 47)
    assert td["lazy", "valid"][:6].squeeze(-1).tolist() == [False] * 5 + [True]
    assert eval(lines[-1].split("#")[0], namespace) is True


def test_readme_timeline_is_the_printed_one(capsys):
    printed = _block(README, "## Timeline", "")
    assert [line.rstrip() for line in printed.strip().splitlines()] == [
        line.rstrip() for line in timeline().splitlines()
    ]
    main()
    out = capsys.readouterr().out
    assert "for every t: True" in out


def test_unknown_bound_example_estimates_and_holds():
    code = _block(DOCS / "unknown_bound.md", "## Example: an estimated bound, held states", "python")
    lines = code.strip().splitlines()
    namespace: dict = {}
    exec("\n".join(lines[:-2]), namespace)
    assert 9 <= eval(lines[-2].split("#")[0], namespace) <= 13  # the 0.99-quantile (10) plus 1, give or take sampling
    assert 0.005 < float(eval(lines[-1].split("#")[0], namespace)) < 0.04
    assert namespace["lazy"].bounds.tolist() == namespace["lazy"].estimate


def test_measured_latencies_example_fits_a_sticky_model():
    namespace: dict = {}
    exec(_block(DOCS / "latency_traces.md", "## Example: a Wi-Fi trace and a fitted bursty model", "python"), namespace)
    assert namespace["trace"].o_max == 18
    assert (namespace["model"].transition.diagonal() > 0.8).all()


def test_action_delay_example_runs_and_the_agent_state_covers_the_total_delay():
    code = _block(DOCS / "action_delays.md", "## Example: delayed observations and actions", "python")
    namespace: dict = {}
    exec(code, namespace)
    td = namespace["td"]
    assert tuple(td["lazy", "augmented"].shape) == (50, 4 + 5 + 3) == tuple(td["total", "augmented"].shape)
    done = td["next", "done"].squeeze(-1)
    same = [k for k in range(47) if td["lazy", "valid"][k] and not done[k : k + 3].any()]  # k + 3 in k's episode
    assert same and all(torch.equal(td["lazy", "augmented"][k], td["total", "augmented"][k + 3]) for k in same)
