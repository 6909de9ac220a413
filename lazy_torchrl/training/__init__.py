"""Factories and the training loop shared by the recipes (``recipes/*.py``) and their tests."""
from .envs import DELAY_KINDS, RETIMERS, make_delay, make_env, make_parallel_env

__all__ = ["DELAY_KINDS", "RETIMERS", "make_delay", "make_env", "make_parallel_env"]
