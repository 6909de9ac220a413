"""Networks and policies beyond TorchRL's own.

* :func:`make_bpql_modules` and :func:`make_dcac_modules` (``actors``): the actor and critic
  networks of BPQL / SAC and of DC/AC (with :class:`AgeOneHot`, DC/AC's age encoding);
* :class:`ForwardModel`: ``f(s, a) → s'`` (an MLP on the state change, normalized), with
  :meth:`ForwardModel.rollout` through a sequence of actions;
* :class:`ModelRolloutPolicy`: parses a re-timed augmented vector, predicts the current state and
  runs an actor trained on true states (delayed-SAC's acting policy);
* :class:`WarmupPolicy` (``warmup``): no-ops while the re-timed state is not valid, random actions
  while asked, around any acting policy.
"""

from .actors import AgeOneHot, make_bpql_modules, make_dcac_modules
from .forward_model import STREAM_LAYOUTS, ForwardModel, ModelRolloutPolicy
from .warmup import WarmupPolicy

__all__ = [
    "STREAM_LAYOUTS",
    "AgeOneHot",
    "ForwardModel",
    "ModelRolloutPolicy",
    "WarmupPolicy",
    "make_bpql_modules",
    "make_dcac_modules",
]
