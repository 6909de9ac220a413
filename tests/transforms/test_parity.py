"""Parity: every delay transform reproduces its recorded outputs bit for bit.

The scenarios (``tests/transforms/parity/scenarios.py``) run every transform -- ``RandomDelay``
with one key and several, ``inbox=True`` and ``False``; each re-timer with and without
``with_reward``; ``LazyRetiming``'s bound above and below the delay's, ``o_max="auto"``,
``on_missing`` ``"error"`` / ``"hold"`` / ``"predict"``; ``RandomActionDelay`` and
``LazyActuation``; each delay model -- on four step counters through all-row, partial and full
resets. Their references (``parity/references/``, written by ``python -m
tests.transforms.parity.record``) hold every output key of every frame. Each test replays a
scenario and asserts, for every key: the same set of keys, the same dtype and shape,
``torch.equal`` at every step, and the output on the env's device; and the same error (frame,
phase, type, message) where a lost packet stops the rollout, the same estimated bound, the same
next global draws.

The scenarios replay on ``StepCountingEnv`` (what was recorded), on ``BatchedCountingEnv`` on the
CPU (a few scenarios covering every transform: the twin env gives the same data) and on
``BatchedCountingEnv`` on CUDA (where a GPU is present: all of them but the two whose delays come
from a generator of the env's device, torch's default one or ``"fork"``'s private one, which on
CUDA is CUDA's generator, not the CPU one the references were recorded with).
"""

from __future__ import annotations

import pytest
import torch

from tests.transforms.parity.record import REFERENCES, load, path_of
from tests.transforms.parity.scenarios import RESETS, ROWS, SCENARIOS, STEPS, run

#: the scenarios replayed on BatchedCountingEnv on the CPU: between them every transform and packet layout
ON_BATCHED_CPU = (
    "delay_several_keys_inbox",
    "delay_one_key_no_inbox",
    "retimer_unordered_arrival_reward",
    "lazy_auto",
    "lazy_lossy_predict",
    "lazy_lossy_error",
    "action_lazy",
    "model_markov",
)


#: the scenarios whose delays come from a generator of the env's device (on CUDA: CUDA's, other draws)
DEVICE_DRAWN = ("model_uniform_global", "model_uniform_fork")


def _same(a, b) -> bool:
    if torch.is_tensor(a) or torch.is_tensor(b):
        return torch.is_tensor(a) and torch.is_tensor(b) and a.dtype == b.dtype and torch.equal(a, b)
    return a == b


def assert_parity(out: dict, ref: dict, device: torch.device) -> None:
    """``out`` (a replay) equals ``ref`` (a recorded reference): meta (the error first), keys, dtypes, shapes,
    values, devices."""
    name = ref["scenario"]
    assert set(out["meta"]) == set(ref["meta"]), f"{name}: meta {sorted(out['meta'])} != {sorted(ref['meta'])}"
    for key, r in ref["meta"].items():
        assert _same(out["meta"][key], r), f"{name} meta {key}: replay {out['meta'][key]!r}, recorded {r!r}"
    got, want = out["keys"], ref["keys"]
    missing, extra = sorted(set(want) - set(got)), sorted(set(got) - set(want))
    assert not missing and not extra, f"{name}: keys missing {missing}, unexpected {extra}"
    for key, r in want.items():
        a = got[key]
        assert a.device == device, f"{name} {key}: on {a.device}, the env is on {device}"
        assert a.dtype == r.dtype, f"{name} {key}: dtype {a.dtype}, recorded {r.dtype}"
        assert a.shape == r.shape, f"{name} {key}: shape {tuple(a.shape)}, recorded {tuple(r.shape)}"
        a = a.cpu()
        if not torch.equal(a, r):
            bad = (a != r).reshape(a.shape[0], a.shape[1], -1).any(-1).nonzero().tolist()
            frame, row = bad[0]
            raise AssertionError(
                f"{name} {key}: differs at {len(bad)} (frame, row) entries, first at frame {frame} row {row}:\n"
                f" replay   {a[frame, row].tolist()}\n recorded {r[frame, row].tolist()}"
            )


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_parity(name):
    assert_parity(run(SCENARIOS[name]), load(name), torch.device("cpu"))


@pytest.mark.parametrize("name", ON_BATCHED_CPU)
def test_parity_on_batched_env(name):
    assert_parity(run(SCENARIOS[name], "batched"), load(name), torch.device("cpu"))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("name", [n for n in SCENARIOS if n not in DEVICE_DRAWN])
def test_parity_on_cuda(name):
    device = torch.device("cuda", torch.cuda.current_device())
    assert_parity(run(SCENARIOS[name], "batched", device), load(name), device)


# -- the references themselves ------------------------------------------------------------------
def test_every_scenario_has_one_reference():
    files = {p.name.removesuffix(".pt.gz") for p in REFERENCES.glob("*.pt.gz")}
    assert files == set(SCENARIOS), (
        f"references without a scenario {files - set(SCENARIOS)}, missing {set(SCENARIOS) - files}"
    )
    assert set(ON_BATCHED_CPU) <= set(SCENARIOS) and set(DEVICE_DRAWN) <= set(SCENARIOS)
    total = sum(path_of(n).stat().st_size for n in SCENARIOS)
    assert total < 1_000_000, f"the references take {total} bytes"


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_reference_is_not_vacuous(name):
    """Each reference crosses the resets it should and records outputs of its transforms."""
    ref = load(name)
    keys, error = ref["keys"], ref["meta"]["error"]
    assert ref["scenario"] == name
    frames = STEPS if error is None else error["frame"]
    assert all(v.shape[:2] == (frames, ROWS) for v in keys.values()), name
    if name.startswith("action_"):  # the actuator's effect: the applied action is not the one sent
        assert not torch.equal(keys["next/last_action"], keys["action"]), f"{name}: no action delayed"
    else:
        assert any("/" in k and not k.startswith("next/") for k in keys), f"{name}: no transform output"
    if error is not None:
        assert error["phase"] == "step" and "lost packet" in error["message"], error
        assert frames > 7, "the error should come after the first all-row reset"
        return
    obs = keys["observation"][..., 0]
    # the reset schedule happened: rows at different step indices, every row restarted at 21 (full reset)
    assert (obs != obs[:, :1]).any(), f"{name}: the rows never diverged"
    assert obs[21].eq(0).all() and obs[8].eq(0).all(), f"{name}: the full resets are missing"
    for t, mask in RESETS.items():
        if mask is not None:
            assert obs[t + 1][torch.tensor(mask)].eq(0).all(), f"{name}: the partial reset after frame {t}"
    for prefix in ("lazy", "ordered", "unordered", "newest", "total"):
        if f"{prefix}/valid" in keys:
            assert keys[f"{prefix}/valid"].any(), f"{name}: {prefix} never valid"


def test_lazy_reference_is_the_constant_delay():
    """An independent check of one reference: the lazy agent uses ``s_{t-3}`` from ``t = 3`` on, per row."""
    keys = load("retimer_lazy")["keys"]
    t = keys["observation"]  # the true step index of each row
    valid = t[..., :1] >= 3
    assert torch.equal(keys["lazy/valid"], valid)
    assert torch.equal(keys["lazy/observation"], torch.where(valid, t - 3, 0.0))
