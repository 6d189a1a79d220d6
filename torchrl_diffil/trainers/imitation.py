"""The pieces of a run and what one epoch does with them (paper Algorithm 1, Appendix B.1).

The epoch loop itself is written out in ``recipes/diffil.py`` (as TorchRL's
``sota-implementations`` do): it builds the pieces with the ``make_*`` functions below and runs,
per epoch,

1. ``N_model`` model steps of the method's
   :class:`~torchrl_diffil.trainers.learners.ImitationLearner` on batches of the four replay
   buffers (``B^SE, B^SR`` source, ``B^TR, B^TL`` target): :func:`model_phase`;
2. ``B^TL`` relabelled once with the current (now frozen) models: :func:`relabel` (for
   DIFF-IL every stored frame encoded once, the rewards ``R_t`` of Eq. A.6);
3. the run's health diagnostics (:mod:`~torchrl_diffil.trainers.health`): :func:`health_row`;
4. ``N_RL`` SAC updates (torchrl ``SACLoss`` on true target states, batches from a torchrl
   replay buffer over ``B^TL`` carrying the learned reward): :func:`sac_update`;
5. 1,000 new learner transitions from a torchrl ``Collector`` into ``B^TL``: :func:`collect`;
6. evaluation on the true target reward (never used for training): :func:`evaluate`; then the
   epoch's row (:func:`finish_row`), logging, an atomic checkpoint and ``metrics.json``
   (:class:`ImitationRun`).

Everything but the learner is shared by every method, so the methods compare on equal footing.
Every random stream is named in :mod:`~torchrl_diffil.trainers.seeds`.
"""
from __future__ import annotations

import copy
import json
import math
import sys
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import NamedTuple

import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import ReplayBuffer

from ..data import STATE_ROWS, FrameBuffer, frame_replay_buffer, load_or_build_dataset, transitions_from_rollout
from ..data.datasets import collect_transitions
from ..data.experts import expert_info
from ..envs import ENV_SPECS, make_env, registered_description, render_revision
from ..modules.fused import cpu_bf16_supported
from ..modules.sac import make_sac_actor, make_sac_critic, make_sac_loss
from ..objectives import BUFFER_NAMES
from ..objectives.methods import METHODS
from ..runtime import code_version, machine_info
from .common import adam, atomic_save, evaluate_policy, rng_state, safe_load, seed_everything, set_rng_state
from .config import DIFFILRunConfig, resolve_bf16
from .flops import model_step_flops
from .health import (health_flags, health_summary, is_failure, reward_distribution, reward_exploitation,
                     true_reward_per_step)
from .learners import ImitationLearner, LossCheck, learner_class
from .seeds import stream_generator, stream_seed

__all__ = ["NonFiniteError", "load_static_datasets", "run_image_size", "make_buffers", "make_health_rows",
           "Replay", "make_replay_buffers", "make_learner", "make_envs", "SAC", "make_sac", "make_collector",
           "fill_target_learner", "model_batch", "model_phase", "relabel", "health_row", "sac_update", "collect",
           "evaluate", "eval_horizon", "finish_row", "PhaseTimer", "finite_check", "ImitationRun", "checkpoint_segments",
           "render_revisions", "env_descriptions", "peak_rss_mib"]


def peak_rss_mib() -> float | None:
    """The process's peak resident memory so far (MiB; ``None`` where the OS does not say)."""
    try:
        import resource
    except ImportError:  # not on POSIX
        return None
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 1024 if sys.platform != "darwin" else peak / 2**20  # KiB on Linux, bytes on macOS


class NonFiniteError(FloatingPointError):
    """A loss or reward became NaN/Inf; the message names it and the epoch."""


def render_revisions(cfg: DIFFILRunConfig) -> dict[str, int]:
    """The rendering revision of the run's source and target envs (``envs.RENDER_REVISIONS``), as
    ``metrics.json`` records it: a run resumes only under the revisions it was made with."""
    return {env_id: render_revision(env_id) for env_id in (cfg.scenario.source, cfg.scenario.target)}


def env_descriptions(cfg: DIFFILRunConfig) -> dict[str, str]:
    """What each of the run's registered (non-paper) envs rendered when it ran
    (``envs.registered_description``), as ``metrics.json`` records it: a later check that the
    run's view equals a paper env's compares this, not the envs file as it is by then."""
    out = {}
    for env_id in (cfg.scenario.source, cfg.scenario.target):
        text = registered_description(env_id)
        if text is not None:
            out[env_id] = text
    return out


def run_image_size(cfg: DIFFILRunConfig) -> int:
    """One encoder sees both domains: both are rendered at the larger of their image sizes."""
    s = cfg.scenario
    return max(ENV_SPECS[s.source].image_size, ENV_SPECS[s.target].image_size)


_STATIC = {"source_expert": ("source", "expert"), "source_random": ("source", "random"),
           "target_random": ("target", "random"),
           # evaluation only (the "reward exploited" health check): no method ever trains on it
           "target_expert": ("target", "expert")}


def load_static_datasets(cfg: DIFFILRunConfig, *, data_dir=None, progress: bool = True,
                         names=BUFFER_NAMES[:3], size: int | None = None) -> dict[str, FrameBuffer]:
    """The static datasets ``names`` of a run (default ``B^SE``, ``B^SR``, ``B^TR``, paper
    B.1; also ``target_expert``), each rendered with its domain's visual shifts, built once and
    cached (``data_dir`` defaults to the run's own ``data_dir``; ``size`` to ``budget.dataset_size``)."""
    s = cfg.scenario
    ds = dict(size=cfg.budget.dataset_size if size is None else size, image_size=run_image_size(cfg), seed=cfg.seed,
              progress=progress, data_dir=cfg.data_dir if data_dir is None else data_dir)
    return {name: load_or_build_dataset(getattr(s, _STATIC[name][0]), _STATIC[name][1],
                                        shifts=getattr(s, f"{_STATIC[name][0]}_shifts"), **ds) for name in names}


def static_dataset_loader(cfg: DIFFILRunConfig):
    """``datasets(seed, names, size=None)``: the run's static datasets as the run of ``seed``
    would load them (an :data:`~torchrl_diffil.trainers.learners.base.StaticDatasets`)."""
    def datasets(seed: int, names, size: int | None = None) -> dict[str, FrameBuffer]:
        other = copy.copy(cfg)
        other.seed = seed
        return load_static_datasets(other, progress=cfg.progress, names=tuple(names), size=size)
    return datasets


# ------------------------------------------------------------------------------------------
# Building the pieces
# ------------------------------------------------------------------------------------------
def make_buffers(cfg: DIFFILRunConfig) -> dict[str, FrameBuffer]:
    """The four frame stores: the static datasets the method reads (paper B.1: ``B^SE, B^SR,
    B^TR``, only those its learner lists) and an empty ``B^TL`` of ``budget.tl_buffer_size``."""
    buffers = load_static_datasets(cfg, progress=cfg.progress, names=learner_class(cfg.method).static_buffers)
    buffers["target_learner"] = FrameBuffer(capacity=cfg.budget.tl_buffer_size)
    return buffers


def make_health_rows(cfg: DIFFILRunConfig, buffers: dict[str, FrameBuffer]) -> dict[str, FrameBuffer]:
    """Rows the "reward exploited" and "reward pays random behaviour" checks score each epoch:
    ``budget.health_expert_steps`` of the target's own expert (evaluation only) and as many
    ``B^TR`` rows (whole episodes from its start). Empty when the check is off, the method
    reads no ``B^TR`` (oracle SAC, GWIL: no per-row reward) or no expert is shipped for the
    target (a warning says so)."""
    n = cfg.budget.health_expert_steps
    if not n or "target_random" not in buffers:
        return {}
    try:
        expert_info(cfg.scenario.target)
    except FileNotFoundError:  # e.g. acrobot, a target only: the paper's number is its reference
        warnings.warn(f"no expert shipped for the target {cfg.scenario.target!r}: the 'reward exploited' and "
                      "'reward pays random behaviour' checks are off for this run", stacklevel=2)
        return {}
    expert = load_static_datasets(cfg, progress=cfg.progress, names=("target_expert",), size=n)["target_expert"]
    return {"target_expert": expert, "target_random": FrameBuffer(data=buffers["target_random"].data[:n])}


class Replay(NamedTuple):
    """The torchrl replay buffers of a run, views of the same frame stores.

    ``target_learner``: ``B^TL``'s full rows (the collector writes through it; a user samples
    reward-transform-ready rows from it). ``model`` / ``diagnostics`` / ``recalibration``: per
    buffer, the rows a model step reads (only the learner's keys: no per-row frame copies), each
    with its own random stream (turning a diagnostic off leaves the training draws unchanged).
    ``sac``: ``B^TL``'s state side with its learned rewards, ``sac.batch_size`` rows a batch.
    """

    target_learner: ReplayBuffer
    model: dict[str, ReplayBuffer]
    diagnostics: dict[str, ReplayBuffer]
    recalibration: dict[str, ReplayBuffer]
    sac: ReplayBuffer


def make_replay_buffers(cfg: DIFFILRunConfig, buffers: dict[str, FrameBuffer], batch_keys) -> Replay:
    """The run's :class:`Replay` over ``buffers``; training batches share the ``batches`` seed
    stream (the order of draws is the loop's), diagnostics and recalibration have their own."""
    batches = stream_generator(cfg.seed, "batches")
    tl = buffers["target_learner"]
    # diffil.start_rows_per_buffer shapes what the models train on; diagnostics stay uniform
    starts = cfg.diffil.start_rows_per_buffer if METHODS[cfg.method].learner == "diffil" else 0

    def views(stream_gen, start_rows=0):
        if not batch_keys:
            return {}
        return {n: frame_replay_buffer(buffers[n], keys=batch_keys, generator=stream_gen, start_rows=start_rows)
                for n in BUFFER_NAMES}

    return Replay(target_learner=frame_replay_buffer(tl, generator=batches), model=views(batches, starts),
                  diagnostics=views(stream_generator(cfg.seed, "diagnostics")),
                  recalibration=views(stream_generator(cfg.seed, "recalibration"), starts),
                  sac=frame_replay_buffer(tl, keys=STATE_ROWS, generator=batches, batch_size=cfg.sac.batch_size))


def make_learner(cfg: DIFFILRunConfig, buffers: dict[str, FrameBuffer], device: torch.device) -> ImitationLearner:
    """The method's learner (networks, losses, optimizers, reward), from the ``global`` seed
    (re-seeded here: building a missing dataset draws from the global RNG, and a run starts
    from the same weights whether its datasets were cached or not)."""
    bf16 = resolve_bf16(cfg.bf16, cfg.device)  # already decided when the config came through run_config
    if bf16 and device.type == "cpu" and not cpu_bf16_supported():
        warnings.warn("bf16=true on a CPU without native bf16 kernels (AVX-512 BW/VL/DQ, AVX-NE-CONVERT or AMX): "
                      "autocast emulates bf16 there, several times slower than float32 (docs/measurements.md); "
                      "bf16=false is faster on this machine", stacklevel=2)
    seed_everything(stream_seed(cfg.seed, "global"))

    def autocast():  # bf16 autocast for the CNN work when bf16=true (opt-in: it changes the numerics)
        return torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16)
    return learner_class(cfg.method)(cfg, run_image_size(cfg), device, autocast=autocast, buffers=buffers)


def make_envs(cfg: DIFFILRunConfig):
    """The learner's pixel env (the target, its shifts, the run's image size) and a state-only
    evaluation env of the same target."""
    s = cfg.scenario
    env = make_env(s.target, seed=stream_seed(cfg.seed, "learner_env"), episode="learner",
                   image_size=run_image_size(cfg), shifts=s.target_shifts)
    eval_env = make_env(s.target, from_pixels=False, seed=stream_seed(cfg.seed, "eval_env"), episode="learner")
    return env, eval_env


class SAC(NamedTuple):
    """The target learner: a tanh-Gaussian actor, torchrl ``SACLoss`` (twin Q), its target
    updater and one Adam over every parameter (paper Appendix A.3-A.4)."""

    actor: torch.nn.Module
    loss: torch.nn.Module
    target_updater: object
    optimizer: torch.optim.Optimizer


def make_sac(cfg: DIFFILRunConfig, env, device: torch.device) -> SAC:
    spec = ENV_SPECS[cfg.scenario.target]
    actor = make_sac_actor(spec.state_dim, env.action_spec)
    loss, updater = make_sac_loss(actor, make_sac_critic(spec.state_dim, spec.action_dim), gamma=cfg.sac.gamma,
                                  tau=cfg.sac.tau, alpha_init=cfg.sac.alpha_init)
    loss.to(device)
    return SAC(actor, loss, updater, adam(loss.parameters(), cfg.sac.lr))


def make_collector(cfg: DIFFILRunConfig, env, actor, device: torch.device, epoch: int) -> Iterator:
    """An endless torchrl ``Collector`` of ``budget.env_steps_per_epoch`` learner transitions a
    batch (re)started at ``epoch`` (its env seeded from the ``learner_env`` stream and the epoch)."""
    env.set_seed(stream_seed(cfg.seed, "learner_env", epoch))
    # the policy runs where the actor lives: a different policy_device would make the
    # collector act with its own copy of the actor, which SAC updates never reach
    on_cpu = device.type == "cpu"
    return Collector(env, actor, frames_per_batch=cfg.budget.env_steps_per_epoch, total_frames=-1,
                     reset_at_each_iter=False, policy_device=None if on_cpu else device, env_device=None,
                     storing_device=None if on_cpu else "cpu", auto_register_policy_transforms=False)


# ------------------------------------------------------------------------------------------
# The epoch's phases
# ------------------------------------------------------------------------------------------
def fill_target_learner(cfg: DIFFILRunConfig, tl_replay: ReplayBuffer) -> None:
    """``B^TL`` starts with ``budget.tl_init_size`` random target transitions (paper B.1), learner
    episode length (the learner's rows carry no time label, so no episode is rolled out past the
    rows kept)."""
    n = cfg.budget.tl_init_size
    if n:
        rows = collect_transitions(cfg.scenario.target, None, n, episode="learner",
                                   seed=stream_seed(cfg.seed, "target_learner_init"), image_size=run_image_size(cfg),
                                   progress=cfg.progress, desc="B^TL init", shifts=cfg.scenario.target_shifts,
                                   whole_episodes=False)
        tl_replay.extend(rows)


def model_batch(views: dict[str, ReplayBuffer], n: int, device: torch.device) -> TensorDict:
    """``n`` rows of each of the four buffers, one sub-tensordict per buffer (a model step's input)."""
    return TensorDict({name: views[name].sample(n).to(device) for name in BUFFER_NAMES}, batch_size=[])


def finite_check(on_nan: str, where_epoch: Callable[[], int]) -> LossCheck:
    """The loss check the phases run: ``True`` when every ``loss_*`` entry is finite; otherwise
    :class:`NonFiniteError` (``on_nan=stop``) or a printed skip (``on_nan=skip``)."""
    def check(losses: TensorDict, where: str) -> bool:
        bad = [k for k, v in losses.items() if k.startswith("loss_") and not torch.isfinite(v).all()]
        if not bad:
            return True
        msg = f"non-finite {', '.join(bad)} in {where} at epoch {where_epoch()}"
        if on_nan == "stop":
            raise NonFiniteError(msg + " (the last good checkpoint is kept; on_nan=skip skips such steps)")
        print("skipping step: " + msg, flush=True)
        return False
    return check


def model_phase(learner: ImitationLearner, views: dict[str, ReplayBuffer], steps: int, batch_size: int,
                device: torch.device, check: LossCheck) -> dict:
    """``steps`` model steps of the learner (step ``k`` = 1 .. steps, its schedule's clock), each
    on a fresh :func:`model_batch`; returns the mean of every scalar it logged, ``model/<key>``.
    Nothing (no batch drawn) for a learner without model steps or one that is :attr:`frozen`."""
    if not learner.batch_keys or learner.frozen:
        return {}
    logs: dict[str, list] = {}
    learner.train()
    for k in range(1, steps + 1):
        out = learner.model_step(model_batch(views, batch_size, device), k, check)
        for key, v in out.items():
            if v.numel() == 1:
                logs.setdefault(key, []).append(float(v.detach()))
    return {f"model/{k}": sum(v) / len(v) for k, v in logs.items()}


@torch.no_grad()
def relabel(learner: ImitationLearner, buffers: dict[str, FrameBuffer], recalibration: dict[str, ReplayBuffer],
            batch_size: int, device: torch.device, method: str, epoch: int) -> torch.Tensor:
    """Rewards ``[N, 1]`` of every ``B^TL`` row from the learner's current models, also set on
    ``B^TL`` for the SAC batches (:meth:`~torchrl_diffil.data.FrameBuffer.set_learned_rewards`)."""
    tl = buffers["target_learner"]
    rewards = learner.rewards(tl, lambda: model_batch(recalibration, batch_size, device))
    if not torch.isfinite(rewards).all():
        raise NonFiniteError(f"non-finite {method} reward at epoch {epoch}")
    tl.set_learned_rewards(rewards)
    return rewards


def health_row(learner: ImitationLearner, buffers: dict[str, FrameBuffer], health_rows: dict[str, FrameBuffer],
               diagnostics: dict[str, ReplayBuffer], rewards: torch.Tensor, *, batch_size: int, device: torch.device,
               epoch: int, newest: int, env_steps: int, horizon: int | None = None) -> dict:
    """This epoch's diagnostics (:mod:`~torchrl_diffil.trainers.health`): the learner's own on a
    fresh diagnostic batch (for DIFF-IL: label means in both BatchNorm modes, every
    ``diffil.health_grad_every`` epochs the gradient each loss term sends into the encoder), the
    ``B^TL`` reward distribution and its correlation with the stored true reward, and, once
    the learner has collected (``env_steps``), the learned reward of its ``newest`` rows against
    the target expert's and ``B^TR``'s (:func:`~torchrl_diffil.trainers.health.reward_exploitation`), each
    one's true reward per step of a ``horizon``-step episode (:func:`eval_horizon`: an early
    termination's missing steps count 0, so the scale agrees with ``eval/return_per_step``)."""
    batch = model_batch(diagnostics, batch_size, device) if diagnostics else None
    row = learner.diagnostics(batch, epoch)
    tl = buffers["target_learner"]
    true = tl.data["reward"]
    row.update(reward_distribution(rewards, true, learner.reward_range))
    if learner.fixed_reward:
        row["reward/fixed"] = 1.0  # not learned: a constant one is no failure
    if health_rows and env_steps:
        expert = learner.score_rows(health_rows["target_expert"])
        if expert is not None:  # no per-row reward (GWIL)
            rows = tl.newest_rows(newest)
            row.update(reward_exploitation(
                rewards[rows.to(rewards.device)], _true_per_step(tl, horizon, rows), expert,
                _true_per_step(health_rows["target_expert"], horizon), _true_per_step(buffers["target_random"], horizon),
                learned_random=learner.score_rows(health_rows["target_random"])))
    return row


def _true_per_step(buffer: FrameBuffer, horizon: int | None, rows: torch.Tensor | None = None) -> float:
    """A buffer's (or its ``rows``') true reward per step of a ``horizon``-step episode, an early
    termination's missing steps counted at 0 (:func:`~torchrl_diffil.trainers.health.true_reward_per_step`)."""
    data = buffer.data
    cols = [data[k] if rows is None else data[k][rows] for k in ("reward", "terminated", "step_count")]
    return true_reward_per_step(*cols, horizon)


def eval_horizon(cfg) -> int:
    """Steps of an evaluation episode: ``budget.eval_episode_steps``, or the target's whole episode."""
    return cfg.budget.eval_episode_steps or ENV_SPECS[cfg.scenario.target].expert_episode_length


SAC_LOGGED = ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy")


def sac_update(sac: SAC, batch: TensorDict, check: LossCheck, device: torch.device) -> dict | None:
    """One SAC update (actor, twin Q, entropy weight) on a ``B^TL`` batch with learned rewards;
    its logged scalars, or ``None`` for a step skipped by ``check``."""
    if device.type != "cpu":
        # on CPU the batch stays device-less: SACLoss is slower on a tensordict that carries
        # a device (per-entry device checks; docs/measurements.md)
        batch = batch.to(device)
    out = sac.loss(batch)
    if not check(out, "SAC loss"):
        return None
    total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
    sac.optimizer.zero_grad(set_to_none=True)
    total.backward()
    sac.optimizer.step()
    sac.target_updater.step()
    return {key: float(out[key].detach()) for key in SAC_LOGGED}


def collect(collector: Iterator, tl_replay: ReplayBuffer) -> int:
    """One collector batch of learner transitions into ``B^TL``; returns how many."""
    batch = next(collector)
    tl_replay.extend(transitions_from_rollout(batch))
    return batch.numel()


def evaluate(cfg: DIFFILRunConfig, eval_env, actor, epoch: int, eval_returns: list[float]) -> tuple[dict, dict | None]:
    """Evaluation due after epoch ``epoch`` (1-based), on the true target reward (never used in
    training): ``budget.eval_episodes`` every ``budget.eval_every`` epochs (appended to
    ``eval_returns``, whose last 10 are the paper's measure) and ``budget.final_eval_episodes``
    every ``budget.final_eval_every`` epochs and at the last one. Returns the row's ``eval/*``
    entries and, when the final evaluation ran, its record (epoch, returns, mean)."""
    b = cfg.budget
    H = eval_horizon(cfg)
    # seeded from the epoch: a resumed run evaluates from the same starts as an unbroken one
    eval_env.set_seed(stream_seed(cfg.seed, "eval_env", epoch))
    out, final = {}, None
    last = epoch == b.epochs
    if epoch % b.eval_every == 0 or last:
        rets = evaluate_policy(eval_env, actor, b.eval_episodes, H)
        eval_returns.extend(rets)
        out["eval/return"] = sum(rets) / len(rets)
        out["eval/return_per_step"] = out["eval/return"] / H
        out["eval/last10_mean"] = sum(eval_returns[-10:]) / len(eval_returns[-10:])
    if epoch % b.final_eval_every == 0 or last:
        rets = evaluate_policy(eval_env, actor, b.final_eval_episodes, H)
        out["eval/final_mean"] = sum(rets) / len(rets)
        out["eval/final_std"] = float(torch.tensor(rets).std()) if len(rets) > 1 else 0.0
        final = {"epoch": epoch, "returns": rets, "mean": out["eval/final_mean"]}
    return out, final


class PhaseTimer:
    """Wall time of each named phase of an epoch: ``with timer("model"): ...``."""

    def __init__(self):
        self.times: dict[str, float] = {}

    @contextmanager
    def __call__(self, name: str):
        t = time.perf_counter()
        try:
            yield
        finally:
            self.times[name] = time.perf_counter() - t


def finish_row(row: dict, times: dict[str, float], history: list[dict], model_gflop: float) -> dict:
    """Completes an epoch's metrics row: the health flags and verdict given the epochs before,
    the wall time of each phase (``time/<phase>_s``, ``time/epoch_s`` their sum), the model
    phase's FLOPs and achieved rate (``perf/model_gflop``, ``perf/model_gflops_per_s``, how close
    it ran to the machine: docs/measurements.md) and the process's peak memory."""
    flags = health_flags(row, history)
    row["health/flags"] = flags
    row["health/failed"] = float(any(is_failure(f) for f in flags))
    row["health/verdict"] = "; ".join(flags) if flags else "healthy"
    row.update({f"time/{name}_s": t for name, t in times.items()})
    row["time/epoch_s"] = sum(times.values())
    if model_gflop:
        row["perf/model_gflop"] = model_gflop
        row["perf/model_gflops_per_s"] = model_gflop / times["model"]
    row["memory/peak_rss_mib"] = peak_rss_mib()
    return row


def progress_line(row: dict, final_eval_episodes: int) -> str:
    """One line per epoch: returns, the reward's state and the health verdict."""
    parts = [f"epoch {row['epoch']}"]
    if "eval/return" in row:
        parts.append(f"return {row['eval/return']:.1f} (last10 {row['eval/last10_mean']:.1f})")
    if "eval/final_mean" in row:
        parts.append(f"{final_eval_episodes}-episode mean {row['eval/final_mean']:.1f}")
    corr = row.get("reward/corr_true")
    parts.append(f"reward {row['reward/mean']:.3g}+-{row['reward/std']:.2g}"
                 + (f" r_true {corr:.2f}" if corr is not None else ""))
    if "model/wasserstein_seq" in row:  # methods without a WGAN critic have none
        parts.append(f"W_seq {row['model/wasserstein_seq']:.3g}")
    parts.append("health: " + row["health/verdict"])
    return " | ".join(parts)


# ------------------------------------------------------------------------------------------
# The run's state: checkpoint, resume, metrics
# ------------------------------------------------------------------------------------------
@dataclass
class ImitationRun:
    """Everything a run checkpoints and reports: its pieces (as the ``make_*`` functions built
    them) and its progress. The recipe's loop updates ``epoch``, ``env_steps``, ``history``,
    ``eval_returns``, ``final_eval`` and ``wall``; :meth:`save_checkpoint` writes all of it
    atomically (models, optimizers, SAC and target networks, the whole ``B^TL``, every RNG and
    generator state) and :meth:`load_checkpoint` restores it, so a killed run continues as if
    unbroken (tested)."""

    cfg: DIFFILRunConfig
    run_dir: Path
    buffers: dict[str, FrameBuffer]
    replay: Replay
    learner: ImitationLearner
    sac: SAC
    env: object
    eval_env: object
    health_rows: dict[str, FrameBuffer] = field(default_factory=dict)
    device: torch.device = torch.device("cpu")
    logger: object = None
    epoch: int = 0
    env_steps: int = 0
    wall: float = 0.0
    history: list[dict] = field(default_factory=list)
    eval_returns: list[float] = field(default_factory=list)
    final_eval: dict | None = None
    #: the processes that trained the run, oldest first: the epoch each began at, its code
    #: (:func:`~torchrl_diffil.runtime.code_version`) and machine (:meth:`begin_segment`)
    segments: list[dict] = field(default_factory=list)
    _model_phase_flops: float | None = None

    @property
    def checkpoint_path(self) -> Path:
        return self.run_dir / "checkpoint.pt"

    def model_phase_gflop(self) -> float:
        """GFLOPs of one epoch's model phase (:func:`~torchrl_diffil.trainers.flops.model_step_flops`
        over one cycle of the model-step schedule, times the epoch's model steps), counted once per
        process on the first rows of each buffer; 0 for a method without model steps."""
        if self._model_phase_flops is None:
            self._model_phase_flops = 0.0
            if self.learner.batch_keys and all(len(self.buffers[n]) for n in BUFFER_NAMES):
                rows = self.cfg.scenario.model_batch_size
                batch = TensorDict({n: self.buffers[n].gather(torch.arange(rows) % len(self.buffers[n]),
                                                              keys=self.learner.batch_keys).to(self.device)
                                    for n in BUFFER_NAMES}, batch_size=[])
                self._model_phase_flops = (model_step_flops(self.learner, batch, self.cfg.diffil.critic_steps_per_generator_step)
                                           * self.learner.model_steps(self.cfg.scenario.model_train_num))
        return self._model_phase_flops / 1e9

    def log(self, row: dict) -> None:
        """The row's numbers to the run's torchrl logger (at the learner's env steps)."""
        if self.logger is not None:
            for k, v in row.items():
                if isinstance(v, (int, float)) and math.isfinite(v):
                    self.logger.log_scalar(k, v, step=self.env_steps)

    def state_dict(self) -> dict:
        gens = {"generator": self.replay.sac.sampler.generator,
                "diag_generator": _views_generator(self.replay.diagnostics),
                "recal_generator": _views_generator(self.replay.recalibration)}
        return {
            **self.learner.state_dict(), "sac": self.sac.loss.state_dict(), "opt_sac": self.sac.optimizer.state_dict(),
            "target_learner": self.buffers["target_learner"].state_dict(), "rng": rng_state(),
            **{k: g.get_state() for k, g in gens.items() if g is not None},
            "epoch": self.epoch, "env_steps": self.env_steps,
            "wall": self.wall, "eval_returns": torch.tensor(self.eval_returns, dtype=torch.float64),
            "history_json": torch.frombuffer(bytearray(json.dumps(self.history).encode()), dtype=torch.uint8),
            "final_eval_json": torch.frombuffer(bytearray(json.dumps(self.final_eval).encode()), dtype=torch.uint8),
            "segments_json": torch.frombuffer(bytearray(json.dumps(self.segments).encode()), dtype=torch.uint8),
        }

    def begin_segment(self) -> dict:
        """Record that this process trains the run from its current epoch, with its code and
        machine (a resumed run may continue on another commit or CPU: its results say so); not
        recorded for a run that has already run its budget."""
        seg = {"from_epoch": self.epoch, **code_version(), "machine": machine_info()}
        if self.epoch >= self.cfg.budget.epochs:  # a finished run, resumed: this process trains nothing
            return seg
        self.segments.append(seg)
        return seg

    def save_checkpoint(self) -> Path:
        return atomic_save(self.state_dict(), self.checkpoint_path)

    def load_checkpoint(self, path: str | Path | None = None) -> None:
        # on the CPU: RNG and generator states must be CPU tensors, and B^TL lives on the CPU
        # (load_state_dict moves model and optimizer tensors to the models' device)
        ck = safe_load(path or self.checkpoint_path, map_location="cpu")
        self.learner.load_state_dict(ck)
        self.sac.loss.load_state_dict(ck["sac"])
        self.sac.optimizer.load_state_dict(ck["opt_sac"])
        self.buffers["target_learner"].load_state_dict(ck["target_learner"])
        set_rng_state(ck["rng"])
        self.replay.sac.sampler.generator.set_state(ck["generator"])
        for name, views in (("diag_generator", self.replay.diagnostics), ("recal_generator", self.replay.recalibration)):
            gen = _views_generator(views)
            if name in ck and gen is not None:  # absent from older checkpoints
                gen.set_state(ck[name])
        if "final_eval_json" in ck:
            self.final_eval = json.loads(bytes(ck["final_eval_json"].tolist()).decode())
        self.segments = checkpoint_segments(ck)
        self.epoch, self.env_steps, self.wall = int(ck["epoch"]), int(ck["env_steps"]), float(ck["wall"])
        self.eval_returns = ck["eval_returns"].tolist()
        self.history = json.loads(bytes(ck["history_json"].tolist()).decode())

    def metrics(self) -> dict:
        """The run's summary (what ``metrics.json`` holds)."""
        last10 = self.eval_returns[-10:]
        return {
            "scenario": self.cfg.scenario.id, "method": self.cfg.method, "seed": self.cfg.seed,
            "epochs_done": self.epoch, "epochs_planned": self.cfg.budget.epochs, "env_steps": self.env_steps,
            "wall_time_s": self.wall, "final_return_last10_mean": sum(last10) / len(last10) if last10 else None,
            "final_eval": self.final_eval, "health": health_summary(self.history),
            "eval_returns": self.eval_returns, "history": self.history, "config": asdict(self.cfg),
            "render_revisions": render_revisions(self.cfg), "env_descriptions": env_descriptions(self.cfg),
            "segments": self.segments,
        }

    def write_metrics(self) -> dict:
        summary = self.metrics()
        (self.run_dir / "metrics.json").write_text(json.dumps(summary, indent=2))
        return summary


def checkpoint_segments(ck: dict) -> list[dict]:
    """The processes a checkpoint records (:attr:`ImitationRun.segments`); one from before they were
    recorded gets a single unrecorded segment from epoch 0, so its results never credit the
    resuming machine with the epochs before."""
    if "segments_json" in ck:
        return json.loads(bytes(ck["segments_json"].tolist()).decode())
    return [{"from_epoch": 0, "commit": None, "machine": None, "unrecorded": True}]


def _views_generator(views: dict[str, ReplayBuffer]) -> torch.Generator | None:
    """The one generator a set of per-buffer views shares (``None`` without views)."""
    for rb in views.values():
        return rb.sampler.generator
    return None
