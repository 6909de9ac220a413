# The keys every recipe shares (lazy_bpql, sac, delayed_sac, dcac): the task, the delay model,
# collection, optimisation, evaluation, logging and checkpoints. A recipe's own config lists
# `common` first in its defaults and adds its own keys. Paper hyperparameters (Table 10) are the
# defaults; `preset=paper` sets the paper's 1M-frame protocol.
delay:
  kind: uniform                   # uniform | constant | categorical | geometric | trace | markov
  o_max: 5                        # maximum observation delay; the lazy agent's constant delay
  o_min: 0                        # smallest delay of `uniform`
  probs: null                     # pmf for `categorical`; [K, o_max+1] regime pmfs for `markov`
  p: 0.5                          # success probability of `geometric` (larger: shorter delays)
  sequence: null                  # recorded delays for `trace` (the n-th state of an episode gets sequence[n])
  transition: null                # [K, K] regime transition matrix for `markov`
  agent_o_max: null               # the bound the agent is told (its re-timer's o_max: the lazy agent's wait, the
                                  # augmented state's action slots); null: delay.o_max, the true bound; larger: a
                                  # more conservative agent (the o_max sensitivity runs: 1.5x, 2x); smaller: an error,
                                  # unless lazy.on_missing=hold (lazy_bpql); auto: estimated (lazy_bpql, see its `lazy` keys)

action_delay:                     # delays of the actions on their way to the actuator (lazy_bpql and dcac)
  kind: none                      # none (every action applied when sent) | uniform | constant | categorical | geometric
                                  # | trace | markov; lazy_bpql: LazyActuation applies every action exactly a_max steps after
                                  # it was sent; dcac: RandomActionDelay applies the newest arrived action (rlrd's actuator)
  a_max: 3                        # maximum action delay; the total delay the lazy agent covers is delay.o_max + a_max
  a_min: 0                        # smallest delay of `uniform`
  probs: null                     # pmf for `categorical`; [K, a_max+1] regime pmfs for `markov`
  p: 0.5                          # success probability of `geometric` (larger: shorter delays)
  sequence: null                  # recorded delays for `trace` (the n-th action of an episode gets sequence[n])
  transition: null                # [K, K] regime transition matrix for `markov`

collector:
  total_frames: 30000             # env frames to collect (all workers together)
  frames_per_batch: 1000          # frames per collection batch; updates run between batches
  num_workers: 2                  # ParallelEnv workers collecting in parallel (1: in this process)
  init_random_frames: 5000        # first frames acted with uniform random actions (official BPQL: 10000); the collector's own warm-up
  mode: null                      # overlap: a collector process of its own collects batch k+1 during batch k's updates,
                                  # acting with the weights of after batch k-1's (always one batch behind sync, whatever
                                  # the timing: a function of the seed, bit-exact resume; the env workers run in turn in
                                  # that process; the fastest on 2 cores, see `threads`); sync: collect a batch, then
                                  # update (bit-exact resume; the workers in ParallelEnv processes); async: as async=true;
                                  # null: async if async=true, sync if `seeds` is a list (several seeds in one process
                                  # run only in sync), else overlap (every recipe runs in it). summary.json and the
                                  # checkpoints record the mode that ran; a saved config whose mode is null is read as
                                  # sync (async with async=true) when resumed
  async: false                    # false: collection as `mode` says; true (mode null or async): a collector process of
                                  # its own collects the next batch during the updates, taking the weights whenever it
                                  # gets to them (frames_per_batch about sync_every, e.g. 100; resume keeps exact
                                  # counts, not bit-exact numbers)
  sync_every: 50                  # with async: updates between two copies of the learner's policy weights to the collector

optim:
  batch_size: 256                 # replay samples per gradient step (paper: 256)
  utd_ratio: 1.0                  # gradient steps per stored frame (paper: 1)
  lr: 3.0e-4                      # Adam learning rate of actor, critics and temperature (paper: 3e-4)
  update_after: 1000              # stored frames before the first update (official code's update_after)
  gamma: 0.99                     # discount (paper: 0.99)
  target_eps: 0.995               # SoftUpdate decay of the target critics (paper's xi = 0.995)
  buffer_size: 1000000            # replay capacity (paper: 1e6)
  buffer_storage: history         # history: each state and action stored once, the augmented states rebuilt when
                                  # sampled (HalfCheetah o_max 20: 128 B a frame); tensor: the rows as they are (1,270 B)
  on_nonfinite: error             # a NaN/inf state the policy would act on, observation or reward when stored, or
                                  # loss or gradient in an update: error: stop with a message naming the key and the
                                  # row, frame or update (before the action is sent; the last checkpoint is kept);
                                  # skip: act with the no-op on such a state, drop those frames / that update and
                                  # count them (train/nonfinite_states, train/nonfinite_frames,
                                  # train/nonfinite_updates, summary.json); ignore: no check

network:
  hidden: [256, 256]              # hidden sizes of actor and critic MLPs (paper: 256-256)

loss:
  alpha_init: null                # null: 1.0 when tuned (our choice, as the official BPQL code), 0.2 when fixed (paper's Table 10); a number overrides both
  fixed_alpha: false              # false: tune alpha to target_entropy (our default); true: keep alpha = alpha_init (0.2 unless set)
  target_entropy: auto            # auto: -|A|

eval:
  every: 5000                     # frames between evaluations (and one at the end)
  episodes: 5                     # deterministic-policy episodes per evaluation
  max_steps: 1000                 # step limit of an evaluation episode

logger:
  backend: csv                    # csv | tensorboard | wandb | mlflow | none (no logger): TorchRL's loggers;
                                  # tensorboard, wandb, mlflow need the extra of that name: pip install -e ".[wandb]"
  dir: ${hydra:runtime.output_dir}  # the run folder: logs, checkpoint, summary.json, eval.csv, learning_curve.png
  exp_name: null                  # the run's name: its folder under <dir>/logs, the W&B / MLflow run name; null:
                                  # <algorithm>_<env.name>_<delay.kind><delay.o_max>_s<seed>, e.g. lazy_bpql_InvertedPendulum-v5_uniform5_s0
                                  # (nodelay for delay-free SAC; `algorithm` is set by each recipe's config)
  project: lazy_torchrl           # the W&B project / MLflow experiment of the run (unused by csv, tensorboard);
                                  # W&B without an account or network: WANDB_MODE=offline

checkpoint:
  every: 10000                    # frames between checkpoints (0: none); a final one is always written at the end
  keep_policies: false            # true: also keep the acting policy of every checkpoint as <run>/policies/<frames>.pt
                                  # (9 digits), to re-play any point of the curve: recipes/evaluate.py run=<that file>,
                                  # benchmarks/model_cost.py; the run is the same either way (a resume may turn it on)

device: cpu                       # cpu | cuda | cuda:<index>: the networks, their updates and replay sampling
                                  # (the envs, collection and the buffer stay on the CPU)
seed: 0                           # seeds torch, the train env workers (seed + i) and the eval env
seeds: null                       # null: the one run of `seed`; a list ([0,1,2]): those seeds trained in one process
                                  # (lazy_bpql only, collector.mode sync (null's), precision=fp32): each seed a whole run of its
                                  # own (envs, replay buffer, evaluation, logger, checkpoints) in the folder a sweep over
                                  # `seed` gives it (hydra.sweep.dir/hydra.sweep.subdir with that seed), their updates
                                  # stacked (one batched product per layer for all seeds); each seed's run equals its
                                  # single-seed run (collector.mode=sync) up to float rounding (docs/recipes.md)
threads: auto                     # torch threads of the learner: auto = min(2, the CPUs this process may use), or an int;
                                  # printed at the start (learner threads: 2 (auto: ...)) and recorded in summary.json's
                                  # provenance. 2 cores, HalfCheetah (benchmarks/results/arrangements/): overlap with 2
                                  # learner threads 1.65x the frames/s of sync with 1, overlap with 1 thread 1.49x. On 8
                                  # or 16 cores (not measured; auto stays at 2): threads up to the cores the collection
                                  # leaves free (256-wide layers: a few threads each), collector.num_workers up to the envs
                                  # one batch needs. Runs sharing the cores (a joblib sweep, other work): threads=1
compile: false                    # torch.compile the update: BPQL/SAC its hand-written gradients (~10 s once, then ~10% faster), DC/AC its loss
precision: fp32                   # the learner's updates: fp32 | bf16 (autocast to bfloat16: the matrix products in bf16,
                                  # the weights, optimizer state, targets and losses fp32; BPQL/SAC through autograd, not
                                  # the hand-written gradients; lazy_bpql and sac only) | auto (bf16 where timed probes at
                                  # start-up find a bf16 256x256 matmul >= 1.3x faster than fp32 (native bf16, e.g. CUDA,
                                  # AVX512-BF16, AMX) and then a whole bf16 update >= 1.05x faster than an fp32 one, on
                                  # throw-away copies; else fp32). The choice and the probes' timings are printed; bf16 is
                                  # recorded in summary.json's provenance
progress: true                    # show the tqdm progress bar
resume: false                     # false: start a new run in logger.dir (overwriting what is there); true: continue it
                                  # from its newest complete checkpoint (none: an error; a finished run: nothing to do);
                                  # auto (recipes/train.py's default, for sweeps): a finished run (summary.json for
                                  # collector.total_frames) is skipped before anything is built, a killed one continues
                                  # from its newest complete checkpoint, a folder without one starts a new run; a
                                  # finished run or checkpoint of another config in the folder is an error naming the keys

# Sweeps (`-m`, a Hydra multirun; docs/sweeps.md): every run gets a folder named by what it is, so that a
# relaunched sweep (resume=auto) skips its finished runs and continues its killed ones.
delay_tag: ${delay.kind}${delay.o_max}  # the delay in a sweep's run folder names (train.py algo=sac_delay_free: nodelay)
hydra:
  sweep:
    dir: multirun                 # the sweep's root folder (Hydra's default, multirun/<date>/<time>, would change on every launch)
    subdir: ${algorithm}/${env.name}/${delay_tag}/s${seed}  # each run's folder below it, e.g.
                                  # lazy_bpql/HalfCheetah-v5/uniform5/s0; sweeping another key: add it here
