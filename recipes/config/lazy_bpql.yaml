# Lazy-BPQL (the paper's Algorithm 1): the lazy agent under random delays, trained with BPQL.
# `python recipes/lazy_bpql.py` runs this default: InvertedPendulum-v5, uniform delays up to 5.
# Paper settings: `python recipes/lazy_bpql.py env=halfcheetah delay.o_max=10 preset=paper seed=1`.
# BPQL under a constant delay (the paper's "BPQL (constant-delay)" rows): `preset=constant_delay`
# (with the paper's budget: `preset=[paper,constant_delay]`).
# Every shared key is described in common.yaml.
defaults:
  - common                        # the shared keys (common.yaml)
  - env: inverted_pendulum        # which task (recipes/config/env/*.yaml)
  - _self_
  - optional preset: null         # `preset=paper`, `preset=constant_delay` (recipes/config/preset/)

algorithm: lazy_bpql              # names the run (logger.exp_name); BPQL under a constant delay is lazy_bpql with delay.kind=constant
