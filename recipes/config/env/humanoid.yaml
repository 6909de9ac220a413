# @package env
name: Humanoid-v5                 # the paper used -v3 (376-dim state); v5 drops the worldbody's
                                  # zero-valued entries, 348 dims: same information, smaller input
kwargs: {}                        # keyword arguments of gymnasium.make
