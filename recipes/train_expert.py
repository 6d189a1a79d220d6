"""Train a SAC source expert on the true state of a registered env.

    python recipes/train_expert.py env=cs total_steps=60000
"""
from __future__ import annotations

import hydra
from omegaconf import DictConfig, OmegaConf


@hydra.main(config_path="config", config_name="expert", version_base="1.3")
def main(cfg: DictConfig) -> None:
    import torchrl_diffil  # noqa: F401
    from torchrl.record.loggers.csv import CSVLogger

    from torchrl_diffil.trainers.expert import ExpertConfig, train_sac_expert

    import torch

    c = OmegaConf.to_container(cfg, resolve=True)
    # SAC's 256x256 MLPs gain nothing from intra-op threads, and with two cores threads make
    # the update ~10x slower as soon as anything else runs (measured here).
    torch.set_num_threads(c.pop("threads"))
    resume = c.pop("resume")
    env = c.pop("env")
    c.setdefault("out_dir", f"runs/expert/{env}")
    if c["out_dir"] is None:
        c["out_dir"] = f"runs/expert/{env}"
    ecfg = ExpertConfig(env_id=env, **c)
    logger = CSVLogger(exp_name=f"expert_{env}", log_dir=ecfg.out_dir)
    summary = train_sac_expert(ecfg, logger=logger, resume=resume)
    print(f"expert {env}: {summary['history'][-1]} after {summary['steps']} steps, "
          f"{summary['wall_time_s']:.0f} s; weights in {ecfg.out_dir}/actor.pt")


if __name__ == "__main__":
    main()
