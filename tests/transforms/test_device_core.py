"""The device-native core: deferred faults, the held-state count, buffers on the env's device, the guide's example.

* faults (a lost packet, a lost action) raise at the step that finds them by default on the CPU
  and with ``strict=True``; with ``strict=False`` (an accelerator's default) they are flagged on
  the device and raised by ``check()`` / ``check_delay_faults(env)``, naming the same rows, once;
* ``LazyRetiming(o_max="auto")`` holds late states by default and counts them in ``held_steps``,
  which equals the sum of its ``("lazy", "missing")`` flags; ``on_missing="error"`` asked for
  explicitly still raises;
* the state is on the env's device, the host counters on the CPU, and ``.to()`` keeps them there;
* the delay models draw on a device with a generator, the same values as without the argument;
* the example of ``docs/device_core.md`` on ``GymEnv(..., num_envs=8)`` runs (slow: gymnasium's
  vector env spawns its workers).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch
from torchrl.envs import Compose, TransformedEnv

from lazy_torchrl import (
    LazyActuation,
    LazyRetiming,
    LossyDelay,
    MarkovModulatedDelay,
    OrderedRetiming,
    RandomDelay,
    TraceDelay,
    UniformDelay,
)
from lazy_torchrl.envs import BatchedCountingEnv
from lazy_torchrl.transforms import check_delay_faults

ROWS = 4


def _lossy_env(retimer):
    base = BatchedCountingEnv(max_steps=1000, obs_dim=2, action_dim=2, batch_size=ROWS)
    delay = RandomDelay(LossyDelay(UniformDelay(2), 0.2), generator=torch.Generator().manual_seed(3))
    return TransformedEnv(base, Compose(delay, retimer))


def _run(env, steps=40):
    """Step ``env``; returns the step index of the RuntimeError that stopped it (None) and its message."""
    td = env.reset()
    for t in range(steps):
        try:
            td = env.step(td.set("action", torch.zeros(ROWS, 2)))["next"]
        except RuntimeError as err:
            return t, str(err)
    return None, None


@pytest.mark.parametrize("make", [LazyRetiming, OrderedRetiming])
def test_deferred_faults_raise_at_check_naming_the_rows_of_the_strict_error(make):
    t_strict, message = _run(_lossy_env(make(strict=True)))
    t_default, message_default = _run(_lossy_env(make()))  # on the CPU: strict
    assert t_strict is not None and "lost packet" in message and "batch rows" in message
    assert (t_default, message_default) == (t_strict, message)
    deferred = _lossy_env(make(strict=False))
    td = deferred.reset()
    for _ in range(t_strict + 1):  # the step that raised in strict mode goes on here
        td = deferred.step(td.set("action", torch.zeros(ROWS, 2)))["next"]
    with pytest.raises(RuntimeError) as err:
        check_delay_faults(deferred)
    assert str(err.value) == message  # the same rows, found at the same step
    deferred.transform[1].check()  # reported once: the flags are cleared


def test_lazy_actuation_defers_a_lost_action():
    def env(strict):
        base = BatchedCountingEnv(max_steps=1000, obs_dim=1, action_dim=1, batch_size=ROWS, echo_action=True)
        delay = LossyDelay(UniformDelay(2), 0.3)
        return TransformedEnv(base, LazyActuation(delay, generator=torch.Generator().manual_seed(0), strict=strict))

    def run(e):
        td = e.reset()
        for _ in range(30):
            td = e.step(td.set("action", torch.ones(ROWS, 1)))["next"]

    with pytest.raises(RuntimeError, match="an action sent 2 steps ago never arrived"):
        run(env(None))
    deferred = env(False)
    run(deferred)
    with pytest.raises(RuntimeError, match="an action sent 2 steps ago never arrived"):
        deferred.transform.check()


def test_strict_must_be_a_bool():
    with pytest.raises(TypeError, match="strict must be a bool or None, got strict=1"):
        LazyRetiming(strict=1)


def test_auto_bound_holds_late_states_by_default_and_counts_them():
    lazy = LazyRetiming("auto", o_cap=4, warmup=5, margin=0, quantile=0.5)
    assert lazy.on_missing == "hold"
    env = _lossy_env(lazy)
    td = env.rollout(60, break_when_any_done=False)
    held = td["next", "lazy", "missing"] & td["next", "lazy", "valid"]  # a state stood in (none at the first reset)
    assert lazy.held_steps > 0
    assert lazy.held_steps == int(held.sum())
    assert lazy.state_dict()["held"] == lazy.held_steps
    # asked for explicitly, the error stays
    assert _run(_lossy_env(LazyRetiming("auto", o_cap=4, warmup=5, on_missing="error")))[0] is not None
    assert LazyRetiming().held_steps == 0 and LazyRetiming().on_missing == "error"


def test_state_on_the_env_device_host_counters_on_the_cpu():
    env = _lossy_env(LazyRetiming("auto", o_cap=4, warmup=5))
    env.rollout(8, break_when_any_done=False)
    delay, lazy = env.transform
    for t in (delay, lazy):
        for name, value in t.state_dict().items():
            assert value.device == torch.device("cpu"), name
    assert delay.obs_hist.shape == (3, ROWS, 2)  # a time-major ring [W, N, |S|]
    moved = delay.clone().to(torch.float64)
    assert moved.block_pos.dtype == torch.int64 and moved.gen_state.dtype == torch.uint8


@pytest.mark.parametrize(
    "model",
    [
        UniformDelay(3),
        LossyDelay(UniformDelay(3), 0.2),
        MarkovModulatedDelay(probs=[[0.7, 0.3], [0.1, 0.9]], transition=[[0.9, 0.1], [0.2, 0.8]]),
        TraceDelay([[1, 0, 2], [2, 2, 0]]),
    ],
)
def test_delay_models_draw_on_a_device_with_a_generator(model):
    a = model.sample((5, 2), generator=torch.Generator().manual_seed(0))
    b = model.sample((5, 2), generator=torch.Generator().manual_seed(0), device="cpu")
    assert torch.equal(a, b) and b.device == torch.device("cpu")
    state = model.init_state(torch.Size([2]), torch.Generator().manual_seed(1), device="cpu")
    d, _ = model.draw(torch.zeros(2, dtype=torch.int64), state, torch.Generator().manual_seed(2))
    assert d.shape == (2,) and d.dtype == torch.int64


def _guide_block(heading: str) -> str:
    text = (Path(__file__).resolve().parents[2] / "docs" / "device_core.md").read_text()
    start = re.compile(rf"^{re.escape(heading)}", re.M).search(text)
    return re.compile(r"```python\n(.*?)```", re.S).search(text, start.end()).group(1)


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:RandomDelay.*are not delayed:UserWarning")
def test_guide_example_on_a_gymnasium_vector_env():
    lines = _guide_block("## Example: delays on a vectorised gymnasium env").strip().splitlines()
    namespace: dict = {}
    exec("\n".join(lines[:-2]), namespace)
    try:
        assert tuple(eval(lines[-2].split("#")[0], namespace)) == (8, 20, 6)
        assert eval(lines[-1].split("#")[0], namespace) is True
    finally:
        namespace["env"].close()
