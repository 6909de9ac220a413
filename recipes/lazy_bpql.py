"""Lazy-BPQL: the lazy agent under random observation delays, trained with BPQL (Algorithm 1).

The agent uses every state exactly ``delay.o_max`` steps after it was generated
(``LazyRetiming``), which makes the random-delay env a constant-delay one; BPQL then trains an
actor on the augmented state ``x_t = (s_{t-o_max}, a_{t-o_max}, ..., a_{t-1})`` and twin beta
critics on the true state ``s_t``.

    python recipes/lazy_bpql.py                                   # InvertedPendulum-v5, uniform delays <= 5
    python recipes/lazy_bpql.py preset=constant_delay             # BPQL under a constant delay of o_max
    python recipes/lazy_bpql.py env=halfcheetah delay.o_max=10 preset=paper seed=1
    python recipes/lazy_bpql.py resume=true hydra.run.dir=<run folder>   # continue a killed run

Every config key is described in ``recipes/config/common.yaml`` (shared by all recipes).
"""
from __future__ import annotations

import hydra
from omegaconf import DictConfig


@hydra.main(config_path="config", config_name="lazy_bpql", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    from lazy_torchrl.training import make_envs, make_sac_agent, sac_kwargs, setup, train

    run_config = setup(cfg)

    # 1. Envs: collection in ParallelEnv workers and a separate evaluation env, same random delays,
    #    seen by the lazy agent: every state used exactly o_max steps after it was generated.
    train_env, eval_env = make_envs(cfg, "lazy")

    # 2. Agent: actor pi(a | x) on ("lazy", "augmented"), twin beta critics Q(s, a) on "observation".
    #    (network sizes, temperature, discount, learning rate, target decay: sac_kwargs(cfg))
    agent = make_sac_agent(eval_env, actor_key=("lazy", "augmented"), critic_key="observation", **sac_kwargs(cfg))

    # 3. Train: collect, store valid frames, update, evaluate, checkpoint.
    return train(
        cfg, run_config, agent, train_env, eval_env,
        valid_key=("lazy", "valid"),
        title=f"lazy-BPQL, {cfg.env.name}, {cfg.delay.kind} delays, o_max={cfg.delay.o_max}",
    )


if __name__ == "__main__":
    main()
