"""Structured observations: several keys delayed as one packet, and image observations.

* ``RandomDelay(in_keys=["observation", "pixels"])``: one delay per step for both keys (a
  ``float32`` vector and a ``uint8`` image). Every re-timer then gives, element for element, the
  stream of the single-key env for ``("<prefix>", "observation")`` and the flags, the delayed
  image under ``("<prefix>", "pixels")`` (the image of the same step), and an augmented vector
  with the image's values between the state and the actions; unbatched and batched with episode
  ends at different rows and a partial reset, with and without the inbox keys, inside
  ``ParallelEnv`` workers, after pickling, with lost packets held;
* an observation left out of ``in_keys`` gives a warning;
* ``augmented=False`` and ``action_history=True``: the delayed image and the action history as
  their own keys, read by a CNN and an MLP, without the flattened image in a float vector;
* the arguments' errors.
"""

from __future__ import annotations

import functools
import pickle
import warnings

import pytest
import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs import Compose, ParallelEnv, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs
from torchrl.modules import MLP, ConvNet

from lazy_torchrl import LazyRetiming, LossyDelay, RandomDelay, TraceDelay
from lazy_torchrl.envs import StepCountingEnv
from tests._factories import RETIMERS, TRACE, step_manually

KINDS = tuple(RETIMERS)
PIXELS = (2, 3, 3)
NPIX = 18
KEYS = ["observation", "pixels"]


def policy(td):
    return td.set("action", torch.tanh(0.37 * td.get("observation")[..., :1] + 0.1))


def env_of(kind, keys=KEYS, *, trace=TRACE, max_steps=7, inbox=True, batch=None, pixels=PIXELS, **kwargs):
    """StepCountingEnv with an image, RandomDelay(in_keys=keys) and the re-timer ``kind``."""

    def base(n=max_steps):
        return StepCountingEnv(max_steps=n, pixels=pixels)

    env = base() if batch is None else SerialEnv(2, [functools.partial(base, n) for n in batch])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the single-key env leaves "pixels" undelayed on purpose
        t = Compose(
            RandomDelay(TraceDelay(trace) if not hasattr(trace, "o_max") else trace, in_keys=keys, inbox=inbox),
            RETIMERS[kind](**kwargs),
        )
        out = TransformedEnv(env, t)
        out.observation_spec
    return out


def run(env, steps=30):
    torch.manual_seed(0)
    return env.rollout(steps, policy, break_when_any_done=False)


def check_packet_stream(multi, single, prefix):
    """``multi`` (keys observation + pixels) against ``single`` (observation alone), frame by frame."""
    for root in ((), ("next",)):
        m, s = multi[root + (prefix,)], single[root + (prefix,)]
        for key in s.keys():
            if key == "augmented":
                continue
            assert torch.equal(m[key], s[key]), (root, key)
        obs, pix = m["observation"], m["pixels"]
        assert pix.dtype == torch.uint8 and pix.shape[-3:] == PIXELS
        assert torch.equal(pix.float(), obs[..., :1, None, None].expand(pix.shape))  # the image of the same step
        aug, ref = m["augmented"], s["augmented"]
        assert torch.equal(aug[..., :1], ref[..., :1])
        assert torch.equal(aug[..., 1 : 1 + NPIX], pix.reshape(*pix.shape[:-3], NPIX).float())
        assert torch.equal(aug[..., 1 + NPIX :], ref[..., 1:])


@pytest.mark.parametrize("inbox", [True, False])
@pytest.mark.parametrize("kind", KINDS)
def test_two_keys_one_packet_every_retimer(kind, inbox):
    multi = env_of(kind, inbox=inbox)
    check_env_specs(multi)
    retimer = multi.transform[1]
    retimer.transform_output_spec(multi.transform[0].transform_output_spec(multi.base_env.output_spec))  # again
    assert retimer.out_keys[:2] == [(kind, "observation"), (kind, "pixels")] and len(set(retimer.out_keys)) == len(
        retimer.out_keys
    )
    assert multi.observation_spec[kind, "pixels"].dtype == torch.uint8
    if inbox:
        box = multi.transform[0]
        assert box.layout["packing"].keys == ["observation", "pixels"]
    check_packet_stream(run(multi), run(env_of(kind, ["observation"])), kind)


@pytest.mark.parametrize("inbox", [True, False])
def test_the_order_of_in_keys_does_not_matter(inbox):
    # the packet's bytes are in key order on both sides, whatever the order of in_keys
    a = run(env_of("ordered", ["pixels", "observation"], inbox=inbox))
    b = run(env_of("ordered", KEYS, inbox=inbox))
    for key in a.keys(True, True):
        assert torch.equal(a[key], b[key]), key


@pytest.mark.parametrize("kind", KINDS)
def test_inbox_of_several_keys_holds_each_key(kind):
    env = env_of(kind, inbox=True, del_keys=False)
    td = run(env, 12)
    mask = td["next", "delay", "inbox_mask"]
    obs, pix = td["next", "delay", "inbox", "observation"], td["next", "delay", "inbox", "pixels"]
    assert obs.shape[-2:] == (4, 1) and pix.shape[-4:] == (4, *PIXELS) and pix.dtype == torch.uint8
    assert torch.equal(pix.float(), obs[..., None, None].expand(pix.shape))
    assert not obs[~mask].any()  # zeros where nothing arrives


@pytest.mark.parametrize("kind", KINDS)
def test_batched_rows_and_a_partial_reset(kind):
    outs = []
    for keys in (KEYS, ["observation"]):
        env = env_of(kind, keys, batch=(5, 8))
        torch.manual_seed(1)
        td = env.reset()
        first, td = step_manually(env, td, 9, policy)
        td.set("_reset", torch.tensor([[True], [False]]))
        td = env.reset(td).exclude("_reset")
        second, _ = step_manually(env, td, 12, policy)
        outs.append(torch.cat([first, second], 0))
    check_packet_stream(outs[0], outs[1], kind)


def test_lost_packets_held():
    def env(keys):
        return env_of(
            "lazy", keys, trace=LossyDelay(TraceDelay([3, 1, 0, 2, 1]), p_loss=0.25), max_steps=9, on_missing="hold"
        )

    multi, single = run(env(KEYS), 40), run(env(["observation"]), 40)
    assert multi["next", "lazy", "missing"].any()
    check_packet_stream(multi, single, "lazy")


def test_pickled_env_and_packed_stream_is_not_rebuilt():
    env = env_of("lazy")
    copy = pickle.loads(pickle.dumps(env))
    a, b = run(env), run(copy)
    assert torch.equal(a["next", "lazy", "augmented"], b["next", "lazy", "augmented"])
    assert not env.transform[1].rebuildable and env.transform[1].packed  # HistoryStorage stores its keys
    assert env_of("lazy", ["observation"]).transform[1].rebuildable


@pytest.mark.slow
def test_inside_parallel_env_workers():
    outs = []
    for keys in (KEYS, ["observation"]):
        env = ParallelEnv(2, [functools.partial(env_of, "ordered", keys, max_steps=n, inbox=False) for n in (5, 8)])
        try:
            env.set_seed(0)
            outs.append(env.rollout(25, policy, break_when_any_done=False))
        finally:
            env.close()
    check_packet_stream(outs[0], outs[1], "ordered")


def test_an_undelayed_observation_gives_a_warning():
    env = TransformedEnv(StepCountingEnv(pixels=PIXELS), Compose(RandomDelay(TraceDelay(TRACE)), LazyRetiming()))
    with pytest.warns(UserWarning, match=r"the observations \['pixels'\] of the env are not delayed"):
        env.observation_spec
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # every observation delayed: no warning
        env_of("lazy").observation_spec


def test_pixels_with_the_action_history_for_a_cnn():
    env = env_of("lazy", ["pixels"], augmented=False, action_history=True)
    check_env_specs(env)
    spec = env.observation_spec["lazy"]
    assert "augmented" not in spec.keys() and spec["observation"].dtype == torch.uint8
    assert spec["actions"].shape == (3, 1)
    td = run(env, 20)
    ref = run(env_of("lazy", ["observation"]), 20)
    valid = td["next", "lazy", "valid"].squeeze(-1)
    image = td["next", "lazy", "observation"]
    assert image.shape == (20, *PIXELS)
    assert torch.equal(
        image[..., 0, 0, 0].float(), ref["next", "lazy", "observation"][..., 0]
    )  # the delayed step's image
    assert torch.equal(td["next", "lazy", "actions"].flatten(-2), ref["next", "lazy", "augmented"][..., 1:])
    assert not td["next", "lazy", "actions"][~valid].any()
    # a CNN reads the delayed image, an MLP the actions; the policy acts in the env
    actor = TensorDictModule(CnnActor(), in_keys=[("lazy", "observation"), ("lazy", "actions")], out_keys=["action"])
    out = env.rollout(10, actor, break_when_any_done=False)
    assert out["action"].shape == (10, 1) and out["action"].abs().max() <= 1


class CnnActor(nn.Module):
    """A CNN on the delayed image and an MLP on its features and the action history."""

    def __init__(self):
        super().__init__()
        self.cnn = ConvNet(num_cells=[4], kernel_sizes=[2], strides=[1])
        self.head = MLP(out_features=1, num_cells=[8])

    def forward(self, image, actions):
        features = self.cnn(image.float() / 255)
        return torch.tanh(self.head(torch.cat([features, actions.flatten(-2)], -1)))


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(augmented=1), TypeError, "augmented must be a bool"),
        (dict(action_history="yes"), TypeError, "action_history must be a bool"),
        (dict(augmented=False, pending_key=("actuator", "pending")), ValueError, "pending_key .* needs augmented=True"),
    ],
)
def test_bad_output_arguments(kwargs, error, match):
    with pytest.raises(error, match=match):
        LazyRetiming(**kwargs)


def test_bad_keys():
    with pytest.raises(ValueError, match="distinct state keys"):
        RandomDelay(TraceDelay(TRACE), in_keys=["observation", "observation"])
    env = TransformedEnv(
        StepCountingEnv(), Compose(RandomDelay(TraceDelay(TRACE), in_keys=["observation", "pixels"]), LazyRetiming())
    )
    with pytest.raises(ValueError, match=r"in_keys: 'pixels' is not an observation of the env"):
        env.observation_spec
    predict = LazyRetiming(on_missing="predict", forward_model=lambda s, a: s)
    with pytest.raises(ValueError, match="needs one delayed state key"):  # a forward model of a packet
        TransformedEnv(
            StepCountingEnv(pixels=PIXELS), Compose(RandomDelay(TraceDelay(TRACE), in_keys=KEYS), predict)
        ).observation_spec
