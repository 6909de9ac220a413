# @package _global_
# DC/AC in rlrd's setting (full windows, actions applied 1-2 steps late, DC/AC reading each state's total
# delay age + beta, delayed done): recipes/dcac_rlrd.py.
defaults:
  - /dcac_rlrd                    # the recipe's config (dcac.yaml with rlrd's settings)
  - _self_
