# Delayed-SAC (delayed-Q adapted to continuous control): SAC on true states, acting on the state
# a learned forward model predicts from the re-timed state and the actions taken since.
# `python recipes/delayed_sac.py` runs this default: InvertedPendulum-v5, uniform delays up to 5.
# Paper settings: `python recipes/delayed_sac.py env=halfcheetah delay.o_max=10 preset=paper seed=1`.
# The Appendix C.3 ablation: `retiming=ordered` vs `retiming=unordered` (InvertedPendulum, o_max 10, 20).
# Every shared key is described in common.yaml.
defaults:
  - delayed_sac_schema          # the types of every key (recipes/config_schema.py): a typo or a wrong type fails at once
  - common                        # the shared keys (common.yaml)
  - env: inverted_pendulum        # which task (recipes/config/env/*.yaml)
  - _self_
  - optional preset: null         # `preset=paper` (recipes/config/preset/)

algorithm: delayed_sac_${retiming}  # names the run (logger.exp_name): delayed_sac_ordered, delayed_sac_unordered, delayed_sac_lazy

retiming: ordered                 # ordered | unordered | lazy: which re-timed state the model rolls forward from

unordered:                        # retiming=unordered only: what the agent knows of a state (the paper leaves it open)
  informed: false                 # false: the k-th state used is taken to be s_(k-1) (the age t-(k-1) and the
                                  # actions since then; wrong when arrivals are scrambled: cause and effect break);
                                  # true: each state's generation index is known (its true age, the exact actions)

model:
  hidden: ${network.hidden}       # hidden sizes of the forward model f(s, a) -> s' (default: the SAC networks', 256-256)
  lr: 3.0e-4                      # Adam learning rate of the model (one model step per SAC step, same batch)
  normalize: true                 # standardize model inputs and predicted state changes with running data statistics
