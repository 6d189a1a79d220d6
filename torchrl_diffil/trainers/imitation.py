"""The epoch loop of every method (paper Algorithm 1, Appendix B.1): collector → replay buffers
→ the method's model steps → rewards → SAC.

The four buffers are torchrl ``ReplayBuffer`` objects over frame stores
(:func:`~torchrl_diffil.data.frame_replay_buffer`): the static ``B^SE, B^SR, B^TR`` and the
learner's FIFO ``B^TL``, which a torchrl ``Collector`` fills. The method itself is an
:class:`~torchrl_diffil.trainers.learners.ImitationLearner` (DIFF-IL, its ablations, the
comparison methods, SAC on the true reward); everything else is shared, so the methods
compare on equal footing. Per epoch (:meth:`ImitationTrainer.train_epoch`):

1. ``N_model`` model steps of the learner on batches sampled from the four replay buffers
   (``B^SE, B^SR`` source, ``B^TR, B^TL`` target); for DIFF-IL the WGAN critics every step on
   features computed without encoder gradients, the encoder / decoders / label nets every
   ``n = 5`` steps.
2. ``B^TL`` relabelled once with the current (now frozen) models (for DIFF-IL: every stored
   frame encoded once, rewards ``R_t`` of Eq. A.6 from the per-frame features, the same
   numbers as the :class:`~torchrl_diffil.transforms.DIFFILReward` transform on sampled
   batches, tested).
3. The run's health diagnostics (:mod:`~torchrl_diffil.trainers.health`): the shared reward
   diagnostics and the learner's own.
4. ``N_RL`` SAC updates (torchrl ``SACLoss``, true target states) on ``B^TL`` batches.
5. 1,000 new learner transitions collected into ``B^TL``.
6. Evaluation on the true target reward (never used for training); :meth:`ImitationTrainer.run`
   then logs and writes an atomic checkpoint (models, optimizers, SAC, ``B^TL``, RNG state,
   epoch, history).
"""
from __future__ import annotations

import json
import math
import sys
import time
import warnings
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from tqdm import tqdm

from ..data import FrameBuffer, load_or_build_dataset, transitions_from_rollout
from ..data.buffer import frame_replay_buffer
from ..data.datasets import collect_transitions
from ..envs import ENV_SPECS, make_env, registered_description, render_revision
from ..modules.fused import cpu_bf16_supported
from ..modules.sac import make_sac_actor, make_sac_critic, make_sac_loss
from ..objectives import BUFFER_NAMES
from .common import adam, atomic_save, evaluate_policy, rng_state, safe_load, seed_everything, set_rng_state
from .config import DIFFILRunConfig
from .flops import model_step_flops
from .health import health_flags, health_summary, is_failure, reward_distribution, reward_exploitation
from .learners import ImitationLearner, learner_class

__all__ = ["ImitationTrainer", "NonFiniteError", "load_static_datasets", "run_image_size"]

_SAC_COLUMNS = ("observation", "action", "next_observation", "done", "terminated")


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


class ImitationTrainer:
    """Builds every piece of a run from a validated :class:`DIFFILRunConfig` and runs it: the
    method's :class:`~torchrl_diffil.trainers.learners.ImitationLearner` (``cfg.method``) and
    the shared parts (datasets, ``B^TL``, collector, SAC, evaluation, health, checkpoints).

    Args:
        cfg: the validated run configuration.
        run_dir: where the checkpoint, metrics, logs and learning curve go.
        logger: a torchrl ``Logger`` (or ``None``).
    """

    def __init__(self, cfg: DIFFILRunConfig, run_dir: str | Path, logger=None):
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.logger = logger
        self.device = torch.device(cfg.device)
        if cfg.bf16 and self.device.type == "cpu" and not cpu_bf16_supported():
            warnings.warn("bf16=true on a CPU without native bf16 kernels (AVX-512 BW/VL/DQ, AVX-NE-CONVERT or AMX): "
                          "autocast emulates bf16 there, several times slower than float32 (docs/measurements.md); "
                          "bf16=false is faster on this machine", stacklevel=2)
        s, b = cfg.scenario, cfg.budget
        self.source, self.target = s.source, s.target
        seed_everything(cfg.seed)
        self.image_size = run_image_size(cfg)
        # --- static datasets (paper B.1: B^SE, B^SR, B^TR; only those the method reads) --------
        learner_cls = learner_class(cfg.method)
        self.buffers = load_static_datasets(cfg, progress=cfg.progress, names=learner_cls.static_buffers)
        self.buffers["target_learner"] = FrameBuffer(capacity=b.tl_buffer_size)
        # the target's own expert, scored by the learned reward for the "reward exploited" check
        # against B^TR (the methods without B^TR, oracle_sac and GWIL, have no per-row reward)
        self.target_expert = None
        if b.health_expert_steps and "target_random" in learner_cls.static_buffers:
            self.target_expert = load_static_datasets(cfg, progress=cfg.progress, names=("target_expert",),
                                                      size=b.health_expert_steps)["target_expert"]
            # as many B^TR rows (whole episodes from its start), for the "reward pays random behaviour" check
            self.target_random_sample = FrameBuffer(data=self.buffers["target_random"].data[:b.health_expert_steps])
        # --- the method: its models, losses and reward ---------------------------------------------
        # seeded again: building a missing dataset draws from the global RNG, and a run must
        # start from the same weights whether its datasets were cached or not
        seed_everything(cfg.seed)
        self.learner: ImitationLearner = learner_cls(cfg, self.image_size, self.device, autocast=self._autocast,
                                                     buffers=self.buffers)
        # --- target learner (SAC on true target states) -----------------------------------------
        spec_t = ENV_SPECS[s.target]
        # the shifts' noise stream from a seed of its own: B^TR was rendered with seed cfg.seed
        self.env = make_env(s.target, seed=cfg.seed + 1000, episode="learner", image_size=self.image_size,
                            shifts=s.target_shifts)
        self.eval_env = make_env(s.target, from_pixels=False, seed=cfg.seed + 10_000, episode="learner")
        self.actor = make_sac_actor(spec_t.state_dim, self.env.action_spec)
        self.critic = make_sac_critic(spec_t.state_dim, spec_t.action_dim)
        self.sac_loss, self.target_updater = make_sac_loss(self.actor, self.critic, gamma=cfg.gamma, tau=cfg.tau,
                                                                alpha_init=cfg.sac_alpha_init)
        self.sac_loss.to(self.device)
        self.opt_sac = adam(self.sac_loss.parameters(), cfg.sac_lr)
        self.generator = torch.Generator().manual_seed(cfg.seed)
        # diagnostics draw their own batches: turning them on or off leaves training unchanged;
        # the BatchNorm recalibration (part of training) has its own draws too
        self.diag_generator = torch.Generator().manual_seed(cfg.seed + 7)
        self.recal_generator = torch.Generator().manual_seed(cfg.seed + 8)
        # --- replay buffers (torchrl ReplayBuffer over the frame stores) ---------------------------
        # B^TL as the collector writes it and a user samples it (full rows, reward transform-ready)
        self.tl_replay = frame_replay_buffer(self.buffers["target_learner"], generator=self.generator)
        # the model losses' view of the four buffers: only their keys, no per-row frame copies
        keys = self.learner.batch_keys
        replays = {}
        for name, gen in (("model", self.generator), ("diag", self.diag_generator), ("recal", self.recal_generator)):
            replays[name] = {n: frame_replay_buffer(self.buffers[n], keys=keys, generator=gen)
                             for n in BUFFER_NAMES} if keys else None
        self.model_replay, self.diag_replay, self.recal_replay = replays["model"], replays["diag"], replays["recal"]
        # --- state -------------------------------------------------------------------------------
        self.epoch = 0
        self.env_steps = 0
        self.history: list[dict] = []
        self.eval_returns: list[float] = []
        self.wall = 0.0
        self.final_eval: dict | None = None
        self._collector = None
        self._model_phase_flops: float | None = None

    # ------------------------------------------------------------------------------ B^TL
    def fill_initial_target_learner(self) -> None:
        """``B^TL`` starts with random target transitions (paper B.1), learner episode length
        (the learner's rows carry no time label, so no episode is rolled out past the rows kept)."""
        n = self.cfg.budget.tl_init_size
        if n:
            rows = collect_transitions(self.target, None, n, episode="learner", seed=self.cfg.seed + 1,
                                       image_size=self.image_size, progress=self.cfg.progress, desc="B^TL init",
                                       shifts=self.cfg.scenario.target_shifts, whole_episodes=False)
            self.tl_replay.extend(rows)

    def collect(self) -> None:
        """Collects ``budget.env_steps_per_epoch`` learner transitions into ``B^TL`` (torchrl ``Collector``)."""
        if self._collector is None:
            self.env.set_seed(self.cfg.seed + 1000 + self.epoch)
            # the policy runs where the actor lives: a different policy_device would make the
            # collector act with its own copy of the actor, which SAC updates never reach
            on_cpu = self.device.type == "cpu"
            self._collector = Collector(self.env, self.actor, frames_per_batch=self.cfg.budget.env_steps_per_epoch,
                                        total_frames=-1, reset_at_each_iter=False,
                                        policy_device=None if on_cpu else self.device, env_device=None,
                                        storing_device=None if on_cpu else "cpu",
                                        auto_register_policy_transforms=False)
            self._collector_iter = iter(self._collector)
        batch = next(self._collector_iter)
        self.tl_replay.extend(transitions_from_rollout(batch))
        self.env_steps += batch.numel()

    # ------------------------------------------------------------------------------ models
    def model_batch(self, replay: dict | None = None) -> TensorDict:
        """``model_batch_size`` samples of each buffer, one sub-tensordict per buffer (the input
        of the learner's model step), drawn from ``replay`` (default: the training draws)."""
        n = self.cfg.scenario.model_batch_size
        replay = self.model_replay if replay is None else replay
        return TensorDict({name: replay[name].sample(n).to(self.device) for name in BUFFER_NAMES}, batch_size=[])

    def model_phase_flops(self) -> float:
        """FLOPs of one epoch's model phase (:func:`~torchrl_diffil.trainers.flops.model_step_flops`
        over one cycle of the model-step schedule, times ``model_train_num``), counted once per
        process on the first rows of each buffer; 0 for a method without model steps."""
        if self._model_phase_flops is None:
            self._model_phase_flops = 0.0
            if self.learner.batch_keys and all(len(self.buffers[name]) for name in BUFFER_NAMES):
                n = self.cfg.scenario.model_batch_size
                idx = torch.arange(n)
                batch = TensorDict({name: self.buffers[name].gather(idx % len(self.buffers[name]),
                                                                    keys=self.learner.batch_keys).to(self.device)
                                    for name in BUFFER_NAMES}, batch_size=[])
                cycle = self.cfg.critic_steps_per_generator_step
                self._model_phase_flops = (model_step_flops(self.learner, batch, cycle)
                                           * self.cfg.scenario.model_train_num)
        return self._model_phase_flops

    def _check_finite(self, losses: TensorDict, where: str) -> bool:
        bad = [k for k, v in losses.items() if k.startswith("loss_") and not torch.isfinite(v).all()]
        if bad:
            msg = f"non-finite {', '.join(bad)} in {where} at epoch {self.epoch}"
            if self.cfg.on_nan == "stop":
                raise NonFiniteError(msg + " (the last good checkpoint is kept; on_nan=skip skips such steps)")
            tqdm.write("skipping step: " + msg)
            return False
        return True

    def _autocast(self):
        """bf16 autocast for the CNN work when ``bf16=true`` (opt-in: it changes the numerics)."""
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.cfg.bf16)

    def model_phase(self) -> dict:
        """``model_train_num`` model steps of the learner (none for a method without models)."""
        if not self.learner.batch_keys:
            return {}
        logs: dict[str, list] = {}
        self.learner.train()
        for k in range(1, self.cfg.scenario.model_train_num + 1):
            out = self.learner.model_step(self.model_batch(), k, self._check_finite)
            for key, v in out.items():
                if v.numel() == 1:
                    logs.setdefault(key, []).append(float(v.detach()))
        return {f"model/{k}": sum(v) / len(v) for k, v in logs.items()}

    # ------------------------------------------------------------------------------ rewards
    @torch.no_grad()
    def relabel_target_learner(self) -> torch.Tensor:
        """Rewards ``[N, 1]`` of every ``B^TL`` row from the learner's current models."""
        rewards = self.learner.rewards(self.buffers["target_learner"], lambda: self.model_batch(self.recal_replay))
        if not torch.isfinite(rewards).all():
            raise NonFiniteError(f"non-finite {self.cfg.method} reward at epoch {self.epoch}")
        return rewards

    # ------------------------------------------------------------------------------ health
    def health(self, rewards: torch.Tensor) -> dict:
        """This epoch's diagnostics (:mod:`~torchrl_diffil.trainers.health`): the learner's own
        on a fresh diagnostic batch (for DIFF-IL: label means in both BatchNorm modes, every
        ``health_grad_every`` epochs the gradient each loss term sends into the encoder), and
        the ``B^TL`` reward distribution and its correlation with the stored true reward."""
        td = self.model_batch(self.diag_replay) if self.diag_replay is not None else None
        row = self.learner.diagnostics(td, self.epoch + 1)
        true = self.buffers["target_learner"].data["reward"]
        row.update(reward_distribution(rewards, true, self.learner.reward_range))
        row.update(self._exploitation(rewards, true))
        return row

    def _exploitation(self, rewards: torch.Tensor, true: torch.Tensor) -> dict:
        """:func:`~torchrl_diffil.trainers.health.reward_exploitation` on the rows the learner
        collected last epoch (none before the first collection)."""
        if self.target_expert is None or self.env_steps == 0:
            return {}
        expert = self.learner.score_rows(self.target_expert)
        if expert is None:  # no per-row reward (GWIL)
            return {}
        newest = self.buffers["target_learner"].newest_rows(self.cfg.budget.env_steps_per_epoch)
        return reward_exploitation(rewards[newest.to(rewards.device)], true[newest], expert,
                                   self.target_expert.data["reward"],
                                   float(self.buffers["target_random"].data["reward"].double().mean()),
                                   learned_random=self.learner.score_rows(self.target_random_sample))

    # ------------------------------------------------------------------------------ SAC
    def rl_phase(self, rewards: torch.Tensor) -> dict:
        buf = self.buffers["target_learner"]
        data = buf.data
        logs: dict[str, list] = {}
        for _ in range(self.cfg.scenario.rl_train_num):
            # SAC reads only the state-side columns of B^TL, by index: sampling whole rows from
            # tl_replay would also gather their frame sequences (docs/measurements.md)
            idx = buf.sample_indices(self.cfg.rl_batch_size, self.generator)
            obs, act, next_obs, done, term = (data.get(k)[idx] for k in _SAC_COLUMNS)
            batch = TensorDict({
                "observation": obs, "action": act,
                "next": {"observation": next_obs, "reward": rewards[idx.to(rewards.device)],
                         "done": done, "terminated": term},
            }, batch_size=[idx.shape[0]])
            if self.device.type != "cpu":
                # on CPU the batch stays device-less: SACLoss is slower on a tensordict that
                # carries a device (per-entry device checks; docs/measurements.md)
                batch = batch.to(self.device)
            out = self.sac_loss(batch)
            if not self._check_finite(out, "SAC loss"):
                continue
            total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
            self.opt_sac.zero_grad(set_to_none=True)
            total.backward()
            self.opt_sac.step()
            self.target_updater.step()
            for key in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"):
                logs.setdefault(key, []).append(float(out[key].detach()))
        return {f"sac/{k}": sum(v) / len(v) for k, v in logs.items()}

    # ------------------------------------------------------------------------------ loop
    def _progress_line(self, row: dict) -> str:
        """One line per epoch: returns, the reward's state and the health verdict."""
        parts = [f"epoch {row['epoch']}"]
        if "eval/return" in row:
            parts.append(f"return {row['eval/return']:.1f} (last10 {row['eval/last10_mean']:.1f})")
        if "eval/final_mean" in row:
            parts.append(f"{self.cfg.budget.final_eval_episodes}-episode mean {row['eval/final_mean']:.1f}")
        corr = row.get("reward/corr_true")
        parts.append(f"reward {row['reward/mean']:.3g}+-{row['reward/std']:.2g}"
                     + (f" r_true {corr:.2f}" if corr is not None else ""))
        if "model/wasserstein_seq" in row:  # methods without a WGAN critic have none
            parts.append(f"W_seq {row['model/wasserstein_seq']:.3g}")
        parts.append("health: " + row["health/verdict"])
        return " | ".join(parts)

    def train_epoch(self) -> dict:
        """One epoch of Algorithm 1 (module docstring, steps 1-6 without the checkpoint).

        Returns the epoch's metrics row: losses and diagnostics, evaluation when due, the
        health flags and verdict, and the wall time of each phase (``time/<phase>_s`` for
        model, relabel, health, rl, collect, eval; ``time/epoch_s`` their sum), the model
        phase's FLOPs and achieved rate (``perf/model_gflop``, ``perf/model_gflops_per_s``) and
        the process's peak memory so far (``memory/peak_rss_mib``).
        """
        cfg = self.cfg
        times: dict[str, float] = {}

        @contextmanager
        def phase(name: str):
            t = time.perf_counter()
            yield
            times[name] = time.perf_counter() - t

        with phase("model"):
            torch.set_num_threads(cfg.threads_model)
            row = self.model_phase()
        with phase("relabel"):
            rewards = self.relabel_target_learner()
        with phase("health"):
            row.update(self.health(rewards))
        with phase("rl"):
            torch.set_num_threads(cfg.threads_rl)
            row.update(self.rl_phase(rewards))
        with phase("collect"):
            self.collect()
        self.epoch += 1
        row.update({"epoch": self.epoch, "env_steps": self.env_steps})
        with phase("eval"):
            row.update(self.evaluate())
        flags = health_flags(row, self.history)
        row["health/flags"] = flags
        row["health/failed"] = float(any(is_failure(f) for f in flags))
        row["health/verdict"] = "; ".join(flags) if flags else "healthy"
        row.update({f"time/{name}_s": t for name, t in times.items()})
        row["time/epoch_s"] = sum(times.values())
        gflop = self.model_phase_flops() / 1e9
        if gflop:  # how close the model phase ran to the machine (docs/measurements.md)
            row["perf/model_gflop"] = gflop
            row["perf/model_gflops_per_s"] = gflop / times["model"]
        row["memory/peak_rss_mib"] = peak_rss_mib()
        return row

    def evaluate(self) -> dict:
        """Evaluation due at this epoch, on the true target reward (never used in training):
        ``budget.eval_episodes`` every ``budget.eval_every`` epochs (the running last-10 mean of
        the paper) and ``budget.final_eval_episodes`` every ``budget.final_eval_every`` epochs
        and at the last one."""
        b = self.cfg.budget
        H = b.eval_episode_steps or ENV_SPECS[self.target].expert_episode_length
        # seeded from the epoch: a resumed run evaluates from the same starts as an unbroken one
        self.eval_env.set_seed(self.cfg.seed + 10_000 + self.epoch)
        out = {}
        last = self.epoch == b.epochs
        if self.epoch % b.eval_every == 0 or last:
            rets = evaluate_policy(self.eval_env, self.actor, b.eval_episodes, H)
            self.eval_returns.extend(rets)
            out["eval/return"] = sum(rets) / len(rets)
            out["eval/return_per_step"] = out["eval/return"] / H
            out["eval/last10_mean"] = sum(self.eval_returns[-10:]) / len(self.eval_returns[-10:])
        if self.epoch % b.final_eval_every == 0 or last:
            rets = evaluate_policy(self.eval_env, self.actor, b.final_eval_episodes, H)
            out["eval/final_mean"] = sum(rets) / len(rets)
            out["eval/final_std"] = float(torch.tensor(rets).std()) if len(rets) > 1 else 0.0
            self.final_eval = {"epoch": self.epoch, "returns": rets, "mean": out["eval/final_mean"]}
        return out

    def run(self) -> dict:
        """Runs (or resumes, with ``resume=true``) until ``budget.epochs``; checkpoints every epoch."""
        cfg, b = self.cfg, self.cfg.budget
        ckpt = self.run_dir / "checkpoint.pt"
        if cfg.resume and ckpt.exists():
            self.load_checkpoint(ckpt)
        elif len(self.buffers["target_learner"]) == 0:
            self.fill_initial_target_learner()
        bar = tqdm(total=b.epochs, initial=self.epoch, disable=not cfg.progress, desc=f"{cfg.method} {cfg.scenario.id}")
        t0 = time.time() - self.wall
        while self.epoch < b.epochs:
            row = self.train_epoch()
            line = self._progress_line(row)
            bar.set_postfix_str(line)
            tqdm.write(line)
            self.wall = time.time() - t0
            row["time/wall_s"] = self.wall
            self.history.append(row)
            if self.logger is not None:
                for k, v in row.items():
                    if isinstance(v, (int, float)) and math.isfinite(v):
                        self.logger.log_scalar(k, v, step=self.env_steps)
            self.save_checkpoint(ckpt)
            self.write_metrics()
            bar.update(1)
        bar.close()
        self.close()
        return self.write_metrics()

    def close(self) -> None:
        """Stops the collector (its env stays usable)."""
        if self._collector is not None:
            self._collector.shutdown()
            self._collector = None

    # ------------------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        return {
            **self.learner.state_dict(), "sac": self.sac_loss.state_dict(), "opt_sac": self.opt_sac.state_dict(),
            "target_learner": self.buffers["target_learner"].state_dict(), "rng": rng_state(),
            "generator": self.generator.get_state(), "diag_generator": self.diag_generator.get_state(),
            "recal_generator": self.recal_generator.get_state(),
            "epoch": self.epoch, "env_steps": self.env_steps,
            "wall": self.wall, "eval_returns": torch.tensor(self.eval_returns, dtype=torch.float64),
            "history_json": torch.frombuffer(bytearray(json.dumps(self.history).encode()), dtype=torch.uint8),
            "final_eval_json": torch.frombuffer(bytearray(json.dumps(self.final_eval).encode()), dtype=torch.uint8),
        }

    def save_checkpoint(self, path: str | Path) -> Path:
        return atomic_save(self.state_dict(), path)

    def load_checkpoint(self, path: str | Path) -> None:
        # on the CPU: RNG and generator states must be CPU tensors, and B^TL lives on the CPU
        # (load_state_dict moves model and optimizer tensors to the models' device)
        ck = safe_load(path, map_location="cpu")
        self.learner.load_state_dict(ck)
        self.sac_loss.load_state_dict(ck["sac"])
        self.opt_sac.load_state_dict(ck["opt_sac"])
        self.buffers["target_learner"].load_state_dict(ck["target_learner"])
        set_rng_state(ck["rng"])
        self.generator.set_state(ck["generator"])
        for name in ("diag_generator", "recal_generator"):  # absent from older checkpoints
            if name in ck:
                getattr(self, name).set_state(ck[name])
        if "final_eval_json" in ck:
            self.final_eval = json.loads(bytes(ck["final_eval_json"].tolist()).decode())
        self.epoch, self.env_steps, self.wall = int(ck["epoch"]), int(ck["env_steps"]), float(ck["wall"])
        self.eval_returns = ck["eval_returns"].tolist()
        self.history = json.loads(bytes(ck["history_json"].tolist()).decode())

    def write_metrics(self) -> dict:
        last10 = self.eval_returns[-10:]
        summary = {
            "scenario": self.cfg.scenario.id, "method": self.cfg.method, "seed": self.cfg.seed,
            "epochs_done": self.epoch, "epochs_planned": self.cfg.budget.epochs, "env_steps": self.env_steps,
            "wall_time_s": self.wall, "final_return_last10_mean": sum(last10) / len(last10) if last10 else None,
            "final_eval": self.final_eval, "health": health_summary(self.history),
            "eval_returns": self.eval_returns, "history": self.history, "config": asdict(self.cfg),
            "render_revisions": render_revisions(self.cfg), "env_descriptions": env_descriptions(self.cfg),
        }
        (self.run_dir / "metrics.json").write_text(json.dumps(summary, indent=2))
        return summary
