"""DC/AC: the delay-correcting actor-critic of Bouteiller et al. (ICLR 2021), a baseline of section 6.1.

The agent sees, by default, rlrd's observation model (``dcac.retiming=newest``: the newest-generated
state that has arrived, with the actions taken since and the age; the rewards of the states it
skips are summed), or the ordered or unordered stream; a state-value critic V(x) is trained with a multi-step
target on sub-trajectories of o_max frames whose actions are resampled from the current policy
(partial trajectory resampling), and the actor through the same resampled estimate. See
``lazy_torchrl/objectives/dcac.py`` for the algorithm and its mapping to the authors' code (rlrd).

    python recipes/dcac.py                                        # InvertedPendulum-v5, uniform delays <= 5
    python recipes/dcac.py dcac.retiming=ordered                  # on the ordered stream instead
    python recipes/dcac.py loss.fixed_alpha=false loss.alpha_init=1.0   # tune the temperature to -|A|
    python recipes/dcac.py env=halfcheetah delay.o_max=10 preset=paper seed=1
    python recipes/dcac_rlrd.py delay.o_max=10                    # rlrd's setting: full windows, action delay, delayed done
    python recipes/dcac.py resume=true hydra.run.dir=<run folder>      # continue a killed run

Every shared config key is described in ``recipes/config/common.yaml``; DC/AC's own under ``dcac``
in ``recipes/config/dcac.yaml``.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from lazy_torchrl.agents import spec_of
from lazy_torchrl.collectors import make_collector
from lazy_torchrl.data import make_replay_buffer
from recipe_utils import buffer_kwargs, collector_kwargs, finished, make_envs, make_trainer, run, sac_kwargs, setup


@hydra.main(config_path="config", config_name="dcac", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    run_config = setup(cfg)
    if (summary := finished(cfg, run_config)) is not None:  # resume=true|auto on a finished run: nothing to build
        return summary
    spec = spec_of(run_config)  # dcac_<dcac.retiming> (or dcac_rlrd): the stream DC/AC sees
    if cfg.dcac.retiming != spec.retiming:
        raise ValueError(
            f"dcac.retiming={cfg.dcac.retiming!r}: algorithm {spec.name!r} acts on the {spec.retiming!r} stream"
        )

    # 1. Envs: GymEnv -> RandomDelay -> the dcac.retiming re-timer (which also passes on the reward
    #    of the used state), for collection (overlap, the default: built in the collector's process;
    #    sync: ParallelEnv workers) and once for evaluation; with
    #    action_delay a RandomActionDelay, with dcac.delayed_done the episode ending when the stream
    #    shows the terminal state (lazy_torchrl.transforms.delayed_done).
    train_env, eval_env = make_envs(cfg, spec)

    # 2. Agent: actor pi(a | x) and twin state-value critics V(x) on the augmented state only,
    #    trained on windows of o_max consecutive frames with resampled actions (the `dcac` keys:
    #    spec.agent_kwargs).
    #    (network sizes, temperature, discount, learning rate, target decay: sac_kwargs(cfg))
    agent = spec.build(eval_env, **spec.agent_kwargs(run_config), **sac_kwargs(cfg))

    # 3. Replay buffer: valid frames with their episode id, sampled as windows of o_max
    #    consecutive frames of one episode (agent.sampler, a WindowSampler).
    replay_buffer = make_replay_buffer(
        agent.buffer_keys,
        valid_key=spec.valid_key,
        sampler=agent.sampler,
        slice_len=agent.slice_len,
        env=eval_env,
        **buffer_kwargs(cfg),
    )

    # 4. Collector: acts with the actor (no-ops while not valid, random warm-up); overlap: in a process of
    #    its own during the updates, one batch behind (the trainer stores its batches); sync: writes the buffer.
    collector = make_collector(
        train_env, agent.policy, replay_buffer, valid_key=spec.valid_key, **collector_kwargs(cfg)
    )

    # 5. Trainer: utd_ratio window updates per stored frame, evaluation, logs, checkpoints, policy.pt.
    trainer = make_trainer(
        cfg, run_config, spec, agent=agent, collector=collector, replay_buffer=replay_buffer, eval_env=eval_env
    )
    return run(trainer, cfg)


if __name__ == "__main__":
    main()
