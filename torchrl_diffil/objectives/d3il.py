"""D3IL losses and reward (Choi, Han, Kim, Chae, Jung, Sung, "Domain Adaptive Imitation
Learning with Visual Observation", NeurIPS 2023; code ``sunghochoi122/D3IL``).

D3IL trains a *feature model* — per domain a domain encoder ``E_d``, a behaviour encoder
``E_b`` and a generator ``G`` (:class:`~torchrl_diffil.modules.d3il.D3ILModels`) — so that the
behaviour feature of an observation sequence carries what the agent does and none of how its
domain looks, then a *reward discriminator* on target behaviour features. Code references
are to ``algorithms/run_imitation/d3il.py`` (``D3ILModel.train_image_translation``, whose
terms the code numbers 1-1 ... 8, and ``D3ILModelwithPolicy``) and ``run_d3il.py`` (weights).

Notation: ``x<y`` is the sequence ``G^{d(x)}(E_d(x), E_b(y))`` — the domain (and generator,
and re-encoding encoders) of buffer ``x`` with the behaviour of buffer ``y`` (the code's
``x0y``); ``x<x`` is ``x``'s reconstruction. Buffers: ``SE, SR`` (source), ``TR, TL`` (target).

Every equation lives in exactly one function:

===============================================  =====================================================
D3IL term (code number)                          function
===============================================  =====================================================
WGAN critic loss, every critic (1-1 ... 2-2)     :func:`~torchrl_diffil.objectives.diffil.wgan_critic_loss`
                                                 (the same ``-(E[D(pos)] - E[D(neg)])`` as DIFF-IL)
WGAN-GP penalty (``gradient_penalty``)           :func:`~torchrl_diffil.objectives.diffil.gradient_penalty`
adversarial critics' encoder side (1-1 ... 2-2)  :func:`wgan_generator_loss_on_fakes`, ``-E[D(fake)]``
image critics' score sums (2-1, 2-2)             :func:`summed_wasserstein_estimate`
image reconstruction (3)                         :func:`image_reconstruction_loss`
image (dual) cycle consistency (4)               :func:`image_cycle_consistency_loss`
feature similarity (5)                           :func:`feature_similarity_loss`
feature reconstruction (6)                       :func:`feature_reconstruction_loss`
feature regularisation (7)                       :func:`feature_norm_regularization`
feature (dual) cycle consistency (8)             :func:`feature_cycle_consistency_loss`
reward discriminator loss (``train``, 'gan')     :func:`reward_discriminator_loss`
reward (``get_reward``)                          :func:`d3il_reward`
===============================================  =====================================================

:class:`D3ILLoss` weighs and routes them (its docstring lists who trains what and where we
depart from the code).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from torch import nn


from ..modules.d3il import D3ILModels, DOMAINS
from .common import BUFFER_NAMES, GAIL_REWARD_FORMS, BufferBatchLoss, gail_reward, gail_reward_range
from .diffil import gradient_penalty, wgan_critic_loss

__all__ = [
    "D3ILLoss",
    "REWARD_FORMS",
    "BUFFER_DOMAIN",
    "summed_wasserstein_estimate",
    "wgan_generator_loss_on_fakes",
    "image_reconstruction_loss",
    "image_cycle_consistency_loss",
    "feature_similarity_loss",
    "feature_reconstruction_loss",
    "feature_norm_regularization",
    "feature_cycle_consistency_loss",
    "reward_discriminator_loss",
    "d3il_reward",
]

#: which domain each buffer belongs to (D3IL: source = expert + non-expert source data,
#: target = non-expert target data + the learner's)
BUFFER_DOMAIN = {"source_expert": "source", "source_random": "source",
                 "target_random": "target", "target_learner": "target"}
#: the code's ``d_rew`` choices (``mixed`` is its default)
REWARD_FORMS = GAIL_REWARD_FORMS

SE, SR, TR, TL = BUFFER_NAMES


# -----------------------------------------------------------------------------------------
# The equations
# -----------------------------------------------------------------------------------------
def summed_wasserstein_estimate(real_scores: Sequence[torch.Tensor],
                                fake_scores: Sequence[torch.Tensor]) -> torch.Tensor:
    """``sum_g E[D(real_g)] - sum_g E[D(fake_g)]``: an image critic's Wasserstein estimate.

    D3IL code terms 2-1 / 2-2 (image adversarial loss): e.g. the source critic's real score is
    ``mean D(SE) + mean D(SR)`` and its fake score ``mean D(SR<SE) + mean D(SE<SR, SE<TR, SR<TR)``:
    each group of generated sequences is scored against the real buffer whose behaviour it
    shows. The critic minimises the negative (:func:`wgan_critic_loss` of the sums).
    """
    real = sum(s.mean() for s in real_scores)
    fake = sum(s.mean() for s in fake_scores)
    return real - fake


def wgan_generator_loss_on_fakes(fake_scores: torch.Tensor) -> torch.Tensor:
    """``-E[D(fake)]``, the encoder/generator side of an adversarial WGAN critic.

    D3IL code: ``feat_e_dom_gan_loss_gg = - feat_e_dom_target_score`` (1-1: target behaviour
    features should score like source ones), ``feat_d_cls_gan_loss_gg = - feat_d_cls_nonexp_score``
    (1-2: non-expert domain features like expert ones) and ``*_trans_gan_loss_gg = - *_fake_scores``
    (2-1, 2-2: generated sequences like real ones). The critic is held fixed.
    """
    return -fake_scores.mean()


def _mean_squared_error(pairs: Sequence[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
    """Mean squared error over the concatenation of ``(prediction, target)`` pairs, as the
    code's ``reduce_mean(square(concat(...) - concat(...)))``."""
    total = sum(F.mse_loss(p, t, reduction="sum") for p, t in pairs)
    return total / sum(t.numel() for _, t in pairs)


def image_reconstruction_loss(pairs: Sequence[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
    """Image reconstruction, D3IL code term 3: ``E[(G^d(E_d(x), E_b(x)) - x)^2]`` over every
    buffer's sequences (``pairs`` of ``(x<x, x)``, images in one unit-range scale)."""
    return _mean_squared_error(pairs)


def image_cycle_consistency_loss(pairs: Sequence[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
    """Image (dual) cycle consistency, D3IL code term 4: swap twice and come back,
    ``E[(G^{d(x)}(E_d(x<y), E_b(y<x)) - x)^2]`` over the 12 ordered pairs ``x != y`` of the
    four buffers (``pairs`` of ``(cycled, x)``)."""
    return _mean_squared_error(pairs)


def feature_similarity_loss(first: torch.Tensor, second: torch.Tensor) -> torch.Tensor:
    """Feature similarity, D3IL code term 5: ``mean_k (E[z_k | first] - E[z_k | second])^2``,
    the squared gap of the batch means of two feature sets ``[N, D]``.

    The code applies it to domain features of ``SE U TR`` against ``SR U TL`` (each side one
    source and one target set: the means may differ by behaviour only, which they should not)
    and to behaviour features of ``SR`` against ``TR`` (random behaviour of both domains).
    """
    return (first.mean(0) - second.mean(0)).pow(2).mean()


def feature_reconstruction_loss(pairs: Sequence[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
    """Feature reconstruction, D3IL code term 6: the features of a reconstruction equal the
    features it was made from, ``E[(E(x<x) - E(x))^2]`` (``pairs`` of ``(E(x<x), E(x))``, both
    sides differentiable, as in the code)."""
    return _mean_squared_error(pairs)


def feature_norm_regularization(features: torch.Tensor, norm: float) -> torch.Tensor:
    """Feature regularisation, D3IL code term 7 (``l2_regularize_with_norm``):
    ``E[(||z||_2 - norm)^2]`` over the rows of ``features`` ``[N, D]``; ``norm = 0`` is the
    code's ``l2_regularize``, ``E[z^2]`` over all entries."""
    if norm == 0:
        return features.pow(2).mean()
    return (features.norm(dim=1) - norm).pow(2).mean()


def feature_cycle_consistency_loss(pairs: Sequence[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
    """Feature (dual) cycle consistency, D3IL code term 8: re-encoding a swapped sequence gives
    back the features it was made from, ``E_d(x<y) = E_d(x)`` and ``E_b(x<y) = E_b(y)``
    (``pairs`` of ``(re-encoded, original)``, both sides differentiable, as in the code)."""
    return _mean_squared_error(pairs)


def reward_discriminator_loss(logit_expert: torch.Tensor, logit_nonexpert: torch.Tensor) -> torch.Tensor:
    """The reward discriminator's BCE, D3IL code ``D3ILModelwithPolicy.train`` ('gan' rule),
    without its gradient penalty: ``mean`` over the concatenation of ``BCE(1, D(z_E))`` and
    ``BCE(0, D(z_N))``, on logits.

    ``z_E``: target behaviour features of expert behaviour rendered in the target domain,
    ``E_b^T(TR<SE)``; ``z_N``: those of non-expert target sequences (``TR`` and ``TL``). The
    code takes the BCE of ``sigmoid + 1e-7`` (Keras clips it to ``[1e-7, 1 - 1e-7]``); the
    logit form is the same loss without that clipping.
    """
    logits = torch.cat([logit_expert, logit_nonexpert])
    labels = torch.cat([torch.ones_like(logit_expert), torch.zeros_like(logit_nonexpert)])
    return F.binary_cross_entropy_with_logits(logits, labels)


#: the D3IL reward of a target sequence from the reward discriminator's logit on
#: ``E_b^T(o_seq,t+1)``: :func:`~torchrl_diffil.objectives.common.gail_reward` (D3IL code
#: ``D3ILModelwithPolicy.get_reward``; ``mixed`` is its default ``d_rew``, ``eps = 1e-7`` its ``_epsilon``)
d3il_reward = gail_reward


# -----------------------------------------------------------------------------------------
# Critic tables (who each critic compares; D3IL code terms 1-1 ... 2-2)
# -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _FeatureCritic:
    """One feature critic: scores ``features`` of the ``positive`` buffers high, the
    ``negative`` ones low. ``adversarial``: the encoders fool it (``-E[D(negative)]``);
    otherwise they help it (the code's "prediction" terms: its Wasserstein estimate)."""

    name: str  # attribute critic_<name> of D3ILModels
    features: str  # "behaviour" | "domain"
    positive: tuple[str, ...]
    negative: tuple[str, ...]
    adversarial: bool


#: 1-1 behaviour features must not tell the domain; 1-2 domain features must not tell expert
#: behaviour; 1-3 behaviour features tell expert from random source behaviour; 1-4 domain
#: features tell the domain. The GP pairs positive and negative rows in this order (1-2:
#: ``SE`` twice against ``SR, TR``, as the code does).
_FEATURE_CRITICS = (
    _FeatureCritic("behaviour_domain", "behaviour", (SE, SR), (TL, TR), adversarial=True),
    _FeatureCritic("domain_behaviour", "domain", (SE,), (SR, TR), adversarial=True),
    _FeatureCritic("behaviour_expertise", "behaviour", (SE,), (SR,), adversarial=False),
    _FeatureCritic("domain_domain", "domain", (SE, SR), (TL, TR), adversarial=False),
)

#: per domain: the image critic's groups, (real buffer, generated pairs showing its behaviour)
#: (code 2-1, 2-2). Expert behaviour rendered in the target domain and learner behaviour
#: rendered in the source domain are not scored: no real sequence of that kind exists.
_IMAGE_GROUPS = {
    "source": ((SE, ((SR, SE),)), (SR, ((SE, SR), (SE, TR), (SR, TR)))),
    "target": ((TR, ((TR, SR), (TL, SR), (TL, TR))), (TL, ((TR, TL),))),
}


def _frozen_call(module: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """``module(x)`` with detached parameters: gradients reach ``x`` only (the encoders'
    and generators' view of a critic). The critics hold no buffers."""
    params = {name: p.detach() for name, p in module.named_parameters()}
    return torch.func.functional_call(module, params, (x,))


def _midpoint_accuracy(pos: torch.Tensor, neg: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Diagnostic: shares of positive rows above and negative rows below the midpoint of the
    two groups' mean scores (0.5 each: the critic cannot separate them; 1: it separates them)."""
    thr = (pos.mean() + neg.mean()) / 2
    return (pos > thr).float(), (neg < thr).float()


def _per_sample_delta(x: torch.Tensor) -> torch.Tensor:
    return torch.rand(x.shape[0], *([1] * (x.ndim - 1)), device=x.device, dtype=x.dtype)


def _tile(x: torch.Tensor, rows: int) -> torch.Tensor:
    """``x`` repeated along its rows to ``rows`` rows (GP pairing of unequal groups)."""
    if rows % x.shape[0]:
        raise ValueError(f"cannot pair {x.shape[0]} rows with {rows}")
    return x.repeat(rows // x.shape[0], *([1] * (x.ndim - 1)))


# -----------------------------------------------------------------------------------------
# The loss module
# -----------------------------------------------------------------------------------------
class D3ILLoss(BufferBatchLoss):
    """The D3IL feature-model losses and reward-discriminator loss, and its reward.

    Trains a :class:`~torchrl_diffil.modules.d3il.D3ILModels` from a batch of the four buffers
    (a sub-tensordict each; source = ``B^SE, B^SR``, target = ``B^TR, B^TL``; all four of one
    size, since every pair of buffers is swapped row by row). Its CNNs are the DIFF-IL per-frame
    encoder and decoder, the same as every image method's, which puts the methods on equal
    footing (DIFF-IL paper, Table 1 setting; :mod:`torchrl_diffil.modules.d3il`).

    :meth:`feature_loss` (one pass through the swap graph, the code's
    ``train_image_translation``):

    * ``loss_image_critic = critic_scale * c_gan_image * sum_d [-W_d + lambda_gp * (GP_d,1 + GP_d,2)]``
      and ``loss_feature_critic = critic_scale * c_gan_feature * sum_c [-W_c + lambda_gp * GP_c]``
      over the two image critics and the four feature critics (:data:`_FEATURE_CRITICS`) train
      the critics only: they see detached inputs.
    * Every other ``loss_*`` entry trains the encoders and generators only (critics called with
      detached parameters): ``loss_image_generator`` (``c_gan_image``, 2-1/2-2),
      ``loss_feature_adversarial`` (``c_gan_feature``, 1-1/1-2), ``loss_feature_prediction``
      (``c_gan_feature``, 1-3/1-4), ``loss_reconstruction`` (``c_recon``, 3), ``loss_cycle``
      (``c_cycle``, 4), ``loss_feature_similarity`` (``c_feature_mean``, 5),
      ``loss_feature_reconstruction`` (``c_feature_recon``, 6), ``loss_feature_regularization``
      (``c_feature_reg``, 7; domain rows to norm ``domain_norm``, behaviour rows to
      ``behaviour_norm``), ``loss_feature_cycle`` (``c_feature_cycle``, 8). Each term with a
      domain and a behaviour part sums both.

    Hence the sum of :meth:`feature_loss`'s ``loss_*`` entries is one valid objective (the
    code's simultaneous update of critics, encoders and generators from one forward pass).

    :meth:`reward_loss`: ``loss_reward = BCE + lambda_gp_reward * GP`` (:func:`reward_discriminator_loss`)
    trains the reward discriminator only, on features computed without gradients: expert rows
    ``E_b^T(TR<SE)``, non-expert rows ``E_b^T`` of ``reward_target_random_share`` of the batch
    from ``B^TR`` and the rest from ``B^TL`` (the code: half and half).

    :meth:`reward_head` is the reward :func:`d3il_reward` of flattened target behaviour features
    (``E_b^T`` of ``o_seq,t+1``); with :attr:`reward_encoder` (``E_b^T``) and
    :attr:`reward_modules` it makes a :class:`~torchrl_diffil.transforms.SequenceReward`
    (``SequenceReward.from_loss(loss)``).

    Where this departs from the D3IL code (each for a stated reason):

    * One encoder/generator objective: the code differentiates a separate total per network
      group (encoder_e, encoder_d, generator), so a behaviour encoder does not feel the
      domain-feature reconstruction and cycle terms that reach it through the generator (nor a
      domain encoder the behaviour ones). Here one objective is minimised over all of them, each
      term reaching every encoder and generator it depends on: the simpler reading, one backward
      pass instead of three.
    * The prediction critics (1-3, 1-4) are trained: the code adds their critic losses to
      ``total_loss_disc_feat`` (so they are meant to be trained) but leaves their weights out of
      the gradient step, and computes 1-4's penalty with critic 1-2; their encoder side is their
      Wasserstein estimate, without the penalty the code also back-propagates into the encoders.
    * WGAN-GP interpolation factors are drawn per sample (the standard penalty, and DIFF-IL's);
      the code draws one per batch.
    * No image masks: our sequences repeat the first frame before an episode start, where the
      code pads with black frames and masks them.

    Args:
        models (D3ILModels): the networks.

    Keyword Args:
        c_gan_image (float): image adversarial weight (run_d3il.py ``c_gan_trans``). Defaults to ``1``.
        c_gan_feature (float): feature adversarial and prediction weight (``c_gan_feat``).
            Defaults to ``0.01``.
        c_recon (float): image reconstruction weight (``c_recon``). Defaults to ``1e5``.
        c_cycle (float): image cycle weight (``c_cycle``). Defaults to ``1e5``.
        c_feature_mean (float): feature similarity weight (``c_feat_mean``). Defaults to ``1e3``.
        c_feature_recon (float): feature reconstruction weight (``c_feat_recon``). Defaults to ``1e3``.
        c_feature_reg (float): feature regularisation weight (``c_feat_reg``). Defaults to ``0.1``.
        c_feature_cycle (float): feature cycle weight (``c_feat_cycle``, DMC tasks). Defaults to ``100``.
        domain_norm (float): target norm of a domain feature (``c_norm_de``, DMC tasks). Defaults to ``1``.
        behaviour_norm (float): target norm of a behaviour feature (``c_norm_be``, DMC tasks).
            Defaults to ``20``.
        critic_scale (float): factor on the critic losses (the code's ``5.0 *``). Defaults to ``5``.
        lambda_gp (float): WGAN-GP weight of the feature model's critics (``_gp_lambda``).
            Defaults to ``10``.
        lambda_gp_reward (float): gradient-penalty weight of the reward discriminator
            (``_gp_lambda_reward``). Defaults to ``100``.
        reward_form (str): :func:`d3il_reward`'s form (``d_rew``). Defaults to ``"mixed"``.
        reward_eps (float): :func:`d3il_reward`'s ``eps`` (``_epsilon``). Defaults to ``1e-7``.
        reward_target_random_share (float): share of the reward discriminator's non-expert rows
            taken from ``B^TR`` (the code's ``d_batch_size // 2``). Defaults to ``0.5``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_diffil.modules.d3il import make_d3il_models
        >>> from torchrl_diffil.objectives import BUFFER_NAMES
        >>> from torchrl_diffil.objectives.d3il import D3ILLoss
        >>> loss_fn = D3ILLoss(make_d3il_models(8))
        >>> td = TensorDict({name: TensorDict({"pixels_seq": torch.randint(
        ...     0, 256, (2, 4, 3, 8, 8), dtype=torch.uint8)}, [2]) for name in BUFFER_NAMES}, [])
        >>> out = loss_fn(td)
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))[:4]
        ['loss_cycle', 'loss_feature_adversarial', 'loss_feature_critic', 'loss_feature_cycle']
        >>> loss_fn.reward_head(torch.zeros(3, loss_fn.models.behaviour_dim)).shape
        torch.Size([3, 1])
        >>> loss_fn.set_keys(pixels_seq="frames")  # read ("<buffer>", "frames") instead
        >>> loss_fn.in_keys[0]
        ('source_expert', 'frames')
        >>> loss_fn.set_keys(pixels_seq=None)  # back to the default
        >>> loss_fn.in_keys[0]
        ('source_expert', 'pixels_seq')

    There is no ``reduction`` argument: every term is a mean over its buffers' samples, and the
    critic terms are differences of means over different buffers.
    """

    tensor_keys: BufferBatchLoss._AcceptedKeys
    models: D3ILModels

    FEATURE_LOSS_KEYS = ("loss_image_critic", "loss_feature_critic", "loss_image_generator",
                         "loss_feature_adversarial", "loss_feature_prediction", "loss_reconstruction",
                         "loss_cycle", "loss_feature_similarity", "loss_feature_reconstruction",
                         "loss_feature_regularization", "loss_feature_cycle")
    REWARD_LOSS_KEYS = ("loss_reward",)

    def __init__(
        self,
        models: D3ILModels,
        *,
        c_gan_image: float = 1.0,
        c_gan_feature: float = 0.01,
        c_recon: float = 1e5,
        c_cycle: float = 1e5,
        c_feature_mean: float = 1e3,
        c_feature_recon: float = 1e3,
        c_feature_reg: float = 0.1,
        c_feature_cycle: float = 100.0,
        domain_norm: float = 1.0,
        behaviour_norm: float = 20.0,
        critic_scale: float = 5.0,
        lambda_gp: float = 10.0,
        lambda_gp_reward: float = 100.0,
        reward_form: str = "mixed",
        reward_eps: float = 1e-7,
        reward_target_random_share: float = 0.5,
    ) -> None:
        super().__init__()
        if reward_form not in REWARD_FORMS:
            raise ValueError(f"reward_form must be one of {REWARD_FORMS}, got {reward_form!r}.")
        if not 0.0 <= reward_target_random_share <= 1.0:
            raise ValueError(f"reward_target_random_share must lie in [0, 1], got {reward_target_random_share}.")
        self.models = models
        self.c_gan_image, self.c_gan_feature = c_gan_image, c_gan_feature
        self.c_recon, self.c_cycle = c_recon, c_cycle
        self.c_feature_mean, self.c_feature_recon = c_feature_mean, c_feature_recon
        self.c_feature_reg, self.c_feature_cycle = c_feature_reg, c_feature_cycle
        self.domain_norm, self.behaviour_norm = domain_norm, behaviour_norm
        self.critic_scale, self.lambda_gp, self.lambda_gp_reward = critic_scale, lambda_gp, lambda_gp_reward
        self.reward_form, self.reward_eps = reward_form, reward_eps
        self.reward_target_random_share = reward_target_random_share
        self._in_keys = None
        self._out_keys = None

    def _default_out_keys(self):
        return [*self.FEATURE_LOSS_KEYS, *self.REWARD_LOSS_KEYS]


    @property
    def reward_range(self) -> tuple[float, float]:
        """Bounds of the reward (:func:`~torchrl_diffil.objectives.common.gail_reward_range`), for the
        "saturated" health flags."""
        return gail_reward_range(self.reward_form, self.reward_eps)

    # --- inputs and encoders ----------------------------------------------------------------
    def _pixels(self, tensordict: TensorDictBase, names: Sequence[str]) -> dict[str, torch.Tensor]:
        m = self.models
        expected = (m.seq_len, 3, m.image_size, m.image_size)
        out = self.buffer_sequences(tensordict, expected, names)
        sizes = {px.shape[0] for px in out.values()}
        if len(sizes) != 1:
            raise ValueError(f"D3IL swaps buffers row by row: every buffer needs the same batch size, got "
                             f"{ {n: px.shape[0] for n, px in out.items()} }.")
        return out

    def _encode(self, pixels: dict[str, torch.Tensor]) -> tuple[dict, dict]:
        """Domain features ``[b, D_d]`` (of ``o_t``) and per-frame behaviour features
        ``[b, L, D_b]`` of real uint8 sequences: one call of each encoder per domain."""
        return self._encode_groups(pixels, {n: BUFFER_DOMAIN[n] for n in pixels}, real=True)

    def _encode_groups(self, seqs: dict, domain_of: dict, *, real: bool) -> tuple[dict, dict]:
        zd, zb = {}, {}
        for d in DOMAINS:
            keys = [k for k in seqs if domain_of[k] == d]
            if not keys:
                continue
            x = torch.cat([seqs[k] for k in keys])
            enc_d, enc_b = self.models.domain_encoder(d), self.models.behaviour_encoder(d)
            if real:
                zd_all, zb_all = enc_d(x[:, -1]), enc_b(x)
            else:
                zd_all, zb_all = enc_d.forward_preprocessed(x[:, -1]), enc_b.forward_preprocessed(x)
            sizes = [seqs[k].shape[0] for k in keys]
            zd.update(zip(keys, zd_all.split(sizes)))
            zb.update(zip(keys, zb_all.split(sizes)))
        return zd, zb

    def _generate(self, jobs: dict) -> dict:
        """``{key: (domain, z_d, z_b)}`` -> ``{key: images}``: one generator call per domain."""
        out = {}
        for d in DOMAINS:
            keys = [k for k, job in jobs.items() if job[0] == d]
            if not keys:
                continue
            images = self.models.generator(d)(torch.cat([jobs[k][1] for k in keys]),
                                              torch.cat([jobs[k][2] for k in keys]))
            out.update(zip(keys, images.split([jobs[k][1].shape[0] for k in keys])))
        return out

    # --- the feature model ------------------------------------------------------------------
    def _image_terms(self, real: dict, fake: dict, out: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """Image critics (2-1, 2-2): the critic loss and the generators' loss."""
        critic_total, gen_total = 0.0, 0.0
        for d in DOMAINS:
            critic = self.models.image_critic(d)
            groups = _IMAGE_GROUPS[d]
            reals = [real[r] for r, _ in groups]
            fakes = [torch.cat([fake[p] for p in pairs]) for _, pairs in groups]
            scores = critic(torch.cat([*reals, *fakes]).detach())
            s_real = scores[: sum(x.shape[0] for x in reals)].split([x.shape[0] for x in reals])
            s_fake = scores[sum(x.shape[0] for x in reals):].split([x.shape[0] for x in fakes])
            w = summed_wasserstein_estimate(s_real, s_fake)
            gp = sum(gradient_penalty(critic, _tile(r, f.shape[0]), f, _per_sample_delta(f))
                     for r, f in zip(reals, fakes))
            critic_total = critic_total - w + self.lambda_gp * gp  # wgan_critic_loss of the summed scores
            frozen = _frozen_call(critic, torch.cat(fakes)).split([x.shape[0] for x in fakes])
            gen_total = gen_total + sum(wgan_generator_loss_on_fakes(s) for s in frozen)
            out[f"wasserstein_image_{d}"] = w.detach()
            out[f"gp_image_{d}"] = gp.detach()
            for (r, _), sr, sf in zip(groups, s_real, s_fake):
                acc_real, acc_fake = _midpoint_accuracy(sr.detach(), sf.detach())
                out[f"acc_image_{d}_{r}"] = acc_real.mean()
                out[f"acc_image_{d}_fake_{r}"] = acc_fake.mean()
        return critic_total, gen_total

    def _feature_critic_terms(self, zd: dict, zb: dict, out: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Feature critics (1-1 ... 1-4): the critic loss, the adversarial and the prediction
        losses of the encoders."""
        feats = {"domain": zd, "behaviour": {n: z.flatten(1) for n, z in zb.items()}}
        critic_total, adversarial, prediction = 0.0, 0.0, 0.0
        for spec in _FEATURE_CRITICS:
            critic = getattr(self.models, f"critic_{spec.name}")
            z = feats[spec.features]
            pos = torch.cat([z[n] for n in spec.positive])
            neg = torch.cat([z[n] for n in spec.negative])
            scores = critic(torch.cat([pos, neg]).detach())
            s_pos, s_neg = scores[: pos.shape[0]], scores[pos.shape[0]:]
            gp = gradient_penalty(critic, _tile(pos, neg.shape[0]), neg)
            critic_total = critic_total + wgan_critic_loss(s_pos, s_neg) + self.lambda_gp * gp
            if spec.adversarial:
                adversarial = adversarial + wgan_generator_loss_on_fakes(_frozen_call(critic, neg))
            else:
                frozen = _frozen_call(critic, torch.cat([pos, neg]))
                prediction = prediction + wgan_critic_loss(frozen[: pos.shape[0]], frozen[pos.shape[0]:])
            out[f"wasserstein_{spec.name}"] = (s_pos.mean() - s_neg.mean()).detach()
            out[f"gp_{spec.name}"] = gp.detach()
            acc_pos, acc_neg = _midpoint_accuracy(s_pos.detach(), s_neg.detach())
            for names, acc in ((spec.positive, acc_pos), (spec.negative, acc_neg)):
                for n, a in zip(names, acc.split([z[n].shape[0] for n in names])):
                    out[f"acc_{spec.name}_{n}"] = a.mean()
        return critic_total, adversarial, prediction

    def feature_loss(self, tensordict: TensorDictBase) -> TensorDict:
        """The feature model's terms (code 1-1 ... 8) from one pass: critic losses (training the
        critics only) and the encoder/generator losses (training the encoders and generators
        only), with the raw errors and critic diagnostics (class docstring)."""
        m = self.models
        px = self._pixels(tensordict, BUFFER_NAMES)
        real = {n: m.domain_encoder(BUFFER_DOMAIN[n]).preprocess(px[n]) for n in BUFFER_NAMES}
        zd, zb = self._encode(px)
        out: dict[str, torch.Tensor] = {}

        # every (domain of x, behaviour of y) pair; x<x is x's reconstruction
        pairs = [(x, y) for x in BUFFER_NAMES for y in BUFFER_NAMES]
        gen = self._generate({(x, y): (BUFFER_DOMAIN[x], zd[x], zb[y]) for x, y in pairs})
        zd_gen, zb_gen = self._encode_groups(gen, {k: BUFFER_DOMAIN[k[0]] for k in gen}, real=False)
        swaps = [(x, y) for x, y in pairs if x != y]
        cycled = self._generate({(x, y): (BUFFER_DOMAIN[x], zd_gen[(x, y)], zb_gen[(y, x)]) for x, y in swaps})

        image_critic, image_gen = self._image_terms(real, gen, out)
        feature_critic, adversarial, prediction = self._feature_critic_terms(zd, zb, out)
        out["gradient_penalty"] = torch.stack([v for k, v in out.items() if k.startswith("gp_")]).max()

        recon = image_reconstruction_loss([(gen[(x, x)], real[x]) for x in BUFFER_NAMES])
        cycle = image_cycle_consistency_loss([(cycled[k], real[k[0]]) for k in swaps])
        mean_d = feature_similarity_loss(torch.cat([zd[SE], zd[TR]]), torch.cat([zd[SR], zd[TL]]))
        mean_b = feature_similarity_loss(zb[SR].flatten(1), zb[TR].flatten(1))
        frecon_d = feature_reconstruction_loss([(zd_gen[(x, x)], zd[x]) for x in BUFFER_NAMES])
        frecon_b = feature_reconstruction_loss([(zb_gen[(x, x)], zb[x]) for x in BUFFER_NAMES])
        reg_d = sum(feature_norm_regularization(zd[x], self.domain_norm) for x in BUFFER_NAMES)
        reg_b = sum(feature_norm_regularization(zb[x].flatten(1), self.behaviour_norm) for x in BUFFER_NAMES)
        fcycle_d = feature_cycle_consistency_loss([(zd_gen[(x, y)], zd[x]) for x, y in swaps])
        fcycle_b = feature_cycle_consistency_loss([(zb_gen[(x, y)], zb[y]) for x, y in swaps])

        out["loss_image_critic"] = self.critic_scale * self.c_gan_image * image_critic
        out["loss_feature_critic"] = self.critic_scale * self.c_gan_feature * feature_critic
        out["loss_image_generator"] = self.c_gan_image * image_gen
        out["loss_feature_adversarial"] = self.c_gan_feature * adversarial
        out["loss_feature_prediction"] = self.c_gan_feature * prediction
        out["loss_reconstruction"] = self.c_recon * recon
        out["loss_cycle"] = self.c_cycle * cycle
        out["loss_feature_similarity"] = self.c_feature_mean * (mean_d + mean_b)
        out["loss_feature_reconstruction"] = self.c_feature_recon * (frecon_d + frecon_b)
        out["loss_feature_regularization"] = self.c_feature_reg * (reg_d + reg_b)
        out["loss_feature_cycle"] = self.c_feature_cycle * (fcycle_d + fcycle_b)

        # raw errors (unweighted, images on a unit range), per buffer where they have one
        with torch.no_grad():
            out["recon_error"] = recon.detach()
            out["cycle_error"] = cycle.detach()
            for x in BUFFER_NAMES:
                out[f"recon_error_{x}"] = F.mse_loss(gen[(x, x)], real[x])
                out[f"cycle_error_{x}"] = image_cycle_consistency_loss(
                    [(cycled[k], real[x]) for k in swaps if k[0] == x])
            out["feature_cycle_error_domain"] = fcycle_d.detach()
            out["feature_cycle_error_behaviour"] = fcycle_b.detach()
            out["feature_similarity_domain"] = mean_d.detach()
            out["feature_similarity_behaviour"] = mean_b.detach()
            out["domain_feature_norm"] = torch.cat([zd[x] for x in BUFFER_NAMES]).norm(dim=1).mean()
            out["behaviour_feature_norm"] = torch.cat([zb[x].flatten(1) for x in BUFFER_NAMES]).norm(dim=1).mean()
        return TensorDict(out, batch_size=[])

    # --- the reward discriminator -----------------------------------------------------------
    @torch.no_grad()
    def reward_features(self, tensordict: TensorDictBase, target_random_share: float | None = None,
                        ) -> tuple[torch.Tensor, torch.Tensor, int]:
        """The reward discriminator's inputs, without gradients: expert rows ``E_b^T(TR<SE)``
        ``[n, L*D_b]``, non-expert rows (``B^TR`` then ``B^TL``) ``[n, L*D_b]``, and how many
        of the latter come from ``B^TR`` (``target_random_share`` of them; default
        ``reward_target_random_share``)."""
        m = self.models
        px = self._pixels(tensordict, (SE, TR, TL))
        n = px[SE].shape[0]
        share = self.reward_target_random_share if target_random_share is None else target_random_share
        k = round(n * share)
        expert_images = m.generator("target")(m.domain_encoder("target")(px[TR][:, -1]),
                                              m.behaviour_encoder("source")(px[SE]))
        z_expert = m.behaviour_encoder("target").forward_preprocessed(expert_images).flatten(1)
        z_nonexpert = m.behaviour_encoder("target")(torch.cat([px[TR][:k], px[TL][: n - k]])).flatten(1)
        return z_expert, z_nonexpert, k

    def reward_loss(self, tensordict: TensorDictBase) -> TensorDict:
        """``loss_reward`` (BCE + ``lambda_gp_reward`` GP, training the reward discriminator
        only) and its accuracy per source of rows: ``acc_reward_source_expert`` (expert
        behaviour rendered in the target domain), ``acc_reward_target_random``,
        ``acc_reward_target_learner``."""
        z_expert, z_nonexpert, k = self.reward_features(tensordict)
        disc = self.models.reward_discriminator
        logits = disc(torch.cat([z_expert, z_nonexpert]))
        l_expert, l_nonexpert = logits[: z_expert.shape[0]], logits[z_expert.shape[0]:]
        bce = reward_discriminator_loss(l_expert, l_nonexpert)
        gp = gradient_penalty(disc, z_expert, z_nonexpert)
        out = {"loss_reward": bce + self.lambda_gp_reward * gp, "reward_bce": bce.detach(), "gp_reward": gp.detach()}
        with torch.no_grad():
            out["acc_reward_source_expert"] = (l_expert > 0).float().mean()
            for name, lg in ((TR, l_nonexpert[:k]), (TL, l_nonexpert[k:])):
                if lg.numel():
                    out[f"acc_reward_{name}"] = (lg < 0).float().mean()
        return TensorDict(out, batch_size=[])

    @property
    def reward_encoder(self) -> nn.Module:
        """The per-frame encoder of the reward, ``E_b^T`` (for
        :meth:`~torchrl_diffil.transforms.SequenceReward.from_loss`)."""
        return self.models.behaviour_encoder_target

    @property
    def reward_modules(self) -> list[nn.Module]:
        """The networks :meth:`reward_head` uses."""
        return [self.models.reward_discriminator]

    def reward_head(self, behaviour_features: torch.Tensor) -> torch.Tensor:
        """Rewards ``[N, 1]`` (:func:`d3il_reward`) of flattened target behaviour features
        ``[N, L*D_b]`` (``E_b^T`` of ``o_seq,t+1``, frames oldest first)."""
        return d3il_reward(self.models.reward_discriminator(behaviour_features), self.reward_form, self.reward_eps)

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Every term: :meth:`feature_loss` then :meth:`reward_loss` (on the features before
        any update). The sum of the ``loss_*`` entries is a valid single objective."""
        out = self.feature_loss(tensordict)
        return out.update(self.reward_loss(tensordict))
