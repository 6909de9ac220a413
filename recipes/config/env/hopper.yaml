# @package env
name: Hopper-v5                   # the paper used -v3: same 11-dim state, 3-dim action
kwargs: {}                        # nothing to set: v5's defaults are v3's (model, frame_skip 4, reset noise 5e-3, healthy ranges)
