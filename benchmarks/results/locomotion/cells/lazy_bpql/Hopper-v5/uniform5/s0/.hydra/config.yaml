delay:
  kind: uniform
  o_max: 5
  o_min: 0
  probs: null
  p: 0.5
  sequence: null
  transition: null
  agent_o_max: null
action_delay:
  kind: none
  a_max: 3
  a_min: 0
  probs: null
  p: 0.5
  sequence: null
  transition: null
collector:
  total_frames: 100000
  frames_per_batch: 1000
  num_workers: 2
  init_random_frames: 5000
  mode: null
  async: false
  sync_every: 50
optim:
  batch_size: 256
  utd_ratio: 1.0
  lr: 0.0003
  update_after: 1000
  gamma: 0.99
  target_eps: 0.995
  buffer_size: 1000000
  buffer_storage: history
  on_nonfinite: error
network:
  hidden:
  - 256
  - 256
loss:
  alpha_init: null
  fixed_alpha: false
  target_entropy: auto
eval:
  every: 10000
  episodes: 10
  max_steps: 1000
logger:
  backend: csv
  dir: ${hydra:runtime.output_dir}
  exp_name: null
  project: lazy_torchrl
checkpoint:
  every: 10000
  keep_policies: false
device: cpu
seed: 0
seeds: null
threads: 1
compile: false
precision: fp32
progress: false
resume: auto
delay_tag: ${delay.kind}${delay.o_max}
env:
  name: Hopper-v5
  kwargs: {}
algorithm: lazy_bpql
lazy:
  on_missing: null
  o_cap: null
  warmup: 1000
  quantile: 0.99
  margin: 1
