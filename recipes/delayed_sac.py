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


@hydra.main(config_path="config", config_name="delayed_sac", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    from lazy_torchrl.training import make_delayed_sac_agent, make_envs, sac_kwargs, setup, train

    run_config = setup(cfg)

    # 1. Envs: collection in ParallelEnv workers and a separate evaluation env, same random delays,
    #    seen through the chosen re-timer (ordered: states used in generation order).
    train_env, eval_env = make_envs(cfg, cfg.retiming)

    # 2. Agent: SAC (actor and twin critics) on the true "observation", a forward model trained on
    #    true transitions, and a policy acting on the model's prediction of the current state.
    #    (network sizes, temperature, discount, learning rate, target decay: sac_kwargs(cfg))
    agent = make_delayed_sac_agent(
        eval_env,
        retiming=cfg.retiming,
        model_hidden=list(cfg.model.hidden),
        model_lr=float(cfg.model.lr),
        model_normalize=bool(cfg.model.normalize),
        **sac_kwargs(cfg),
    )

    # 3. Train: collect, store valid frames, one SAC and one model update per step, evaluate, checkpoint.
    return train(
        cfg, run_config, agent, train_env, eval_env,
        valid_key=(cfg.retiming, "valid"),
        title=f"delayed-SAC ({cfg.retiming}), {cfg.env.name}, {cfg.delay.kind} delays, o_max={cfg.delay.o_max}",
    )


if __name__ == "__main__":
    main()
