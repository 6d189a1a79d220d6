"""The DIFF-IL epoch loop (paper Algorithm 1, Appendix B.1).

Per epoch:

1. ``N_model`` model steps on batches drawn from the four buffers (``B^SE, B^SR`` source,
   ``B^TR, B^TL`` target): the WGAN critics every step on features computed without encoder
   gradients, the encoder / decoders / label nets every ``n = 5`` steps.
2. ``B^TL`` relabelled once with the current (now frozen) models: every stored frame encoded
   once, rewards ``R_t`` (Eq. A.6) from the per-frame features
   (:func:`~torchrl_diffil.transforms.relabel_rewards_from_features`; the same numbers as the
   :class:`~torchrl_diffil.transforms.DIFFILReward` transform, tested).
3. ``N_RL`` SAC updates (torchrl ``SACLoss``, true target states) on ``B^TL`` batches.
4. 1,000 new learner transitions collected by a torchrl ``Collector`` into the FIFO ``B^TL``.
5. Evaluation on the true target reward (never used for training), logging, an atomic
   checkpoint (models, optimizers, SAC, ``B^TL``, RNG state, epoch, history).
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import asdict
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from tqdm import tqdm

from ..data import FrameBuffer, load_or_build_dataset, transitions_from_rollout
from ..data.datasets import collect_transitions
from ..envs import ENV_SPECS, make_env
from ..modules import make_diffil_models
from ..modules.sac import init_lazy, make_sac_actor, make_sac_critic, make_sac_loss
from ..objectives import DIFFILLoss
from ..transforms import DIFFILReward
from .common import adam, atomic_save, evaluate_policy, rng_state, safe_load, seed_everything, set_rng_state
from .config import DIFFILRunConfig
from .health import (encoder_gradient_norms, health_flags, health_summary, is_failure, label_means_by_mode,
                     reward_distribution)

__all__ = ["DIFFILTrainer", "NonFiniteError", "BUFFER_NAMES"]

BUFFER_NAMES = ("source_expert", "source_random", "target_random", "target_learner")
_MODEL_KEYS = ("pixels_seq", "step_count", "episode_length")
_SAC_COLUMNS = ("observation", "action", "next_observation", "done", "terminated")


class NonFiniteError(FloatingPointError):
    """A loss or reward became NaN/Inf; the message names it and the epoch."""


class DIFFILTrainer:
    """Builds every piece of a DIFF-IL run from a validated :class:`DIFFILRunConfig` and runs it.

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
        s, b = cfg.scenario, cfg.budget
        self.source, self.target = s.source, s.target
        seed_everything(cfg.seed)
        img_s, img_t = ENV_SPECS[s.source].image_size, ENV_SPECS[s.target].image_size
        self.image_size = max(img_s, img_t)  # one encoder sees both domains: render both at one size
        # --- static datasets (paper B.1: B^SE, B^SR, B^TR) -------------------------------------
        ds = dict(size=b.dataset_size, image_size=self.image_size, data_dir=cfg.data_dir, progress=cfg.progress)
        self.buffers = {
            "source_expert": load_or_build_dataset(s.source, "expert", seed=cfg.seed, **ds),
            "source_random": load_or_build_dataset(s.source, "random", seed=cfg.seed, **ds),
            "target_random": load_or_build_dataset(s.target, "random", seed=cfg.seed, **ds),
        }
        self.buffers["target_learner"] = FrameBuffer(capacity=b.tl_buffer_size)
        # --- models and losses -------------------------------------------------------------------
        # channels_last: same numbers (to float rounding, tested), ~1.5-2x faster CNNs on CPU.
        self.models = make_diffil_models(self.image_size, channels_last=cfg.channels_last).to(self.device)
        self.loss = DIFFILLoss.from_method(
            cfg.method, self.models, lambda_disc=s.lambda_disc, lambda_gen=s.lambda_gen,
            lambda_recon=s.lambda_recon, lambda_fcon=s.lambda_fcon, lambda_gp=s.lambda_gp, alpha=s.alpha,
            lambda_label_seq_source=s.lambda_label_seq_source, lambda_label_seq_target=s.lambda_label_seq_target,
            lambda_label_frame=s.lambda_label_frame, gp_scaled_by_disc=s.gp_scaled_by_disc,
        )
        self.reward = DIFFILReward.from_loss(self.loss, frame_index=cfg.reward_frame_index)
        self.opt_critic = adam(self.models.critic_parameters(), s.model_lr)
        self.opt_generator = adam(self.models.generator_parameters(), s.model_lr)
        self.opt_frame_label = adam(self.models.frame_label_parameters(), s.model_lr)
        # --- target learner (SAC on true target states) -----------------------------------------
        spec_t = ENV_SPECS[s.target]
        self.env = make_env(s.target, seed=cfg.seed, episode="learner", image_size=self.image_size)
        self.eval_env = make_env(s.target, from_pixels=False, seed=cfg.seed + 10_000, episode="learner")
        self.actor = make_sac_actor(spec_t.state_dim, self.env.action_spec)
        init_lazy(self.actor, spec_t.state_dim, self.env.action_spec)
        self.critic = make_sac_critic(spec_t.state_dim, spec_t.action_dim)
        self.sac_loss, self.target_updater = make_sac_loss(self.actor, self.critic, gamma=cfg.gamma, tau=cfg.tau,
                                                                alpha_init=cfg.sac_alpha_init)
        self.sac_loss.to(self.device)
        self.opt_sac = adam(self.sac_loss.parameters(), cfg.sac_lr)
        self.generator = torch.Generator().manual_seed(cfg.seed)
        # diagnostics draw their own batches: turning them on or off leaves training unchanged
        self.diag_generator = torch.Generator().manual_seed(cfg.seed + 7)
        # --- state -------------------------------------------------------------------------------
        self.epoch = 0
        self.env_steps = 0
        self.history: list[dict] = []
        self.eval_returns: list[float] = []
        self.wall = 0.0
        self.final_eval: dict | None = None
        self._collector = None

    # ------------------------------------------------------------------------------ B^TL
    def _fill_initial_tl(self) -> None:
        """``B^TL`` starts with random target transitions (paper B.1), learner episode length."""
        n = self.cfg.budget.tl_init_size
        if n:
            rows = collect_transitions(self.target, None, n, episode="learner", seed=self.cfg.seed + 1,
                                       image_size=self.image_size, progress=self.cfg.progress, desc="B^TL init")
            self.buffers["target_learner"].extend(rows)

    def _collect(self) -> None:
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
        self.buffers["target_learner"].extend(transitions_from_rollout(batch))
        self.env_steps += batch.numel()

    # ------------------------------------------------------------------------------ models
    def model_batch(self, generator: torch.Generator | None = None) -> TensorDict:
        n = self.cfg.scenario.model_batch_size
        generator = self.generator if generator is None else generator
        return TensorDict({name: self.buffers[name].gather(self.buffers[name].sample_indices(n, generator),
                                                              keys=_MODEL_KEYS).to(self.device)
                           for name in BUFFER_NAMES}, batch_size=[])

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
        s = self.cfg.scenario
        n = self.cfg.critic_steps_per_generator_step
        logs: dict[str, list] = {}
        self.models.train()
        for k in range(1, s.model_train_num + 1):
            td = self.model_batch()
            generator_step = k % n == 0
            with self._autocast():
                # on a generator step one encoder pass (with its graph) serves both the critic
                # step (detached features; the encoder is unchanged by it) and the generator
                feats = self.loss.encode(td) if generator_step else None
                out = self.loss.critic_loss(td, features=feats)
            if self._check_finite(out, "critic_loss"):
                self.opt_critic.zero_grad(set_to_none=True)
                out["loss_critic"].backward()
                self.opt_critic.step()
            if generator_step:
                with self._autocast():
                    gen = self.loss.generator_loss(td, features=feats)
                if self._check_finite(gen, "generator_loss"):
                    total = sum(v for key, v in gen.items() if key.startswith("loss_"))
                    self.opt_generator.zero_grad(set_to_none=True)
                    self.opt_frame_label.zero_grad(set_to_none=True)
                    total.backward()
                    self.opt_generator.step()
                    self.opt_frame_label.step()
                out = out.update(gen)
            for key, v in out.items():
                if v.numel() == 1:
                    logs.setdefault(key, []).append(float(v.detach()))
        return {f"model/{k}": sum(v) / len(v) for k, v in logs.items()}

    # ------------------------------------------------------------------------------ rewards
    @torch.no_grad()
    def recalibrate_label_batchnorm(self) -> None:
        """``reward_batchnorm=recalibrated``: before relabelling, set the label nets' BatchNorm
        running statistics to those of features of a fresh batch of all four buffers (the
        statistics the losses train the label nets with), so the reward's eval mode reads as
        the training mode does (``docs/stability.md``)."""
        n = self.cfg.batchnorm_recalibration_batches
        seq, frame = [], []
        with self._autocast():
            for _ in range(n):
                feats = self.loss.encode(self.model_batch(self.diag_generator))
                seq.append(feats.seq.float())
                frame.append(feats.frame.float())
        self.models.label_seq.set_batchnorm_statistics(torch.cat(seq))
        self.models.label_frame.set_batchnorm_statistics(torch.cat(frame))

    @torch.no_grad()
    def relabel_target_learner(self) -> torch.Tensor:
        """Rewards ``[N, 1]`` of every ``B^TL`` row from features encoded once per frame."""
        buf = self.buffers["target_learner"]
        seq_idx, extra_rows = buf.next_sequence_index()
        data = buf.data
        frames = torch.cat([data["pixels"], data["next_pixels"][extra_rows]])
        with self._autocast():
            feats = self.reward.encode_frames(frames.to(self.device)).float()
        frame_idx = None
        if self.cfg.reward_frame_index == "current":
            frame_idx = torch.arange(len(buf))
        rewards = self.reward.rewards_from_features(feats, seq_idx.to(self.device),
                                                    None if frame_idx is None else frame_idx.to(self.device))
        if not torch.isfinite(rewards).all():
            raise NonFiniteError(f"non-finite DIFF-IL reward at epoch {self.epoch}")
        return rewards

    # ------------------------------------------------------------------------------ health
    def health(self, rewards: torch.Tensor) -> dict:
        """This epoch's diagnostics (:mod:`~torchrl_diffil.trainers.health`) on the models as
        the reward uses them: label means in both BatchNorm modes on a fresh model batch, the
        ``B^TL`` reward distribution and its correlation with the stored true reward, and every
        ``health_grad_every`` epochs the gradient each loss term sends into the encoder."""
        td = self.model_batch(self.diag_generator)
        with self._autocast():
            row = label_means_by_mode(self.loss, td, BUFFER_NAMES)
            k, number = self.cfg.health_grad_every, self.epoch + 1
            if k and (number == 1 or number % k == 0):
                row.update(encoder_gradient_norms(self.loss, td))
        true = self.buffers["target_learner"].data["reward"]
        row.update(reward_distribution(rewards, true, self.reward.eps))
        return row

    # ------------------------------------------------------------------------------ SAC
    def rl_phase(self, rewards: torch.Tensor) -> dict:
        buf = self.buffers["target_learner"]
        data = buf.data
        logs: dict[str, list] = {}
        for _ in range(self.cfg.scenario.rl_train_num):
            idx = buf.sample_indices(self.cfg.rl_batch_size, self.generator)
            # index only the state-side columns: gathering whole rows would copy their frames
            # too (1.7 ms of the ~17 ms update, measured)
            obs, act, next_obs, done, term = (data.get(k)[idx] for k in _SAC_COLUMNS)
            batch = TensorDict({
                "observation": obs, "action": act,
                "next": {"observation": next_obs, "reward": rewards[idx.to(rewards.device)],
                         "done": done, "terminated": term},
            }, batch_size=[idx.shape[0]])
            if self.device.type != "cpu":
                # on CPU the batch stays device-less: SACLoss runs ~1.6 ms (10%) slower per
                # update on a tensordict that carries a device (per-entry device checks)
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
        parts.append(f"W_seq {row.get('model/wasserstein_seq', float('nan')):.3g}")
        parts.append("health: " + row["health/verdict"])
        return " | ".join(parts)

    def run(self) -> dict:
        cfg, b = self.cfg, self.cfg.budget
        ckpt = self.run_dir / "checkpoint.pt"
        if cfg.resume and ckpt.exists():
            self.load_checkpoint(ckpt)
        elif len(self.buffers["target_learner"]) == 0:
            self._fill_initial_tl()
        H = ENV_SPECS[self.target].expert_episode_length
        bar = tqdm(total=b.epochs, initial=self.epoch, disable=not cfg.progress, desc=f"DIFF-IL {cfg.scenario.id}")
        t0 = time.time() - self.wall
        while self.epoch < b.epochs:
            te = time.time()
            torch.set_num_threads(cfg.threads_model)
            row = self.model_phase()
            t_model = time.time() - te
            if cfg.reward_batchnorm == "recalibrated":
                self.recalibrate_label_batchnorm()
            rewards = self.relabel_target_learner()
            row.update(self.health(rewards))
            torch.set_num_threads(cfg.threads_rl)
            t1 = time.time()
            row.update(self.rl_phase(rewards))
            t_rl = time.time() - t1
            t1 = time.time()
            self._collect()
            t_collect = time.time() - t1
            self.epoch += 1
            row.update({"epoch": self.epoch, "env_steps": self.env_steps,
                        "time/model_s": t_model, "time/rl_s": t_rl, "time/collect_s": t_collect})
            if self.epoch % b.eval_every == 0 or self.epoch == b.epochs:
                rets = evaluate_policy(self.eval_env, self.actor, b.eval_episodes, H)
                self.eval_returns.extend(rets)
                row["eval/return"] = sum(rets) / len(rets)
                row["eval/return_per_step"] = row["eval/return"] / H
                row["eval/last10_mean"] = sum(self.eval_returns[-10:]) / len(self.eval_returns[-10:])
            if self.epoch % b.final_eval_every == 0 or self.epoch == b.epochs:
                rets = evaluate_policy(self.eval_env, self.actor, b.final_eval_episodes, H)
                row["eval/final_mean"] = sum(rets) / len(rets)
                row["eval/final_std"] = float(torch.tensor(rets).std()) if len(rets) > 1 else 0.0
                self.final_eval = {"epoch": self.epoch, "returns": rets, "mean": row["eval/final_mean"]}
            flags = health_flags(row, self.history)
            row["health/flags"] = flags
            row["health/failed"] = float(any(is_failure(f) for f in flags))
            row["health/verdict"] = "; ".join(flags) if flags else "healthy"
            line = self._progress_line(row)
            bar.set_postfix_str(line)
            tqdm.write(line)
            self.wall = time.time() - t0
            row["time/wall_s"] = self.wall
            row["time/epoch_s"] = time.time() - te
            self.history.append(row)
            if self.logger is not None:
                for k, v in row.items():
                    if isinstance(v, (int, float)) and math.isfinite(v):
                        self.logger.log_scalar(k, v, step=self.env_steps)
            self.save_checkpoint(ckpt)
            self.write_metrics()
            bar.update(1)
        bar.close()
        if self._collector is not None:
            self._collector.shutdown()
        return self.write_metrics()

    # ------------------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        return {
            "models": self.models.state_dict(), "sac": self.sac_loss.state_dict(),
            "opt_critic": self.opt_critic.state_dict(), "opt_generator": self.opt_generator.state_dict(),
            "opt_frame_label": self.opt_frame_label.state_dict(), "opt_sac": self.opt_sac.state_dict(),
            "target_learner": self.buffers["target_learner"].state_dict(), "rng": rng_state(),
            "generator": self.generator.get_state(), "diag_generator": self.diag_generator.get_state(),
            "epoch": self.epoch, "env_steps": self.env_steps,
            "wall": self.wall, "eval_returns": torch.tensor(self.eval_returns, dtype=torch.float64),
            "history_json": torch.frombuffer(bytearray(json.dumps(self.history).encode()), dtype=torch.uint8),
            "final_eval_json": torch.frombuffer(bytearray(json.dumps(self.final_eval).encode()), dtype=torch.uint8),
        }

    def save_checkpoint(self, path: str | Path) -> Path:
        return atomic_save(self.state_dict(), path)

    def load_checkpoint(self, path: str | Path) -> None:
        ck = safe_load(path, map_location=self.device)
        self.models.load_state_dict(ck["models"])
        self.sac_loss.load_state_dict(ck["sac"])
        for name in ("opt_critic", "opt_generator", "opt_frame_label", "opt_sac"):
            getattr(self, name).load_state_dict(ck[name])
        self.buffers["target_learner"].load_state_dict(ck["target_learner"])
        set_rng_state(ck["rng"])
        self.generator.set_state(ck["generator"])
        if "diag_generator" in ck:  # checkpoints written before the health diagnostics lack it
            self.diag_generator.set_state(ck["diag_generator"])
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
        }
        (self.run_dir / "metrics.json").write_text(json.dumps(summary, indent=2))
        return summary
