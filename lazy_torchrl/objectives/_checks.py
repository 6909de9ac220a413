"""Argument checks shared by the losses and updaters (``bpql``, ``bpql_updater``, ``dcac``) and the
actor/critic factories (:mod:`lazy_torchrl.modules.actors`): real numbers and counts."""

from __future__ import annotations

from numbers import Real

__all__ = ["is_count", "is_real"]


def is_real(value) -> bool:
    """A real number, not a bool."""
    return isinstance(value, Real) and not isinstance(value, bool)


def is_count(value, minimum: int) -> bool:
    """An int (not a bool) of at least ``minimum``."""
    return isinstance(value, int) and not isinstance(value, bool) and value >= minimum
