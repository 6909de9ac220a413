"""Losses and update steps: :class:`BPQLLoss` (beta critic on the undelayed state, actor on the
augmented state) and :func:`make_bpql_modules` (``bpql``); :class:`BPQLUpdater` (one full update
step, with the fast path: stacked critics, gradients written by hand) and
:func:`make_bpql_optimizer` (``bpql_updater``); DC/AC's :class:`DCACLoss` (state-value critic,
multi-step targets on resampled sub-trajectories), :class:`DCACUpdater`, :func:`make_dcac_modules`
and its pieces; :class:`NonFiniteError`, what the updaters raise for a NaN or inf loss or gradient
(``on_nonfinite="error"``).
"""

from ._modules import NonFiniteError
from .bpql import BPQLLoss, make_bpql_modules
from .bpql_updater import BPQLUpdater, make_bpql_optimizer
from .dcac import AgeOneHot, DCACLoss, DCACUpdater, make_dcac_modules, multistep_length, resample_trajectory

__all__ = [
    "AgeOneHot",
    "BPQLLoss",
    "BPQLUpdater",
    "DCACLoss",
    "DCACUpdater",
    "NonFiniteError",
    "make_bpql_modules",
    "make_bpql_optimizer",
    "make_dcac_modules",
    "multistep_length",
    "resample_trajectory",
]
