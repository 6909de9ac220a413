"""Losses and update steps: :class:`BPQLLoss` (beta critic on the undelayed state, actor on the
augmented state), :class:`BPQLUpdater` (one full update step), :func:`make_bpql_optimizer` and
:func:`make_bpql_modules`; DC/AC's :class:`DCACLoss` (state-value critic, multi-step targets on
resampled sub-trajectories), :class:`DCACUpdater`, :func:`make_dcac_modules` and its pieces;
:class:`NonFiniteError`, what the updaters raise for a NaN or inf loss or gradient
(``on_nonfinite="error"``).
"""
from .bpql import BPQLLoss, BPQLUpdater, make_bpql_modules, make_bpql_optimizer
from .dcac import AgeOneHot, DCACLoss, DCACUpdater, make_dcac_modules, multistep_length, resample_trajectory
from ._modules import NonFiniteError

__all__ = [
    "BPQLLoss", "BPQLUpdater", "make_bpql_modules", "make_bpql_optimizer",
    "NonFiniteError",
    "AgeOneHot", "DCACLoss", "DCACUpdater", "make_dcac_modules", "multistep_length", "resample_trajectory",
]
