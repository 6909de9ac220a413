# One entry point for every algorithm (recipes/train.py), for sweeps: `algo=<name>` picks the algorithm,
# with its recipe's config (recipes/config/algo/*.yaml; the recipe's own keys, e.g. variant, stay overridable).
# `python recipes/train.py -m algo=lazy_bpql,bpql_constant env=halfcheetah delay.o_max=5 seed=0,1,2` runs six runs
# into multirun/<algorithm>/<task>/<delay>/s<seed> (common.yaml's hydra.sweep); docs/sweeps.md has the launchers.
# Every shared key is described in common.yaml.
defaults:
  - algo: lazy_bpql               # lazy_bpql | bpql_constant | sac_delay_free | sac_normal | sac_lazy_augmented |
                                  # delayed_sac_ordered | delayed_sac_unordered | dcac_newest | dcac_ordered | dcac_unordered |
                                  # dcac_rlrd (DC/AC in rlrd's setting: algo/dcac_rlrd.yaml)
  - _self_

resume: auto                      # sweeps skip finished runs and continue killed ones (common.yaml: resume)
