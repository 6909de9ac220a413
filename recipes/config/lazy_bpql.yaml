# Lazy-BPQL (the paper's Algorithm 1): the lazy agent under random delays, trained with BPQL.
# `python recipes/lazy_bpql.py` runs this default: InvertedPendulum-v5, uniform delays up to 5.
# Paper settings: `python recipes/lazy_bpql.py env=halfcheetah delay.o_max=10 preset=paper seed=1`.
# BPQL under a constant delay (the paper's "BPQL (constant-delay)" rows): `preset=constant_delay`
# (with the paper's budget: `preset=[paper,constant_delay]`).
# An unknown bound: `delay.agent_o_max=auto lazy.o_cap=30 lazy.on_missing=hold`; a bound below the delays'
# with lost states held: `delay.o_max=30 delay.agent_o_max=10 lazy.on_missing=hold` (benchmarks/unknown_bound.py).
# Every shared key is described in common.yaml.
defaults:
  - lazy_bpql_schema            # the types of every key (recipes/config_schema.py): a typo or a wrong type fails at once
  - common                        # the shared keys (common.yaml)
  - env: inverted_pendulum        # which task (recipes/config/env/*.yaml)
  - _self_
  - optional preset: null         # `preset=paper`, `preset=constant_delay` (recipes/config/preset/)

algorithm: lazy_bpql              # names the run (logger.exp_name); BPQL under a constant delay is lazy_bpql with delay.kind=constant

lazy:                             # the lazy agent (LazyRetiming); its bound is delay.agent_o_max (null: delay.o_max; a
                                  # number: >= delay.o_max unless on_missing=hold; auto: estimated from the delays of a
                                  # `warmup`-step calibration rollout, needs o_cap)
  on_missing: null                # a state not arrived by its use (lost, or later than the bound): error | hold (reuse the
                                  # last used state, flagged in (lazy, missing), counted in summary.json's held_steps) |
                                  # null: hold with agent_o_max=auto (an estimated bound survives the tail), else error;
                                  # predict needs a forward model (Python API)
  o_cap: null                     # with delay.agent_o_max=auto: the largest bound, which sizes the augmented vector (required)
  warmup: 1000                    # with agent_o_max=auto: the steps of random actions, on one env before training (not
                                  # counted in the frames), whose delays the estimate counts; every env then uses it
  quantile: 0.99                  # with agent_o_max=auto: the estimate is this quantile of those delays ...
  margin: 1                       # ... plus this many steps, at most o_cap
