# Evaluate a trained policy (recipes/evaluate.py): rebuild the run's env (task, delays, re-timer),
# load <run>/policy.pt, play deterministic episodes, print and save the returns.
# `python recipes/evaluate.py run=<run folder> episodes=10`; `video=true` also records the first episode.
run: null                         # the run folder to evaluate (required): a finished training run's folder (its hydra.run.dir,
                                  # holding policy.pt), or a policy file (<run>/policies/<frames>.pt: checkpoint.keep_policies)
episodes: 10                      # deterministic-policy episodes to play
seed: 0                           # torch.manual_seed(seed) and env.set_seed(seed) first: the same seed plays the same
                                  # episodes (initial states and delays)
max_steps: null                   # step limit of an episode; null: the run's eval.max_steps
out: null                         # the results file (JSON); null: <run>/evaluate.json (a kept policy's: <run>/evaluate_<frames>.json)
true_state: false                 # true (delayed-SAC runs only): the SAC actor acts on the undelayed state, not the forward
                                  # model's prediction, at the same steps: what a perfect model would score (a diagnostic)
threads: 1                        # torch threads (2 threads on this 2-core machine are slower)
video: false                      # true: record the first episode with TorchRL's VideoRecorder (needs MuJoCo's headless
                                  # rendering, EGL or OSMesa; without it a one-line message says why, and the episodes
                                  # are still played); the returns are the same with or without a video
video_format: mp4                 # mp4 (needs torchcodec >= 0.10; without it the frames are saved as pt) | pt (a uint8
                                  # [1, T, 3, H, W] tensor, torch.load) | memmap: TorchRL CSVLogger's video formats
video_size: [240, 240]            # width and height of the video frames (gymnasium.make's width, height)

hydra:
  run:
    dir: .                        # writes nothing of Hydra's own: no outputs/ folder, and the run's .hydra/ is left as it is
  output_subdir: null             # no .hydra/ folder
defaults:
  - evaluate_schema               # the types of every key (recipes/config_schema.py)
  - _self_
  - override hydra/job_logging: none   # no evaluate.log
  - override hydra/hydra_logging: none
