# @package env
name: InvertedPendulum-v5         # Gymnasium id; the paper used -v2 (same 4-dim state, 1-dim action)
kwargs: {}                        # nothing to set: v5's defaults are v2's (model, frame_skip 2, reset noise 0.01)
