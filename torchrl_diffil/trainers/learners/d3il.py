"""``d3il``: D3IL (Choi et al., NeurIPS 2023; code ``sunghochoi122/D3IL``) as an
:class:`~.base.ImitationLearner`, in the DIFF-IL paper's Table 1 setting.

The D3IL code runs two phases: it pre-trains the feature model (encoders, generators and their
critics; :meth:`~torchrl_diffil.objectives.D3ILLoss.feature_loss`) for 50,000 steps on batches
of 8 sequences per buffer, then freezes it and trains the reward discriminator (20 updates
per 1,000 environment steps, batches of 128) alongside SAC. On the shared per-epoch schedule
of the DIFF-IL paper (Appendix B: ``model_train_num`` model steps per epoch on batches of
``model_batch_size`` per buffer, then SAC), every model step here is

1. while fewer than ``d3il.feature_steps`` model steps have run (counted over the whole run,
   checkpointed): one feature-model step on the first ``d3il.feature_batch_size`` rows of each
   buffer's batch (critics, encoders and generators updated together from one pass, as the
   code does); afterwards the feature model is frozen, as the code's ``it_updates = 0``;
2. one reward-discriminator step on the whole batch.

So the feature model and the reward discriminator train together from the first epoch (the
code's two phases overlap; its 50,000 pre-training steps are more model steps than any of our
budgets runs, so by default the feature model trains for the whole run), the reward
discriminator takes ``model_train_num`` steps per epoch instead of 20, and the feature model's
``B^TL`` batch is the learner's buffer (the code's pre-training uses ``B^TR`` there, having no
learner data yet; its optional fine-tuning uses the learner's). Rewards: every ``B^TL`` row is
relabelled with :func:`~torchrl_diffil.objectives.d3il.d3il_reward` of the reward
discriminator on ``E_b^T(o_seq,t+1)``, each stored frame encoded once.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict

from ...modules.d3il import D3ILModels, make_d3il_models
from ...objectives import BUFFER_NAMES
from ...objectives.d3il import D3ILLoss, REWARD_FORMS
from ...transforms import SequenceReward
from ..common import adam
from .base import ImitationLearner, LossCheck, step_optimizers

__all__ = ["D3ILConfig", "D3ILLearner", "build_d3il", "d3il_reward_transform"]


@dataclass
class D3ILConfig:
    """D3IL's hyperparameters (the recipe's ``d3il.<key>``). Loss weights and norms are the
    code's values for the DMC tasks (run_d3il.py); learning rates default to the shared
    ``scenario.model_lr``."""

    # schedule
    feature_steps: int = 50_000  # run_d3il.py pretrain_epochs: feature-model steps, then frozen (it_updates = 0)
    feature_batch_size: int = 8  # run_d3il.py it_batch_size: rows per buffer of a feature-model step
    feature_lr: float | None = None  # None: scenario.model_lr (shared table); run_d3il.py it_lr = 3e-4
    reward_lr: float | None = None  # None: scenario.model_lr; run_d3il.py d_learning_rate = 1e-3, the same
    # networks
    domain_dim: int = 8  # run_d3il.py make_encoder_d: Dense(8)
    frame_dim: int = 32  # our choice: the DIFF-IL encoder's feature size, the shared per-frame CNN
    # feature-model loss weights (run_d3il.py)
    c_gan_image: float = 1.0  # c_gan_trans
    c_gan_feature: float = 0.01  # c_gan_feat
    c_recon: float = 1e5  # c_recon
    c_cycle: float = 1e5  # c_cycle
    c_feature_mean: float = 1e3  # c_feat_mean
    c_feature_recon: float = 1e3  # c_feat_recon
    c_feature_reg: float = 0.1  # c_feat_reg
    c_feature_cycle: float = 100.0  # c_feat_cycle of the DMC tasks (gym IP/IDP use 10, Reacher 1e3-1e4)
    domain_norm: float = 1.0  # c_norm_de of the DMC tasks (0 for the gym tasks)
    behaviour_norm: float = 20.0  # c_norm_be of the DMC tasks (0 for the gym tasks)
    critic_scale: float = 5.0  # d3il.py: "5.0 *" on the critics' totals
    lambda_gp: float = 10.0  # d3il.py _gp_lambda
    # reward discriminator and reward
    lambda_gp_reward: float = 100.0  # d3il.py _gp_lambda_reward
    reward_form: str = "mixed"  # run_d3il.py d_rew
    reward_eps: float = 1e-7  # d3il.py _epsilon
    reward_target_random_share: float = 0.5  # d3il.py train: d_batch_size // 2 non-expert rows from B^TR

    def check(self) -> None:
        """Raises ``ValueError`` naming the first invalid key (the run config's validation calls it)."""
        _check(self)

def _check(cfg: D3ILConfig) -> None:
    def fail(key, why):
        raise ValueError(f"config key 'd3il.{key}' = {getattr(cfg, key)!r}: {why}")

    for key in ("feature_batch_size", "domain_dim", "frame_dim"):
        if getattr(cfg, key) <= 0:
            fail(key, "must be positive")
    if cfg.feature_steps < 0:
        fail("feature_steps", "must be >= 0 (0: the feature model never trains)")
    for key in ("feature_lr", "reward_lr"):
        if getattr(cfg, key) is not None and getattr(cfg, key) <= 0:
            fail(key, "must be > 0 (or null: scenario.model_lr)")
    if cfg.reward_form not in REWARD_FORMS:
        fail("reward_form", f"valid: {', '.join(REWARD_FORMS)}")
    if not 0.0 <= cfg.reward_target_random_share <= 1.0:
        fail("reward_target_random_share", "must lie in [0, 1]")
    if cfg.reward_eps <= 0:
        fail("reward_eps", "must be > 0")


def build_d3il(cfg, image_size: int) -> tuple[D3ILModels, D3ILLoss]:
    """The D3IL networks and losses of a run, as its config says (on CPU)."""
    d = cfg.d3il
    _check(d)
    models = make_d3il_models(image_size, domain_dim=d.domain_dim, frame_dim=d.frame_dim,
                              channels_last=cfg.channels_last)
    loss = D3ILLoss(
        models, c_gan_image=d.c_gan_image, c_gan_feature=d.c_gan_feature, c_recon=d.c_recon, c_cycle=d.c_cycle,
        c_feature_mean=d.c_feature_mean, c_feature_recon=d.c_feature_recon, c_feature_reg=d.c_feature_reg,
        c_feature_cycle=d.c_feature_cycle, domain_norm=d.domain_norm, behaviour_norm=d.behaviour_norm,
        critic_scale=d.critic_scale, lambda_gp=d.lambda_gp, lambda_gp_reward=d.lambda_gp_reward,
        reward_form=d.reward_form, reward_eps=d.reward_eps, reward_target_random_share=d.reward_target_random_share,
    )
    return models, loss


def d3il_reward_transform(loss: D3ILLoss) -> SequenceReward:
    """The D3IL reward as a TorchRL transform: ``E_b^T`` per frame, then
    :meth:`D3ILLoss.reward_head` on the concatenated features (the networks by reference)."""
    return SequenceReward.from_loss(loss)


class D3ILLearner(ImitationLearner):
    """D3IL's networks, its three Adam optimizers (feature model, its critics, the reward
    discriminator) and the model step of the module docstring.

    Every image network is the DIFF-IL per-frame :class:`~torchrl_diffil.modules.networks.Encoder`
    or :class:`~torchrl_diffil.modules.networks.Decoder` (:mod:`torchrl_diffil.modules.d3il`),
    so the image methods compare on the same CNNs; 32x32 frames, SAC on true target states
    and the per-epoch schedule are the DIFF-IL paper's shared setting.
    """

    batch_keys = ("pixels_seq",)

    def __init__(self, cfg, image_size: int, device: torch.device, autocast=None, buffers=None):
        self.models, self.loss = build_d3il(cfg, image_size)
        super().__init__(self.models.to(device), autocast=autocast)
        self.cfg = cfg
        self.device = device
        self.reward = d3il_reward_transform(self.loss)
        self.reward_range = self.loss.reward_range
        d, lr = cfg.d3il, cfg.scenario.model_lr
        feature_lr = lr if d.feature_lr is None else d.feature_lr
        self._opts = {"feature_model": adam(self.models.feature_model_parameters(), feature_lr),
                      "feature_critic": adam(self.models.critic_parameters(), feature_lr),
                      "reward": adam(self.models.reward_parameters(), lr if d.reward_lr is None else d.reward_lr)}
        self.feature_steps_done = 0

    def optimizers(self):
        return self._opts

    @property
    def feature_model_frozen(self) -> bool:
        return self.feature_steps_done >= self.cfg.d3il.feature_steps

    def model_step(self, batch: TensorDict, step: int, check: LossCheck) -> dict:
        out: dict[str, torch.Tensor] = {}
        trains_features = not self.feature_model_frozen
        if trains_features:
            n = self.cfg.d3il.feature_batch_size
            small = TensorDict({name: batch[name][:n] for name in BUFFER_NAMES}, batch_size=[])
            with self.autocast():
                feat = self.loss.feature_loss(small)
            if check(feat, "feature_loss"):
                total = sum(v for key, v in feat.items() if key.startswith("loss_"))
                step_optimizers(total, self._opts["feature_model"], self._opts["feature_critic"])
                self.feature_steps_done += 1  # a skipped (non-finite) step does not count
            out.update(feat.items())
        with self.autocast():
            rew = self.loss.reward_loss(batch)
        if check(rew, "reward_loss"):
            step_optimizers(rew["loss_reward"], self._opts["reward"])
        out.update(rew.items())
        out["feature_model_step"] = torch.tensor(float(trains_features))  # its epoch mean: share of steps it trained
        return out

    @torch.no_grad()
    def diagnostics(self, batch, epoch: int) -> dict:
        """The reward discriminator on a fresh batch: its mean probability ``D`` per source of
        rows (expert behaviour rendered in the target domain, ``B^TR``, ``B^TL``), and the share
        of ``B^TL`` rows where it is saturated (``D`` within 1e-3 of 0 or 1)."""
        with self.autocast():  # half B^TR, half B^TL: both non-expert sources, whatever the training mix
            z_expert, z_nonexpert, k = self.loss.reward_features(batch, target_random_share=0.5)
        disc = self.models.reward_discriminator
        p_expert = torch.sigmoid(disc(z_expert.float())).flatten()
        p_nonexpert = torch.sigmoid(disc(z_nonexpert.float())).flatten()
        p_tr, p_tl = p_nonexpert[:k], p_nonexpert[k:]
        return {
            "d3il/reward_prob_source_expert": float(p_expert.mean()),
            "d3il/reward_prob_target_random": float(p_tr.mean()),
            "d3il/reward_prob_target_learner": float(p_tl.mean()),
            "d3il/reward_saturated_target_learner": float(((p_tl < 1e-3) | (p_tl > 1 - 1e-3)).float().mean()),
            "d3il/feature_steps_done": float(self.feature_steps_done),
        }

    # the feature-model step count belongs to the run's state: a resumed run freezes on time
    def state_dict(self) -> dict:
        return {**super().state_dict(), "d3il_feature_steps_done": torch.tensor(self.feature_steps_done)}

    def load_state_dict(self, state) -> None:
        super().load_state_dict(state)
        self.feature_steps_done = int(state["d3il_feature_steps_done"])
