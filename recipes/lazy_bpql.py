"""Lazy-BPQL: the lazy agent under random observation delays, trained with BPQL (Algorithm 1).

The agent uses every state exactly ``delay.o_max`` steps after it was generated
(``LazyRetiming``), which makes the random-delay env a constant-delay one; BPQL then trains an
actor on the augmented state ``x_t = (s_{t-o_max}, a_{t-o_max}, ..., a_{t-1})`` and twin beta
critics on the true state ``s_t``.

    python recipes/lazy_bpql.py                                   # InvertedPendulum-v5, uniform delays <= 5
    python recipes/lazy_bpql.py delay.kind=constant               # BPQL under a constant delay of o_max
    python recipes/lazy_bpql.py env=halfcheetah delay.o_max=10 preset=paper seed=1
    python recipes/lazy_bpql.py resume=true hydra.run.dir=<run folder>   # continue a killed run

Every config key is described in ``recipes/config/lazy_bpql.yaml``.
"""
from __future__ import annotations

import hydra
from omegaconf import DictConfig, OmegaConf


@hydra.main(config_path="config", config_name="lazy_bpql", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    import torch

    from lazy_torchrl.training import (
        OffPolicyTrainer,
        make_env,
        make_logger,
        make_parallel_env,
        make_sac_agent,
        trainer_config,
    )

    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)  # network initialisation and the in-process eval env's delays
    run_config = OmegaConf.to_container(cfg, resolve=True)
    delay = run_config["delay"]

    # 1. Envs: collection in ParallelEnv workers and a separate evaluation env, same random delays.
    train_env = make_parallel_env(
        cfg.collector.num_workers, cfg.env.name, run_config["env"]["kwargs"], delay, "lazy", num_threads=cfg.threads
    )
    eval_env = make_env(cfg.env.name, run_config["env"]["kwargs"], delay, "lazy")

    # 2. Agent: actor pi(a | x) on ("lazy", "augmented"), twin beta critics Q(s, a) on "observation".
    agent = make_sac_agent(
        eval_env,
        actor_key=("lazy", "augmented"),
        critic_key="observation",
        hidden=cfg.network.hidden,
        alpha_init=cfg.loss.alpha_init,
        fixed_alpha=cfg.loss.fixed_alpha,
        target_entropy=cfg.loss.target_entropy,
        gamma=cfg.optim.gamma,
        lr=cfg.optim.lr,
        target_eps=cfg.optim.target_eps,
        compile=cfg.compile,
    )

    # 3. Train: collect, store valid frames, update, evaluate, checkpoint.
    trainer = OffPolicyTrainer(
        trainer_config(cfg),
        train_env,
        eval_env,
        agent.policy,
        agent,
        agent.buffer_keys,
        cfg.logger.dir,
        valid_key=("lazy", "valid"),
        logger=make_logger(cfg.logger.backend, cfg.logger.dir, cfg.logger.project),
        run_config=run_config,
        title=f"lazy-BPQL, {cfg.env.name}, {cfg.delay.kind} delays, o_max={cfg.delay.o_max}",
        progress=cfg.progress,
    )
    summary = trainer.train(resume=cfg.resume)
    eval_env.close()
    print(
        f"final evaluation return {summary['final_eval_return']:.1f} ± {summary['final_eval_return_std']:.1f} "
        f"after {summary['frames']} frames, {summary['updates']} updates, {summary['wall_time_s']:.0f} s "
        f"-> {cfg.logger.dir}"
    )
    return summary


if __name__ == "__main__":
    main()
