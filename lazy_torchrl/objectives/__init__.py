"""Losses and update steps.

* BPQL: :class:`BPQLLoss` (beta critic on the undelayed state, actor on the augmented state;
  ``bpql``, with :func:`alpha_init_or_default`, the temperature when none is given);
  :class:`BPQLUpdater` (one full update step, with the fast path: stacked critics, gradients written
  by hand) and :func:`make_bpql_optimizer` (``bpql_updater``); :class:`MultiSeedBPQLUpdater`, the updates
  of several seeds of one config stacked into one (``multi_seed``);
* DC/AC (``dcac``): :class:`DCACLoss` (state-value critic, multi-step targets on resampled
  sub-trajectories, :func:`multistep_length`, :func:`resample_trajectory`) and :class:`DCACUpdater`;
* the learner's precision (``precision``): :func:`choose_precision` (``"auto"``: timed bf16
  probes, :func:`bf16_probe` and :func:`bf16_update_probe`) and :class:`PrecisionChoice`;
* non-finite values (``nonfinite``): :class:`NonFiniteError`, what the updaters raise for a NaN or
  inf loss or gradient (``on_nonfinite="error"``), the modes :data:`NONFINITE_MODES` and the checks.

The networks the losses train are built by :mod:`lazy_torchrl.modules` (:func:`~lazy_torchrl.modules.make_bpql_modules`,
:func:`~lazy_torchrl.modules.make_dcac_modules`).
"""

from .bpql import FIXED_ALPHA, TUNED_ALPHA_INIT, BPQLLoss, alpha_init_or_default
from .bpql_updater import BPQLUpdater, make_bpql_optimizer
from .dcac import DCACLoss, DCACUpdater, multistep_length, resample_trajectory
from .multi_seed import MultiSeedBPQLUpdater
from .nonfinite import (
    GRAD_CHECK_EVERY,
    NONFINITE_MODES,
    NONFINITE_SKIPPED,
    NONFINITE_STATE,
    NonFiniteError,
    all_finite,
    check_on_nonfinite,
    losses_finite,
    nonfinite_report,
    optimizer_grads,
)
from .precision import PRECISIONS, PrecisionChoice, bf16_probe, bf16_update_probe, choose_precision

__all__ = [
    "FIXED_ALPHA",
    "GRAD_CHECK_EVERY",
    "NONFINITE_MODES",
    "NONFINITE_SKIPPED",
    "NONFINITE_STATE",
    "PRECISIONS",
    "TUNED_ALPHA_INIT",
    "BPQLLoss",
    "BPQLUpdater",
    "DCACLoss",
    "DCACUpdater",
    "MultiSeedBPQLUpdater",
    "NonFiniteError",
    "PrecisionChoice",
    "all_finite",
    "alpha_init_or_default",
    "bf16_probe",
    "bf16_update_probe",
    "check_on_nonfinite",
    "choose_precision",
    "losses_finite",
    "make_bpql_optimizer",
    "multistep_length",
    "nonfinite_report",
    "optimizer_grads",
    "resample_trajectory",
]
