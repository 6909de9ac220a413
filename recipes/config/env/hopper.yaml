# @package env
name: Hopper-v5                   # the paper used -v3: same 11-dim state, 3-dim action
kwargs: {}                        # keyword arguments of gymnasium.make
