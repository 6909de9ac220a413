"""Non-finite values in training: what the updaters, the replay buffer and the trainer do with a NaN or inf.

:data:`NONFINITE_MODES` are the choices of every ``on_nonfinite`` setting (``"error"``, ``"skip"``,
``"ignore"``; :func:`check_on_nonfinite` checks one); :class:`NonFiniteError` is what ``"error"``
raises; :func:`all_finite` is the one check of many tensors at once, :func:`losses_finite` the
cheaper one of a few loss scalars, :func:`nonfinite_report` the message naming what is not finite,
:func:`optimizer_grads` the gradients an optimizer step would apply;
a skipped update's logs carry :data:`NONFINITE_SKIPPED`, and a frame whose acting policy got a non-finite
state (and acted with the no-op instead) carries :data:`NONFINITE_STATE`.

**What an updater checks** (:class:`~lazy_torchrl.objectives.BPQLUpdater`,
:class:`~lazy_torchrl.objectives.DCACUpdater`, before each optimizer step): the losses at every
update, and every gradient too at every :data:`GRAD_CHECK_EVERY`-th update (the updaters'
``grad_check_every``; update 0 is one). Reading every gradient costs a few percent of a CPU update
(one pass over all the parameters' gradients), the loss sum a few scalar operations. A NaN or inf in
a batch (an observation, a reward, a state the networks read) reaches the losses, so it is caught at
its own update whatever the schedule: ``"error"`` raises with nothing stepped, ``"skip"`` drops the
update with nothing changed. A non-finite gradient with finite losses (values near float's range:
the critics' squared error overflows first, so a run diverging) is caught at its update when that
update's gradients are checked; otherwise it is applied, which makes the parameters non-finite and
so the next update's losses: that update raises :class:`NonFiniteError` in both modes, naming the
updates since the last gradient check (nothing is left to skip; the last checkpoint is from before).
``grad_check_every=1`` checks every update's gradients; ``"ignore"`` checks nothing.
"""

from __future__ import annotations

import torch

__all__ = [
    "GRAD_CHECK_EVERY",
    "NONFINITE_MODES",
    "NONFINITE_SKIPPED",
    "NONFINITE_STATE",
    "NonFiniteError",
    "all_finite",
    "check_on_nonfinite",
    "losses_finite",
    "nonfinite_report",
    "optimizer_grads",
]

#: what an updater or the trainer does with a non-finite loss, gradient or stored value:
#: ``"error"`` raises :class:`NonFiniteError`, ``"skip"`` drops it (the update or the frame) and counts
#: it, ``"ignore"`` does not check
NONFINITE_MODES = ("error", "skip", "ignore")
#: the entry a skipped update's logs carry (``True``), so that the trainer can count it
NONFINITE_SKIPPED = "nonfinite_skipped"
#: the flag (``bool``, one per frame) the acting policy (:class:`~lazy_torchrl.modules.WarmupPolicy`)
#: writes: True where the state it acts on held a NaN or inf and it acted with the no-op instead
#: (``on_nonfinite="skip"``); the replay buffer counts these frames (``counts.nonfinite_states``)
NONFINITE_STATE = "nonfinite_state"
#: the updaters' default ``grad_check_every``: their gradients are checked at every 10th update (their
#: losses at every update); see the module docstring for what that leaves to the next update
GRAD_CHECK_EVERY = 10


class NonFiniteError(FloatingPointError):
    """A NaN or infinite value where training cannot go on: a stored observation or reward, a loss, a gradient.

    Raised (with ``on_nonfinite="error"``, the default) by the updaters before the optimizer
    step, so that the parameters are those from before the bad update, by the acting policy
    (:class:`~lazy_torchrl.modules.WarmupPolicy`) before an action on a non-finite state is sent to
    the env, and by the replay buffer before a bad batch is stored; the message names the update,
    the frame or the batch row, and the key.

    Examples:
        >>> from lazy_torchrl.objectives import NonFiniteError
        >>> issubclass(NonFiniteError, FloatingPointError)
        True
    """


def check_on_nonfinite(value, name: str = "on_nonfinite") -> str:
    """``value`` if it is one of :data:`NONFINITE_MODES`, else a ``ValueError`` naming ``name`` and the value.

    Examples:
        >>> from lazy_torchrl.objectives.nonfinite import check_on_nonfinite
        >>> check_on_nonfinite("skip")
        'skip'
    """
    if not isinstance(value, str) or value not in NONFINITE_MODES:
        raise ValueError(f"{name} must be one of {NONFINITE_MODES}, got {name}={value!r}.")
    return value


def all_finite(tensors) -> bool:
    """Whether every entry of every tensor in ``tensors`` is finite, with one reduction per tensor.

    The per-tensor sums are stacked and checked at once: NaN and ±inf propagate through a sum, so
    the sums are all finite when the tensors are. A sum can also overflow on finite entries; only
    then (a non-finite sum) is every tensor checked entry by entry, so the answer is exact. On a
    GPU the ``bool`` is one device-to-host sync.

    Examples:
        >>> import torch
        >>> from lazy_torchrl.objectives.nonfinite import all_finite
        >>> all_finite([torch.ones(3), torch.tensor(2.0)]), all_finite([torch.ones(3), torch.tensor(float("nan"))])
        (True, False)
        >>> all_finite([torch.full((2,), 3e38)])  # the sum overflows, the entries are finite
        True
    """
    tensors = list(tensors)
    if not tensors or bool(torch.stack([t.sum() for t in tensors]).isfinite().all()):
        return True
    return all(bool(t.isfinite().all()) for t in tensors)


def losses_finite(tensors) -> bool:
    """Whether every entry of ``tensors`` (a few losses, usually scalars) is finite, from one sum of them all.

    NaN and ±inf propagate through the sum (``inf - inf`` is NaN), so a finite sum means finite
    tensors; a non-finite one (or an overflow of finite values) is checked tensor by tensor
    (:func:`all_finite`), so the answer is exact. A few scalar operations on a CPU; on a GPU the
    ``bool`` is one device-to-host sync.

    Examples:
        >>> import torch
        >>> from lazy_torchrl.objectives.nonfinite import losses_finite
        >>> losses_finite([torch.tensor(1.0), torch.tensor(-2.0)]), losses_finite([torch.tensor(float("inf"))] * 2)
        (True, False)
        >>> losses_finite([torch.tensor(3e38), torch.tensor(3e38)])  # the sum overflows, the losses are finite
        True
    """
    total = None
    tensors = list(tensors)
    for t in tensors:
        value = t if t.ndim == 0 else t.sum()
        total = value if total is None else total + value
    return total is None or bool(total.isfinite()) or all_finite(tensors)


def nonfinite_report(losses: dict, optimizer: torch.optim.Optimizer) -> str:
    """Which of ``losses`` (name: tensor) and of ``optimizer``'s gradients are not finite, for an error message.

    Args:
        losses (dict): name → scalar loss tensor.
        optimizer (torch.optim.Optimizer): its parameters' ``.grad`` are checked, named by their
            group's ``name`` (or the group's index) and their index in it.

    Examples:
        >>> import torch
        >>> from lazy_torchrl.objectives import nonfinite_report
        >>> w = torch.nn.Parameter(torch.ones(2))
        >>> w.grad = torch.tensor([1.0, float("inf")])
        >>> optimizer = torch.optim.SGD([{"params": [w], "name": "actor"}], lr=0.1)
        >>> nonfinite_report({"loss_actor": torch.tensor(float("nan")), "loss_qvalue": torch.tensor(1.0)}, optimizer)
        'loss_actor=nan; non-finite gradients of actor[0]'
    """
    parts = [f"{k}={float(v)}" for k, v in losses.items() if not bool(torch.isfinite(v).all())]
    grads = [
        f"{group.get('name', g)}[{i}]"
        for g, group in enumerate(optimizer.param_groups)
        for i, p in enumerate(group["params"])
        if p.grad is not None and not bool(p.grad.isfinite().all())
    ]
    if grads:
        parts.append(f"non-finite gradients of {', '.join(grads)}")
    return "; ".join(parts)


def optimizer_grads(optimizer: torch.optim.Optimizer) -> list:
    """The gradients the optimizer's next step would apply (those that are not ``None``).

    Args:
        optimizer (torch.optim.Optimizer): the optimizer.

    Examples:
        >>> import torch
        >>> from lazy_torchrl.objectives import optimizer_grads
        >>> a, b = torch.nn.Parameter(torch.ones(2)), torch.nn.Parameter(torch.ones(3))
        >>> a.grad = torch.zeros(2)
        >>> [g.shape for g in optimizer_grads(torch.optim.SGD([a, b], lr=0.1))]
        [torch.Size([2])]
    """
    return [p.grad for group in optimizer.param_groups for p in group["params"] if p.grad is not None]
