"""Delayed-SAC: SAC on true states, acting on states predicted by a learned forward model.

The baseline of the paper's section 6.1 (delayed-Q of Derman et al., 2021, adapted to continuous
control by Kim et al., 2023). A forward model ``f(s, a) → s'`` learns from true transitions; to
act, the agent rolls it from the re-timed (delayed) state through the actions taken since that
state and feeds the predicted current state to a SAC actor trained on true states.
``retiming=ordered`` (default) vs ``retiming=unordered`` is the paper's Appendix C.3 ablation.

    python recipes/delayed_sac.py                                 # InvertedPendulum-v5, uniform delays <= 5
    python recipes/delayed_sac.py retiming=unordered delay.o_max=10   # the unordered agent of App. C.3
    python recipes/delayed_sac.py env=halfcheetah delay.o_max=10 preset=paper seed=1
    python recipes/delayed_sac.py resume=true hydra.run.dir=<run folder>   # continue a killed run

Every shared config key is described in ``recipes/config/common.yaml``.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from lazy_torchrl.agents import spec_of
from lazy_torchrl.collectors import make_collector
from lazy_torchrl.data import make_replay_buffer
from recipe_utils import buffer_kwargs, collector_kwargs, finished, make_envs, make_trainer, run, sac_kwargs, setup


@hydra.main(config_path="config", config_name="delayed_sac", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    run_config = setup(cfg)
    if (summary := finished(cfg, run_config)) is not None:  # resume=true|auto on a finished run: nothing to build
        return summary
    spec = spec_of(run_config)  # delayed_sac_<retiming>: the stream the model rolls forward from

    # 1. Envs: GymEnv -> RandomDelay -> the chosen re-timer (ordered: states used in generation
    #    order), for collection (overlap, the default: built in the collector's process; sync:
    #    ParallelEnv workers) and once for evaluation.
    train_env, eval_env = make_envs(cfg, spec)

    # 2. Agent: SAC (actor and twin critics) on the true "observation", a forward model trained on
    #    true transitions (the `model` keys: spec.agent_kwargs), and a policy acting on the model's
    #    prediction of the current state.
    #    (network sizes, temperature, discount, learning rate, target decay: sac_kwargs(cfg))
    agent = spec.build(eval_env, **spec.agent_kwargs(run_config), **sac_kwargs(cfg))

    # 3. Replay buffer: valid frames, the keys of SAC and of the model (true transitions).
    replay_buffer = make_replay_buffer(agent.buffer_keys, valid_key=spec.valid_key, env=eval_env, **buffer_kwargs(cfg))

    # 4. Collector: acts with the model-predicting policy (no-ops while not valid, random warm-up;
    #    overlap: in a process of its own during the updates, one batch behind, model and actor).
    collector = make_collector(
        train_env, agent.policy, replay_buffer, valid_key=spec.valid_key, **collector_kwargs(cfg)
    )

    # 5. Trainer: each update is one SAC step and one forward-model step (agent.step), evaluation,
    #    logs, checkpoints, policy.pt.
    trainer = make_trainer(
        cfg, run_config, spec, agent=agent, collector=collector, replay_buffer=replay_buffer, eval_env=eval_env
    )
    return run(trainer, cfg)


if __name__ == "__main__":
    main()
