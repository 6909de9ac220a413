"""Losses and update steps.

* BPQL: :class:`BPQLLoss` (beta critic on the undelayed state, actor on the augmented state;
  ``bpql``, with :func:`alpha_init_or_default`, the temperature when none is given);
  :class:`BPQLUpdater` (one full update step, with the fast path: stacked critics, gradients written
  by hand) and :func:`make_bpql_optimizer` (``bpql_updater``);
* DC/AC (``dcac``): :class:`DCACLoss` (state-value critic, multi-step targets on resampled
  sub-trajectories, :func:`multistep_length`, :func:`resample_trajectory`) and :class:`DCACUpdater`;
* non-finite values (``nonfinite``): :class:`NonFiniteError`, what the updaters raise for a NaN or
  inf loss or gradient (``on_nonfinite="error"``), the modes :data:`NONFINITE_MODES` and the checks.

The networks the losses train are built by :mod:`lazy_torchrl.modules` (:func:`~lazy_torchrl.modules.make_bpql_modules`,
:func:`~lazy_torchrl.modules.make_dcac_modules`).
"""

from .bpql import FIXED_ALPHA, TUNED_ALPHA_INIT, BPQLLoss, alpha_init_or_default
from .bpql_updater import BPQLUpdater, make_bpql_optimizer
from .dcac import DCACLoss, DCACUpdater, multistep_length, resample_trajectory
from .nonfinite import (
    NONFINITE_MODES,
    NONFINITE_SKIPPED,
    NONFINITE_STATE,
    NonFiniteError,
    all_finite,
    check_on_nonfinite,
    nonfinite_report,
    optimizer_grads,
)

__all__ = [
    "FIXED_ALPHA",
    "NONFINITE_MODES",
    "NONFINITE_SKIPPED",
    "NONFINITE_STATE",
    "TUNED_ALPHA_INIT",
    "BPQLLoss",
    "BPQLUpdater",
    "DCACLoss",
    "DCACUpdater",
    "NonFiniteError",
    "all_finite",
    "alpha_init_or_default",
    "check_on_nonfinite",
    "make_bpql_optimizer",
    "multistep_length",
    "nonfinite_report",
    "optimizer_grads",
    "resample_trajectory",
]
