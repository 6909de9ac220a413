"""The algorithms as agents: an acting policy, an update step and checkpoint state, for the trainer.

* :class:`Agent` (``agent``): what the trainer drives; :func:`store_action`, :func:`resolve_device`;
* ``sac``: :func:`make_sac_agent` (BPQL, and plain SAC when the actor and the critics read the
  same key) and the paper's SAC baselines (:data:`SAC_VARIANTS`, :func:`sac_variant`,
  :func:`make_sac_variant_agent`);
* ``delayed_sac``: :func:`make_delayed_sac_agent` (SAC on true states acting through a learned
  forward model, :class:`DelayedSACAgent`);
* ``dcac_agent``: :func:`make_dcac_agent` (DC/AC on windows of frames, :class:`DCACAgent`);
* ``registry``: every algorithm the recipes train, by name (:data:`ALGORITHMS`, :func:`agent_spec`,
  :func:`spec_of`): the stream it acts on, its valid key, its own config keys and its agent builder
  (an :class:`AgentSpec`).
"""

from .agent import Agent, resolve_device, store_action
from .dcac_agent import DCACAgent, make_dcac_agent
from .delayed_sac import DelayedSACAgent, make_delayed_sac_agent
from .registry import ALGORITHMS, RECIPES, AgentSpec, agent_spec, recipe_of, spec_of
from .sac import SAC_VARIANTS, SACVariant, make_sac_agent, make_sac_variant_agent, sac_variant

__all__ = [
    "ALGORITHMS",
    "RECIPES",
    "SAC_VARIANTS",
    "Agent",
    "AgentSpec",
    "DCACAgent",
    "DelayedSACAgent",
    "SACVariant",
    "agent_spec",
    "make_dcac_agent",
    "make_delayed_sac_agent",
    "make_sac_agent",
    "make_sac_variant_agent",
    "recipe_of",
    "resolve_device",
    "sac_variant",
    "spec_of",
    "store_action",
]
