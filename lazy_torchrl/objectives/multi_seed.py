"""Several seeds of one BPQL config updated in one process: :class:`MultiSeedBPQLUpdater`.

A results table is several seeds of each setting, and seeds are independent. Their updates are the
same computation on different numbers, so ``K`` seeds can share each operation:
:class:`MultiSeedBPQLUpdater` stacks the ``K`` losses' actors, critics, target critics and
temperatures on a leading seed dimension and runs the hand-written gradients of
:class:`~lazy_torchrl.objectives.BPQLUpdater` on the stacks (``_seed_gradients.py``): each layer of
every seed is one batched matrix product, one fused Adam steps every seed's tensors, one ``lerp_``
per tensor updates every seed's targets. What a seed computes reads only its own batch, noise and
parameters, so each seed is the single-seed update of its own loss, to float rounding
(``tests/objectives/test_multi_seed.py``).

The seeds' losses stay usable as they are: after stacking, each parameter of ``losses[k]`` is a view
of entry ``k`` of its stack (the same ``nn.Parameter`` objects, so the actor a collector acts with and
``losses[k].state_dict()`` follow every update). ``torch.save`` writes a view's whole storage, so
clone a seed's tensors before saving them alone (:meth:`MultiSeedBPQLUpdater.seed_state_dict` does,
for the optimizer's state).

Seeds owed different numbers of updates (a trainer's schedule follows each seed's stored frames):
with ``optimizers="per_seed"`` every seed has an Adam of its own, over the views of its entries (the
optimizer ``BPQLUpdater(losses[k])`` builds, on the same ``nn.Parameter`` objects), and
``step(batches, active=...)`` updates only the seeds named: the gradients are still computed for all
``K`` seeds in one batched pass (the inactive seeds' results are dropped), and only the active seeds'
Adams and targets step. ``draw_noise`` draws a seed's noise where a trainer's single-seed update would
(from torch's global generator, in the order ``BPQLUpdater`` draws it), for :meth:`step`'s ``noise``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import unravel_key
from torch import nn
from torchrl.objectives import SoftUpdate

from ._checks import is_real as _is_real
from ._mlp_gradients import Workspace, build_fast_plan, fast_tensors
from ._seed_gradients import seeds_core
from .bpql import BPQLLoss
from .bpql_updater import make_bpql_optimizer
from .nonfinite import GRAD_CHECK_EVERY, NonFiniteError, all_finite, losses_finite

__all__ = ["MultiSeedBPQLUpdater"]

_LOSS_NAMES = ("loss_actor", "loss_qvalue", "loss_alpha")


def _same(a, b) -> bool:
    if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
        return (
            isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor) and a.shape == b.shape and bool((a == b).all())
        )
    return a == b


def _settings(loss: BPQLLoss, plan) -> dict:
    """What must be equal for two losses to share one stacked update."""
    extractor = plan.actor_extractor
    return {
        "the actor's layers": plan.actor_names,
        "the critic's layers": plan.critic_names,
        "the actor's input keys": loss._actor_keys,
        "the critic's input keys": loss._critic_keys,
        "the action's position in the critic's input": loss._action_pos,
        "the reward key": unravel_key(loss.tensor_keys.reward),
        "the terminated key": unravel_key(loss.tensor_keys.terminated),
        "the priority key": unravel_key(loss.tensor_keys.priority),
        "safe_tanh": plan.safe_tanh,
        "the action bounds' centre": plan.center,
        "the action bounds' half-range": plan.half_range,
        "the scale mapping's bias": extractor.scale_mapping.bias,
        "the scale mapping's min_val": extractor.scale_mapping.min_val,
        "the scale's lower bound": extractor.scale_lb,
        "gamma": loss.value_estimator.gamma,
        "fixed_alpha": loss.fixed_alpha or loss.target_entropy is None,
        "the target entropy": None if loss.fixed_alpha else loss.target_entropy,
        "min_log_alpha": loss.min_log_alpha,
        "max_log_alpha": loss.max_log_alpha,
        "log_alpha trainable": isinstance(loss.log_alpha, nn.Parameter) and loss.log_alpha.requires_grad,
    }


class MultiSeedBPQLUpdater:
    """``K`` BPQL updates in one: ``losses[k]`` stepped on ``batches[k]``, every layer of every seed one batched product.

    Equivalent to ``[BPQLUpdater(loss) for loss in losses]`` (the hand-written gradients, a fused
    Adam with one group per network, the soft target update with decay ``eps``), each stepped on its
    own batch with its own noise, but every operation covers all ``K`` seeds: the actors are one
    stack ``[K, out, in]``, the ``K·N`` critics one stack, one Adam steps the stacked tensors (Adam is
    per element, so this is ``K`` Adams), one ``lerp_`` per tensor updates the targets. Building the
    updater copies each loss's critics into its targets (as ``SoftUpdate``, and so ``BPQLUpdater``,
    does), then makes every parameter of ``losses[k]`` a view of entry ``k`` of its stack: the
    losses, and the actors built with them, read the trained weights without copies.

    The noise of seed ``k``'s draws comes from ``generators[k]``, in the order ``BPQLUpdater`` draws
    it (``a'`` first, then ``a~``), so a seed equals a ``BPQLUpdater`` whose global generator is in
    the state ``generators[k]`` is in. With ``generators=None`` every seed draws from torch's global
    generator, seed 0 first.

    Every seed's losses must be those :class:`~lazy_torchrl.objectives.BPQLUpdater` computes by hand
    (ReLU MLPs from :func:`~lazy_torchrl.modules.make_bpql_modules`, ``loss_function="l2"``), with the
    same shapes, keys, action bounds, discount and temperature settings, on one device
    (``ValueError`` naming what differs). ``on_nonfinite="skip"`` is not offered: one update covers
    every active seed, so one seed cannot skip an update alone.

    Args:
        losses (sequence of BPQLLoss): one loss per seed (``K >= 1``), with their own parameters.

    Keyword Args:
        eps (float, optional): the target decay ``θ̄ ← eps·θ̄ + (1 − eps)·θ``. Defaults to ``0.995``.
        lr (float, optional): the learning rate of every network. Defaults to ``3e-4``.
        actor_lr, critic_lr, alpha_lr (float, optional): per-network learning rates; default ``lr``.
        adam_kwargs (dict, optional): passed to :class:`torch.optim.Adam` (``betas``, ``eps``,
            ``fused``...), as :func:`~lazy_torchrl.objectives.make_bpql_optimizer` passes them.
        generators (sequence of torch.Generator, optional): one per seed, on the parameters'
            device. Defaults to ``None`` (torch's global generator for every seed).
        on_nonfinite (str, optional): ``"error"`` (default) raises
            :class:`~lazy_torchrl.objectives.NonFiniteError` naming the seeds whose loss or gradient
            is not finite, before any optimizer step; ``"ignore"`` does not check.
        grad_check_every (int, optional): every how many updates the gradients are checked too (the
            losses at every update). Defaults to :data:`~lazy_torchrl.objectives.GRAD_CHECK_EVERY`.
        optimizers (str, optional): ``"stacked"`` (default): one Adam over the stacks, every seed
            stepped by every :meth:`step`; ``"per_seed"``: one Adam per seed over the views of its
            entries (:attr:`seed_optimizers`), so that :meth:`step` can leave seeds out (``active``)
            and the seeds' Adam states may be at different steps.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from lazy_torchrl.modules import make_bpql_modules
        >>> from lazy_torchrl.objectives import BPQLLoss, MultiSeedBPQLUpdater
        >>> losses = []
        >>> for seed in range(3):
        ...     _ = torch.manual_seed(seed)
        ...     losses.append(BPQLLoss(*make_bpql_modules(3, 5, 1, hidden=(8,))))
        >>> generators = [torch.Generator().manual_seed(100 + seed) for seed in range(3)]
        >>> updater = MultiSeedBPQLUpdater(losses, generators=generators)
        >>> frames = lambda: {"observation": torch.randn(4, 3), ("lazy", "augmented"): torch.randn(4, 5)}
        >>> flags = {k: torch.zeros(4, 1, dtype=torch.bool) for k in ("terminated", "truncated", "done")}
        >>> batch = lambda: TensorDict({**frames(), "action": torch.zeros(4, 1),
        ...                             "next": {**frames(), **flags, "reward": torch.ones(4, 1)}}, [4])
        >>> logs = updater.step([batch() for _ in range(3)])
        >>> logs.batch_size, sorted(logs.keys())
        (torch.Size([3]), ['alpha', 'entropy', 'loss_actor', 'loss_alpha', 'loss_qvalue'])
        >>> [round(loss.log_alpha.item(), 4) for loss in losses]  # each seed's temperature has moved
        [-0.0003, -0.0003, -0.0003]
        >>> sorted(updater.seed_state_dict(1))  # the format of BPQLUpdater(losses[1]).state_dict()
        ['optimizer', 'target_updater']

        Seeds owed different numbers of updates (one Adam per seed), the noise drawn by the caller:

        >>> per_seed = MultiSeedBPQLUpdater([BPQLLoss(*make_bpql_modules(3, 5, 1, hidden=(8,))) for _ in range(3)],
        ...                                 optimizers="per_seed")
        >>> noise = torch.stack([per_seed.draw_noise(4) for _ in range(2)])  # seeds 0 and 2
        >>> per_seed.step([batch(), batch()], active=[0, 2], noise=noise).batch_size
        torch.Size([2])
        >>> per_seed.seed_updates
        [1, 0, 1]
    """

    def __init__(
        self,
        losses: Sequence[BPQLLoss],
        *,
        eps: float = 0.995,
        lr: float = 3e-4,
        actor_lr: float | None = None,
        critic_lr: float | None = None,
        alpha_lr: float | None = None,
        adam_kwargs: dict | None = None,
        generators: Sequence[torch.Generator] | None = None,
        on_nonfinite: str = "error",
        grad_check_every: int = GRAD_CHECK_EVERY,
        optimizers: str = "stacked",
    ):
        if optimizers not in ("stacked", "per_seed"):
            raise ValueError(f"optimizers must be 'stacked' or 'per_seed', got optimizers={optimizers!r}")
        if isinstance(losses, BPQLLoss) or not isinstance(losses, Sequence) or len(losses) == 0:
            raise TypeError(f"losses must be a non-empty sequence of BPQLLoss, got {type(losses).__name__}")
        for k, loss in enumerate(losses):
            if not isinstance(loss, BPQLLoss):
                raise TypeError(f"losses[{k}] must be a BPQLLoss, got {type(loss).__name__}")
        if len({id(loss) for loss in losses}) != len(losses):
            raise ValueError("losses must be distinct BPQLLoss objects (one per seed)")
        if not (_is_real(eps) and 0.0 <= eps <= 1.0):
            raise ValueError(f"eps must be a number in [0, 1], got {eps!r}")
        if on_nonfinite not in ("error", "ignore"):
            raise ValueError(
                f"on_nonfinite must be 'error' or 'ignore', got {on_nonfinite!r} (one Adam step covers every "
                "seed, so one seed cannot skip an update alone)"
            )
        if isinstance(grad_check_every, bool) or not isinstance(grad_check_every, int) or grad_check_every < 1:
            raise ValueError(f"grad_check_every must be a positive int, got grad_check_every={grad_check_every!r}")
        adam_kwargs = dict(adam_kwargs or {})
        rates = {"lr": lr, "actor_lr": actor_lr, "critic_lr": critic_lr, "alpha_lr": alpha_lr}
        for name, value in rates.items():
            if value is not None and not (_is_real(value) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")

        plans = []
        for k, loss in enumerate(losses):
            plan, reason = build_fast_plan(loss)
            if plan is None:
                raise ValueError(f"losses[{k}]: the stacked update needs the hand-written gradients, but {reason}")
            plans.append(plan)
        first = _settings(losses[0], plans[0])
        for k in range(1, len(losses)):
            for name, value in _settings(losses[k], plans[k]).items():
                if not _same(value, first[name]):
                    raise ValueError(f"losses[{k}] differs from losses[0] in {name}: {value!r} != {first[name]!r}")
        self.losses = list(losses)
        self.plan = plans[0]
        self.seeds = len(losses)
        self.eps = eps
        self.on_nonfinite, self.grad_check_every = on_nonfinite, grad_check_every
        #: calls of :meth:`step` so far
        self.updates = 0
        #: the updates of each seed so far (a seed left out of a step's ``active`` is not counted)
        self.seed_updates = [0] * len(losses)
        self.optimizers = optimizers
        #: one ``SoftUpdate(losses[k], eps=eps)`` per seed (built first: it copies the critics into the targets)
        self.target_updaters = [SoftUpdate(loss, eps=eps) for loss in self.losses]
        self._rates = {"lr": lr, "actor_lr": actor_lr, "critic_lr": critic_lr, "alpha_lr": alpha_lr}
        self._adam_kwargs = adam_kwargs

        per_seed = [fast_tensors(loss, self.plan) for loss in self.losses]  # (online, target, actor) lists
        shapes = [[t.shape for t in group] for group in per_seed[0]]
        device, dtype = per_seed[0][2][0].device, per_seed[0][2][0].dtype
        for k, tensors in enumerate(per_seed):
            if [[t.shape for t in group] for group in tensors] != shapes:
                raise ValueError(f"losses[{k}]'s networks have other shapes than losses[0]'s")
            if any(t.device != device or t.dtype != dtype for group in tensors for t in group):
                raise ValueError(f"losses[{k}]'s parameters are not all {dtype} on {device}, as losses[0]'s are")
        tensors = [t for seed in per_seed for group in seed for t in group] + [loss.log_alpha for loss in self.losses]
        if len({id(t) for t in tensors}) != len(tensors):
            raise ValueError("the losses share parameter tensors: each seed needs its own networks")
        for k, loss in enumerate(self.losses):
            if any(
                t.untyped_storage().nbytes() != t.numel() * t.element_size() for t in (*per_seed[k][0], loss.log_alpha)
            ):
                raise ValueError(
                    f"losses[{k}]'s parameters are views into a larger tensor (already stacked by another "
                    "MultiSeedBPQLUpdater?): build the seeds' losses anew"
                )
        self.device = device
        self.n_critics = shapes[0][0][0]
        if generators is not None:
            generators = list(generators)
            if len(generators) != self.seeds or not all(isinstance(g, torch.Generator) for g in generators):
                raise ValueError(f"generators must be {self.seeds} torch.Generator (one per seed), got {generators!r}")
            for k, g in enumerate(generators):
                if torch.device(g.device).type != device.type:
                    raise ValueError(f"generators[{k}] is on {g.device}, the parameters on {device}")
        self.generators = generators

        # the stacks: seed k's tensor becomes a view of entry k (the same Parameter objects)
        self._views = {}  # id(a seed's tensor) -> (its stack, k)
        online, target, actor = (
            [self._stack([t[i][j] for t in per_seed]) for j in range(len(shapes[i]))] for i in range(3)
        )
        log_alphas = [loss.log_alpha for loss in self.losses]
        self.log_alpha = self._stack(log_alphas)
        self._alpha_trained = bool(first["log_alpha trainable"])
        self._stacks = {"online": online, "target": target, "actor": actor}
        # the core reads the critics as [K·N, ...]: views of the [K, N, ...] stacks
        self._flat = {name: [s.view(-1, *s.shape[2:]) for s in self._stacks[name]] for name in ("online", "target")}
        self._grads = [torch.zeros_like(s) for s in (*online, *actor)]
        self._flat_grads = [g.view(-1, *g.shape[2:]) for g in self._grads[: len(online)]] + self._grads[len(online) :]
        if self._alpha_trained:
            self.log_alpha.grad = torch.zeros_like(self.log_alpha)
        #: the one Adam over the stacks (``optimizers="stacked"``), else None
        self.optimizer = None
        #: ``optimizers="per_seed"``: seed ``k``'s Adam (``make_bpql_optimizer(losses[k], ...)``), over the
        #: views of its entries, whose gradients are views of the stacked gradients; else None
        self.seed_optimizers = None
        if optimizers == "stacked":
            self.optimizer = self._stacked_optimizer()
        else:
            self.seed_optimizers = [self._seed_optimizer(k) for k in range(self.seeds)]
            grad_of = {id(s): g for s, g in zip((*online, *actor), self._grads)}
            if self._alpha_trained:
                grad_of[id(self.log_alpha)] = self.log_alpha.grad
            for optimizer in self.seed_optimizers:
                for group in optimizer.param_groups:
                    for p in group["params"]:
                        stack, k = self._views[id(p)]
                        p.grad = grad_of[id(stack)][k]
        self._workspace = Workspace()

    def _stack(self, tensors: list) -> torch.Tensor:
        """One stack ``[K, ...]`` of the seeds' tensors; each becomes a view of its entry."""
        stack = torch.stack([t.detach() for t in tensors])
        if isinstance(tensors[0], nn.Parameter) and tensors[0].requires_grad:
            stack = nn.Parameter(stack)
        for k, t in enumerate(tensors):
            t.data = stack.data[k]
            self._views[id(t)] = (stack, k)
        return stack

    def _stacked_optimizer(self) -> torch.optim.Adam:
        """Adam over the stacks, grouped and configured as ``make_bpql_optimizer(losses[0], ...)``."""
        reference = make_bpql_optimizer(self.losses[0], **self._rates, **self._adam_kwargs)
        groups = []
        for group in reference.param_groups:
            stacks = [self._views[id(p)][0] for p in group["params"]]
            groups.append({**{k: v for k, v in group.items() if k != "params"}, "params": stacks})
        return torch.optim.Adam(groups, **reference.defaults)

    @property
    def alpha(self) -> torch.Tensor:
        """Every seed's temperature ``exp(log α)``, ``[K]`` (clamped as ``BPQLLoss`` clamps it)."""
        loss = self.losses[0]
        if loss.min_log_alpha is not None or loss.max_log_alpha is not None:
            self.log_alpha.data.clamp_(loss.min_log_alpha, loss.max_log_alpha)
        return self.log_alpha.detach().exp()

    def _gather(self, batches) -> tuple[list, list | None]:
        """The seeds' batches as one list of 1-D tensordicts, or a ``[K, B]`` one."""
        if isinstance(batches, TensorDictBase):
            if batches.ndim < 2 or batches.shape[0] != self.seeds:
                raise ValueError(
                    f"batches must have {self.seeds} (the seeds) as its first batch dimension and the rows "
                    f"after it, got batch_size={tuple(batches.batch_size)}"
                )
            return batches.reshape(self.seeds, -1), None
        batches = list(batches)
        if len(batches) != self.seeds or not all(isinstance(b, TensorDictBase) for b in batches):
            raise ValueError(f"batches must be {self.seeds} tensordicts (one per seed) or one [K, B] tensordict")
        flat = [b if b.ndim == 1 else b.reshape(-1) for b in batches]
        if len({b.shape[0] for b in flat}) != 1:
            raise ValueError(f"every seed's batch must have as many rows, got {[b.shape[0] for b in flat]}")
        return flat, batches

    def _read(self, data, key) -> torch.Tensor:
        if isinstance(data, TensorDictBase):
            return data.get(key)
        return torch.stack([d.get(key) for d in data])

    def _active(self, active) -> list[int]:
        if active is None:
            return list(range(self.seeds))
        if isinstance(active, (str, bytes)) or not isinstance(active, Sequence):
            raise ValueError(f"active must be a sequence of seed indices, got active={active!r}")
        active = list(active)
        if (
            not active
            or any(isinstance(k, bool) or not isinstance(k, int) or not 0 <= k < self.seeds for k in active)
            or active != sorted(set(active))
        ):
            raise ValueError(
                f"active must be increasing distinct seed indices in [0, {self.seeds}), at least one, got active={active!r}"
            )
        if len(active) < self.seeds and self.seed_optimizers is None:
            raise ValueError(
                f"active={active!r} leaves seeds out, which one Adam over the stacks cannot: build the updater with "
                "optimizers='per_seed'"
            )
        return active

    @torch.no_grad()
    def draw_noise(self, rows: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """The noise of one seed's update on ``rows`` rows, ``[2·rows, |A|]``: the ``a'`` draws, then the
        ``a~`` ones, from ``generator`` (default: torch's global generator), as ``BPQLUpdater`` draws them.

        Args:
            rows (int): the rows of the seed's batch.
            generator (torch.Generator, optional): where the numbers come from. Defaults to ``None``.
        """
        if isinstance(rows, bool) or not isinstance(rows, int) or rows < 1:
            raise ValueError(f"rows must be a positive int, got rows={rows!r}")
        actor = self._stacks["actor"][-1]
        noise = torch.empty(2 * rows, actor.shape[1] // 2, device=self.device, dtype=actor.dtype)
        noise[:rows].normal_(generator=generator)
        noise[rows:].normal_(generator=generator)
        return noise

    @torch.no_grad()
    def step(self, batches, active=None, noise=None) -> TensorDict:
        """One update of every seed (or of the ``active`` ones): ``batches[i]`` for the ``i``-th of them
        (tensordicts with as many rows each, or, with every seed, one ``[K, B]`` tensordict); returns the
        losses, each ``[len(active)]``.

        Each batch gets its seed's critic errors under the loss's priority key, as ``BPQLUpdater`` writes them.

        Args:
            batches: one batch per updated seed.
            active (sequence of int, optional): the seeds updated, increasing (``optimizers="per_seed"``
                for a strict subset). Defaults to ``None``: every seed. The gradients are computed for
                every seed in one pass; the others' are dropped, and their parameters, targets,
                optimizer states and generators are left as they were.
            noise (torch.Tensor, optional): the noise of each updated seed's draws,
                ``[len(active), 2·B, |A|]`` (:meth:`draw_noise`). Defaults to ``None``: drawn from
                each active seed's generator.
        """
        loss, plan = self.losses[0], self.plan
        active = self._active(active)
        everyone = len(active) == self.seeds
        if not everyone:
            if isinstance(batches, TensorDictBase):
                raise ValueError("with active seeds left out, batches must be a list (one tensordict per active seed)")
            batches = list(batches)
            if len(batches) != len(active):
                raise ValueError(f"batches must be {len(active)} tensordicts (one per active seed), got {len(batches)}")
            slot = {k: i for i, k in enumerate(active)}
            batches = [batches[slot.get(k, 0)] for k in range(self.seeds)]  # the others' rows: dropped
        data, originals = self._gather(batches)
        x = self._read(data, loss._actor_keys[0])
        if x.device != self.device:
            raise ValueError(f"the batch is on {x.device}, the parameters on {self.device}: move it there first")
        parts = [self._read(data, k) for k in loss._critic_keys]
        next_parts = [  # (the next action is the actor's draw: not read)
            None if i == loss._action_pos else self._read(data, ("next", *k)) for i, k in enumerate(loss._critic_keys)
        ]
        reward = self._read(data, unravel_key(("next", loss.tensor_keys.reward)))
        terminated = self._read(data, unravel_key(("next", loss.tensor_keys.terminated)))
        n, n_act = x.shape[1], self._stacks["actor"][-1].shape[1] // 2
        eps = self._workspace.get("noise", (self.seeds, 2 * n, n_act), x)
        if noise is not None:
            if not isinstance(noise, torch.Tensor) or tuple(noise.shape) != (len(active), 2 * n, n_act):
                shape = tuple(noise.shape) if isinstance(noise, torch.Tensor) else type(noise).__name__
                raise ValueError(f"noise must be a [{len(active)}, {2 * n}, {n_act}] tensor, got {shape}")
            if not everyone:
                eps.zero_()
            eps[active] = noise.to(eps)
        else:
            if not everyone:
                eps.zero_()
            for k in active:  # a' first, then a~, as BPQLUpdater draws them
                g = None if self.generators is None else self.generators[k]
                eps[k, :n].normal_(generator=g)
                eps[k, n:].normal_(generator=g)
        alpha = self.alpha
        target_entropy = None if (loss.fixed_alpha or loss.target_entropy is None) else loss.target_entropy
        losses, error, alpha_grad = seeds_core(
            plan,
            self._read(data, ("next", *loss._actor_keys[0])),
            x,
            parts,
            next_parts,
            loss._action_pos,
            reward,
            terminated,
            eps,
            alpha,
            self.log_alpha.detach(),
            target_entropy,
            loss.value_estimator.gamma,
            self._stacks["actor"],
            self._flat["online"],
            self._flat["target"],
            self.n_critics,
            self._workspace,
            self._flat_grads,
        )
        priority = error.abs().amax(1)  # [K, B]
        key = loss.tensor_keys.priority
        if originals is None:
            batches.set(key, priority.reshape(batches.batch_size))
        else:
            for k in active:
                originals[k].set(key, priority[k].reshape(originals[k].batch_size))
        if self.seed_optimizers is None:
            for stack, grad in zip((*self._stacks["online"], *self._stacks["actor"]), self._grads):
                stack.grad = grad
            if self._alpha_trained and alpha_grad is not None:
                self.log_alpha.grad = alpha_grad.reshape(self.log_alpha.shape)
        elif self._alpha_trained and alpha_grad is not None:  # the seeds' gradients are views of this one
            self.log_alpha.grad.copy_(alpha_grad.reshape(self.log_alpha.shape))
        names = ("loss_actor", "loss_qvalue", "loss_alpha", "entropy")
        out = TensorDict({**dict(zip(names, losses)), "alpha": alpha}, batch_size=[self.seeds])
        self._check(out, active)
        if self.seed_optimizers is None:
            self.optimizer.step()
        else:
            for k in active:
                self.seed_optimizers[k].step()
        if everyone:
            for target, online in zip(self._stacks["target"], self._stacks["online"]):
                target.lerp_(online, 1.0 - self.eps)
        else:
            for target, online in zip(self._stacks["target"], self._stacks["online"]):
                for k in active:
                    target[k].lerp_(online[k], 1.0 - self.eps)
        self.updates += 1
        for k in active:
            self.seed_updates[k] += 1
        return out if everyone else out[torch.tensor(active, device=out.device)]

    __call__ = step

    def _check(self, out: TensorDict, active: list[int]) -> None:
        """``NonFiniteError`` naming the active seeds whose loss (every update) or gradient (every
        ``grad_check_every``-th) is not finite; nothing has been stepped."""
        if self.on_nonfinite == "ignore":
            return
        grads = self._grads + ([self.log_alpha.grad] if self._alpha_trained else [])
        if len(active) < self.seeds:  # only the active seeds' numbers
            index = torch.tensor(active, device=self.device)
            out = out[index]
            grads = [g.index_select(0, index) for g in grads]
            active_seeds = active
        else:
            active_seeds = list(range(self.seeds))
        losses = [out.get(k) for k in _LOSS_NAMES]
        check_grads = self.updates % self.grad_check_every == 0
        if losses_finite(losses) and (not check_grads or all_finite(grads)):
            return
        m = len(active_seeds)
        bad = torch.zeros(m, dtype=torch.bool, device=self.device)
        for t in (*losses, *(grads if check_grads else ())):
            bad |= ~torch.isfinite(t.reshape(m, -1)).all(-1)
        what = {
            name: [k for i, k in enumerate(active_seeds) if not torch.isfinite(out.get(name)[i])]
            for name in _LOSS_NAMES
        }
        what = ", ".join(f"{name} of seeds {seeds}" for name, seeds in what.items() if seeds) or "a gradient"
        raise NonFiniteError(
            f"{type(self).__name__}: non-finite loss or gradient in update {self.updates} (counted from 0 since "
            f"the updater was built) of the seeds {[k for i, k in enumerate(active_seeds) if bad[i]]} ({what}). The optimizer "
            "was not stepped: every seed's parameters, targets and optimizer state are those from before this update."
        )

    # -- checkpoints: one seed's state in BPQLUpdater's format -------------------------------------
    def _seed_optimizer(self, k: int) -> torch.optim.Adam:
        return make_bpql_optimizer(self.losses[k], **self._rates, **self._adam_kwargs)

    def seed_state_dict(self, k: int) -> dict:
        """Seed ``k``'s optimizer and target-updater state, as ``BPQLUpdater(losses[k]).state_dict()``
        gives it (its tensors cloned out of the stacks); its networks are ``losses[k].state_dict()``."""
        self._seed_index(k)
        if self.seed_optimizers is not None:
            state = self.seed_optimizers[k].state_dict()
            state["state"] = {i: {n: v.clone() for n, v in entry.items()} for i, entry in state["state"].items()}
            return {"optimizer": state, "target_updater": self.target_updaters[k].state_dict()}
        optimizer = self._seed_optimizer(k)
        for group in optimizer.param_groups:
            for p in group["params"]:
                stack, _ = self._views[id(p)]
                state = self.optimizer.state.get(stack)
                if state:
                    optimizer.state[p] = {
                        name: v.clone() if name == "step" else v[k].clone() for name, v in state.items()
                    }
        return {"optimizer": optimizer.state_dict(), "target_updater": self.target_updaters[k].state_dict()}

    def state_dict(self) -> dict:
        """``{"seeds": [seed_state_dict(k) for every seed]}``."""
        return {"seeds": [self.seed_state_dict(k) for k in range(self.seeds)]}

    def load_state_dict(self, state_dict: dict) -> None:
        """Restore :meth:`state_dict`: one ``BPQLUpdater``-format state per seed; with ``optimizers="stacked"``
        all at the same Adam step (``ValueError`` otherwise: one Adam steps every seed), with ``"per_seed"``
        each at its own. Load the networks with ``losses[k].load_state_dict``."""
        seeds = state_dict.get("seeds") if isinstance(state_dict, dict) else None
        if not isinstance(seeds, list) or len(seeds) != self.seeds:
            raise ValueError(f"state_dict must be {{'seeds': [one state per seed]}} with {self.seeds} states")
        if self.seed_optimizers is not None:
            for k, state in enumerate(seeds):
                self.load_seed_state_dict(k, state)
            return
        loaded = []
        for k, state in enumerate(seeds):
            optimizer = self._seed_optimizer(k)
            optimizer.load_state_dict(state["optimizer"])
            loaded.append(optimizer)
        for stack_group, *seed_groups in zip(self.optimizer.param_groups, *(o.param_groups for o in loaded)):
            for i, stack in enumerate(stack_group["params"]):
                states = [optimizer.state.get(group["params"][i], {}) for optimizer, group in zip(loaded, seed_groups)]
                steps = {float(s["step"]) if "step" in s else None for s in states}
                if len(steps) != 1:
                    raise ValueError(
                        f"the seeds' Adam states are at different steps ({sorted(steps, key=str)}): one Adam steps "
                        "every seed's stack"
                    )
                if not states[0]:
                    self.optimizer.state.pop(stack, None)
                    continue
                self.optimizer.state[stack] = {  # the step (the same for every seed) once, the moments stacked
                    name: states[0][name].clone()
                    if name == "step"
                    else torch.stack([state[name] for state in states]).to(stack.device)
                    for name in states[0]
                }
        for k, state in enumerate(seeds):
            self.target_updaters[k].load_state_dict(state["target_updater"])

    def load_seed_state_dict(self, k: int, state_dict: dict) -> None:
        """Restore seed ``k``'s optimizer and target-updater state from :meth:`seed_state_dict`'s format
        (``BPQLUpdater(losses[k]).state_dict()``'s), alone (``optimizers="per_seed"``; ``ValueError``
        otherwise: one Adam over the stacks holds every seed at one step). Load the networks with
        ``losses[k].load_state_dict``.

        Args:
            k (int): the seed's index.
            state_dict (dict): ``{"optimizer": ..., "target_updater": ...}``.
        """
        self._seed_index(k)
        if self.seed_optimizers is None:
            raise ValueError(
                "load_seed_state_dict loads one seed alone, which one Adam over the stacks cannot: build the "
                "updater with optimizers='per_seed', or load every seed with load_state_dict"
            )
        if not isinstance(state_dict, dict) or not {"optimizer", "target_updater"} <= state_dict.keys():
            raise ValueError(f"state_dict must hold 'optimizer' and 'target_updater', got {type(state_dict).__name__}")
        self.seed_optimizers[k].load_state_dict(state_dict["optimizer"])
        self.target_updaters[k].load_state_dict(state_dict["target_updater"])

    def _seed_index(self, k) -> None:
        if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k < self.seeds:
            raise ValueError(f"k must be a seed index in [0, {self.seeds}), got {k!r}")
