# DC/AC (Bouteiller et al., ICLR 2021): state-value critic on the augmented state, multi-step
# targets on sub-trajectories of o_max frames whose actions are resampled from the current policy.
# `python recipes/dcac.py` runs this default: InvertedPendulum-v5, uniform delays up to 5.
# Paper settings: `python recipes/dcac.py env=halfcheetah delay.o_max=10 preset=paper seed=1`.
# Every shared key is described in common.yaml.
defaults:
  - dcac_schema                 # the types of every key (recipes/config_schema.py): a typo or a wrong type fails at once
  - common                        # the shared keys (common.yaml)
  - env: inverted_pendulum        # which task (recipes/config/env/*.yaml)
  - _self_
  - optional preset: null         # `preset=paper` (recipes/config/preset/)

algorithm: dcac_${dcac.retiming}  # names the run (logger.exp_name): dcac_newest, dcac_ordered, dcac_unordered

loss:
  alpha_init: 0.2                 # DC/AC's temperature (rlrd: entropy_scale 1 with reward_scale 5, the same objective)
  fixed_alpha: true               # rlrd keeps it fixed; false tunes it to loss.target_entropy (-|A|) as lazy-BPQL does

dcac:
  retiming: newest                # newest | ordered | unordered: the stream DC/AC sees (newest: rlrd's observation model,
                                  # the newest-generated state that has arrived, the rewards of skipped states summed)
  actor_weight: 0.2               # rlrd's loss_alpha: total loss = w * actor loss + (1 - w) * critic loss
  reward_scale: 1.0               # multiplies the stream's rewards in the critic target (rlrd: 5, with alpha 1)
  age_one_hot: true               # feed the age one-hot encoded (as rlrd encodes its delays) instead of as a number
  full_windows: false             # true: only full windows of K frames of one episode (rlrd's trajectory memory, cleared
                                  # at every episode end); false: every stored frame starts a window, masked at its end
  delayed_done: false             # true: the episode ends when the stream shows the terminal state (rlrd: `done` travels
                                  # with the state); false: at the env's own termination
