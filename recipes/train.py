"""One entry point for every algorithm, for sweeps: ``algo=<name>`` runs that algorithm's recipe.

``recipes/config/algo/<name>.yaml`` is the recipe's own config (``/lazy_bpql``, ``/sac``,
``/delayed_sac``, ``/dcac``) with the keys that make the algorithm (``variant``, ``retiming``,
``dcac.retiming``; ``delay.kind=constant`` for BPQL under a constant delay). This script hands the
composed config to that recipe's ``main``, so a run is exactly ``python recipes/<recipe>.py`` with
the same keys. ``resume`` defaults to ``auto`` here: a relaunched sweep skips its finished runs and
continues its killed ones (``recipes/config/common.yaml``).

    python recipes/train.py algo=sac_normal delay.o_max=10        # as python recipes/sac.py variant=normal delay.o_max=10
    python recipes/train.py -m algo=lazy_bpql,bpql_constant,sac_normal seed=0,1,2   # multirun/<algorithm>/<task>/<delay>/s<seed>
    python recipes/train.py -m algo=sac_delay_free seed=0,1,2    # its folders: sac_delay_free/<task>/nodelay/s<seed>
    python recipes/train.py algo=lazy_bpql seeds=[0,1,2]         # the same folders as seed=0,1,2, trained in one process
    python recipes/train.py -m hydra/launcher=joblib hydra.launcher.n_jobs=2 ...    # local processes ([sweep] extra)
    python recipes/train.py -m hydra/launcher=ray_tasks ...                          # a Ray cluster ([ray] extra)
    python recipes/train.py -m hydra/launcher=submitit_slurm ...                     # SLURM ([slurm] extra)

``docs/sweeps.md`` describes the launchers; ``benchmarks/learning.py`` runs the named grids with it.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import hydra
from omegaconf import DictConfig

import config_schema  # noqa: F401  (registers the config schema that train.yaml's algo configs list first)
from lazy_torchrl.agents import recipe_of

RECIPES_DIR = Path(__file__).resolve().parent


def recipe_main(recipe: str):
    """The ``main`` of ``recipes/<recipe>.py``, loaded from its file (``recipes/`` is no package)."""
    spec = importlib.util.spec_from_file_location(f"recipes_{recipe}", RECIPES_DIR / f"{recipe}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


@hydra.main(config_path="config", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    # lazy_bpql, sac, delayed_sac or dcac: the recipe of cfg.algorithm in the agent registry
    # (lazy_torchrl.agents.ALGORITHMS); a hydra.main given a config runs on it
    return recipe_main(recipe_of(cfg))(cfg)


if __name__ == "__main__":
    main()
