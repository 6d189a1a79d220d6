"""DIFF-IL (and its component ablations) as an :class:`~.base.ImitationLearner`: paper
Algorithm 1's model step and the reward of Eq. (A.6)."""
from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import torch
from tensordict import TensorDict
from torch import nn

from ...modules import DIFFILModels, make_diffil_models
from ...objectives import BUFFER_NAMES, DIFFILLoss
from ...transforms import DIFFILReward
from ..common import adam
from .base import ImitationLearner, LossCheck, step_optimizers

__all__ = ["DIFFILLearner", "build_models_and_losses", "label_means_by_mode", "feature_scale",
           "encoder_gradient_norms"]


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


# ------------------------------------------------------------------------------------------
# DIFF-IL's own health diagnostics (the generic ones: trainers.health)
# ------------------------------------------------------------------------------------------
@contextmanager
def _preserved_buffers(module: nn.Module) -> Iterator[None]:
    """Restores every buffer (BatchNorm running statistics) and the train/eval modes afterwards."""
    saved = {name: b.detach().clone() for name, b in module.named_buffers()}
    modes = {name: m.training for name, m in module.named_modules()}
    try:
        yield
    finally:
        with torch.no_grad():
            for name, b in module.named_buffers():
                b.copy_(saved[name])
        for name, m in module.named_modules():
            m.train(modes[name])


@torch.no_grad()
def label_means_by_mode(loss, tensordict, features=None) -> dict:
    """Mean ``F_s`` (and ``F_f``) per buffer in both BatchNorm modes, and their largest gap.

    ``eval``: running statistics, the mode :class:`~torchrl_diffil.transforms.DIFFILReward`
    computes rewards in. ``train``: statistics of the batch, the mode the losses train the
    label nets in (all four buffers in one call, as :class:`DIFFILLoss` does). Also the mean
    label product ``F_s·F_f`` of each buffer in each mode (the quantity inside the reward).

    Args:
        loss: a :class:`~torchrl_diffil.objectives.DIFFILLoss`.
        tensordict: one model batch (a sub-tensordict per buffer, as the loss takes).
        features: ``loss.encode(tensordict)`` if already computed (one encoder pass serves
            every diagnostic of the batch).
    """
    models = loss.models
    out: dict[str, float] = {}
    with _preserved_buffers(models):
        models.eval()  # the encoder has no BatchNorm: its features do not depend on the mode
        feats = loss.encode(tensordict) if features is None else features
        nets = [("seq", models.label_seq, feats.seq)]
        if loss.use_frame_label:
            nets.append(("frame", models.label_frame, feats.frame))
        gap = 0.0
        for mode in ("eval", "train"):
            product = None
            for name, net, z in nets:
                net.train(mode == "train")
                p = torch.sigmoid(net(z.float())).flatten()
                product = p if product is None else product * p
                for buffer, pb in zip(BUFFER_NAMES, p.split(feats.sizes)):
                    out[f"labels/{name}_{buffer}_{mode}"] = float(pb.mean())
            for buffer, pb in zip(BUFFER_NAMES, product.split(feats.sizes)):
                out[f"labels/product_{buffer}_{mode}"] = float(pb.mean())
        for key, v in list(out.items()):
            if key.endswith("_eval"):
                gap = max(gap, abs(v - out[key[: -len("_eval")] + "_train"]))
        out["labels/max_mode_gap"] = gap
    return out


@torch.no_grad()
def feature_scale(loss, tensordict, features=None) -> dict:
    """Spread of the encoder's features and the gap between the domains' means, per feature kind.

    ``features/<kind>_std``: mean over dimensions of the batch standard deviation of the four
    buffers' features together (what the critics' input BatchNorm divides by in training mode);
    ``features/<kind>_norm``: their mean L2 norm; ``features/<kind>_gap_se_tl``: the distance
    between the ``B^SE`` and ``B^TL`` feature means in units of that spread;
    ``features/<kind>_var_min``: the smallest per-dimension batch variance (biased, as BatchNorm
    normalises with), the one the BatchNorm eps could matter for (torch 1e-5, Keras 1e-3). A spread that shrinks
    while the gap holds makes the BatchNorm'd critics steeper in the raw features, which is one
    reading of a gradient penalty that creeps up before a critic diverges (docs/stability.md).
    ``features``: ``loss.encode(tensordict)`` if already computed.
    """
    models = loss.models
    feats = features
    if feats is None:
        with _preserved_buffers(models):
            models.eval()  # the encoder has no BatchNorm: its features do not depend on the mode
            feats = loss.encode(tensordict)
    out = {}
    names = list(BUFFER_NAMES)
    for kind, z in (("frame", feats.frame.float()), ("seq", feats.seq.float())):
        std = z.std(dim=0).mean().clamp_min(1e-12)
        parts = dict(zip(names, z.split(feats.sizes)))
        gap = (parts["source_expert"].mean(0) - parts["target_learner"].mean(0)).norm()
        out[f"features/{kind}_std"] = float(std)
        out[f"features/{kind}_norm"] = float(z.norm(dim=-1).mean())
        out[f"features/{kind}_gap_se_tl"] = float(gap / std)
        out[f"features/{kind}_var_min"] = float(z.var(dim=0, unbiased=False).min())
    return out


def encoder_gradient_norms(loss, tensordict) -> dict:
    """L2 norm of the gradient each encoder-side loss term sends into the encoder's weights.

    One batch, each ``loss_*`` term of :meth:`DIFFILLoss.generator_loss` differentiated on its
    own (the frame label term is absent: it trains ``F_f`` on stop-gradient features). Shows
    which terms actually shape the features. Models, BatchNorm statistics and gradients are
    left as they were.
    """
    models = loss.models
    params = [p for p in models.encoder.parameters() if p.requires_grad]
    out = {}
    with _preserved_buffers(models):
        models.train()
        terms = loss.generator_loss(tensordict)
        names = [k for k, v in terms.items() if k.startswith("loss_") and v.requires_grad]
        for i, key in enumerate(names):
            grads = torch.autograd.grad(terms[key], params, retain_graph=i < len(names) - 1, allow_unused=True)
            if all(g is None for g in grads):  # a term that does not reach the encoder at all
                continue
            sq = sum(float(g.float().pow(2).sum()) for g in grads if g is not None)
            out[f"grad_encoder/{key[len('loss_'):]}"] = math.sqrt(sq)
    return out
