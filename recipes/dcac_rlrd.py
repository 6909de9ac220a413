"""DC/AC in rlrd's setting: ``recipes/dcac.py`` with the settings of the authors' code (``rmst/rlrd``).

Its config (``recipes/config/dcac_rlrd.yaml``) is DC/AC's on the newest stream (rlrd's observation
model) with three more of rlrd's settings, each one override away from our DC/AC's default:

* full windows (``dcac.full_windows=true``): a window of ``K`` frames is drawn only whole, from one
  episode (rlrd's trajectory memory clears its window at every episode end);
* an action delay (``action_delay.kind=uniform action_delay.a_min=1 action_delay.a_max=2``): every
  action is applied one or two steps after it was sent, the newest arrived one (rlrd's default);
  each state carries the action age ``β`` of the action that produced it, the augmented state
  ``[s, o_max + a_max slots, age, β]`` keeps the actions sent after that one, and DC/AC reads the
  total delay ``age + β`` (rlrd's ``obs_del + act_del``);
* a delayed ``done`` (``dcac.delayed_done=true``): the episode ends when the stream shows the
  terminal state (``lazy_torchrl.transforms.delayed_done``).

    python recipes/dcac_rlrd.py delay.o_max=10                          # InvertedPendulum-v5
    python recipes/dcac_rlrd.py delay.o_max=10 dcac.full_windows=false  # one setting back to ours
    python recipes/train.py algo=dcac_rlrd delay.o_max=10               # the same run
"""

from __future__ import annotations

import hydra
from dcac import main as dcac_main
from omegaconf import DictConfig


@hydra.main(config_path="config", config_name="dcac_rlrd", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    return dcac_main(cfg)  # a hydra.main given a config runs on it


if __name__ == "__main__":
    main()
