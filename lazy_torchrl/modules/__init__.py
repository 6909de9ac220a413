"""Networks beyond TorchRL's own: the learned forward model of delayed-SAC and its acting policy.

* :class:`ForwardModel`: ``f(s, a) → s'`` (an MLP on the state change, normalized), with
  :meth:`ForwardModel.rollout` through a sequence of actions;
* :class:`ModelRolloutPolicy`: parses a re-timed augmented vector, predicts the current state and
  runs an actor trained on true states.
"""

from .forward_model import STREAM_LAYOUTS, ForwardModel, ModelRolloutPolicy

__all__ = ["STREAM_LAYOUTS", "ForwardModel", "ModelRolloutPolicy"]
