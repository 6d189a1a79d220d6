"""DIFF-IL (and its component ablations) as an :class:`~.base.ImitationLearner`: paper
Algorithm 1's model step and the reward of Eq. (A.6)."""
from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDict

from ...modules import DIFFILModels, make_diffil_models
from ...objectives import DIFFILLoss
from ...transforms import DIFFILReward
from ..common import adam
from ..health import encoder_gradient_norms, feature_scale, label_means_by_mode
from .base import ImitationLearner, LossCheck, step_optimizers

__all__ = ["DIFFILLearner", "build_models_and_losses"]


def build_models_and_losses(cfg, image_size: int) -> tuple[DIFFILModels, DIFFILLoss, DIFFILReward]:
    """The networks, the model losses and the reward transform of a DIFF-IL run, as its config
    says (on CPU). Shared by the learner and the analysis that rebuilds a run from its directory."""
    s = cfg.scenario
    # channels_last: same numbers (to float rounding, tested), faster CNNs on CPU
    models = make_diffil_models(image_size, channels_last=cfg.channels_last, batchnorm_eps=cfg.batchnorm_eps,
                                batchnorm_momentum=cfg.batchnorm_momentum)
    loss = DIFFILLoss.from_method(
        cfg.method, models, lambda_disc=s.lambda_disc, lambda_gen=s.lambda_gen,
        lambda_recon=s.lambda_recon, reconstruction_scale=cfg.reconstruction_scale, lambda_fcon=s.lambda_fcon,
        lambda_gp=s.lambda_gp, alpha=s.alpha, lambda_label_seq_source=s.lambda_label_seq_source,
        lambda_label_seq_target=s.lambda_label_seq_target,
        lambda_label_seq_target_random=cfg.lambda_label_seq_target_random, lambda_label_frame=s.lambda_label_frame,
        gp_scaled_by_disc=s.gp_scaled_by_disc, critic_rows=cfg.critic_rows,
    )
    return models, loss, DIFFILReward.from_loss(loss, frame_index=cfg.reward_frame_index)


class DIFFILLearner(ImitationLearner):
    """The seven DIFF-IL networks, their three Adam optimizers and Algorithm 1's model step.

    Each model step updates the WGAN critics on features computed without encoder gradients;
    every ``critic_steps_per_generator_step``-th step (the paper's n = 5) also the encoder,
    decoders and label nets. Rewards: optionally the label nets' BatchNorm statistics are
    recalibrated on fresh features (``reward_batchnorm=recalibrated``, docs/stability.md),
    then ``B^TL`` is relabelled from features encoded once per frame.
    """

    batch_keys = ("pixels_seq", "step_count", "episode_length")

    def __init__(self, cfg, image_size: int, device: torch.device, autocast=None, buffers=None):
        self.models, self.loss, self.reward = build_models_and_losses(cfg, image_size)
        super().__init__(self.models.to(device), autocast=autocast)
        self.cfg = cfg
        self.device = device
        self.reward_range = (0.0, -float(torch.log(torch.tensor(self.reward.eps, dtype=torch.float64))))
        lr = cfg.scenario.model_lr
        self._opts = {"critic": adam(self.models.critic_parameters(), lr),
                      "generator": adam(self.models.generator_parameters(), lr),
                      "frame_label": adam(self.models.frame_label_parameters(), lr)}

    def optimizers(self):
        return self._opts

    def model_step(self, batch: TensorDict, step: int, check: LossCheck) -> dict:
        generator_step = step % self.cfg.critic_steps_per_generator_step == 0
        with self.autocast():
            # on a generator step one encoder pass (with its graph) serves both the critic
            # step (detached features; the encoder is unchanged by it) and the generator
            feats = self.loss.encode(batch) if generator_step else None
            out = self.loss.critic_loss(batch, features=feats)
        if check(out, "critic_loss"):
            step_optimizers(out["loss_critic"], self._opts["critic"])
        if generator_step:
            with self.autocast():
                gen = self.loss.generator_loss(batch, features=feats)
            if check(gen, "generator_loss"):
                total = sum(v for key, v in gen.items() if key.startswith("loss_"))
                step_optimizers(total, self._opts["generator"], self._opts["frame_label"])
            out = out.update(gen)
        return dict(out.items())

    @torch.no_grad()
    def recalibrate_label_batchnorm(self, sample_batch: Callable[[], TensorDict]) -> None:
        """``reward_batchnorm=recalibrated``: before relabelling, set the label nets' BatchNorm
        running statistics to those of features of fresh batches of all four buffers (the
        statistics the losses train the label nets with), so the reward's eval mode reads as
        the training mode does (``docs/stability.md``)."""
        seq, frame = [], []
        with self.autocast():
            for _ in range(self.cfg.batchnorm_recalibration_batches):
                feats = self.loss.encode(sample_batch())
                seq.append(feats.seq.float())
                frame.append(feats.frame.float())
        self.models.label_seq.set_batchnorm_statistics(torch.cat(seq))
        self.models.label_frame.set_batchnorm_statistics(torch.cat(frame))

    @torch.no_grad()
    def rewards(self, buffer, sample_batch) -> torch.Tensor:
        if self.cfg.reward_batchnorm == "recalibrated":
            self.recalibrate_label_batchnorm(sample_batch)
        return self.score_rows(buffer)

    def diagnostics(self, batch, epoch: int) -> dict:
        """Label means in both BatchNorm modes, the features' spread; every ``health_grad_every``
        epochs (and at the first) the gradient each loss term sends into the encoder."""
        with self.autocast():
            with torch.no_grad():
                feats = self.loss.encode(batch)  # the encoder has no BatchNorm: one pass serves both
            row = label_means_by_mode(self.loss, batch, features=feats)
            row.update(feature_scale(self.loss, batch, features=feats))
            k = self.cfg.health_grad_every
            if k and (epoch == 1 or epoch % k == 0):
                row.update(encoder_gradient_norms(self.loss, batch))
        return row
