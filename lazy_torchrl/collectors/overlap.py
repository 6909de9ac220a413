"""``OverlapCollector``: the next batch collected in a process of its own during the updates, on a fixed schedule.

The overlap mode (``make_collector(..., mode="overlap")``, the recipe key ``collector.mode=overlap``)
runs collection beside the updates like the asynchronous mode, but on a schedule that no timing
can change: the learner asks for batch ``k + 1`` (:meth:`OverlapCollector.request`, with the
policy weights it has when it receives batch ``k``: those after batch ``k - 1``'s updates) and
then updates on batch ``k`` while the collector's process collects; it then waits for batch
``k + 1`` (:meth:`OverlapCollector.receive`). Every batch after the first two is collected with
the policy of exactly one batch earlier than the synchronous mode's, and the process is only ever
told something (weights, a seed, a reset) while it is idle, between two batches. The run stays a
function of its seed: the same seed gives the same frames, buffer and parameters, and a run
killed after a checkpoint and resumed continues bit for bit (the trainer keeps the in-flight
batch's weights in the checkpoint and asks for that batch again from the same seeded resets).

The collection itself is TorchRL's :class:`~torchrl.collectors.Collector` (public API), built in
the process from a picklable env factory; this module only carries its commands and batches over
a pipe. Why not :class:`~torchrl.collectors.MultiAsyncCollector` (the asynchronous mode's)? In
torchrl 0.14 its iterator tells the worker to start the next batch before it hands out the last
one, so there is no point between two batches where the trainer can re-seed and reset the envs
before a checkpoint; its default weight sync (``SharedMemWeightSyncScheme``) writes new weights
into the worker's policy from a background thread whenever they are sent, so a batch may act with
two versions; and a message that reaches its worker during a batch makes it drop that batch.

The process acts on the CPU with one torch thread. On a non-finite state the acting policy of the
process acts with the no-op and flags the frame (``on_nonfinite="error"`` included: the replay
buffer then raises when the trainer stores the batch, as in the asynchronous mode); any error in
the process is raised by :meth:`~OverlapCollector.receive` with the process's traceback.
"""

from __future__ import annotations

import contextlib
import copy
import multiprocessing
import traceback
from collections.abc import Iterator, Mapping

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.envs import EnvBase

from ..modules.warmup import WarmupPolicy

__all__ = ["OverlapCollector", "policy_weights"]

#: seconds between two checks that the collector's process is alive while the learner waits for it
_POLL_S = 1.0


def policy_weights(policy: torch.nn.Module) -> dict[str, torch.Tensor]:
    """A copy of ``policy``'s ``state_dict`` on the CPU: the weights :meth:`OverlapCollector.request` sends.

    Examples:
        >>> import torch
        >>> from lazy_torchrl.collectors import policy_weights
        >>> net = torch.nn.Linear(2, 1)
        >>> weights = policy_weights(net)
        >>> sorted(weights), weights["weight"].data_ptr() != net.weight.data_ptr()
        (['bias', 'weight'], True)
    """
    return {k: v.detach().to("cpu", copy=True) for k, v in policy.state_dict().items()}


def _checksum(module: torch.nn.Module) -> float:
    return float(sum(v.double().sum() for v in module.state_dict().values() if v.is_floating_point()))


def _serve(conn, create_env_fn, policy: WarmupPolicy, frames_per_batch: int, threads: int) -> None:
    """The collector's process: build the env and a TorchRL ``Collector``, then answer commands one at a time."""
    torch.set_num_threads(threads)
    try:
        collector = Collector(
            create_env_fn(),
            policy,
            frames_per_batch=frames_per_batch,
            total_frames=-1,  # the learner counts the budget and asks batch by batch
            auto_register_policy_transforms=False,
        )
        batches = iter(collector)
        conn.send(("ready", None))
    except Exception as err:
        conn.send(("error", "".join(traceback.format_exception(err))))
        return
    while True:
        try:
            command, arg = conn.recv()
        except EOFError:  # the learner is gone
            break
        try:
            if command == "collect":
                weights, random, version = arg
                policy.policy.load_state_dict(weights)
                collector.init_random_frames = float("inf") if random else -1  # uniform random actions, or the policy
                batch = next(batches)
                conn.send(("batch", (batch, version, _checksum(policy.policy))))
            elif command == "seed":
                out = collector.set_seed(arg)
                torch.manual_seed(arg)  # the policy's noise, the random warm-up and the delays of this process
                np.random.seed(arg % 2**32)
                conn.send(("seeded", out))
            elif command == "reset":
                collector.reset()
                conn.send(("reset", None))
            elif command == "close":
                collector.shutdown()
                conn.send(("closed", None))
                break
            else:
                raise ValueError(f"unknown command {command!r}")
        except Exception as err:
            conn.send(("error", "".join(traceback.format_exception(err))))
            break


class OverlapCollector:
    """Collects one batch at a time in a process of its own, when asked and with the weights it is sent.

    The trainer's overlap mode drives it (see the module docstring): :meth:`request` starts the next
    batch with the given weights (returns at once), :meth:`receive` waits for it. :meth:`set_seed`
    and :meth:`reset` act on the process's envs between batches (with no batch in flight). Iterating
    it (as a TorchRL collector) asks for the next batch before it hands out the last one, with the
    weights of the last :meth:`update_policy_weights_`; its budget is :attr:`total_frames`, its
    uniform random warm-up the first :attr:`init_random_frames` frames, both counted from the start of
    each iteration (or from the first :meth:`request`).

    Args:
        create_env_fn (callable): a picklable env factory (``functools.partial(make_serial_env, ...)``),
            called in the collector's process.
        policy (TensorDictModuleBase): the agent's acting policy; the process acts with a CPU copy of it
            behind a :class:`~lazy_torchrl.modules.WarmupPolicy` mask, its weights replaced by those sent.

    Keyword Args:
        frames_per_batch (int): frames per batch (all envs of ``create_env_fn``'s env together).
        total_frames (int): frames to collect.
        init_random_frames (int): first frames acted with uniform random actions. Defaults to 0.
        valid_key (nested key or None): the re-timer's ``valid`` flag (no-ops elsewhere); ``None`` for an
            undelayed env. Defaults to ``("lazy", "valid")``.
        on_nonfinite (str): ``"skip"`` or ``"error"``: a frame whose state holds a NaN or inf acts with the
            no-op and is flagged (the replay buffer raises or drops it when stored); ``"ignore"``: no check.
            Defaults to ``"error"``.
        threads (int): torch threads of the collector's process. Defaults to 1.

    Attributes:
        last_policy_version (int or None): the version sent with the last batch received.
        last_policy_checksum (float or None): the sum of the weights the process acted with for that batch.

    Examples:
        >>> from functools import partial
        >>> from lazy_torchrl.agents import make_sac_agent
        >>> from lazy_torchrl.collectors import OverlapCollector, policy_weights
        >>> from lazy_torchrl.envs import make_env, make_serial_env
        >>> factory = partial(make_serial_env, 1, "InvertedPendulum-v5", None, {"kind": "uniform", "o_max": 2})
        >>> agent = make_sac_agent(make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 2}), hidden=(8,))
        >>> collector = OverlapCollector(factory, agent.policy, frames_per_batch=20, total_frames=40)
        >>> _ = collector.set_seed(0)
        >>> collector.request(policy_weights(agent.policy), version=0)
        >>> batch = collector.receive()  # collected while this process was free to do something else
        >>> batch.batch_size, collector.last_policy_version
        (torch.Size([20]), 0)
        >>> collector.shutdown()
    """

    def __init__(
        self,
        create_env_fn,
        policy,
        *,
        frames_per_batch: int,
        total_frames: int,
        init_random_frames: int = 0,
        valid_key=("lazy", "valid"),
        on_nonfinite: str = "error",
        threads: int = 1,
    ):
        for name, value in (
            ("frames_per_batch", frames_per_batch),
            ("total_frames", total_frames),
            ("threads", threads),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {name}={value!r}")
        if isinstance(create_env_fn, EnvBase) or not callable(create_env_fn):
            raise TypeError(
                "OverlapCollector builds the env in its own process: pass a picklable env factory "
                f"(e.g. functools.partial(make_serial_env, ...)), got create_env_fn={type(create_env_fn).__name__}"
            )
        self.requested_frames_per_batch = frames_per_batch
        self.total_frames = total_frames
        self.init_random_frames = init_random_frames
        self.replay_buffer = None  # the trainer stores the batches it receives
        self._weights: Mapping | None = None
        self._version: int | None = None
        self._asked = 0  # frames asked for since the budget started
        self._in_flight = False
        self.last_policy_version = self.last_policy_checksum = None
        acting = "skip" if on_nonfinite == "error" else on_nonfinite
        actor = WarmupPolicy(copy.deepcopy(policy).to("cpu"), None, valid_key=valid_key, on_nonfinite=acting)
        ctx = multiprocessing.get_context(multiprocessing.get_start_method(allow_none=True) or "spawn")
        self._conn, child = ctx.Pipe()
        self._process = ctx.Process(
            target=_serve, args=(child, create_env_fn, actor, frames_per_batch, threads), daemon=True
        )
        self._process.start()
        child.close()
        self._answer("ready")

    # -- talking to the process ----------------------------------------------------------------
    def _answer(self, expected: str):
        while not self._conn.poll(_POLL_S):
            if not self._process.is_alive():
                raise RuntimeError(
                    f"the overlap collector's process ended (exit code {self._process.exitcode}) without an answer"
                )
        try:
            kind, value = self._conn.recv()
        except EOFError:
            raise RuntimeError(
                f"the overlap collector's process ended (exit code {self._process.exitcode}) without an answer"
            ) from None
        if kind == "error":
            self._in_flight = False
            raise RuntimeError(f"the overlap collector's process failed:\n{value}")
        if kind != expected:
            raise RuntimeError(f"the overlap collector's process answered {kind!r}, {expected!r} was expected")
        return value

    def _idle(self, what: str) -> None:
        if self._in_flight:
            raise RuntimeError(f"{what} with a batch in flight: receive() it first (the schedule acts between batches)")

    def set_seed(self, seed: int, static_seed: bool = False) -> int:
        """Seed the process's envs (TorchRL's ``Collector.set_seed``), its torch and numpy RNGs with ``seed``."""
        self._idle("set_seed")
        if static_seed:
            raise ValueError("static_seed=True is not supported by OverlapCollector")
        self._conn.send(("seed", int(seed)))
        return self._answer("seeded")

    def reset(self) -> None:
        """Reset the process's envs (TorchRL's ``Collector.reset``): the next batch starts new episodes."""
        self._idle("reset")
        self._conn.send(("reset", None))
        self._answer("reset")

    def update_policy_weights_(self, weights: Mapping | torch.nn.Module, *, version: int | None = None) -> None:
        """The weights (a ``state_dict``, or a module) that the next batches asked by iteration act with.

        They are sent with the next request, never during a batch."""
        self._weights = policy_weights(weights) if isinstance(weights, torch.nn.Module) else dict(weights)
        self._version = version

    def request(self, weights: Mapping[str, torch.Tensor], *, version: int | None = None) -> None:
        """Start the next batch in the process, acting with ``weights`` (a ``state_dict`` of the policy).

        Uniform random actions while fewer than :attr:`init_random_frames` frames were asked for
        before it. Returns at once; :meth:`receive` waits for the batch.

        Args:
            weights (mapping): the policy's weights (:func:`policy_weights`).

        Keyword Args:
            version (int, optional): a label of the weights, handed back as :attr:`last_policy_version`.
        """
        self._idle("request")
        random = self._asked < self.init_random_frames
        self._conn.send(("collect", (dict(weights), random, version)))
        self._asked += self.requested_frames_per_batch
        self._in_flight = True

    def receive(self) -> TensorDictBase:
        """Wait for the batch in flight and return it (``RuntimeError`` if none is, or the process failed)."""
        if not self._in_flight:
            raise RuntimeError("receive() with no batch in flight: request() one first")
        batch, self.last_policy_version, self.last_policy_checksum = self._answer("batch")
        self._in_flight = False
        return batch

    def __iter__(self) -> Iterator[TensorDictBase]:
        if self._weights is None:
            raise RuntimeError("update_policy_weights_(weights) before iterating: the first batch acts with them")
        self._asked = 0
        if self.total_frames > 0:
            self.request(self._weights, version=self._version)
        while self._in_flight:
            batch = self.receive()
            if self._asked < self.total_frames:  # the next batch runs while this one is used
                self.request(self._weights, version=self._version)
            yield batch

    def restart_budget(self) -> None:
        """Count the budget and the random warm-up from here (before the first :meth:`request` of a run)."""
        self._idle("restart_budget")
        self._asked = 0

    def shutdown(self, timeout: float = 30.0) -> None:
        """Stop the process (its envs closed); a batch in flight is dropped. Safe to call twice."""
        if self._process is None:
            return
        try:
            if self._process.is_alive():
                if self._in_flight:
                    self._in_flight = False
                    with contextlib.suppress(RuntimeError):  # dropped; an error of it is moot now
                        self._answer("batch")
                self._conn.send(("close", None))
                if self._conn.poll(timeout):
                    self._conn.recv()
            self._process.join(timeout)
        except (OSError, EOFError, BrokenPipeError):
            pass
        finally:
            if self._process.is_alive():
                self._process.terminate()
                self._process.join(timeout)
            self._conn.close()
            self._process = None

    def __del__(self):
        if getattr(self, "_process", None) is not None:
            self.shutdown(timeout=5.0)
