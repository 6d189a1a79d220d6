"""Source experts: torchrl SAC on the true state and true reward of a registered env.

Paper Appendix B.1: "an expert policy is trained using SAC in the source environment".
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from tqdm import tqdm

from ..data.experts import load_expert_actor  # noqa: F401  (re-exported: it loads what train_sac_expert writes)
from ..data.serialization import atomic_save, safe_load, td_from_state
from ..envs import ENV_SPECS, check_env_id, make_env
from ..modules.sac import make_sac_actor, make_sac_critic, make_sac_loss
from .common import adam, evaluate_policy, rng_state, seed_everything, set_rng_state
from .config import ConfigError

__all__ = ["ExpertConfig", "train_sac_expert", "load_expert_actor"]


@dataclass
class ExpertConfig:
    env_id: str
    total_steps: int = 100_000
    init_random_steps: int = 5_000
    steps_per_batch: int = 1_000
    updates_per_step: float = 1.0
    batch_size: int = 256
    lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    buffer_size: int = 1_000_000
    eval_every: int = 10_000
    eval_episodes: int = 5
    seed: int = 0
    out_dir: str = "runs/expert"

    def __post_init__(self):
        try:
            self.env_id = check_env_id(self.env_id)
        except (KeyError, ValueError) as err:
            raise ConfigError(f"config key 'env' = {self.env_id!r}: {err}") from err
        for k in ("total_steps", "steps_per_batch", "batch_size", "buffer_size", "eval_every", "eval_episodes"):
            if getattr(self, k) <= 0:
                raise ConfigError(f"config key {k!r} = {getattr(self, k)!r}: must be positive")


def _build(cfg: ExpertConfig):
    env = make_env(cfg.env_id, from_pixels=False, seed=cfg.seed, episode="expert")
    spec = ENV_SPECS[cfg.env_id]
    actor = make_sac_actor(spec.state_dim, env.action_spec)
    critic = make_sac_critic(spec.state_dim, spec.action_dim)
    loss, target_updater = make_sac_loss(actor, critic, gamma=cfg.gamma, tau=cfg.tau)
    optim = adam(loss.parameters(), cfg.lr)
    return env, actor, loss, target_updater, optim


def train_sac_expert(cfg: ExpertConfig, logger=None, resume: bool = True, progress: bool = True) -> dict:
    """Train (or resume) a SAC expert; writes ``checkpoint.pt`` every eval, returns a summary.

    Output directory: ``checkpoint.pt`` (full training state, atomic), ``actor.pt`` (policy
    weights only), ``expert.json`` (how it was trained and its measured returns).
    """
    seed_everything(cfg.seed)
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    env, actor, loss, target_updater, optim = _build(cfg)
    eval_env = make_env(cfg.env_id, from_pixels=False, seed=cfg.seed + 1000, episode="expert")
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.buffer_size), batch_size=cfg.batch_size)
    H = ENV_SPECS[cfg.env_id].expert_episode_length
    state = {"steps": 0, "updates": 0, "wall": 0.0, "history": []}
    ckpt_path = out / "checkpoint.pt"
    if resume and ckpt_path.exists():
        ck = safe_load(ckpt_path)
        loss.load_state_dict(ck["loss"])
        optim.load_state_dict(ck["optim"])
        rb.extend(td_from_state(ck["buffer"]))
        set_rng_state(ck["rng"])
        state = {"steps": int(ck["steps"]), "updates": int(ck["updates"]), "wall": float(ck["wall"]),
                 "history": [dict(zip(("steps", "mean", "std"), h)) for h in ck["history"].tolist()]}
        env.set_seed(cfg.seed + state["steps"])
    remaining = cfg.total_steps - state["steps"]
    if remaining > 0:
        collector = Collector(
            env, actor, frames_per_batch=cfg.steps_per_batch, total_frames=remaining,
            init_random_frames=max(0, cfg.init_random_steps - state["steps"]), reset_at_each_iter=False,
            auto_register_policy_transforms=False,
        )
        bar = tqdm(total=cfg.total_steps, initial=state["steps"], disable=not progress, desc=f"SAC {cfg.env_id}")
        t0 = time.time() - state["wall"]
        for batch in collector:
            rb.extend(batch.reshape(-1))
            state["steps"] += batch.numel()
            bar.update(batch.numel())
            if state["steps"] >= cfg.init_random_steps:
                for _ in range(int(batch.numel() * cfg.updates_per_step)):
                    losses = loss(rb.sample())
                    total = losses["loss_actor"] + losses["loss_qvalue"] + losses["loss_alpha"]
                    optim.zero_grad()
                    total.backward()
                    optim.step()
                    target_updater.step()
                    state["updates"] += 1
            if state["steps"] % cfg.eval_every < cfg.steps_per_batch or state["steps"] >= cfg.total_steps:
                rets = torch.tensor(evaluate_policy(eval_env, actor, cfg.eval_episodes, H))
                state["history"].append({"steps": state["steps"], "mean": rets.mean().item(), "std": rets.std().item()})
                state["wall"] = time.time() - t0
                bar.set_postfix(eval_return=f"{rets.mean():.1f}")
                if logger is not None:
                    logger.log_scalar("eval/return", rets.mean().item(), step=state["steps"])
                    logger.log_scalar("train/updates_per_s", state["updates"] / max(state["wall"], 1e-9), step=state["steps"])
                n = len(rb)
                atomic_save({
                    "loss": loss.state_dict(), "optim": optim.state_dict(),
                    "buffer": rb[:n].to_dict(), "rng": rng_state(),
                    "steps": state["steps"], "updates": state["updates"], "wall": state["wall"],
                    "history": torch.tensor([[h["steps"], h["mean"], h["std"]] for h in state["history"]]),
                }, ckpt_path)
                atomic_save(actor.state_dict(), out / "actor.pt")
                _write_summary(cfg, state, out)  # the curve so far, readable while the run goes on
        collector.shutdown()
        bar.close()
    return _write_summary(cfg, state, out)


def _write_summary(cfg: ExpertConfig, state: dict, out: Path) -> dict:
    """``training.json``: how the expert was trained and its evaluation curve so far."""
    summary = {"config": asdict(cfg), "kind": "sac", "steps": state["steps"], "updates": state["updates"],
               "wall_time_s": state["wall"], "history": state["history"]}
    (out / "training.json").write_text(json.dumps(summary, indent=2))
    return summary

