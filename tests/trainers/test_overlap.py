"""The overlap mode (``TrainerConfig(mode="overlap")``, an :class:`OverlapCollector`): batch ``k + 1`` is
collected during batch ``k``'s updates with the weights of after batch ``k - 1``'s, on a schedule no
timing changes: two runs of one seed are the same run, each batch's recorded policy is exactly one
batch older than the synchronous mode's (read from the weights the collector's process acted with),
and a run stopped after a checkpoint and resumed ends as the uninterrupted run, bit for bit."""

from __future__ import annotations

from functools import partial

import pytest
import torch

from lazy_torchrl.agents import make_sac_agent
from lazy_torchrl.collectors import OverlapCollector, make_collector, policy_weights
from lazy_torchrl.data import make_replay_buffer
from lazy_torchrl.envs import make_env, make_serial_env
from lazy_torchrl.trainers import TrainerConfig
from tests._trainer import build_trainer

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("one_thread")]

TASK, DELAY = "InvertedPendulum-v5", {"kind": "uniform", "o_max": 2}
#: 500 frames in batches of 100, 100 of random warm-up, a checkpoint every 200
CONFIG = dict(
    total_frames=500,
    frames_per_batch=100,
    init_random_frames=100,
    batch_size=16,
    update_after=50,
    utd_ratio=0.5,
    eval_every=100,
    eval_episodes=1,
    eval_max_steps=20,
    checkpoint_every=200,
    mode="overlap",
)


def _trainer(run_dir, **cfg):
    torch.manual_seed(0)
    eval_env = make_env(TASK, delay=DELAY)
    agent = make_sac_agent(eval_env, hidden=(8,))
    factory = partial(make_serial_env, 2, TASK, None, DELAY)  # built in the collector's process
    return build_trainer(factory, eval_env, agent, run_dir, **{**CONFIG, **cfg}), agent


def _weights_sum(module) -> float:
    return float(sum(v.double().sum() for v in module.state_dict().values() if v.is_floating_point()))


def _train(run_dir, resume=False, **cfg):
    trainer, agent = _trainer(run_dir, **cfg)
    after = []  # the learner's weights after each batch's updates (their sum)
    step = trainer._after_batch
    trainer._after_batch = lambda *a, **k: (after.append(_weights_sum(trainer.policy.policy)), step(*a, **k))[1]
    initial = _weights_sum(trainer.policy.policy)
    summary = trainer.train(resume=resume)
    trainer.eval_env.close()
    return trainer, agent, summary, initial, after


def _same_state(a, b) -> None:
    sa, sb = a.updater.state_dict(), b.updater.state_dict()
    flat_a, flat_b = torch.utils._pytree.tree_flatten(sa)[0], torch.utils._pytree.tree_flatten(sb)[0]
    assert len(flat_a) == len(flat_b)
    for x, y in zip(flat_a, flat_b, strict=True):
        assert torch.equal(x, y) if isinstance(x, torch.Tensor) else x == y


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the one_thread fixture (a module's fixture cannot use it)
    try:
        return _train(tmp_path_factory.mktemp("overlap") / "run")
    finally:
        torch.set_num_threads(threads)


def test_two_runs_of_one_seed_are_the_same_run(uninterrupted, tmp_path):
    first, _, summary, _, _ = uninterrupted
    second, _, again, _, _ = _train(tmp_path / "run")
    for key in ("frames", "stored_frames", "buffer_frames", "updates", "buffer_checksum", "final_eval_return"):
        assert again[key] == summary[key], key
    assert second.progress.evals == first.progress.evals
    assert second.batch_policy_versions == first.batch_policy_versions
    _same_state(first, second)
    rows = slice(0, len(first.buffer))
    assert torch.equal(first.buffer.storage[rows]["action"], second.buffer.storage[rows]["action"])


def test_each_batch_acts_with_the_policy_of_one_batch_earlier_than_sync(uninterrupted):
    trainer, _, summary, initial, after = uninterrupted
    recorded = trainer.batch_policy_versions
    assert [b for b, _, _ in recorded] == list(range(5))
    assert [v for _, v, _ in recorded] == [0, 0, 1, 2, 3]  # batch k: version k - 1 (sync: k)
    # from the weights the collector's process acted with: batch k's are the learner's after batch k - 2's
    # updates (the initial ones for k < 2), never those after batch k - 1's
    weights_before = [initial, initial, *after[:-1]]  # the learner's weights when batch k - 1 arrived
    for k, _, checksum in recorded:
        assert checksum == pytest.approx(weights_before[k], rel=1e-12, abs=1e-12), k
    assert len(set(after)) == len(after) and after[0] != initial  # every batch's updates moved the weights
    for k in range(2, 5):
        assert recorded[k][2] != pytest.approx(after[k - 1], rel=1e-9)  # not the synchronous mode's
    assert summary["updates"] > 0


def test_a_run_stopped_after_a_checkpoint_and_resumed_is_the_uninterrupted_run(uninterrupted, tmp_path):
    full, _, summary, _, _ = uninterrupted
    run_dir = tmp_path / "run"
    trainer, _ = _trainer(run_dir)
    save = trainer.save_checkpoint

    def save_then_stop():
        save()
        raise KeyboardInterrupt  # a stop right after the first checkpoint, its next batch in flight

    trainer.save_checkpoint = save_then_stop
    with pytest.raises(KeyboardInterrupt):
        trainer.train()
    trainer.eval_env.close()
    assert trainer.counts.frames == 200 and not (run_dir / "summary.json").exists()
    resumed, _, again, _, _ = _train(run_dir, resume=True)
    for key in ("frames", "stored_frames", "buffer_frames", "updates", "buffer_checksum", "final_eval_return"):
        assert again[key] == summary[key], key
    assert resumed.batch_policy_versions == full.batch_policy_versions[2:]  # the batches after the checkpoint
    assert resumed.progress.evals == full.progress.evals
    _same_state(full, resumed)
    assert (run_dir / "eval.csv").read_text() == (full.run_dir / "eval.csv").read_text()


def test_the_mode_and_the_collector_go_together(tmp_path):
    with pytest.raises(ValueError, match="asynchronous=True is mode='async'"):
        TrainerConfig(mode="overlap", asynchronous=True)
    with pytest.raises(ValueError, match="mode must be one of"):
        TrainerConfig(mode="parallel")
    env = make_env(TASK, delay=DELAY)
    agent = make_sac_agent(env, hidden=(8,))
    rb = make_replay_buffer(agent.buffer_keys, 100, 4, env=env)
    sync = make_collector(env, agent.policy, rb, frames_per_batch=10, total_frames=20)
    from lazy_torchrl.trainers import OffPolicyTrainer

    config = TrainerConfig(total_frames=20, frames_per_batch=10, eval_every=10, mode="overlap")
    with pytest.raises(ValueError, match="OverlapCollector go together"):
        OffPolicyTrainer(
            config, collector=sync, replay_buffer=rb, updater=agent, policy=agent.policy, eval_env=env, run_dir=tmp_path
        )
    sync.shutdown()
    with pytest.raises(TypeError, match="picklable env factory"):
        make_collector(env, agent.policy, rb, frames_per_batch=10, total_frames=20, mode="overlap")


def _failing_env():
    raise OSError("no such env here")


def test_the_collector_acts_between_batches_only_and_reports_its_process_errors():
    env = make_env(TASK, delay=DELAY)
    agent = make_sac_agent(env, hidden=(8,))
    collector = OverlapCollector(
        partial(make_serial_env, 1, TASK, None, DELAY), agent.policy, frames_per_batch=10, total_frames=20
    )
    try:
        with pytest.raises(RuntimeError, match="no batch in flight"):
            collector.receive()
        collector.request(policy_weights(agent.policy), version=3)
        for call in (collector.reset, lambda: collector.set_seed(1), lambda: collector.request({})):
            with pytest.raises(RuntimeError, match="with a batch in flight"):
                call()
        assert collector.receive().batch_size == torch.Size([10]) and collector.last_policy_version == 3
    finally:
        collector.shutdown()
    with pytest.raises(RuntimeError, match=r"(?s)process failed.*no such env here"):
        OverlapCollector(_failing_env, agent.policy, frames_per_batch=10, total_frames=20)
