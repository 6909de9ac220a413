"""One BPQL update step, the recipes' default: :class:`BPQLUpdater` and :func:`make_bpql_optimizer`.

The fast path lives here, not in the loss: when the networks are those
:func:`~lazy_torchrl.modules.make_bpql_modules` builds (ReLU MLPs, a TanhNormal actor with a
``NormalParamExtractor``), :class:`BPQLUpdater` computes the losses of
:class:`~lazy_torchrl.objectives.BPQLLoss` with the critics stacked into batched matrix products
and writes their gradients by hand, without autograd (``_bpql_gradients.py``, whose docstring gives the
formulas; the kernels are in ``_mlp_gradients.py``), optionally ``torch.compile``-d. Otherwise it steps the
loss's autograd path: ``loss(batch)``, one ``backward()``, the optimizer, the target update. Both
paths give the same numbers from the same noise draws (``tests/objectives/test_bpql_updater.py``).

- :class:`BPQLUpdater`: one full update step (losses, gradients, optimizer, target update),
  shared by the recipes and ``benchmarks/update_speed.py``.
- :func:`make_bpql_optimizer`: Adam (fused where available) with one group per network.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.modules import MLP
from torchrl.objectives import SoftUpdate

from ._bpql_gradients import FusedGradients, fused_unsupported
from ._checks import is_real as _is_real
from ._state import UpdaterState, trainable
from .bpql import BPQLLoss
from .nonfinite import GRAD_CHECK_EVERY, NONFINITE_SKIPPED
from .precision import autocast

__all__ = ["BPQLUpdater", "make_bpql_optimizer"]


def _fp32_output(module, args, output):
    """A forward hook: a floating output that is not fp32 (a bf16 one, under autocast) cast to fp32."""
    if isinstance(output, torch.Tensor) and output.is_floating_point() and output.dtype != torch.float32:
        return output.float()
    return output


#: why the bf16 updates do not use the hand-written gradients
_BF16_UNFUSED = "precision='bf16' runs the autocast path with autograd (the hand-written gradients are fp32 only)"


def make_bpql_optimizer(
    loss_module: BPQLLoss,
    *,
    lr: float = 3e-4,
    actor_lr: float | None = None,
    critic_lr: float | None = None,
    alpha_lr: float | None = None,
    **adam_kwargs,
) -> torch.optim.Adam:
    """One Adam over the actor, the critics and the temperature, one parameter group each.

    The groups are named ``"actor"``, ``"qvalue"`` and ``"alpha"`` (absent with ``fixed_alpha``);
    Adam is per-parameter, so this is three Adam optimizers stepped by one call. Fused Adam is used
    where torch supports it, else the foreach implementation (pass ``fused``/``foreach`` to choose).

    Args:
        loss_module (BPQLLoss): the loss whose parameters are optimized.

    Keyword Args:
        lr (float, optional): learning rate of every group (paper: 3e-4). Defaults to ``3e-4``.
        actor_lr, critic_lr, alpha_lr (float, optional): per-group learning rates; default ``lr``.
        **adam_kwargs: passed to :class:`torch.optim.Adam` (``betas``, ``eps``, ``fused``, ...).

    Examples:
        >>> from lazy_torchrl.modules import make_bpql_modules
        >>> from lazy_torchrl.objectives import BPQLLoss, make_bpql_optimizer
        >>> loss = BPQLLoss(*make_bpql_modules(3, 7, 2, hidden=(8,)))
        >>> optimizer = make_bpql_optimizer(loss, critic_lr=1e-3)
        >>> [(g["name"], g["lr"]) for g in optimizer.param_groups]
        [('actor', 0.0003), ('qvalue', 0.001), ('alpha', 0.0003)]
    """
    if not isinstance(loss_module, BPQLLoss):
        raise TypeError(f"loss_module must be a BPQLLoss, got {type(loss_module).__name__}")
    rates = {"lr": lr, "actor_lr": actor_lr, "critic_lr": critic_lr, "alpha_lr": alpha_lr}
    for name, value in rates.items():
        if value is not None and not (_is_real(value) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {value!r}")

    groups = [
        {"params": trainable(loss_module.actor_network_params), "lr": actor_lr or lr, "name": "actor"},
        {"params": trainable(loss_module.qvalue_network_params), "lr": critic_lr or lr, "name": "qvalue"},
    ]
    if isinstance(loss_module.log_alpha, nn.Parameter):
        groups.append({"params": [loss_module.log_alpha], "lr": alpha_lr or lr, "name": "alpha"})
    if "fused" in adam_kwargs or "foreach" in adam_kwargs:
        return torch.optim.Adam(groups, **adam_kwargs)
    try:
        return torch.optim.Adam(groups, fused=True, **adam_kwargs)
    except (RuntimeError, ValueError, TypeError):  # fused Adam not available for these tensors
        return torch.optim.Adam(groups, foreach=True, **adam_kwargs)


class BPQLUpdater(UpdaterState):
    """One BPQL update step: losses, one backward of their sum, the optimizer step, the target update.

    ``step(batch)`` computes ``loss_module(batch)``, back-propagates
    ``loss_actor + loss_qvalue + loss_alpha`` once (each term reaches only its own parameters, so
    this is the three separate gradients), steps ``optimizer`` and then the target critics as
    ``SoftUpdate(loss_module, eps=eps).step()`` does, ``θ̄ ← eps·θ̄ + (1 − eps)·θ`` (the paper's
    ξ = 0.995 is ``eps``), tensor by tensor (:meth:`update_targets`). The ``SoftUpdate`` is
    :attr:`target_updater`; like any ``SoftUpdate``, building it copies the critics into their
    targets, so build the updater before loading a checkpoint (``loss.load_state_dict``).

    Fused gradients: when the networks are ReLU MLPs with a TanhNormal actor ending in a
    ``NormalParamExtractor`` (as :func:`~lazy_torchrl.modules.make_bpql_modules` builds them)
    and ``loss_function="l2"``, the losses and their gradients are computed by hand, without
    autograd, and written into the parameters' ``.grad`` (overwritten, not accumulated): the same
    numbers as ``loss_module(batch)`` + ``backward()`` from the same noise, in fewer operations.
    :attr:`uses_fused` says whether it runs (:attr:`fused_reason` why not). Gradient hooks on the
    parameters are not called on this path, and it reads ``requires_grad`` when the updater is
    built: build the updater after freezing any parameter, or pass ``fused=False``. The batch must
    be on the parameters' device (the fused path raises a ``ValueError`` otherwise); the noise,
    buffers and constants of the fused path are created there, never on torch's default device.

    Args:
        loss_module (BPQLLoss): the loss.
        optimizer (torch.optim.Optimizer, optional): defaults to ``make_bpql_optimizer(loss_module, lr=lr)``.

    Keyword Args:
        eps (float, optional): the SoftUpdate decay, in ``[0, 1]``. Defaults to ``0.995``.
        lr (float, optional): learning rate of the default optimizer. Defaults to ``3e-4``.
        fused (bool or "auto", optional): ``"auto"`` (default) uses the fused gradients when the
            loss allows them, ``True`` requires them (``ValueError`` with the reason otherwise),
            ``False`` always back-propagates with autograd.
        compile (bool, optional): ``torch.compile`` the fused gradients' computation (it needs
            them: ``ValueError`` otherwise). The first step then compiles for seconds (on CPU with
            a C++ compiler); the noise is still drawn eagerly, so the numbers stay those of
            ``forward`` + ``backward()``. Defaults to ``False``.
        on_nonfinite (str, optional): what :meth:`step` does when a loss or a gradient is NaN or
            infinite, checked after the gradients and before the optimizer step: ``"error"``
            (default) raises :class:`~lazy_torchrl.objectives.NonFiniteError` naming the update,
            with the parameters, targets and optimizer state untouched; ``"skip"`` leaves them
            untouched too, counts the update in :attr:`nonfinite_updates` and returns its losses
            with ``nonfinite_skipped=True``; ``"ignore"`` does not check. The losses are checked
            at every update (one sum), the gradients at every ``grad_check_every``-th
            (:mod:`~lazy_torchrl.objectives.nonfinite` says what a gradient between two checks
            does); ``benchmarks/update_speed.py``'s ``*_unchecked`` variants give the cost; on a
            GPU it is one device-to-host sync per update.
        grad_check_every (int, optional): every how many updates the gradients are checked too
            (1: every update). Defaults to :data:`~lazy_torchrl.objectives.GRAD_CHECK_EVERY` (10).
        precision (str, optional): ``"fp32"`` (default) or ``"bf16"`` (:meth:`set_precision`):
            bf16 runs ``loss_module(batch)`` under :func:`torch.autocast` to bfloat16 and
            back-propagates with autograd (the hand-written gradients are fp32 only, so bf16 never
            uses them; with ``compile=True`` the loss's forward is ``torch.compile``-d instead);
            the parameters, targets, optimizer state and losses stay fp32.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from lazy_torchrl.modules import make_bpql_modules
        >>> from lazy_torchrl.objectives import BPQLLoss, BPQLUpdater, NonFiniteError
        >>> loss = BPQLLoss(*make_bpql_modules(3, 5, 1, hidden=(8,)))
        >>> updater = BPQLUpdater(loss)
        >>> frames = lambda: {"observation": torch.randn(4, 3), ("lazy", "augmented"): torch.randn(4, 5)}
        >>> flags = {k: torch.zeros(4, 1, dtype=torch.bool) for k in ("terminated", "truncated", "done")}
        >>> batch = TensorDict({**frames(), "action": torch.zeros(4, 1),
        ...                     "next": {**frames(), **flags, "reward": torch.ones(4, 1)}}, [4])
        >>> logs = updater.step(batch)
        >>> sorted(logs.keys())
        ['alpha', 'entropy', 'loss_actor', 'loss_alpha', 'loss_qvalue']
        >>> loss.log_alpha.item() != 0.0  # alpha_init=1 has moved
        True
        >>> updater.uses_fused, BPQLUpdater(loss, fused=False).uses_fused
        (True, False)
        >>> batch["next", "reward"][0] = float("nan")
        >>> try:
        ...     updater.step(batch)
        ... except NonFiniteError as err:
        ...     print(str(err)[:61])
        BPQLUpdater: non-finite loss or gradient in update 1 (counted
        >>> skipping = BPQLUpdater(loss, on_nonfinite="skip")
        >>> bool(skipping.step(batch)["nonfinite_skipped"]), skipping.nonfinite_updates
        (True, 1)
    """

    def __init__(
        self,
        loss_module: BPQLLoss,
        optimizer: torch.optim.Optimizer | None = None,
        *,
        eps: float = 0.995,
        lr: float = 3e-4,
        fused: bool | str = "auto",
        compile: bool = False,
        on_nonfinite: str = "error",
        grad_check_every: int = GRAD_CHECK_EVERY,
        precision: str = "fp32",
    ):
        self._init_nonfinite(on_nonfinite, grad_check_every)
        if not isinstance(loss_module, BPQLLoss):
            raise TypeError(f"loss_module must be a BPQLLoss, got {type(loss_module).__name__}")
        if fused not in ("auto", True, False):
            raise ValueError(f"fused must be 'auto', True or False, got {fused!r}")
        if not isinstance(compile, bool):
            raise TypeError(f"compile must be a bool, got {compile!r}")
        if not (_is_real(eps) and 0.0 <= eps <= 1.0):
            raise ValueError(f"eps must be a number in [0, 1], got {eps!r}")
        if optimizer is not None and not isinstance(optimizer, torch.optim.Optimizer):
            raise TypeError(f"optimizer must be a torch.optim.Optimizer, got {type(optimizer).__name__}")
        self.loss_module = loss_module
        self.optimizer = make_bpql_optimizer(loss_module, lr=lr) if optimizer is None else optimizer
        self.target_updater = SoftUpdate(loss_module, eps=eps)
        self.eps = eps
        self._soft_pairs = None  # (target, online) critic tensors, read on the first update_targets
        self._fused_arg, self._compile = fused, compile
        if fused is True and precision == "bf16":
            raise ValueError(f"fused=True but {_BF16_UNFUSED}")
        self.fused_reason = fused_unsupported(loss_module) if fused else "fused=False"
        if fused is True and self.fused_reason:
            raise ValueError(f"fused=True but {self.fused_reason}")
        if compile and self.fused_reason and precision != "bf16":
            raise ValueError(
                f"compile=True compiles the fused gradients, which this loss cannot use: {self.fused_reason}"
            )
        self._fp32_reason = self.fused_reason
        self.set_precision(precision)

    def set_precision(self, precision: str) -> None:
        """Run the next updates in ``precision``: ``"fp32"`` (the fused gradients where the loss allows
        them) or ``"bf16"`` (autocast, autograd; the loss's forward compiled with ``compile=True``).

        The parameters and the optimizer's state are left as they are (fp32 either way).
        """
        if precision not in ("fp32", "bf16"):
            raise ValueError(f"precision must be 'fp32' or 'bf16', got precision={precision!r}")
        if precision == "bf16" and self._fused_arg is True:
            raise ValueError(f"fused=True but {_BF16_UNFUSED}")
        self.precision = precision
        self._device = self.loss_module.log_alpha.device
        self._compiled_loss = None
        for handle in getattr(self, "_fp32_outputs", ()):
            handle.remove()
        self._fp32_outputs = []
        if precision == "bf16":
            # the networks' matrix products in bf16, their outputs back to fp32: the distribution, the
            # targets and the losses are computed (and reduced) in fp32
            nets = (self.loss_module.actor_network, self.loss_module.qvalue_network)
            mlps = [m for net in nets for m in net.modules() if isinstance(m, MLP)]
            layers = mlps or [m for net in nets for m in net.modules() if isinstance(m, nn.Linear)]
            self._fp32_outputs = [m.register_forward_hook(_fp32_output) for m in layers]
            self.fused_reason, self._fused = _BF16_UNFUSED, None
            if self._compile:
                self._compiled_loss = torch.compile(self.loss_module)
        else:
            self.fused_reason = self._fp32_reason
            self._fused = None if self.fused_reason else FusedGradients(self.loss_module, compile=self._compile)

    @property
    def uses_fused(self) -> bool:
        """Whether :meth:`step` computes the gradients by hand (see :attr:`fused_reason` if not)."""
        return self._fused is not None

    def step(self, batch: TensorDictBase) -> TensorDictBase:
        """One update on ``batch``; returns the (detached) loss tensordict for logging.

        A non-finite loss or gradient is handled as ``on_nonfinite`` says, before the optimizer step.
        """
        self.optimizer.zero_grad(set_to_none=True)
        if self._fused is not None and self._fused.loss is self.loss_module:  # (not if loss_module was replaced)
            losses = self._fused(batch)  # computed without autograd: nothing to detach
        elif self.precision == "bf16":  # the matrix products in bf16; parameters, losses, backward fp32
            with autocast("bf16", self._device):
                forward = self.loss_module if self._compiled_loss is None else self._compiled_loss
                losses = forward(batch)
            (losses.get("loss_actor") + losses.get("loss_qvalue") + losses.get("loss_alpha")).float().backward()
            losses = losses.detach()
        else:
            losses = self.loss_module(batch)
            (losses.get("loss_actor") + losses.get("loss_qvalue") + losses.get("loss_alpha")).backward()
            losses = losses.detach()
        if self._skip_nonfinite({k: losses.get(k) for k in ("loss_actor", "loss_qvalue", "loss_alpha")}):
            losses.set(NONFINITE_SKIPPED, torch.tensor(True))
            return losses
        self.optimizer.step()
        self.update_targets()
        self.updates += 1
        return losses

    __call__ = step

    def __getstate__(self):  # the cached tensors are the loss's, which a deep copy of the loss replaces
        return {**self.__dict__, "_soft_pairs": None, "_compiled_loss": None}

    @torch.no_grad()
    def update_targets(self) -> None:
        """``θ̄ ← eps·θ̄ + (1 − eps)·θ``: what ``self.target_updater.step()`` does.

        On the tensors themselves, read once: ``SoftUpdate.step`` walks the parameter tensordicts on
        every call (0.20 ms against 0.04 ms at HalfCheetah sizes).
        """
        if self._soft_pairs is None:
            online, target = self.loss_module.qvalue_network_params, self.loss_module.target_qvalue_network_params
            self._soft_pairs = [(target.get(k), online.get(k)) for k in online.keys(True, True)]
        for target, online in self._soft_pairs:
            target.lerp_(online, 1.0 - self.eps)
