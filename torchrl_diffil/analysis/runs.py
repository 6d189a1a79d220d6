"""A trained run rebuilt from its directory, for the figures.

A run directory written by ``recipes/diffil.py`` holds ``config.yaml``, ``metrics.json`` and
``checkpoint.pt``. :func:`load_run` rebuilds it with the trainer's own builders, so a run is
built in one place (:mod:`torchrl_diffil.trainers`):

* the config: :func:`~torchrl_diffil.trainers.config.config_from_dict` of the saved config;
* the seven networks and the reward transform, configured as the run was (method,
  ``diffil.reward_frame_index``): :func:`~torchrl_diffil.trainers.learners.build_models_and_losses`,
  then the checkpoint's weights, in ``eval()`` mode (BatchNorm running statistics);
* ``B^SE, B^SR, B^TR``: :func:`~torchrl_diffil.trainers.imitation.load_static_datasets` (same
  env, size, seed and image size; cached, so instant on the machine that trained, rebuilt
  from the shipped experts elsewhere); ``B^TL`` as it was at the checkpoint.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import torch

from ..data import FrameBuffer
from ..modules import DIFFILModels
from ..trainers.config import ConfigError, DIFFILRunConfig, config_from_dict, validate
from ..objectives import METHODS
from ..trainers.run import check_render_revisions, register_config_envs
from ..trainers.imitation import load_static_datasets, run_image_size
from ..trainers.learners import build_models_and_losses
from ..transforms import DIFFILReward
from .common import method_label, scenario_title

__all__ = ["RunAnalysis", "load_run", "read_run_config", "time_ordered_rows", "learner_rows"]


@dataclass
class RunAnalysis:
    """A trained run rebuilt for analysis (see :func:`load_run`).

    Attributes:
        run_dir: the run directory.
        cfg: the run's configuration.
        models: the networks at the checkpoint, in ``eval()`` mode.
        reward: the run's :class:`~torchrl_diffil.transforms.DIFFILReward` on ``models``
            (the one path from features to rewards; it knows the method's
            ``use_frame_label`` and the run's ``frame_index``).
        buffers: the four buffers, keyed by :data:`~torchrl_diffil.objectives.BUFFER_NAMES`.
        sac_state: the SAC loss state dict of the checkpoint (actor, critics, entropy weight).
        epoch: epochs done at the checkpoint.
        env_steps: learner env steps collected into ``B^TL`` at the checkpoint.
        eval_returns: every evaluation episode's return so far.
    """

    run_dir: Path
    cfg: DIFFILRunConfig
    models: DIFFILModels
    reward: DIFFILReward
    buffers: dict
    sac_state: dict
    epoch: int
    env_steps: int
    eval_returns: list = field(default_factory=list)
    #: derived arrays computed once per run (e.g. the source-expert feature bank of `features.py`)
    cache: dict = field(default_factory=dict, repr=False)

    @property
    def scenario(self) -> str:
        return self.cfg.scenario.id

    @property
    def source(self) -> str:
        return self.cfg.scenario.source

    @property
    def target(self) -> str:
        return self.cfg.scenario.target

    @property
    def method(self) -> str:
        return self.cfg.method

    @property
    def seed(self) -> int:
        return int(self.cfg.seed)

    @property
    def image_size(self) -> int:
        return run_image_size(self.cfg)

    @property
    def use_frame_label(self) -> bool:
        """Whether the reward uses the frame label ``F_f`` (not for 'W/O F_label,f' and
        'Seq. Mapping Only')."""
        return self.reward.use_frame_label

    @property
    def frame_index(self) -> str:
        """Which frame ``F_f`` sees in the reward: ``"next"`` (``o_t+1``) or ``"current"``."""
        return self.reward.frame_index

    @property
    def title(self) -> str:
        return (f"{scenario_title(self.scenario)} ({method_label(self.method)}, seed {self.seed}, epoch "
                f"{self.epoch}, {self.env_steps:,} learner env steps)")


def read_run_config(run_dir: str | Path) -> DIFFILRunConfig:
    """The configuration of a run directory (``config.yaml``, else ``metrics.json["config"]``),
    with the envs the run registered registered again."""
    import yaml

    run_dir = Path(run_dir)
    if (run_dir / "config.yaml").exists():
        raw = yaml.safe_load((run_dir / "config.yaml").read_text())
    elif (run_dir / "metrics.json").exists():
        raw = json.loads((run_dir / "metrics.json").read_text())["config"]
    else:
        raise FileNotFoundError(f"{run_dir}: no config.yaml or metrics.json: not a recipes/diffil.py run directory")
    # a run of your own envs: register them as the run did (a no-op when they already are)
    register_config_envs(raw.get("envs"))
    return validate(config_from_dict(raw))


def load_run(run_dir: str | Path, *, checkpoint: str | Path | None = None, data_dir: str | Path | None = None,
             progress: bool = False) -> RunAnalysis:
    """Rebuild a run from its directory for analysis (module docstring).

    Args:
        run_dir: a directory written by ``recipes/diffil.py``.
        checkpoint: defaults to ``run_dir / "checkpoint.pt"``.
        data_dir: where the static datasets are cached; defaults to the run's ``data_dir``
            (then ``$TORCHRL_DIFFIL_DATA`` / ``~/.cache/torchrl_diffil/datasets``). Missing
            datasets are rebuilt (same env, policy, size, seed, image size as the run).
        progress: show progress bars while a missing dataset is built.
    """
    run_dir = Path(run_dir)
    cfg = read_run_config(run_dir)
    if METHODS[cfg.method].learner != "diffil":
        raise ConfigError(f"{run_dir} is a {method_label(cfg.method)} run: the analysis figures read DIFF-IL's label "
                         "nets and features; the report (recipes/report.py) covers every method")
    ckpt = Path(checkpoint) if checkpoint is not None else run_dir / "checkpoint.pt"
    if not ckpt.exists():
        raise FileNotFoundError(f"{ckpt}: no checkpoint (the run has not finished an epoch)")
    check_render_revisions(cfg, run_dir, purpose="be analysed")  # its B^TL beside re-rendered datasets
    # mmap: B^TL's frames stay on disk until a figure reads them
    ck = torch.load(ckpt, map_location="cpu", weights_only=True, mmap=True)
    models, _, reward = build_models_and_losses(cfg, run_image_size(cfg))
    models.load_state_dict(ck["models"])
    models.eval()
    buffers = load_static_datasets(cfg, data_dir=data_dir, progress=progress)
    tl = FrameBuffer(capacity=int(ck["target_learner"]["capacity"]))
    tl.load_state_dict(ck["target_learner"])
    buffers["target_learner"] = tl
    evals = ck["eval_returns"].tolist() if "eval_returns" in ck else []
    return RunAnalysis(run_dir=run_dir, cfg=cfg, models=models, reward=reward, buffers=buffers, sac_state=ck["sac"],
                       epoch=int(ck["epoch"]), env_steps=int(ck.get("env_steps", 0)), eval_returns=evals)


def time_ordered_rows(buf: FrameBuffer) -> torch.Tensor:
    """Storage rows of ``buf``, oldest first (a FIFO that wrapped starts at its cursor)."""
    return buf.newest_rows()


def learner_rows(run: RunAnalysis) -> torch.Tensor:
    """Rows of ``B^TL`` collected by the learner (the newest ``env_steps``), oldest first; all
    rows when the learner has collected none (then they are the random initial fill)."""
    buf = run.buffers["target_learner"]
    return buf.newest_rows(run.env_steps if run.env_steps > 0 else None)
