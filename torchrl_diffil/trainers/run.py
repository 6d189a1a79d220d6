"""Glue from a validated config to a finished run: output checks, logger, trainer, report."""
from __future__ import annotations

import os
from pathlib import Path

from .config import ConfigError, DIFFILRunConfig, validate

__all__ = ["run_diffil", "make_logger", "check_writable"]


def check_writable(path: Path) -> None:
    """Fail before any work when the output directory cannot be written, naming it."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".write_test"
        probe.write_bytes(b"x" * 1024)
        probe.unlink()
    except OSError as err:
        raise OSError(f"output directory {path} is not writable: {err}") from err


def make_logger(kind: str, run_dir: Path, name: str):
    """A torchrl logger: CSV (default, offline), wandb (``WANDB_MODE=offline`` works), or none."""
    if kind == "none":
        return None
    if kind == "csv":
        from torchrl.record.loggers.csv import CSVLogger

        return CSVLogger(exp_name="logs", log_dir=str(run_dir))
    from torchrl.record.loggers.wandb import WandbLogger

    os.environ.setdefault("WANDB_MODE", "offline")
    return WandbLogger(exp_name=name, save_dir=str(run_dir), project="torchrl_diffil")


def run_diffil(cfg: DIFFILRunConfig) -> dict:
    """Run DIFF-IL as configured; returns the metrics summary (also in ``metrics.json``)."""
    import torchrl_diffil  # noqa: F401  (MUJOCO_GL)

    validate(cfg)
    run_dir = Path(cfg.out_dir)
    if (run_dir / "checkpoint.pt").exists() and not cfg.resume:
        raise ConfigError(
            f"{run_dir} already holds a run (checkpoint.pt); pass resume=true to continue it, "
            f"or choose another out_dir: nothing was overwritten"
        )
    check_writable(run_dir)
    import yaml
    from dataclasses import asdict

    (run_dir / "config.yaml").write_text(yaml.safe_dump(asdict(cfg), sort_keys=False))
    if cfg.device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise ConfigError(f"config key 'device' = {cfg.device!r}: CUDA is not available on this machine")
    from ..analysis.curves import plot_learning_curve
    from ..data.experts import expert_info
    from ..envs import PAPER_RESULTS
    from .diffil import DIFFILTrainer

    logger = make_logger(cfg.logger, run_dir, f"{cfg.scenario.id}_{cfg.method}_s{cfg.seed}")
    trainer = DIFFILTrainer(cfg, run_dir, logger=logger)
    metrics = trainer.run()
    refs = {}
    paper = PAPER_RESULTS.get(cfg.scenario.id, {}).get("diffil")
    if paper:
        refs["paper DIFF-IL"] = paper[0]
    try:
        refs["target expert (shipped)"] = expert_info(cfg.scenario.target)["expert_return_mean"]
    except FileNotFoundError:
        pass
    png = plot_learning_curve(metrics, run_dir / "learning_curve.png", refs)
    last = metrics["final_return_last10_mean"]
    print(f"\nDIFF-IL {cfg.scenario.id} ({cfg.method}, seed {cfg.seed}): {metrics['epochs_done']} epochs, "
          f"{metrics['env_steps']} learner env steps, {metrics['wall_time_s']:.0f} s")
    print(f"  evaluation returns: {[round(r, 1) for r in metrics['eval_returns']]}")
    print(f"  mean of the last 10 evaluation episodes: {last:.1f}" + (f" (paper: {paper[0]})" if paper else ""))
    print(f"  metrics: {run_dir / 'metrics.json'}\n  checkpoint: {run_dir / 'checkpoint.pt'}\n"
          f"  learning curve: {png}\n  logs: {run_dir / 'logs'}")
    return metrics
