"""``tpil``: Third-Person Imitation Learning (Stadie, Abbeel & Sutskever, ICLR 2017; code
``bstadie/third_person_im``) as an :class:`~.base.ImitationLearner`.

Each model step is one Adam step of the encoder, the class discriminator and the domain
classifier on ``loss_expert + loss_domain`` (:class:`~torchrl_diffil.objectives.tpil.TPILLoss`),
the domain term reaching the encoder through a gradient-reversal layer: the original's single
objective and single optimiser. The reward of a ``B^TL`` row is
:func:`~torchrl_diffil.objectives.tpil.tpil_reward` of the class discriminator on its
``o_seq,t+1``, relabelled in bulk before every SAC phase.

The DIFF-IL paper's comparison setting (Appendix "Other Cross-Domain IL Methods": TPIL
re-implemented with SAC, as the D3IL paper did) replaces the original's TRPO learner, its
image size and its frame pair; the shared per-epoch schedule (``scenario.model_train_num``
steps of ``scenario.model_batch_size`` samples per buffer at ``scenario.model_lr``) applies as
to every method.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict

from ...modules.tpil import make_tpil_models
from ...objectives.tpil import DOMAIN_FRAMES, REWARD_KINDS, TPILLoss
from ...transforms import SequenceReward
from ..common import adam
from .base import ImitationLearner, LossCheck, step_optimizers

__all__ = ["TPILConfig", "TPILLearner", "build_tpil"]


@dataclass
class TPILConfig:
    """TPIL's hyperparameters (the recipe's ``tpil.<key>``)."""

    grl_lambda: float = 0.2  # TPIL code, DomainConfusionVelocityDiscriminator: flip_gradient(..., l=0.2)
    domain_loss_weight: float = 0.2  # TPIL code, same class: self.loss = 0.2*dom_loss + class_loss
    hidden_dim: int = 128  # TPIL code, same class: layer_size = 128
    hidden_layers: int = 2  # TPIL code, same class: n_mlp_layers = 3 (two hidden, one output)
    # our choice: B^TR labelled non-expert like B^SR, so D_R sees non-expert behaviour in both
    # domains and the expert label is not one more name for "source domain"
    target_random_nonexpert: bool = True
    # our choice: every encoded frame is domain-confused (the encoder is per-frame); "last" = the
    # original's one frame per sample
    domain_frames: str = "all"
    # our choice: GAIL's -log(1 - D + eps), the form of DIFF-IL's reward (Eq. A.6); "prob" is the
    # original's D, "logit" D3IL's log D - log(1 - D)
    reward: str = "gail"
    reward_eps: float = 1e-12  # DIFF-IL Eq. A.6's eps, the same reward form on the same scale

    def check(self) -> None:
        """Raises ``ValueError`` naming the first invalid key (the run config's validation calls it)."""
        _validate(self)

def _validate(c: TPILConfig) -> None:
    if c.reward not in REWARD_KINDS:
        raise ValueError(f"config key 'tpil.reward' = {c.reward!r}: valid: {', '.join(REWARD_KINDS)}")
    if c.domain_frames not in DOMAIN_FRAMES:
        raise ValueError(f"config key 'tpil.domain_frames' = {c.domain_frames!r}: valid: {', '.join(DOMAIN_FRAMES)}")
    for key in ("grl_lambda", "domain_loss_weight"):
        if getattr(c, key) < 0:
            raise ValueError(f"config key 'tpil.{key}' = {getattr(c, key)!r}: must be >= 0")
    if not 0 < c.reward_eps < 1:
        raise ValueError(f"config key 'tpil.reward_eps' = {c.reward_eps!r}: must lie in (0, 1)")
    if c.hidden_dim <= 0 or c.hidden_layers < 0:
        raise ValueError(f"tpil.hidden_dim = {c.hidden_dim}, tpil.hidden_layers = {c.hidden_layers}: "
                         "need hidden_dim > 0 and hidden_layers >= 0")


def build_tpil(cfg, image_size: int):
    """The networks, the loss and the reward transform of a TPIL run, as its config says (on CPU)."""
    c: TPILConfig = cfg.tpil
    _validate(c)
    models = make_tpil_models(image_size, hidden=(c.hidden_dim,) * c.hidden_layers,
                              channels_last=cfg.channels_last)
    loss = TPILLoss(models, grl_lambda=c.grl_lambda, domain_loss_weight=c.domain_loss_weight,
                    target_random_nonexpert=c.target_random_nonexpert, domain_frames=c.domain_frames,
                    reward=c.reward, reward_eps=c.reward_eps)
    reward = SequenceReward.from_loss(loss)
    return models, loss, reward


class TPILLearner(ImitationLearner):
    """The encoder, the two discriminator heads, one Adam optimiser and TPIL's model step."""

    batch_keys = ("pixels_seq",)

    def __init__(self, cfg, image_size: int, device: torch.device, autocast=None, buffers=None):
        self.models, self.loss, self.reward = build_tpil(cfg, image_size)
        super().__init__(self.models.to(device), autocast=autocast)
        self.cfg = cfg
        self.device = device
        self.reward_range = self.loss.reward_range
        self._opts = {"model": adam(self.models.parameters(), cfg.scenario.model_lr)}

    def optimizers(self):
        return self._opts

    def model_step(self, batch: TensorDict, step: int, check: LossCheck) -> dict:
        with self.autocast():
            out = self.loss(batch)
        if check(out, "tpil_loss"):
            step_optimizers(out["loss_expert"] + out["loss_domain"], self._opts["model"])
        return dict(out.items())

    @torch.no_grad()
    def diagnostics(self, batch, epoch: int) -> dict:
        """The discriminators' accuracies and mean expert probability per buffer on a fresh
        batch, after the epoch's model steps (the model-step logs average over the steps)."""
        with self.autocast():
            out = self.loss(batch)
        return {f"tpil/{k}": float(v) for k, v in out.items()
                if k.startswith(("acc_", "expert_prob_", "domain_bce"))}
