"""TPIL losses and reward (Stadie, Abbeel & Sutskever, "Third-Person Imitation Learning", ICLR
2017; code ``bstadie/third_person_im``), in the DIFF-IL paper's comparison setting.

TPIL = GAIL on domain-confused features: a feature extractor ``D_F``, a class discriminator
``D_R`` telling expert from non-expert behaviour, and a domain classifier ``D_D`` telling the
source domain from the target domain, connected to ``D_F`` through a gradient-reversal layer
(Ganin & Lempitsky 2015) so that ``D_F`` learns features ``D_D`` cannot separate while ``D_R``
can still tell expert from non-expert.

Every equation lives in exactly one function of this module:

=========================================  ===========================================
source                                     function
=========================================  ===========================================
gradient reversal ``G`` (Ganin 2015)       :func:`gradient_reversal`
class loss ``L_R`` (TPIL)                  :func:`expert_classification_loss`
domain-confusion loss ``L_D`` (TPIL)       :func:`domain_confusion_loss`
learner reward                             :func:`tpil_reward`
=========================================  ===========================================

:class:`TPILLoss` combines them: ``loss_expert + loss_domain`` with ``loss_domain =
domain_loss_weight * L_D(D_D(G_lambda(z)))`` is the original's single objective
(``self.loss = 0.2*dom_loss + class_loss`` with ``flip_gradient(..., l=0.2)`` in
``DomainConfusionVelocityDiscriminator``), minimised by one optimiser over all three networks.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from torch import nn


from ..modules.networks import concat_sequence_features
from ..modules.reward import diffil_reward
from ..modules.tpil import TPILModels
from .common import BUFFER_NAMES, BufferBatchLoss

__all__ = [
    "TPILLoss",
    "GradientReversal",
    "gradient_reversal",
    "expert_classification_loss",
    "domain_confusion_loss",
    "tpil_reward",
    "REWARD_KINDS",
    "DOMAIN_FRAMES",
]

#: the learner rewards :func:`tpil_reward` computes
REWARD_KINDS = ("gail", "prob", "logit")
#: which frame features of a sequence the domain classifier sees
DOMAIN_FRAMES = ("all", "last")


# -----------------------------------------------------------------------------------------
# The equations
# -----------------------------------------------------------------------------------------
class GradientReversal(torch.autograd.Function):
    """The gradient-reversal layer ``G_lambda``: identity forward, ``-lambda`` times the
    gradient backward (:func:`gradient_reversal`)."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, lambda_: float) -> torch.Tensor:
        ctx.lambda_ = float(lambda_)
        return x.view_as(x)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor, None]:
        return -ctx.lambda_ * grad, None


def gradient_reversal(x: torch.Tensor, lambda_: float = 1.0) -> torch.Tensor:
    """``G_lambda(x)``: ``G(x) = x`` and ``dG/dx = -lambda I``, the gradient reversal layer
    ``R_lambda`` of Ganin & Lempitsky ("Unsupervised Domain Adaptation by Backpropagation",
    ICML 2015) as TPIL uses it (code ``flip_gradient(x, l)``, called with ``l = 0.2``).

    Whatever is computed downstream of ``G`` is minimised by the networks after it and
    maximised (with weight ``lambda``) by the networks before it: in TPIL the domain classifier
    learns to tell the domains apart while the feature extractor learns to confuse it.
    """
    return GradientReversal.apply(x, lambda_)


def expert_classification_loss(logit: torch.Tensor, is_expert: torch.Tensor) -> torch.Tensor:
    """The class loss ``L_R`` of TPIL: ``mean_i CE(D_R(z_i), c_i)``, expert class 1.

    Binary cross-entropy on logits, averaged over every row given (the original averages its
    softmax cross-entropy over the stacked expert, expert-failure and novice samples:
    ``class_loss`` in ``DomainConfusionVelocityDiscriminator``, data from
    ``CyberPunkTrainer.shuffle_to_training_data``).

    Args:
        logit (torch.Tensor): ``D_R`` logits ``[N, 1]``.
        is_expert (torch.Tensor): matching 0/1 labels (1 for ``B^SE``).
    """
    return F.binary_cross_entropy_with_logits(logit.float(), is_expert.float())


def domain_confusion_loss(logit: torch.Tensor, is_source: torch.Tensor) -> torch.Tensor:
    """The domain loss ``L_D`` of TPIL: ``mean_i CE(D_D(G(z_i)), d_i)``, source domain 1.

    Binary cross-entropy on logits, averaged over the rows (``dom_loss`` in
    ``DomainConfusionVelocityDiscriminator``). ``D_D`` minimises it; the feature extractor, on
    the far side of :func:`gradient_reversal`, maximises it. ``ln 2`` is full confusion of a
    balanced batch.

    Args:
        logit (torch.Tensor): ``D_D`` logits ``[..., 1]``.
        is_source (torch.Tensor): matching 0/1 labels (1 for ``B^SE``, ``B^SR``).
    """
    return F.binary_cross_entropy_with_logits(logit.float(), is_source.float())


def tpil_reward(logit: torch.Tensor, kind: str = "gail", eps: float = 1e-12) -> torch.Tensor:
    """The learner's reward from the class discriminator's logit on ``z_seq,t+1``, with
    ``D = sigmoid(logit)`` the probability of the expert class.

    * ``"gail"`` (our default): ``-log(1 - D + eps)``, GAIL's positive reward and the form of
      the DIFF-IL reward (Eq. A.6 with its ``eps = 1e-12``,
      :func:`~torchrl_diffil.modules.reward.diffil_reward`), so TPIL and DIFF-IL turn a
      discriminator into a reward the same way.
    * ``"prob"``: ``D`` itself, as the original code rewards the novice
      (``reward_extractor.get_reward(...)[:, 0]``, "the prob of being an expert").
    * ``"logit"``: ``log D - log(1 - D)`` (the logit, exactly), the ``'mixed'`` reward of the
      D3IL / DisentanGAIL code (``VisualDiscriminator.get_reward``).
    """
    if kind == "gail":
        return diffil_reward(logit, None, eps=eps)
    if kind == "prob":
        return torch.sigmoid(logit)
    if kind == "logit":
        return logit
    raise ValueError(f"reward kind must be one of {REWARD_KINDS}, got {kind!r}.")


# -----------------------------------------------------------------------------------------
# The loss module
# -----------------------------------------------------------------------------------------
class _Features(NamedTuple):
    frame: torch.Tensor  # per-frame features [N, L, D]; rows ordered SE, SR, TR, TL
    sizes: tuple[int, int, int, int]  # rows per buffer

    @property
    def seq(self) -> torch.Tensor:  # z_seq,t [N, L * D]
        return concat_sequence_features(self.frame)


def _accuracy(logit: torch.Tensor, label: torch.Tensor) -> torch.Tensor:
    """Share of rows whose logit is on the side of their 0/1 label (threshold ``D = 0.5``)."""
    return ((logit.detach() > 0).float() == label).float().mean()


class TPILLoss(BufferBatchLoss):
    """The TPIL model loss in the DIFF-IL comparison setting.

    Trains the encoder ``D_F``, the class discriminator ``D_R`` and the domain classifier
    ``D_D`` of a :class:`~torchrl_diffil.modules.tpil.TPILModels` from a batch drawn from the
    four buffers:

    * ``loss_expert`` = :func:`expert_classification_loss` of ``D_R(z_seq)``: expert = ``B^SE``
      (label 1); non-expert = ``B^SR``, ``B^TL`` and, with ``target_random_nonexpert=True``,
      ``B^TR`` (label 0). It trains ``D_F`` and ``D_R``.
    * ``loss_domain`` = ``domain_loss_weight`` * :func:`domain_confusion_loss` of
      ``D_D(G_lambda(z_t))``: source = ``B^SE``, ``B^SR`` (label 1), target = ``B^TR``,
      ``B^TL`` (label 0). It trains ``D_D`` (minimising) and, reversed by
      :func:`gradient_reversal` with ``grl_lambda``, ``D_F`` (maximising). It never reaches
      ``D_R``.

    So the sum of the ``loss_*`` entries is the original's single objective, for one optimiser
    over all three networks.

    Where this differs from the original (the DIFF-IL paper's comparison setting, Appendix
    "Other Cross-Domain IL Methods"): 32x32 images and DIFF-IL's per-frame encoder (the same
    feature extractor for every image method, :mod:`torchrl_diffil.modules.tpil`); ``D_R`` on
    the 4-frame sequence ``o_t-3 .. o_t`` instead of the pair ``(o_t, o_t+3)``; one logit
    instead of a two-way softmax; ``B^SR`` and ``B^TR`` are the shared static random datasets
    (the original's "expert fail" data is a random policy in the expert's domain, i.e.
    ``B^SR``; it has no ``B^TR``); a SAC learner fed :func:`tpil_reward` instead of TRPO.

    Args:
        models (TPILModels): the networks.

    Keyword Args:
        grl_lambda (float): ``lambda`` of :func:`gradient_reversal`. Defaults to ``0.2`` (the
            original's ``flip_gradient(..., l=0.2)``).
        domain_loss_weight (float): weight of ``L_D``. Defaults to ``0.2`` (the original's
            ``0.2*dom_loss + class_loss``).
        target_random_nonexpert (bool): label ``B^TR`` non-expert in ``L_R``. Defaults to
            ``True``. ``False`` leaves ``B^TR`` to the domain loss only, as the original (which
            has no such data) would.
        domain_frames (str): which frame features ``D_D`` sees: ``"all"`` (default, each of
            the ``L`` frames of every sequence: the encoder is per-frame, so every encoded frame
            should be domain-confused) or ``"last"`` (``z_t`` only, the original's one frame).
        reward (str): :func:`tpil_reward` kind. Defaults to ``"gail"``.
        reward_eps (float): ``eps`` of the ``"gail"`` reward. Defaults to ``1e-12``.

    Input: a tensordict with one sub-tensordict per buffer (``source_expert``,
    ``source_random``, ``target_random``, ``target_learner``), each holding ``pixels_seq``,
    uint8 ``[B, L, 3, H, W]`` (frames ``t-L+1 .. t``). The input is not modified.

    Outputs: ``loss_expert``, ``loss_domain`` and detached diagnostics: ``domain_bce`` (``L_D``
    before its weight; ``ln 2`` = full confusion), ``acc_expert_<buffer>`` (accuracy of
    ``D_R`` per buffer at ``D = 0.5``: ``B^SE`` counted correct above, the others below),
    ``expert_prob_<buffer>`` (mean ``D``), ``acc_domain`` and ``acc_domain_<buffer>``
    (accuracy of ``D_D``; 0.5 = confused).

    Reward: :meth:`reward_head` maps sequence features ``z_seq,t+1`` to rewards with the
    current ``D_R``; with :attr:`reward_encoder` and :attr:`reward_modules` it makes a
    :class:`~torchrl_diffil.transforms.SequenceReward`
    (``SequenceReward(loss.reward_encoder, loss.reward_head, modules=loss.reward_modules)``;
    this layer cannot import the transforms).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_diffil.modules.tpil import make_tpil_models
        >>> from torchrl_diffil.objectives.tpil import TPILLoss
        >>> _ = torch.manual_seed(0)
        >>> loss_fn = TPILLoss(make_tpil_models(32))
        >>> def buffer(b=3):
        ...     return TensorDict(pixels_seq=torch.randint(0, 256, (b, 4, 3, 32, 32), dtype=torch.uint8),
        ...                       batch_size=[b])
        >>> td = TensorDict(source_expert=buffer(), source_random=buffer(),
        ...                 target_random=buffer(), target_learner=buffer(), batch_size=[])
        >>> losses = loss_fn(td)
        >>> sorted(k for k in losses.keys() if k.startswith("loss_"))
        ['loss_domain', 'loss_expert']
        >>> sum(v for k, v in losses.items() if k.startswith("loss_")).backward()
        >>> loss_fn.reward_head(torch.zeros(2, 128)).shape
        torch.Size([2, 1])
        >>> loss_fn.set_keys(pixels_seq="frames")  # read ("<buffer>", "frames") instead
        >>> loss_fn.in_keys[0]
        ('source_expert', 'frames')
        >>> loss_fn.set_keys()  # every key back to its default
        >>> loss_fn.in_keys[0]
        ('source_expert', 'pixels_seq')
    """

    tensor_keys: BufferBatchLoss._AcceptedKeys
    models: TPILModels

    def __init__(
        self,
        models: TPILModels,
        *,
        grl_lambda: float = 0.2,
        domain_loss_weight: float = 0.2,
        target_random_nonexpert: bool = True,
        domain_frames: str = "all",
        reward: str = "gail",
        reward_eps: float = 1e-12,
    ) -> None:
        super().__init__()
        if domain_frames not in DOMAIN_FRAMES:
            raise ValueError(f"domain_frames must be one of {DOMAIN_FRAMES}, got {domain_frames!r}.")
        if reward not in REWARD_KINDS:
            raise ValueError(f"reward must be one of {REWARD_KINDS}, got {reward!r}.")
        if grl_lambda < 0 or domain_loss_weight < 0:
            raise ValueError(f"grl_lambda and domain_loss_weight must be >= 0, got {grl_lambda}, {domain_loss_weight}.")
        if not 0 < reward_eps < 1:
            raise ValueError(f"reward_eps must lie in (0, 1), got {reward_eps}.")
        self.models = models
        self.grl_lambda = grl_lambda
        self.domain_loss_weight = domain_loss_weight
        self.target_random_nonexpert = target_random_nonexpert
        self.domain_frames = domain_frames
        self.reward = reward
        self.reward_eps = reward_eps
        self._in_keys = None
        self._out_keys = None

    def _default_out_keys(self):
        return ["loss_expert", "loss_domain"]


    # --- reward -----------------------------------------------------------------------------
    @property
    def reward_range(self) -> tuple[float, float] | None:
        """Bounds of the reward, for the "saturated" health flags: ``(0, -ln eps)`` (``"gail"``),
        ``(0, 1)`` (``"prob"``), none (``"logit"``, the exact logit: unbounded)."""
        if self.reward == "gail":
            return 0.0, -math.log(self.reward_eps)
        return (0.0, 1.0) if self.reward == "prob" else None

    @property
    def reward_encoder(self) -> nn.Module:
        """The per-frame encoder the reward encodes ``o_seq,t+1`` with."""
        return self.models.encoder

    @property
    def reward_modules(self) -> list[nn.Module]:
        """The networks :meth:`reward_head` uses (put in eval mode by the reward transform)."""
        return [self.models.expert_disc]

    def reward_head(self, seq_features: torch.Tensor) -> torch.Tensor:
        """:func:`tpil_reward` of ``D_R(z_seq,t+1)``: sequence features ``[N, L*D]`` -> ``[N, 1]``."""
        return tpil_reward(self.models.expert_disc(seq_features), self.reward, self.reward_eps)

    # --- losses -----------------------------------------------------------------------------
    def encode(self, tensordict: TensorDictBase) -> _Features:
        """Per-frame features ``[N, L, D]`` of the four buffers' ``pixels_seq`` (one encoder pass)."""
        expected = (self.models.seq_len, *self.models.encoder.image_shape)
        seqs = list(self.buffer_sequences(tensordict, expected).values())
        return _Features(self.models.encoder(torch.cat(seqs)), tuple(s.shape[0] for s in seqs))

    def forward(self, tensordict: TensorDictBase, features: _Features | None = None) -> TensorDict:
        """Both terms from one encoder pass (or from ``features`` of :meth:`encode`); the sum of
        the ``loss_*`` entries is the objective of all three networks."""
        feats = self.encode(tensordict) if features is None else features
        n_se, n_sr, n_tr, n_tl = feats.sizes
        n_s = n_se + n_sr
        out: dict[str, torch.Tensor] = {}

        # L_R: one D_R call on every row (B^TR too, for its accuracy); the loss on the labelled rows
        logit = self.models.expert_disc(feats.seq)
        is_expert = torch.zeros_like(logit, dtype=torch.float32)
        is_expert[:n_se] = 1.0
        used = torch.ones(logit.shape[0], dtype=torch.bool, device=logit.device)
        if not self.target_random_nonexpert:
            used[n_s:n_s + n_tr] = False
        out["loss_expert"] = expert_classification_loss(logit[used], is_expert[used])
        for buffer, lg, lb in zip(BUFFER_NAMES, logit.split(feats.sizes), is_expert.split(feats.sizes)):
            out[f"acc_expert_{buffer}"] = _accuracy(lg, lb)
            out[f"expert_prob_{buffer}"] = torch.sigmoid(lg.detach().float()).mean()

        # L_D through the gradient reversal: D_D learns the domains, D_F learns to hide them
        z = feats.frame if self.domain_frames == "all" else feats.frame[:, -1:]
        dom_logit = self.models.domain_disc(gradient_reversal(z, self.grl_lambda))  # [N, L or 1, 1]
        is_source = torch.zeros_like(dom_logit, dtype=torch.float32)
        is_source[:n_s] = 1.0
        bce = domain_confusion_loss(dom_logit, is_source)
        out["loss_domain"] = self.domain_loss_weight * bce
        out["domain_bce"] = bce.detach()
        out["acc_domain"] = _accuracy(dom_logit, is_source)
        for buffer, lg, lb in zip(BUFFER_NAMES, dom_logit.split(feats.sizes), is_source.split(feats.sizes)):
            out[f"acc_domain_{buffer}"] = _accuracy(lg, lb)
        return TensorDict(out, batch_size=[])
