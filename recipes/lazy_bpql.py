"""Lazy-BPQL: the lazy agent under random observation delays, trained with BPQL (Algorithm 1).

The agent uses every state exactly ``delay.o_max`` steps after it was generated
(``LazyRetiming``), which makes the random-delay env a constant-delay one; BPQL then trains an
actor on the augmented state ``x_t = (s_{t-o_max}, a_{t-o_max}, ..., a_{t-1})`` and twin beta
critics on the true state ``s_t``.

    python recipes/lazy_bpql.py                                   # InvertedPendulum-v5, uniform delays <= 5
    python recipes/lazy_bpql.py preset=constant_delay             # BPQL under a constant delay of o_max
    python recipes/lazy_bpql.py env=halfcheetah delay.o_max=10 preset=paper seed=1
    python recipes/lazy_bpql.py delay.agent_o_max=auto lazy.o_cap=10 lazy.on_missing=hold   # the bound estimated
    python recipes/lazy_bpql.py resume=true hydra.run.dir=<run folder>   # continue a killed run
    python recipes/lazy_bpql.py action_delay.kind=uniform action_delay.a_max=3   # also random action delays <= 3
    python recipes/lazy_bpql.py seeds=[0,1,2]      # three seeds in one process (sync), in multirun/lazy_bpql/<task>/<delay>/s<seed>

Under action delays ``LazyActuation`` applies every action exactly ``a_max`` steps after it was
sent; the agent acts on ``x_t = (s_{t-o_max}, a_{t-o_max-a_max}, ..., a_{t-1})`` and BPQL learns
from the stream of the constant total delay ``o_max + a_max``, pairing every action with the
state it is applied at (``docs/action_delays.md``).

Every config key is described in ``recipes/config/common.yaml`` (shared by all recipes).
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from lazy_torchrl.agents import spec_of
from lazy_torchrl.collectors import make_collector
from lazy_torchrl.data import make_replay_buffer
from recipe_utils import (
    buffer_kwargs,
    collector_kwargs,
    finished,
    learning_keys,
    make_envs,
    make_trainer,
    run,
    run_seeds,
    sac_kwargs,
    seeds_of,
    setup,
)


@hydra.main(config_path="config", config_name="lazy_bpql", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    if seeds_of(cfg) is not None:  # seeds=[...]: each seed's run built below, trained together in this process
        return run_seeds(cfg, build)
    run_config = setup(cfg)
    if (summary := finished(cfg, run_config)) is not None:  # resume=true|auto on a finished run: nothing to build
        return summary
    trainer, _ = build(cfg, run_config)
    return run(trainer, cfg)


def build(cfg: DictConfig, run_config: dict):
    """One run's envs, agent, replay buffer, collector and trainer; ``(trainer, agent)``."""
    spec = spec_of(run_config)  # lazy_bpql: acts on ("lazy", ...), reads the `lazy` group, action delays

    # 1. Envs: GymEnv -> RandomDelay -> LazyRetiming, for collection (overlap, the default: a factory the
    #    collector's process builds; sync: ParallelEnv workers) and once for evaluation: every state
    #    used exactly o_max steps after it was generated (the `lazy` keys:
    #    an estimated bound, held states). Under action delays LazyActuation comes first, and the env
    #    also writes the total-delay stream ("total", ...).
    train_env, eval_env = make_envs(cfg, spec)
    learn = learning_keys(cfg)  # what the loss learns from: the lazy stream, or the total-delay one

    # 2. Agent: actor pi(a | x) on ("lazy", "augmented"), twin beta critics Q(s, a) on "observation",
    #    BPQLLoss and BPQLUpdater (losses, gradients, Adam, target update in one step).
    #    (network sizes, temperature, discount, learning rate, target decay: sac_kwargs(cfg))
    agent = spec.build(
        eval_env, loss_actor_key=learn["augmented"], stored_action_key=learn["action"], **sac_kwargs(cfg)
    )

    # 3. Replay buffer: only frames whose learned-from state is valid, only the loss's keys (with the
    #    applied action under action delays: agent.prepare).
    replay_buffer = make_replay_buffer(
        agent.buffer_keys, valid_key=learn["valid"], prepare=agent.prepare, env=eval_env, **buffer_kwargs(cfg)
    )

    # 4. Collector: acts with the actor (no-ops while not valid, random warm-up); overlap: in a process of
    #    its own during the updates, one batch behind (the trainer stores its batches); sync: writes the buffer.
    collector = make_collector(
        train_env, agent.policy, replay_buffer, valid_key=spec.valid_key, **collector_kwargs(cfg)
    )

    # 5. Trainer: utd_ratio updates per stored frame, evaluation, logs, checkpoints, policy.pt.
    trainer = make_trainer(
        cfg, run_config, spec, agent=agent, collector=collector, replay_buffer=replay_buffer, eval_env=eval_env
    )
    return trainer, agent


if __name__ == "__main__":
    main()
