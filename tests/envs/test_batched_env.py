"""``BatchedCountingEnv``: ``N`` step counters with their own episode lengths, in torch ops on any device.

* ``check_env_specs`` passes (lengths per row, observation and action sizes, the optional
  ``last_action`` and ``pixels`` observations, truncation), on the CPU and on CUDA;
* each row counts its own episodes and ends them at its own length; a ``"_reset"`` mask restarts
  exactly the masked rows, a reset without one every row;
* with equal lengths its data equal ``StepCountingEnv(batch_size=[N])``'s, key for key, and row
  ``i`` equals an unbatched ``StepCountingEnv(max_steps[i])``;
* the delay transforms compose on it: ``RandomDelay(UniformDelay(3))`` + ``LazyRetiming`` gives the
  constant delay 3 on every row, across rows' resets at different steps;
* it stays on the device it was given, and its ``_step`` / ``_reset`` run no data-dependent op
  (no value read back to the host): on the CPU through a dispatch mode that sees every op, on
  CUDA under ``torch.cuda.set_sync_debug_mode("error")``.
"""

from __future__ import annotations

import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import check_env_specs

from lazy_torchrl import LazyRetiming, RandomDelay, UniformDelay
from lazy_torchrl.envs import BatchedCountingEnv, StepCountingEnv
from tests.transforms._reference import StepPolicy

CUDA = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
DEVICES = ["cpu", pytest.param("cuda", marks=CUDA)]
LENGTHS = (3, 5, 8, 4)


def _leaves(td) -> dict:
    return {k: td.get(k) for k in td.keys(True, True)}


# -- specs ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize(
    "kwargs",
    [
        dict(max_steps=LENGTHS),
        dict(max_steps=6, batch_size=3, obs_dim=3, action_dim=2),
        dict(max_steps=LENGTHS, echo_action=True, pixels=(2, 3), truncate=True),
        dict(max_steps=[1]),
    ],
    ids=["lengths", "dims", "extras", "one-step"],
)
def test_check_env_specs(kwargs, device):
    env = BatchedCountingEnv(device=device, **kwargs)
    check_env_specs(env, seed=0)
    assert env.batch_size == (len(env.max_steps),)
    assert env.observation_spec["observation"].shape == env.batch_size + (env.obs_dim,)
    assert env.action_spec.shape == env.batch_size + (env.action_dim,)
    assert env.full_done_spec["done"].dtype == torch.bool


def test_bad_arguments():
    with pytest.raises(ValueError, match="max_steps"):
        BatchedCountingEnv(max_steps=0)
    with pytest.raises(ValueError, match=r"max_steps\[1\]"):
        BatchedCountingEnv(max_steps=[3, 0])
    with pytest.raises(ValueError, match="empty"):
        BatchedCountingEnv(max_steps=[])
    with pytest.raises(ValueError, match="one length per row"):
        BatchedCountingEnv(max_steps=[3, 4], batch_size=3)
    with pytest.raises(ValueError, match="batch_size"):
        BatchedCountingEnv(batch_size=(2, 2))
    with pytest.raises(ValueError, match="obs_dim"):
        BatchedCountingEnv(obs_dim=0)
    with pytest.raises(ValueError, match="pixels"):
        BatchedCountingEnv(pixels=(0,))
    with pytest.raises(ValueError, match="echo_action"):
        BatchedCountingEnv(echo_action=1)
    env = BatchedCountingEnv(max_steps=torch.tensor([2, 3]))  # a tensor of lengths
    assert env.max_steps == [2, 3] and env.batch_size == (2,)
    assert BatchedCountingEnv(max_steps=7, batch_size=[5]).max_steps == [7] * 5


# -- episodes and resets -------------------------------------------------------------------------
@pytest.mark.parametrize("truncate", [False, True])
def test_rows_end_at_their_own_lengths(truncate):
    env = BatchedCountingEnv(max_steps=LENGTHS, obs_dim=2, truncate=truncate)
    td = env.rollout(20, break_when_any_done=False)
    assert td.batch_size == (4, 20)
    for row, n in enumerate(LENGTHS):
        k = torch.arange(20)
        assert td["observation"][row].tolist() == [[float(i % n)] * 2 for i in k.tolist()]
        assert td["next", "reward"][row].squeeze(-1).tolist() == [float(i % n + 1) for i in k.tolist()]
        end = (k % n == n - 1).unsqueeze(-1)
        assert torch.equal(td["next", "done"][row], end)
        assert torch.equal(td["next", "truncated" if truncate else "terminated"][row], end)
        assert not td["next", "terminated" if truncate else "truncated"][row].any()
    assert td["observation"].dtype == torch.float32 and td["next", "reward"].dtype == torch.float32


def _steps(env, td, n):
    for _ in range(n):
        td = env.step(env.rand_action(td))["next"]
    return td


def test_partial_reset_restarts_only_the_masked_rows():
    env = BatchedCountingEnv(max_steps=100, batch_size=4, echo_action=True, pixels=(2,))
    td = _steps(env, env.reset(), 5)
    before = td["last_action"].clone()
    assert td["observation"].squeeze(-1).tolist() == [5.0] * 4
    mask = torch.tensor([[True], [False], [False], [True]])
    td["_reset"] = mask
    td = env.reset(td)
    assert td["observation"].squeeze(-1).tolist() == [0.0, 5.0, 5.0, 0.0]
    assert td["pixels"][:, 0].tolist() == [0, 5, 5, 0]
    assert torch.equal(td["last_action"], torch.where(mask, 0.0, before))
    assert not td["done"].any()
    td = _steps(env, td.exclude("_reset"), 2)  # every row goes on from where it is
    assert td["observation"].squeeze(-1).tolist() == [2.0, 7.0, 7.0, 2.0]
    assert env.reset()["observation"].squeeze(-1).tolist() == [0.0] * 4  # no mask: every row
    assert not env.reset()["last_action"].any()


def test_partial_reset_mask_of_shape_n():
    env = BatchedCountingEnv(max_steps=100, batch_size=3)
    td = _steps(env, env.reset(), 2)
    td["_reset"] = torch.tensor([[False], [True], [False]])
    assert env.reset(td)["observation"].squeeze(-1).tolist() == [2.0, 0.0, 2.0]
    env._reset(td.set("_reset", torch.tensor([True, False, False])))  # a flat mask, as _reset receives it
    assert env.count.squeeze(-1).tolist() == [0, 0, 2]


# -- the same data as StepCountingEnv ------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs",
    [dict(), dict(obs_dim=3, action_dim=2), dict(truncate=True), dict(echo_action=True, pixels=(2, 2))],
    ids=["plain", "dims", "truncate", "extras"],
)
def test_equals_step_counting_env(kwargs):
    act = kwargs.get("action_dim", 1)
    a = StepCountingEnv(max_steps=4, batch_size=[3], **kwargs).rollout(
        11, StepPolicy(act, batch=3), break_when_any_done=False
    )
    b = BatchedCountingEnv(max_steps=4, batch_size=3, **kwargs).rollout(
        11, StepPolicy(act, batch=3), break_when_any_done=False
    )
    la, lb = _leaves(a), _leaves(b)
    assert la.keys() == lb.keys()
    for key, x in la.items():
        assert x.dtype == lb[key].dtype and torch.equal(x, lb[key]), key


def test_each_row_equals_an_unbatched_step_counting_env():
    b = BatchedCountingEnv(max_steps=LENGTHS, echo_action=True).rollout(
        17, StepPolicy(1, batch=4), break_when_any_done=False
    )
    for row, n in enumerate(LENGTHS):
        a = StepCountingEnv(max_steps=n, echo_action=True).rollout(
            17, StepPolicy(1, row=row), break_when_any_done=False
        )
        la, lb = _leaves(a), _leaves(b[row])
        assert la.keys() == lb.keys()
        for key, x in la.items():
            assert torch.equal(x, lb[key]), (row, key)


# -- the delay transforms on it ------------------------------------------------------------------
@pytest.mark.parametrize("device", DEVICES)
def test_random_delay_and_lazy_give_a_constant_delay(device):
    torch.manual_seed(0)
    base = BatchedCountingEnv(max_steps=(5, 7, 9, 11), obs_dim=2, device=device)
    env = TransformedEnv(base, Compose(RandomDelay(UniformDelay(3)), LazyRetiming()))
    check_env_specs(env, seed=0)
    td = env.rollout(40, break_when_any_done=False)
    for root in ((), ("next",)):
        t = td[root + ("observation",)]  # the true step index of each row and frame
        valid = t[..., :1] >= 3
        assert torch.equal(td[root + ("lazy", "valid")], valid)
        assert torch.equal(td[root + ("lazy", "observation")], torch.where(valid, t - 3, 0.0))
    assert td["next", "done"].sum() >= 10 and not torch.equal(td["next", "done"][0], td["next", "done"][1])
    # the delays were random, not the constant 3: some state arrived early
    env_inbox = TransformedEnv(BatchedCountingEnv(max_steps=9, batch_size=4), RandomDelay(UniformDelay(3)))
    assert env_inbox.rollout(10)["next", "delay", "inbox_mask"][..., :3].any()


# -- device and host syncs -----------------------------------------------------------------------
@pytest.mark.parametrize("device", DEVICES)
def test_stays_on_its_device(device):
    device = torch.device(device)
    env = BatchedCountingEnv(max_steps=LENGTHS, device=device, echo_action=True, pixels=(2,))
    assert env.device.type == device.type
    assert env.count.device.type == device.type and env.lengths.device.type == device.type
    for key in env.observation_spec.keys(True, True):
        assert env.observation_spec[key].device.type == device.type, key
    td = env.rollout(9, break_when_any_done=False)
    for key, value in _leaves(td).items():
        assert value.device.type == device.type, key
    td = env.reset()
    td["_reset"] = torch.tensor([[True], [False], [True], [False]], device=device)
    assert env.reset(td)["observation"].device.type == device.type


class _Ops(TorchDispatchMode):
    """Records the name of every aten op run inside the context."""

    def __init__(self):
        super().__init__()
        self.ops: list[str] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.ops.append(str(func))
        return func(*args, **(kwargs or {}))


#: ops that read a value back to the host or make a shape depend on the data
_SYNCS = ("_local_scalar_dense", "nonzero", "masked_select", "unique", "item")


def test_step_and_reset_run_no_data_dependent_op():
    """``.item()``, ``bool(t)``, ``nonzero``, boolean indexing by a mask all dispatch one of ``_SYNCS``;
    (``.tolist()`` and ``.numpy()`` do not dispatch: the CUDA test below catches those)."""
    env = BatchedCountingEnv(max_steps=LENGTHS, echo_action=True, pixels=(2,))
    td = env.reset().set("action", torch.ones(4, 1))
    with _Ops() as rec:
        env._step(td)
        env._reset(td.set("_reset", torch.tensor([[True], [False], [True], [False]])))
        env._reset(None)
    assert rec.ops, "the dispatch mode saw nothing"
    bad = [op for op in rec.ops if any(s in op for s in _SYNCS)]
    assert not bad, f"data-dependent ops in _step/_reset: {bad}"
    with _Ops() as rec:  # the detector does see a sync
        bool(env.count.any())
    assert any("_local_scalar_dense" in op for op in rec.ops)


@CUDA
def test_no_host_sync_on_cuda():
    env = BatchedCountingEnv(max_steps=LENGTHS, device="cuda", echo_action=True, pixels=(2,))
    td = env.reset().set("action", torch.ones(4, 1, device="cuda"))
    mask = torch.tensor([[True], [False], [True], [False]], device="cuda")
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        for _ in range(3):
            env._step(td)
        env._reset(td.clone().set("_reset", mask))
    finally:
        torch.cuda.set_sync_debug_mode("default")
