"""Train a SAC source expert on the true state of a registered env.

    .venv/bin/python recipes/train_expert.py env=cs total_steps=60000

Your own env: register it at start-up with ``envs=`` (the same entries as
:func:`torchrl_diffil.envs.register_envs`), either a YAML file holding an ``envs:`` list or
the list inline (hydra override syntax, quoted for the shell)::

    .venv/bin/python recipes/train_expert.py env=pend_far envs=my_envs.yaml
    .venv/bin/python recipes/train_expert.py env=pend_far 'envs=[{id: pend_far,
        dm_control: {domain: pendulum, task: swingup}, state_dim: 3, action_dim: 1, image_size: 32,
        expert_episode_length: 1000, random_episode_length: 200, family: pendulum,
        camera: {lookat: [0.0, 0.0, 0.6], distance: 2.5}}]'

The weights land in ``out_dir`` (default ``runs/expert/<env>``) as ``actor.pt``: give that
path as the entry's ``expert:`` (or set ``TORCHRL_DIFFIL_EXPERTS=runs/expert``) to collect the
env's expert dataset. Resuming registers the same entries again (pass the same ``envs=``).
"""
from __future__ import annotations

from torchrl_diffil.runtime import use_recipe_defaults

use_recipe_defaults()  # MUJOCO_GL=egl, LP_NUM_THREADS=0, before mujoco is imported

import hydra  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402


@hydra.main(config_path="config", config_name="expert", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from torchrl.record.loggers.csv import CSVLogger

    from torchrl_diffil.trainers.expert import ExpertConfig, train_sac_expert
    from torchrl_diffil.trainers.run import exit_on_user_error, register_config_envs

    import torch

    c = OmegaConf.to_container(cfg, resolve=True)
    # SAC's 256x256 MLPs gain nothing from intra-op threads, and on a small machine threads
    # slow the update down badly as soon as anything else runs (docs/measurements.md).
    torch.set_num_threads(c.pop("threads"))
    resume = c.pop("resume")
    env = c.pop("env")
    with exit_on_user_error():  # a bad entry: one line naming it and its key, exit code 2
        register_config_envs(c.pop("envs", None))
    c.setdefault("out_dir", f"runs/expert/{env}")
    if c["out_dir"] is None:
        c["out_dir"] = f"runs/expert/{env}"
    with exit_on_user_error():  # a bad value: one line on stderr, exit code 2
        ecfg = ExpertConfig(env_id=env, **c)
    logger = CSVLogger(exp_name=f"expert_{env}", log_dir=ecfg.out_dir)
    summary = train_sac_expert(ecfg, logger=logger, resume=resume)
    print(f"expert {env}: {summary['history'][-1]} after {summary['steps']} steps, "
          f"{summary['wall_time_s']:.0f} s; weights in {ecfg.out_dir}/actor.pt")


if __name__ == "__main__":
    from torchrl_diffil.trainers.run import run_hydra_main

    run_hydra_main(main, task_function=main)  # hydra's own config errors: one line, exit code 2 too
