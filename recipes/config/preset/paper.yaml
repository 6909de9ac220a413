# @package _global_
# The paper's protocol (Table 10, section 6): 1M frames, evaluation every 10k frames, official warm-up.
collector:
  total_frames: 1000000           # one million time-steps per run
  init_random_frames: 10000       # official BPQL code: 10000 uniform random frames
eval:
  every: 10000                    # evaluation cadence of the learning curves
  episodes: 10                    # more episodes for the reported returns
checkpoint:
  every: 50000                    # checkpoint cadence of long runs
loss:
  alpha_init: 0.2                 # Table 10's temperature: alpha starts at 0.2 and is tuned to loss.target_entropy
                                  # (-dim A, Table 10) unless loss.fixed_alpha=true (the defaults start at 1.0)
