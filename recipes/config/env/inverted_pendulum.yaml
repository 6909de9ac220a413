# @package env
name: InvertedPendulum-v5         # Gymnasium id; the paper used -v2 (same 4-dim state, 1-dim action)
kwargs: {}                        # keyword arguments of gymnasium.make
