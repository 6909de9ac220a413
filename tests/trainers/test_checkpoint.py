"""Checkpoints (``lazy_torchrl.trainers.checkpoint``) and the trainer's use of them: a manifest
written last and verified on loading, the newest complete checkpoint whichever folder holds it,
damaged checkpoints, full disks and bad resumes that fail loudly and change nothing, only the
stored replay rows written (and restored exactly), the final state and ``policy.pt``."""

from __future__ import annotations

import errno
import hashlib
import json
import re
import shutil
import warnings
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from lazy_torchrl.agents import make_sac_agent
from lazy_torchrl.data import WindowSampler
from lazy_torchrl.envs import make_env
from lazy_torchrl.trainers import checkpoint as ckpt
from lazy_torchrl.trainers import trainer as trainer_module
from lazy_torchrl.trainers.checkpoint import CheckpointError, find_checkpoint, save_checkpoint, verify_checkpoint
from lazy_torchrl.trainers.provenance import provenance
from tests._trainer import build_trainer

DELAY = {"kind": "uniform", "o_max": 2}
RUN_CONFIG = {"env": {"name": "InvertedPendulum-v5"}, "delay": DELAY, "network": {"hidden": [16]}, "seed": 0}


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def _snapshot(folder: Path) -> dict:
    """Every file below ``folder``: relative path -> bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _buffer(capacity=100_000, sampler=None, rows=300, start=0):
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(capacity), sampler=sampler, batch_size=24)
    if rows:
        _extend(rb, rows, start)
    return rb


def _extend(rb, rows, start=0):
    for first in range(start, start + rows, 10):  # in batches of 10 frames, as a collector would
        t = torch.arange(first, min(first + 10, start + rows))
        episode = t // 37  # episodes of 37 frames, for the window sampler
        obs = torch.sin(0.1 * t.unsqueeze(-1) + torch.arange(10.0))  # the same frames for the same t
        rb.extend(TensorDict({"obs": obs, ("collector", "episode"): episode, "t": t}, [len(t)]))


# -- the module, without a trainer ---------------------------------------------------------------
def test_manifest_records_every_file_size_and_hash_and_is_written_last(tmp_path, monkeypatch):
    order = []
    write = ckpt._write
    monkeypatch.setattr(ckpt, "_write", lambda obj, path: (order.append(path.name), write(obj, path))[1])
    replace = ckpt.os.replace
    monkeypatch.setattr(ckpt.os, "replace", lambda a, b: (order.append(Path(b).name), replace(a, b))[1])
    path = save_checkpoint(tmp_path, {"w": torch.ones(5)}, _buffer(), progress={"frames": 300, "updates": 7})
    assert order[:3] == ["state.pt", "buffer.pt", "manifest.json"]  # then the swap: checkpoint.tmp -> checkpoint
    manifest = json.loads((path / "manifest.json").read_text())
    assert manifest["progress"] == {"frames": 300, "updates": 7}
    assert set(manifest["files"]) == {"state.pt", "buffer.pt"}
    for name, record in manifest["files"].items():
        data = (path / name).read_bytes()
        assert record == {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint"]


def test_a_write_cut_short_has_no_manifest_and_the_previous_checkpoint_is_found(tmp_path, monkeypatch):
    save_checkpoint(tmp_path, {"w": torch.zeros(3)}, _buffer(), progress={"frames": 100})
    kept = _snapshot(tmp_path / "checkpoint")
    save = torch.save

    def killed(obj, f):  # a kill while the buffer is written: the process stops there
        if str(getattr(f, "name", "")).endswith("buffer.pt"):
            f.write(b"\0" * 1000)
            raise KeyboardInterrupt
        return save(obj, f)

    monkeypatch.setattr(torch, "save", killed)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(tmp_path, {"w": torch.ones(3)}, _buffer(), progress={"frames": 200})
    monkeypatch.setattr(torch, "save", save)
    assert (tmp_path / "checkpoint.tmp" / "state.pt").exists() and not (
        tmp_path / "checkpoint.tmp" / "manifest.json"
    ).exists()
    found = find_checkpoint(tmp_path)
    assert found.path.name == "checkpoint" and found.progress["frames"] == 100
    assert _snapshot(tmp_path / "checkpoint") == kept
    save_checkpoint(tmp_path, {"w": torch.ones(3)}, _buffer(), progress={"frames": 200})  # the next save cleans up
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint"]
    assert find_checkpoint(tmp_path).progress["frames"] == 200


def _layout(run: Path, folders: dict) -> None:
    """``folders``: name -> (frames, complete); each a real checkpoint moved into place."""
    scratch = run.parent / f"{run.name}-scratch"
    for name, (frames, complete) in folders.items():
        save_checkpoint(scratch, {"frames": frames}, progress={"frames": frames})
        (scratch / "checkpoint").rename(run / name)
        if not complete:
            (run / name / "manifest.json").unlink()


@pytest.mark.parametrize(
    "folders, newest",
    [
        ({"checkpoint.old": (100, True), "checkpoint.tmp": (200, True)}, "checkpoint.tmp"),  # a kill during the swap
        ({"checkpoint.tmp": (200, True)}, "checkpoint.tmp"),  # the first checkpoint, killed during the swap
        ({"checkpoint": (100, True), "checkpoint.tmp": (200, True)}, "checkpoint.tmp"),  # killed before the swap
        ({"checkpoint": (200, True), "checkpoint.tmp": (300, False)}, "checkpoint"),  # killed while writing
        ({"checkpoint": (200, True), "checkpoint.old": (100, True)}, "checkpoint"),  # killed before removing .old
        ({"checkpoint": (100, True), "checkpoint.old": (300, True)}, "checkpoint.old"),  # by progress, not by name
    ],
)
def test_the_newest_complete_checkpoint_is_found_whichever_folder_holds_it(tmp_path, folders, newest):
    run = tmp_path / "run"
    run.mkdir()
    _layout(run, folders)
    found = find_checkpoint(run)
    assert found.path.name == newest
    assert found.load() == {"frames": folders[newest][0]}
    # the next save completes an interrupted swap and leaves one checkpoint
    save_checkpoint(run, {"frames": 999}, progress={"frames": 999})
    assert sorted(p.name for p in run.iterdir()) == ["checkpoint"]


def test_no_checkpoint_is_none_and_a_folder_without_manifest_is_an_error(tmp_path):
    assert find_checkpoint(tmp_path) is None
    _layout(tmp_path, {"checkpoint": (100, False)})
    with pytest.raises(
        CheckpointError, match=r"checkpoint/manifest.json is missing.*run folder " + re.escape(str(tmp_path))
    ):
        find_checkpoint(tmp_path)


@pytest.mark.parametrize("sampler", ["random", "window"])
def test_only_the_stored_rows_are_written_and_restored_exactly(tmp_path, sampler):
    make = (lambda: None) if sampler == "random" else (lambda: WindowSampler(4))
    rb = _buffer(sampler=make())
    path = save_checkpoint(tmp_path, {}, rb, progress={"frames": 300})
    rows_bytes = 300 * (10 * 4 + 8 + 8 + 8)  # obs, episode, t, the buffer's "index"
    assert rows_bytes < (path / "buffer.pt").stat().st_size < rows_bytes + 20_000  # not the 100k-row capacity
    other = _buffer(sampler=make(), rows=0)
    find_checkpoint(tmp_path).load(other)
    assert len(other) == 300 and other.storage.max_size == 100_000 and other._writer._cursor == 300
    assert (other.storage[:300] == rb.storage[:300]).all()
    for _ in range(2):  # the same samples, and after the same new frames the same storage and samples
        torch.manual_seed(3)
        a = rb.sample()
        torch.manual_seed(3)
        b = other.sample()
        assert (a == b).all()
        _extend(rb, 50, start=300)
        _extend(other, 50, start=300)
    assert len(other) == len(rb) == 400 and (other.storage[:400] == rb.storage[:400]).all()


def test_a_wrapped_circular_buffer_restores_its_cursor(tmp_path):
    rb = _buffer(capacity=50, rows=120)  # written around twice: the cursor is at 20
    save_checkpoint(tmp_path, {}, rb, progress={"frames": 120})
    other = _buffer(capacity=50, rows=0)
    find_checkpoint(tmp_path).load(other)
    assert other._writer._cursor == rb._writer._cursor == 20
    _extend(rb, 10, start=120)
    _extend(other, 10, start=120)
    assert (other.storage[:50] == rb.storage[:50]).all()
    with pytest.raises(CheckpointError, match=r"buffer.pt in run folder .*capacity 50, this one 60"):
        find_checkpoint(tmp_path).load(_buffer(capacity=60, rows=0))


def test_not_enough_free_space_is_an_error_that_keeps_the_last_checkpoint(tmp_path, monkeypatch):
    save_checkpoint(tmp_path, {"w": torch.zeros(3)}, _buffer(), progress={"frames": 100})
    kept = _snapshot(tmp_path)
    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage._replace(free=500_000))  # < 1 MiB of slack
    with pytest.raises(CheckpointError, match=r"not enough free space .*run folder " + re.escape(str(tmp_path))) as err:
        save_checkpoint(tmp_path, {"w": torch.ones(3)}, _buffer(), progress={"frames": 200})
    assert "checkpoint.tmp needs about" in str(err.value) and f"{tmp_path / 'checkpoint'} is kept" in str(err.value)
    assert _snapshot(tmp_path) == kept  # nothing written, the last checkpoint untouched
    assert find_checkpoint(tmp_path).progress["frames"] == 100


def test_a_disk_that_fills_up_during_the_write_is_an_error_that_keeps_the_last_checkpoint(tmp_path, monkeypatch):
    save_checkpoint(tmp_path, {"w": torch.zeros(3)}, _buffer(), progress={"frames": 100})
    kept = _snapshot(tmp_path)
    save = torch.save

    def full(obj, f):  # what an ordinary write raises on a full disk, halfway through buffer.pt
        if str(getattr(f, "name", "")).endswith("buffer.pt"):
            f.write(b"\0" * 4096)
            raise OSError(errno.ENOSPC, "No space left on device")
        return save(obj, f)

    monkeypatch.setattr(torch, "save", full)
    with pytest.raises(CheckpointError, match=r"checkpoint.tmp/buffer.pt in run folder .*the disk is full") as err:
        save_checkpoint(tmp_path, {"w": torch.ones(3)}, _buffer(), progress={"frames": 200})
    assert isinstance(err.value.__cause__, OSError) and err.value.run_dir == tmp_path
    assert _snapshot(tmp_path) == kept  # the partial checkpoint.tmp is gone
    assert find_checkpoint(tmp_path).load()["w"].tolist() == [0.0, 0.0, 0.0]


# -- the trainer -----------------------------------------------------------------------------------
def _trainer(run_dir, **cfg):
    torch.manual_seed(0)  # the networks' initialisation
    train_env, eval_env = make_env("InvertedPendulum-v5", delay=DELAY), make_env("InvertedPendulum-v5", delay=DELAY)
    agent = make_sac_agent(eval_env, hidden=(16,))
    config = dict(
        total_frames=400,
        frames_per_batch=100,
        init_random_frames=100,
        batch_size=16,
        update_after=50,
        eval_every=200,
        eval_episodes=1,
        eval_max_steps=20,
        checkpoint_every=200,
    )
    trainer = build_trainer(train_env, eval_env, agent, run_dir, run_config=RUN_CONFIG, **{**config, **cfg})
    return trainer, agent


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished 400-frame run (checkpoints at 200 and, the final one, 400 frames, the default 1e6 capacity):
    its folder, summary, the agent's final state and the trainer."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        run = tmp_path_factory.mktemp("finished") / "run"
        trainer, agent = _trainer(run)
        summary = trainer.train()
    finally:
        torch.set_num_threads(before)
    return run, summary, agent, trainer


@pytest.fixture
def run_copy(finished, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(finished[0], run)
    return run


def _assert_equal_state(a, b, where=""):
    if isinstance(a, torch.Tensor):
        assert torch.equal(a, b), where
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _assert_equal_state(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_equal_state(x, y, f"{where}[{i}]")
    else:
        assert a == b, where


@pytest.mark.slow
def test_the_final_state_is_saved_after_the_last_batch(finished):
    run, summary, agent, _ = finished
    found = find_checkpoint(run)
    assert found.path.name == "checkpoint"
    assert found.progress["frames"] == summary["frames"] == 400 and found.progress["updates"] == summary["updates"]
    state = found.load()
    _assert_equal_state(state["updater"], agent.state_dict(), "updater")  # networks, targets, alpha, optimisers
    assert state["progress"]["evals"][-1][0] == 400


@pytest.mark.slow
def test_the_final_state_is_saved_without_periodic_checkpoints(tmp_path):
    trainer, agent = _trainer(tmp_path, total_frames=200, checkpoint_every=0)
    trainer.train()
    found = find_checkpoint(tmp_path)
    assert found.progress["frames"] == 200
    _assert_equal_state(found.load()["updater"], agent.state_dict(), "updater")


@pytest.mark.slow
def test_the_policy_file_loads_weights_only_and_rebuilds_the_acting_policy(finished):
    run, summary, agent, _ = finished
    saved = torch.load(run / "policy.pt", weights_only=True)
    assert saved["config"] == RUN_CONFIG and saved["frames"] == 400 and saved["updates"] == summary["updates"]
    assert saved["in_keys"] == [("lazy", "augmented")] and "action" in saved["out_keys"]
    _assert_equal_state(saved["state_dict"], dict(agent.policy.state_dict()), "policy")
    # rebuilt from the config alone, it acts as the trained policy
    env = make_env(saved["config"]["env"]["name"], delay=saved["config"]["delay"])
    rebuilt = make_sac_agent(env, hidden=saved["config"]["network"]["hidden"]).policy
    rebuilt.load_state_dict(saved["state_dict"])
    torch.manual_seed(1)
    td = env.rollout(10, break_when_any_done=False)
    from torchrl.envs import ExplorationType, set_exploration_type

    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        assert torch.equal(rebuilt(td.clone())["action"], agent.policy(td.clone())["action"])


@pytest.mark.slow
def test_only_the_stored_rows_are_written_and_the_buffer_resumes_exactly(finished, run_copy):
    run, summary, _, trainer = finished
    files = {p.name: p.stat().st_size for p in (run / "checkpoint").iterdir()}
    assert set(files) == {"state.pt", "buffer.pt", "manifest.json"}
    stored = trainer.buffer.storage[: len(trainer.buffer)]
    rows_bytes = sum(v.numel() * v.element_size() for v in stored.values(True, True))
    assert summary["buffer_frames"] > 200 and trainer.buffer.storage.max_size == 1_000_000
    assert files["buffer.pt"] < rows_bytes + 50_000  # the stored rows, not the million-row capacity
    assert sum(files.values()) < 500_000  # was ~94 MB (the whole capacity memory-mapped)
    other, _ = _trainer(run_copy)
    assert other.load_checkpoint()
    assert other.buffer_checksum() == summary["buffer_checksum"] and len(other.buffer) == summary["buffer_frames"]
    assert (other.buffer.storage[: len(other.buffer)] == stored).all()
    assert other.buffer._writer.state_dict() == trainer.buffer._writer.state_dict()
    torch.manual_seed(4)
    a = trainer.buffer.sample()
    torch.manual_seed(4)
    assert (other.buffer.sample() == a).all()


DAMAGE = {
    "flipped_state": ("checkpoint/state.pt", "state.pt has been altered"),
    "truncated_buffer": ("checkpoint/buffer.pt", r"buffer.pt has \d+ bytes, the manifest records \d+"),
    "deleted_buffer": ("checkpoint/buffer.pt", "buffer.pt is missing"),
    "deleted_state": ("checkpoint/state.pt", "state.pt is missing"),
    "deleted_manifest": ("checkpoint/manifest.json", "manifest.json is missing"),
}


@pytest.mark.slow
@pytest.mark.parametrize("damage", sorted(DAMAGE))
def test_a_damaged_checkpoint_is_an_error_naming_the_file_and_changes_nothing(run_copy, damage):
    name, match = DAMAGE[damage]
    path = run_copy / name
    data = path.read_bytes()
    if damage == "flipped_state":
        path.write_bytes(data[:-200] + bytes([data[-200] ^ 0xFF]) + data[-199:])
    elif damage == "truncated_buffer":
        path.write_bytes(data[: len(data) // 2])
    else:
        path.unlink()
    before = _snapshot(run_copy)
    trainer, _ = _trainer(run_copy, total_frames=600)  # a resume that would continue the run
    with pytest.raises(CheckpointError, match=match) as err:
        trainer.train(resume=True)
    assert str(path) in str(err.value) and f"run folder {run_copy}" in str(err.value)
    assert _snapshot(run_copy) == before


@pytest.mark.slow
def test_a_complete_checkpoint_left_in_tmp_by_a_kill_during_the_swap_is_resumed(run_copy):
    (run_copy / "checkpoint").rename(run_copy / "checkpoint.tmp")
    trainer, _ = _trainer(run_copy)
    assert trainer.load_checkpoint() and trainer.counts.frames == 400


@pytest.mark.slow
def test_resume_without_a_checkpoint_is_an_error(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    for folder in (empty, tmp_path / "mistyped"):
        trainer, _ = _trainer(folder)
        with pytest.raises(CheckpointError, match=f"run folder {folder} holds no checkpoint"):
            trainer.train(resume=True)
    assert not list(empty.iterdir()) and not (tmp_path / "mistyped").exists()


@pytest.mark.slow
def test_resume_of_a_finished_run_says_so_and_changes_nothing(finished, run_copy, capsys):
    before = _snapshot(run_copy)
    trainer, _ = _trainer(run_copy)
    summary = trainer.train(resume=True)
    assert summary == json.loads((run_copy / "summary.json").read_text()) and summary["frames"] == 400
    assert "holds a finished run" in capsys.readouterr().out
    assert _snapshot(run_copy) == before
    with pytest.raises(ValueError, match=f"total_frames=200 is below the 400 frames .*run folder {run_copy}"):
        _trainer(run_copy, total_frames=200)[0].train(resume=True)
    assert _snapshot(run_copy) == before


@pytest.mark.slow
def test_a_checkpoint_of_another_config_is_not_resumed_and_nothing_changes(finished, run_copy):
    """A sweep that sends two runs into one folder stops at the resume, naming the keys that differ."""
    assert torch.load(run_copy / "checkpoint" / "state.pt", weights_only=True)["config"] == RUN_CONFIG
    before = _snapshot(run_copy)
    trainer, _ = _trainer(run_copy)
    trainer.run_config = {
        **RUN_CONFIG,
        "network": {"hidden": [32]},
        "progress": False,
    }  # progress: not the run's identity
    with pytest.raises(
        ValueError,
        match=re.escape(
            f"run folder {run_copy} holds a checkpoint of another config (network.hidden: [16] there, [32] here)"
        ),
    ):
        trainer.train(resume=True)
    assert _snapshot(run_copy) == before


@pytest.mark.slow
def test_raising_total_frames_continues_a_finished_run(finished, run_copy):
    first = finished[1]
    trainer, _ = _trainer(run_copy, total_frames=600)
    summary = trainer.train(resume=True)
    assert summary["frames"] == 600 and summary["updates"] > first["updates"]
    assert summary["stored_frames"] > first["stored_frames"]
    rows = (run_copy / "eval.csv").read_text().strip().splitlines()[1:]
    assert [int(r.split(",")[0]) for r in rows] == [200, 400, 600]
    assert find_checkpoint(run_copy).progress["frames"] == 600
    assert torch.load(run_copy / "policy.pt", weights_only=True)["frames"] == 600
    assert summary["provenance"] == first["provenance"]  # the same machine and versions: still one segment


@pytest.mark.slow
def test_the_run_records_what_it_was_computed_on_in_its_checkpoints_and_summary(finished):
    run, summary, _, _ = finished
    assert summary["provenance"] == [{"from_frames": 0, **provenance()}]
    assert json.loads((run / "summary.json").read_text())["provenance"] == summary["provenance"]
    assert find_checkpoint(run).load()["provenance"] == summary["provenance"]


@pytest.mark.slow
@pytest.mark.parametrize("entry, value", [("mujoco", "99.0.0"), ("cpu", "Another CPU (AVX512)")])
def test_a_resume_elsewhere_warns_naming_what_changed_and_records_a_new_segment(
    finished, run_copy, monkeypatch, entry, value
):
    moved = {**provenance(), entry: value}
    monkeypatch.setattr(trainer_module, "provenance", lambda device="cpu", **learner: dict(moved))
    trainer, _ = _trainer(run_copy, total_frames=600)
    changed = rf"\({entry} .+ there, {re.escape(value)} here\)"
    with pytest.warns(RuntimeWarning, match=rf"resumes at 400 frames on another machine or software .*{changed}"):
        summary = trainer.train(resume=True)
    assert summary["frames"] == 600
    assert summary["provenance"] == [*finished[1]["provenance"], {"from_frames": 400, **moved}]
    assert find_checkpoint(run_copy).load()["provenance"] == summary["provenance"]


@pytest.mark.slow
def test_a_checkpoint_without_provenance_starts_the_record_at_its_frames(finished, run_copy, monkeypatch):
    load = ckpt.RunCheckpoint.load  # as a checkpoint written before the provenance was kept
    monkeypatch.setattr(
        ckpt.RunCheckpoint,
        "load",
        lambda self, buffer=None: {k: v for k, v in load(self, buffer).items() if k != "provenance"},
    )
    trainer, _ = _trainer(run_copy, total_frames=600)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        summary = trainer.train(resume=True)
    assert summary["provenance"] == [{"from_frames": 400, **provenance()}]


def _state_dict(path: Path) -> dict:
    return torch.load(path, weights_only=True)["state_dict"]


@pytest.mark.slow
def test_kept_policies_are_the_acting_policy_of_every_checkpoint_and_change_nothing(finished, tmp_path):
    run, summary, _agent, _ = finished
    kept = tmp_path / "kept"
    other = _trainer(kept, keep_policies=True)[0].train()
    files = sorted(p.name for p in (kept / "policies").iterdir())
    assert files == ["000000200.pt", "000000400.pt"]  # the checkpoints at 200 and, the final one, 400 frames
    # the run is the same run: curve, updates, buffer, final policy
    assert (kept / "eval.csv").read_bytes() == (run / "eval.csv").read_bytes()
    for key in ("updates", "stored_frames", "buffer_checksum", "final_eval_return"):
        assert other[key] == summary[key], key
    _assert_equal_state(_state_dict(kept / "policy.pt"), _state_dict(run / "policy.pt"), "policy")
    _assert_equal_state(_state_dict(kept / "policies" / "000000400.pt"), _state_dict(run / "policy.pt"), "final")
    # each is a policy file (policy.pt's format) of its point of the run, not the final policy
    first = torch.load(kept / "policies" / "000000200.pt", weights_only=True)
    final = torch.load(run / "policy.pt", weights_only=True)
    assert first.keys() == final.keys() and first["in_keys"] == final["in_keys"] and first["config"] == RUN_CONFIG
    assert first["frames"] == 200 and 0 < first["updates"] < summary["updates"]
    assert any(not torch.equal(first["state_dict"][k], v) for k, v in final["state_dict"].items())


@pytest.mark.slow
def test_a_resumed_run_keeps_the_policies_the_uninterrupted_run_keeps(tmp_path):
    # stopped at its 200-frame checkpoint (a finished 200-frame run), then continued to 400 frames
    ref, _ = _trainer(tmp_path / "ref", keep_policies=True)
    ref.train()
    first, _ = _trainer(tmp_path / "resumed", total_frames=200, keep_policies=True)
    first.train()
    resumed, _ = _trainer(tmp_path / "resumed", keep_policies=True)
    resumed.train(resume=True)
    for name in ("000000200.pt", "000000400.pt"):
        _assert_equal_state(
            _state_dict(tmp_path / "resumed" / "policies" / name),
            _state_dict(tmp_path / "ref" / "policies" / name),
            name,
        )
    # turned on at a resume, they start at the resume's checkpoints
    plain, _ = _trainer(tmp_path / "late", total_frames=200)
    plain.train()
    late, _ = _trainer(tmp_path / "late", keep_policies=True)
    late.train(resume=True)
    assert sorted(p.name for p in (tmp_path / "late" / "policies").iterdir()) == ["000000400.pt"]


@pytest.mark.slow
def test_a_full_disk_during_training_ends_with_a_clear_error_and_keeps_the_last_checkpoint(tmp_path, monkeypatch):
    usage, calls = shutil.disk_usage(tmp_path), []

    def disk_usage(path):  # room for the first checkpoint (200 frames), not for the second
        calls.append(path)
        return usage if len(calls) == 1 else usage._replace(free=10_000)

    monkeypatch.setattr(shutil, "disk_usage", disk_usage)
    trainer, _ = _trainer(tmp_path)
    with pytest.raises(CheckpointError, match=f"not enough free space to write a checkpoint in run folder {tmp_path}"):
        trainer.train()
    assert len(calls) == 2
    found = verify_checkpoint(tmp_path / "checkpoint")
    assert found.progress["frames"] == 200 and not (tmp_path / "checkpoint.tmp").exists()
    other, _ = _trainer(tmp_path)
    assert other.load_checkpoint() and other.counts.frames == 200
