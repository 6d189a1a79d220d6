"""DIFF-IL: train a target learner by cross-domain imitation from pixels (paper Algorithm 1),
or one of the methods it is compared with, in the same harness.

    python recipes/diffil.py                                  # cs-to-pend, quick budget
    python recipes/diffil.py scenario=pend-to-cs budget=paper seed=1
    python recipes/diffil.py method=no_frame_label            # an ablation
    python recipes/diffil.py method=d3il                      # a comparison method (d3il, degail, gwil, tpil)
    python recipes/diffil.py method=oracle_sac                # SAC on the true target reward
    python recipes/diffil.py resume=true                      # continue a killed run
    python recipes/diffil.py -m seed=0,1,2 scenario=cs-to-pend,pend-to-cs   # a sweep

A mistake in the config (a bad value, an unknown key, a wrong type, an unknown scenario) is
reported in one line on stderr with exit code 2; ``HYDRA_FULL_ERROR=1`` shows its traceback.
"""
from __future__ import annotations

import sys
from pathlib import Path

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a clone without install

from torchrl_diffil.runtime import use_recipe_defaults  # noqa: E402

use_recipe_defaults()  # MUJOCO_GL, LP_NUM_THREADS and the from_any fast path, before mujoco is imported
from torchrl_diffil.trainers.config import DIFFILRunConfig  # noqa: E402

ConfigStore.instance().store(name="diffil_schema", node=DIFFILRunConfig)


@hydra.main(config_path="config", config_name="diffil", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    from torchrl_diffil.analysis.curves import plot_run_learning_curve
    from torchrl_diffil.trainers.run import exit_on_user_error, run_config, run_diffil

    with exit_on_user_error():  # a bad value: one line on stderr, exit code 2
        run_cfg = run_config(OmegaConf.to_container(cfg, resolve=True))
        metrics = run_diffil(run_cfg)
    print(f"  learning curve: {plot_run_learning_curve(metrics, run_cfg.out_dir)}")
    return metrics


if __name__ == "__main__":
    from torchrl_diffil.trainers.run import run_hydra_main

    run_hydra_main(main, task_function=main)  # hydra's own config errors: one line, exit code 2 too
