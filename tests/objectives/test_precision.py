"""The learner's precision: ``choose_precision`` decides ``auto`` from timed probes (mocked here: fp32
when the bf16 matmul is slow, bf16 when it is at least ``MIN_BF16_SPEEDUP`` faster and, given the
run's updater, a whole bf16 update at least ``MIN_BF16_UPDATE_SPEEDUP`` faster than an fp32 one;
never probing for an explicit choice); the update probe leaves the run's updater and RNG untouched;
and a bf16 update runs under autocast through autograd while the parameters, gradients, optimizer
state, targets and losses stay fp32."""

from __future__ import annotations

import warnings

import pytest
import torch

from lazy_torchrl.modules import make_bpql_modules
from lazy_torchrl.objectives import BPQLLoss, BPQLUpdater, bf16_probe, bf16_update_probe, choose_precision
from lazy_torchrl.objectives.precision import MIN_BF16_SPEEDUP, MIN_BF16_UPDATE_SPEEDUP
from lazy_torchrl.trainers.provenance import provenance_changes
from tests.objectives import test_bpql as bpql


def _probe(speedup):
    calls = []

    def probe(device):
        calls.append(device)
        return {"fp32_s": 1e-4, "bf16_s": 1e-4 / speedup, "speedup": speedup, "rows": 256, "size": 256}

    return probe, calls


@pytest.mark.parametrize(
    "speedup, chosen",
    [(0.2, "fp32"), (1.0, "fp32"), (MIN_BF16_SPEEDUP - 0.01, "fp32"), (MIN_BF16_SPEEDUP, "bf16"), (4.0, "bf16")],
)
def test_auto_picks_bf16_only_when_the_probe_finds_it_fast_enough(speedup, chosen):
    probe, calls = _probe(speedup)
    choice = choose_precision("auto", "cpu", probe=probe)
    assert choice.precision == chosen and len(calls) == 1 and choice.probe["speedup"] == speedup
    assert f"{speedup:.2f}x the fp32 speed" in choice.reason
    assert ("not native here" in choice.reason) is (chosen == "fp32")


def test_an_explicit_precision_is_never_probed_and_a_bad_one_is_an_error(monkeypatch):
    probe, calls = _probe(4.0)
    assert choose_precision("fp32", probe=probe).precision == "fp32"
    assert choose_precision("bf16", probe=probe).precision == "bf16"
    assert calls == []
    with pytest.raises(ValueError, match=r"precision must be one of .*got precision='fp16'"):
        choose_precision("fp16")
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: False)
    choice = choose_precision("auto", "cuda", probe=probe)  # a GPU without bf16: fp32, unprobed
    assert choice.precision == "fp32" and "does not support bf16" in choice.reason and calls == []
    with pytest.raises(ValueError, match="does not support bf16"):
        choose_precision("bf16", "cuda")


def test_the_probe_times_both_matmuls_and_leaves_the_rng_alone():
    state = torch.get_rng_state()
    probe = bf16_probe(calls=3, reps=2)
    assert probe["fp32_s"] > 0 and probe["bf16_s"] > 0 and probe["rows"] == probe["size"] == 256
    assert probe["speedup"] == pytest.approx(probe["fp32_s"] / probe["bf16_s"])
    assert torch.equal(state, torch.get_rng_state())


def _update_probe(speedup):
    calls = []

    def probe(updater):
        calls.append(updater)
        return {"fp32_s": 0.014, "bf16_s": 0.014 / speedup, "speedup": speedup, "rows": 256, "reps": 5}

    return probe, calls


@pytest.mark.parametrize(
    "update_speedup, chosen",
    [
        (0.7, "fp32"),
        (1.0, "fp32"),
        (MIN_BF16_UPDATE_SPEEDUP - 0.01, "fp32"),
        (MIN_BF16_UPDATE_SPEEDUP, "bf16"),
        (1.5, "bf16"),
    ],
)
def test_auto_with_native_bf16_picks_it_only_when_the_whole_update_is_faster(update_speedup, chosen):
    probe, calls = _probe(4.0)
    update_probe, update_calls = _update_probe(update_speedup)
    updater = object()
    choice = choose_precision("auto", "cpu", probe=probe, updater=updater, update_probe=update_probe)
    assert choice.precision == chosen and len(calls) == 1 and update_calls == [updater]
    assert choice.probe["speedup"] == 4.0 and choice.probe["update"]["speedup"] == update_speedup
    # the reason gives both timings: the matmul's (native) and the update's, and which way it went
    assert "4.00x the fp32 speed" in choice.reason and "bf16 is native" in choice.reason
    assert f"a bf16 update takes {update_speedup:.2f}x the fp32 update's speed" in choice.reason
    assert f"{0.014 / update_speedup:.2g} s vs 0.014 s" in choice.reason and "not native" not in choice.reason
    assert choice.reason.endswith(f"{MIN_BF16_UPDATE_SPEEDUP}x: {chosen}")
    assert ("below" in choice.reason) is (chosen == "fp32")


def test_auto_does_not_time_the_update_where_bf16_is_not_native_nor_for_an_explicit_precision():
    probe, _ = _probe(0.25)
    update_probe, update_calls = _update_probe(4.0)
    choice = choose_precision("auto", "cpu", probe=probe, updater=object(), update_probe=update_probe)
    assert choice.precision == "fp32" and "not native here" in choice.reason and "update" not in choice.probe
    for precision in ("fp32", "bf16"):
        assert choose_precision(precision, updater=object(), update_probe=update_probe).precision == precision
    assert update_calls == []


def _snapshot(updater):
    loss = updater.loss_module
    state = {k: v.clone() for k, v in loss.state_dict().items()}
    optim = {
        (i, k): v.clone() if isinstance(v, torch.Tensor) else v
        for i, s in enumerate(updater.optimizer.state.values())
        for k, v in s.items()
    }
    grads = [None if p.grad is None else p.grad.clone() for g in updater.optimizer.param_groups for p in g["params"]]
    return state, optim, grads, updater.updates, updater.precision, updater.uses_fused


def _same(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and torch.equal(a, b)
    return a == b


def test_the_update_probe_times_both_updates_and_leaves_the_run_alone():
    torch.manual_seed(0)
    loss = BPQLLoss(*make_bpql_modules(bpql.S, bpql.AUG, bpql.A, hidden=(8,)), fixed_alpha=False)
    loss.make_value_estimator(gamma=bpql.GAMMA)
    updater = BPQLUpdater(loss)
    updater.step(bpql.make_batch(seed=0))  # optimizer state and gradients exist
    before, rng = _snapshot(updater), torch.get_rng_state()
    probe = bf16_update_probe(updater, rows=8, warmup=1, reps=2)
    assert probe["fp32_s"] > 0 and probe["bf16_s"] > 0 and probe["rows"] == 8 and probe["reps"] == 2
    assert probe["speedup"] == pytest.approx(probe["fp32_s"] / probe["bf16_s"])
    assert _same(before, _snapshot(updater)) and torch.equal(rng, torch.get_rng_state())
    # and the run goes on as an unprobed one does: the same next update
    torch.manual_seed(5)
    probed = updater.step(bpql.make_batch(seed=1))
    torch.manual_seed(0)
    twin = BPQLUpdater(BPQLLoss(*make_bpql_modules(bpql.S, bpql.AUG, bpql.A, hidden=(8,)), fixed_alpha=False))
    twin.loss_module.make_value_estimator(gamma=bpql.GAMMA)
    twin.step(bpql.make_batch(seed=0))
    torch.manual_seed(5)
    unprobed = twin.step(bpql.make_batch(seed=1))
    assert all(torch.equal(probed[k], unprobed[k]) for k in ("loss_actor", "loss_qvalue", "loss_alpha"))
    with pytest.raises(TypeError, match="updater must be a BPQLUpdater"):
        bf16_update_probe(object())
    with pytest.raises(ValueError, match="reps must be a positive int, got reps=0"):
        bf16_update_probe(updater, reps=0)


def _updater(precision, **kwargs):
    torch.manual_seed(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return BPQLUpdater(bpql.make_loss(fixed_alpha=False), precision=precision, **kwargs)


def test_a_bf16_update_runs_with_fp32_master_weights_optimizer_state_targets_and_losses():
    fp32, bf16 = _updater("fp32"), _updater("bf16")
    assert fp32.uses_fused and not bf16.uses_fused and "fp32 only" in bf16.fused_reason
    outs = {}
    for name, updater in (("fp32", fp32), ("bf16", bf16)):
        torch.manual_seed(1)
        for s in range(3):
            outs[name] = updater.step(bpql.make_batch(seed=s))
    loss = bf16.loss_module
    for tensor in (*loss.parameters(), *loss.buffers()):
        assert tensor.dtype in (torch.float32, torch.bool, torch.int64), tensor.dtype
    assert all(p.dtype == torch.float32 for p in loss.target_qvalue_network_params.values(True, True))
    for group in bf16.optimizer.param_groups:
        for p in group["params"]:
            assert p.grad is not None and p.grad.dtype == torch.float32
            assert all(v.dtype == torch.float32 for k, v in bf16.optimizer.state[p].items() if k != "step")
    for key in ("loss_actor", "loss_qvalue", "loss_alpha"):
        assert outs["bf16"][key].dtype == torch.float32 and torch.isfinite(outs["bf16"][key])
        # the same updates in bf16: close to fp32's, not equal (the products did run in bf16)
        assert outs["bf16"][key] == pytest.approx(float(outs["fp32"][key]), rel=0.1, abs=0.05), key
    actor_fp32 = torch.cat([p.reshape(-1) for p in fp32.loss_module.actor_network_params.values(True, True)])
    actor_bf16 = torch.cat([p.reshape(-1) for p in loss.actor_network_params.values(True, True)])
    assert not torch.equal(actor_fp32, actor_bf16) and torch.allclose(actor_fp32, actor_bf16, atol=1e-2)


def test_set_precision_switches_paths_and_fused_true_refuses_bf16():
    updater = _updater("fp32")
    updater.set_precision("bf16")
    assert updater.precision == "bf16" and not updater.uses_fused
    updater.step(bpql.make_batch(seed=0))
    updater.set_precision("fp32")
    assert updater.uses_fused
    updater.step(bpql.make_batch(seed=1))
    with pytest.raises(ValueError, match="fused=True but precision='bf16'"):
        _updater("bf16", fused=True)
    with pytest.raises(ValueError, match="precision must be 'fp32' or 'bf16'"):
        updater.set_precision("auto")


def test_a_record_without_precision_is_fp32():
    assert provenance_changes({"from_frames": 0, "torch": "2"}, {"torch": "2"}) == []
    assert provenance_changes({"torch": "2"}, {"torch": "2", "precision": "bf16"}) == [
        "precision fp32 there, bf16 here"
    ]


@pytest.mark.slow
def test_a_compiled_bf16_update_runs(monkeypatch):
    # the smallest networks and batch, and torch.compile's "aot_eager" backend: Dynamo captures the
    # loss's autocast forward into one graph and AOTAutograd traces its backward, what compile=True
    # adds to the bf16 path; inductor's C++ code generation (a minute of kernel compiles) is left out
    compiled = []
    compile_ = torch.compile

    def compile_aot_eager(model, **kwargs):
        compiled.append(model)
        return compile_(model, backend="aot_eager", **kwargs)

    monkeypatch.setattr(torch, "compile", compile_aot_eager)
    torch.manual_seed(0)
    loss = BPQLLoss(*make_bpql_modules(bpql.S, bpql.AUG, bpql.A, hidden=(4,)), fixed_alpha=False)
    loss.make_value_estimator(gamma=bpql.GAMMA)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        updater = BPQLUpdater(loss, precision="bf16", compile=True)
    out = updater.step(bpql.make_batch(seed=0, batch=(4,)))
    assert torch.isfinite(out["loss_qvalue"]) and updater._compiled_loss is not None
    assert compiled == [loss] and updater.updates == 1


def _update_speed():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "update_speed.py"
    spec = importlib.util.spec_from_file_location("update_speed_bf16", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("native", [False, True])
def test_the_benchmark_times_the_bf16_variants_where_native_and_says_why_not_elsewhere(monkeypatch, native):
    import lazy_torchrl.objectives as objectives

    probe, _ = _probe(4.0 if native else 0.25)
    monkeypatch.setattr(objectives, "choose_precision", lambda p, d: choose_precision(p, d, probe=probe))
    update_speed = _update_speed()
    if native:  # the compiled variant compiles for a while: time the eager one here
        monkeypatch.setattr(update_speed, "BF16_VARIANTS", ("bpql_bf16",))
    result = update_speed.run(reps=1, updates=1, batch=8, hidden=(8,), variants=("plain", "bpql"), bf16=True)
    entries = result["bf16"]["variants"]
    assert result["bf16"]["precision_auto"] == ("bf16" if native else "fp32")
    if native:
        assert entries["bpql_bf16"]["supported"] and entries["bpql_bf16"]["updates_per_s"] > 0
        assert "bpql_bf16" in result["updates_per_s"]
    else:
        assert set(entries) == {"bpql_bf16", "bpql_bf16_compiled"}
        assert all(not e["supported"] and "not native here" in e["why"] for e in entries.values())
        assert not set(entries) & set(result["updates_per_s"])
