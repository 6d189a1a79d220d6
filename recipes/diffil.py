"""DIFF-IL: train a target learner by cross-domain imitation from pixels (paper Algorithm 1),
or one of the methods it is compared with, in the same harness.

    python recipes/diffil.py                                  # idp-to-ip, quick budget
    python recipes/diffil.py scenario=pend-to-cs budget=paper seed=1
    python recipes/diffil.py method=no_frame_label            # an ablation
    python recipes/diffil.py method=d3il                      # a comparison method (d3il, degail, gwil, tpil)
    python recipes/diffil.py method=oracle_sac                # SAC on the true target reward
    python recipes/diffil.py method=constant_reward           # SAC on a reward of 1 per step
    python recipes/diffil.py resume=true                      # continue a killed run
    python recipes/diffil.py -m seed=0,1,2 scenario=cs-to-pend,pend-to-cs   # a sweep

The loop is here, in :func:`train`, as in TorchRL's ``sota-implementations``: :func:`build`
makes the pieces (datasets and ``B^TL`` as torchrl replay buffers, the method's learner, SAC,
envs, logger) with the ``make_*`` functions of :mod:`torchrl_diffil.trainers.imitation`, and
each epoch runs the model phase, relabels ``B^TL``, checks the run's health, updates SAC,
collects, evaluates and checkpoints, in that order.

A mistake in the config (a bad value, an unknown key, a wrong type, an unknown scenario) is
reported in one line on stderr with exit code 2; ``HYDRA_FULL_ERROR=1`` shows its traceback.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a clone without install

from torchrl_diffil.runtime import use_recipe_defaults  # noqa: E402

use_recipe_defaults()  # MUJOCO_GL=egl, LP_NUM_THREADS=0, before mujoco is imported
from torchrl_diffil.trainers.config import DIFFILRunConfig  # noqa: E402

ConfigStore.instance().store(name="diffil_schema", node=DIFFILRunConfig)


def build(cfg: DIFFILRunConfig, logger=None):
    """The pieces of a run of ``cfg`` (a validated config), resumed from its checkpoint when
    ``cfg.resume`` and one exists, else with ``B^TL`` filled with random transitions."""
    import torch

    from torchrl_diffil.trainers import imitation as il

    device = torch.device(cfg.device)
    buffers = il.make_buffers(cfg)                       # B^SE, B^SR, B^TR (cached datasets) and an empty B^TL
    health_rows = il.make_health_rows(cfg, buffers)      # target-expert rows, evaluation only
    learner = il.make_learner(cfg, buffers, device)      # the method's networks, losses, reward
    replay = il.make_replay_buffers(cfg, buffers, learner.batch_keys)
    env, eval_env = il.make_envs(cfg)
    sac = il.make_sac(cfg, env, device)
    run = il.ImitationRun(cfg=cfg, run_dir=Path(cfg.out_dir), buffers=buffers, replay=replay, learner=learner,
                          sac=sac, env=env, eval_env=eval_env, health_rows=health_rows, device=device, logger=logger)
    if cfg.resume and run.checkpoint_path.exists():
        run.load_checkpoint()
    else:
        learner.prepare(il.static_dataset_loader(cfg), logger=logger)  # e.g. D3IL's pre-training (cached, shared by seeds)
        if len(buffers["target_learner"]) == 0:
            il.fill_target_learner(cfg, replay.target_learner)
    run.begin_segment()  # this process's code and machine, into the run's records
    return run


def train(run) -> dict:
    """Algorithm 1, epoch by epoch, until ``budget.epochs``: every epoch is checkpointed, so a
    killed run continues with ``resume=true``. Returns the metrics summary (``metrics.json``)."""
    import torch
    from tqdm import tqdm

    from torchrl_diffil.trainers import imitation as il

    cfg, s, b = run.cfg, run.cfg.scenario, run.cfg.budget
    check = il.finite_check(cfg.on_nan, lambda: run.epoch)
    collector = None
    bar = tqdm(total=b.epochs, initial=run.epoch, disable=not cfg.progress, desc=f"{cfg.method} {s.id}")
    t0 = time.time() - run.wall
    while run.epoch < b.epochs:
        timer = il.PhaseTimer()
        with timer("model"):  # the method's model steps (DIFF-IL: critics every step, encoder side every n-th)
            torch.set_num_threads(cfg.threads_model)
            row = il.model_phase(run.learner, run.replay.model, run.learner.model_steps(s.model_train_num), s.model_batch_size,
                                 run.device, check)
        with timer("relabel"):  # every B^TL row's learned reward from the current models
            rewards = il.relabel(run.learner, run.buffers, run.replay.recalibration, s.model_batch_size,
                                 run.device, cfg.method, run.epoch)
        with timer("health"):
            row.update(il.health_row(run.learner, run.buffers, run.health_rows, run.replay.diagnostics, rewards,
                                     batch_size=s.model_batch_size, device=run.device, epoch=run.epoch + 1,
                                     newest=b.env_steps_per_epoch, env_steps=run.env_steps,
                                     horizon=il.eval_horizon(cfg)))
        with timer("rl"):  # SAC on the true target states and the learned reward
            torch.set_num_threads(cfg.threads_rl)
            logs = [il.sac_update(run.sac, run.replay.sac.sample(), check, run.device) for _ in range(s.rl_train_num)]
            logs = [x for x in logs if x is not None]
            row.update({f"sac/{k}": sum(x[k] for x in logs) / len(logs) for k in il.SAC_LOGGED} if logs else {})
        with timer("collect"):
            if collector is None:
                collector = il.make_collector(cfg, run.env, run.sac.actor, run.device, run.epoch)
                collector_iter = iter(collector)
            run.env_steps += il.collect(collector_iter, run.replay.target_learner)
        run.epoch += 1
        row.update({"epoch": run.epoch, "env_steps": run.env_steps})
        with timer("eval"):  # true target reward, never used for training
            evaluation, final = il.evaluate(cfg, run.eval_env, run.sac.actor, run.epoch, run.eval_returns)
            row.update(evaluation)
            run.final_eval = final or run.final_eval
        il.finish_row(row, timer.times, run.history, run.model_phase_gflop())
        line = il.progress_line(row, b.final_eval_episodes)
        bar.set_postfix_str(line)
        tqdm.write(line)
        run.wall = time.time() - t0
        row["time/wall_s"] = run.wall
        run.history.append(row)
        run.log(row)
        run.save_checkpoint()
        run.write_metrics()
        bar.update(1)
    bar.close()
    if collector is not None:
        collector.shutdown()
    return run.write_metrics()


def run_diffil(cfg: DIFFILRunConfig) -> dict:
    """A whole run of a validated config: its output directory checked and prepared, its logger,
    :func:`build`, :func:`train`; prints where everything is and returns the metrics."""
    from torchrl_diffil.trainers.run import make_logger, prepare_run_dir, run_dir_lock, run_summary

    run_dir = prepare_run_dir(cfg)
    with run_dir_lock(run_dir):  # one process per run directory
        logger = make_logger(cfg.logger, run_dir, f"{cfg.scenario.id}_{cfg.method}_s{cfg.seed}")
        metrics = train(build(cfg, logger))
    print(run_summary(cfg, metrics))
    return metrics


@hydra.main(config_path="config", config_name="diffil", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    from torchrl_diffil.analysis.curves import plot_run_learning_curve
    from torchrl_diffil.trainers.run import exit_on_user_error, run_config

    with exit_on_user_error():  # a bad value: one line on stderr, exit code 2
        run_cfg = run_config(OmegaConf.to_container(cfg, resolve=True))
        metrics = run_diffil(run_cfg)
    print(f"  learning curve: {plot_run_learning_curve(metrics, run_cfg.out_dir)}")
    return metrics


if __name__ == "__main__":
    from torchrl_diffil.trainers.run import run_hydra_main

    run_hydra_main(main, task_function=main)  # hydra's own config errors: one line, exit code 2 too
