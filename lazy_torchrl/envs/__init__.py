"""Small envs that make delay semantics visible (:class:`StepCountingEnv`)."""

from .counting import StepCountingEnv

__all__ = ["StepCountingEnv"]
