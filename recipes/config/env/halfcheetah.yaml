# @package env
name: HalfCheetah-v5              # the paper used -v3: same 17-dim state, 6-dim action
kwargs: {}                        # nothing to set: v5's defaults are v3's (model, frame_skip 5, ctrl cost 0.1, reset noise 0.1)
