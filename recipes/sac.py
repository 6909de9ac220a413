"""SAC baselines of the paper: delay-free SAC, normal SAC, lazy-augmented SAC (``variant=``).

All three are plain SAC (actor and twin critics on the same input); they differ in what the
agent sees (``lazy_torchrl.training.SAC_VARIANTS``):

* ``variant=delay_free``: no delays, everything on ``"observation"`` (normalises the scores);
* ``variant=normal``: the naive agent of section 6.1 on the ordered stream, acting only on fresh
  states (no-ops otherwise) as if the delayed stream were Markov;
* ``variant=lazy_augmented``: actor and critics on the lazy augmented state (App. C.1).

    python recipes/sac.py                                  # delay-free SAC on InvertedPendulum-v5
    python recipes/sac.py variant=normal delay.o_max=10
    python recipes/sac.py variant=lazy_augmented env=halfcheetah preset=paper

Every shared config key is described in ``recipes/config/common.yaml``.
"""
from __future__ import annotations

import hydra
from omegaconf import DictConfig


@hydra.main(config_path="config", config_name="sac", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    from lazy_torchrl.training import make_envs, make_sac_variant_agent, sac_kwargs, sac_variant, setup, train

    run_config = setup(cfg)
    variant = sac_variant(cfg.variant)  # what the agent sees, when it acts

    # 1. Envs: the variant's stream (none for delay_free), collection workers and an eval env.
    train_env, eval_env = make_envs(cfg, variant.retiming, with_reward=variant.with_reward)

    # 2. Agent: SAC with actor and critics on the variant's state.
    #    (network sizes, temperature, discount, learning rate, target decay: sac_kwargs(cfg))
    agent = make_sac_variant_agent(variant, eval_env, **sac_kwargs(cfg))

    # 3. Train: acts (and stores frames) only where the variant's valid flag is set.
    delays = "no delays" if variant.retiming is None else f"{cfg.delay.kind} delays, o_max={cfg.delay.o_max}"
    return train(
        cfg, run_config, agent, train_env, eval_env,
        valid_key=variant.valid_key,
        title=f"SAC ({cfg.variant}), {cfg.env.name}, {delays}",
    )


if __name__ == "__main__":
    main()
