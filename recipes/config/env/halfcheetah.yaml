# @package env
name: HalfCheetah-v5              # the paper used -v3: same 17-dim state, 6-dim action
kwargs: {}                        # keyword arguments of gymnasium.make
