# SAC baselines (recipes/sac.py): `variant=delay_free | normal | lazy_augmented`.
# Every shared key is described in common.yaml; `delay` is unused by `variant=delay_free`.
defaults:
  - sac_schema                  # the types of every key (recipes/config_schema.py): a typo or a wrong type fails at once
  - common                        # the shared keys (common.yaml)
  - env: inverted_pendulum        # which task (recipes/config/env/*.yaml)
  - _self_
  - optional preset: null         # `preset=paper`: the paper's 1M-frame budget (recipes/config/preset/)

algorithm: sac_${variant}         # names the run (logger.exp_name): sac_delay_free, sac_normal, sac_lazy_augmented

variant: delay_free               # delay_free: no delays | normal: naive agent on the ordered stream | lazy_augmented: SAC on the lazy augmented state
