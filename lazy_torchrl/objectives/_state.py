"""What the updaters (:class:`~lazy_torchrl.objectives.BPQLUpdater`, :class:`~lazy_torchrl.objectives.DCACUpdater`)
share: a network's trainable parameters, the checkpoint state of an updater holding an optimizer and a
target updater, and the non-finite check before the optimizer step."""

from __future__ import annotations

from torch import nn

from .nonfinite import (
    GRAD_CHECK_EVERY,
    NonFiniteError,
    all_finite,
    check_on_nonfinite,
    losses_finite,
    nonfinite_report,
    optimizer_grads,
)

__all__ = ["UpdaterState", "trainable"]


def trainable(params) -> list:
    """The trainable leaves (``nn.Parameter`` with ``requires_grad``) of a loss's parameter tensordict."""
    return [p for p in params.values(True, True) if isinstance(p, nn.Parameter) and p.requires_grad]


class UpdaterState:
    """``state_dict``/``load_state_dict`` of an updater holding ``optimizer`` and ``target_updater``,
    and the updaters' non-finite check (:meth:`_skip_nonfinite`, before the optimizer step)."""

    def _init_nonfinite(self, on_nonfinite: str, grad_check_every: int = GRAD_CHECK_EVERY) -> None:
        #: ``"error"``, ``"skip"`` or ``"ignore"``: what :meth:`step` does with a non-finite loss or gradient
        self.on_nonfinite = check_on_nonfinite(on_nonfinite)
        if isinstance(grad_check_every, bool) or not isinstance(grad_check_every, int) or grad_check_every < 1:
            raise ValueError(f"grad_check_every must be a positive int, got grad_check_every={grad_check_every!r}")
        #: every how many updates the gradients are checked too (the losses are checked at every update)
        self.grad_check_every = grad_check_every
        #: calls of ``step`` so far (skipped ones included), since the updater was built
        self.updates = 0
        #: the updates skipped for a non-finite loss or gradient (``on_nonfinite="skip"``)
        self.nonfinite_updates = 0

    def _skip_nonfinite(self, losses: dict) -> bool:
        """After the gradients, before the optimizer step: whether this update must be skipped.

        ``losses`` (name: tensor) are checked at every update, as one sum (:func:`losses_finite`);
        every gradient the optimizer would apply is checked too (:func:`all_finite`) at every
        :attr:`grad_check_every`-th update (update 0, ``grad_check_every``, ...). Non-finite:
        ``"error"`` raises :class:`NonFiniteError` naming the update and what is not finite;
        ``"skip"`` clears the gradients, counts the update in :attr:`nonfinite_updates` and returns
        True (no optimizer step, no target update follow). When the parameters themselves are no
        longer finite (an update between two gradient checks applied a non-finite gradient with
        finite losses), there is nothing left to skip: :class:`NonFiniteError` in both modes.
        """
        if self.on_nonfinite == "ignore":
            return False
        gradients = self.updates % self.grad_check_every == 0
        if losses_finite(losses.values()) and (not gradients or all_finite(optimizer_grads(self.optimizer))):
            return False
        params = [p for group in self.optimizer.param_groups for p in group["params"]]
        if not all_finite(p.detach() for p in params):
            last = self.updates - self.updates % self.grad_check_every
            raise NonFiniteError(
                f"{type(self).__name__}: the parameters are no longer finite at update {self.updates} (counted from 0 "
                f"since the updater was built): an update after update {last}, the last whose gradients were checked, "
                f"applied a non-finite gradient with finite losses ({nonfinite_report(losses, self.optimizer)}). "
                "Nothing is left to skip: resume from the last checkpoint (grad_check_every=1 checks every update's "
                "gradients)."
            )
        if self.on_nonfinite == "error":
            raise NonFiniteError(
                f"{type(self).__name__}: non-finite loss or gradient in update {self.updates} (counted from 0 since "
                f"the updater was built): {nonfinite_report(losses, self.optimizer)}. The optimizer was not stepped: "
                "the parameters, the targets and the optimizer state are those from before this update. A NaN or "
                "inf in the batch (the env's observations or rewards) or a diverging run; on_nonfinite='skip' "
                "drops such updates."
            )
        self.optimizer.zero_grad(set_to_none=True)
        self.nonfinite_updates += 1
        self.updates += 1
        return True

    def state_dict(self) -> dict:
        """The optimizer's and target updater's state (the networks are in ``loss_module.state_dict()``)."""
        return {"optimizer": self.optimizer.state_dict(), "target_updater": self.target_updater.state_dict()}

    def load_state_dict(self, state_dict: dict) -> None:
        """Restore :meth:`state_dict`."""
        self.optimizer.load_state_dict(state_dict["optimizer"])
        self.target_updater.load_state_dict(state_dict["target_updater"])
