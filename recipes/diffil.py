"""DIFF-IL: train a target learner by cross-domain imitation from pixels (paper Algorithm 1).

    python recipes/diffil.py                                  # cs-to-pend, quick budget
    python recipes/diffil.py scenario=pend-to-cs budget=paper seed=1
    python recipes/diffil.py method=no_frame_label            # an ablation
    python recipes/diffil.py resume=true                      # continue a killed run
    python recipes/diffil.py -m seed=0,1,2 scenario=cs-to-pend,pend-to-cs   # a sweep
"""
from __future__ import annotations

import sys
from pathlib import Path

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a clone without install

from torchrl_diffil.trainers.config import DIFFILRunConfig  # noqa: E402

ConfigStore.instance().store(name="diffil_schema", node=DIFFILRunConfig)


@hydra.main(config_path="config", config_name="diffil", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    from torchrl_diffil.trainers.run import run_diffil

    return run_diffil(OmegaConf.to_object(cfg))


if __name__ == "__main__":
    main()
