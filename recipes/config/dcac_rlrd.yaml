# DC/AC in rlrd's setting (rmst/rlrd's random-delay wrapper and trajectory memory): recipes/dcac.py on the
# newest stream with the three settings of rlrd that recipes/dcac.py's defaults leave out. Each is one
# override, to put our default back: dcac.full_windows=false, action_delay.kind=none, dcac.delayed_done=false.
# `python recipes/dcac_rlrd.py delay.o_max=10` (or `python recipes/train.py algo=dcac_rlrd delay.o_max=10`).
# Every key is DC/AC's (dcac.yaml) or shared (common.yaml).
defaults:
  - dcac                          # DC/AC's config (its schema, common.yaml, env, preset)
  - _self_

algorithm: dcac_rlrd              # names the run (logger.exp_name) and its sweep folders

dcac:
  retiming: newest                # rlrd's observation model: the newest-generated state that has arrived
  full_windows: true              # rlrd keeps a window only once it holds K transitions, and clears it at every episode end
  delayed_done: true              # rlrd's done travels with the state: the episode ends when the stream shows the terminal state

action_delay:                     # rlrd's default action delay: an action sent at step t is applied at t+1 or t+2
  kind: uniform                   # uniform on a_min..a_max (rlrd: act_delay_range=range(0, 2), applied one step later)
  a_min: 1                        # at least one step: rlrd steps the env before the brain's new action can arrive
  a_max: 2                        # at most two; the re-timer's action slots cover delay.o_max + a_max actions (rlrd's buffer)
  # each state carries the action age beta of the action that produced it (rlrd's act_delay): the augmented
  # state is [s, slots, age, beta] and DC/AC reads the total delay age + beta (rlrd's obs_del + act_del)
