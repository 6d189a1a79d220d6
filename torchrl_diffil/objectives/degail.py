"""DeGAIL (DisentanGAIL) losses: GAIL on encoded frame sequences whose features are kept free
of domain information by mutual-information constraints.

Cetin & Celiktutan, "Domain-Robust Visual Imitation Learning with Mutual Information
Constraints", ICLR 2021; code
``Aladoro/domain-robust-visual-il``, ``disentangail_models.py`` (class ``DisentanGAIL``) and
``gail_models.py``, with the settings of its ``training_notebook.ipynb``.

Every equation of the method lives in exactly one function of this module:

==============================================  ============================================
original                                        function
==============================================  ============================================
GAIL discriminator loss (``_ce_gan_loss``)      :func:`discriminator_cross_entropy`
joint / marginal samples (``_get_mi_batches``)  :func:`domain_label_pairs`
DV estimate of ``I(z; d)`` (``_dv_kl``)         :func:`donsker_varadhan_mi`
bias-corrected MINE loss (``unbiased_mi``)      :func:`mine_bias_corrected_loss`
its moving average (``unbiased_mi_decay``)      :func:`mine_moving_average`
MI penalty (``get_mi``, double estimator)       :func:`mi_penalty`
expert constraint's adaptive penalty            :func:`adapt_mi_constant`
prior constraint's dual penalty                 :func:`dual_constant_loss`
reward (``VisualDiscriminator.get_reward``)     :func:`degail_reward`
Gaussian latent (``GaussianPreprocessor``)      :func:`~torchrl_diffil.modules.degail.gaussian_latent_stddev`
==============================================  ============================================

:class:`DeGAILLoss` computes them on a model batch of the four buffers and routes gradients so
that each network is trained by its own loss only.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from torch import nn

from ..modules.degail import DeGAILModels
from ..modules.networks import concat_sequence_features
from .common import BUFFER_NAMES, GAIL_REWARD_FORMS, BufferBatchLoss, gail_reward, gail_reward_range

__all__ = [
    "DeGAILLoss",
    "REWARD_FORMS",
    "discriminator_cross_entropy",
    "domain_label_pairs",
    "donsker_varadhan_mi",
    "mine_bias_corrected_loss",
    "mine_moving_average",
    "mi_penalty",
    "adapt_mi_constant",
    "dual_constant_loss",
    "degail_reward",
]

LN2 = math.log(2.0)
#: the original's three reward forms (``d_rew``; ``mixed`` is its default and the notebook's)
REWARD_FORMS = GAIL_REWARD_FORMS


# -----------------------------------------------------------------------------------------
# The equations
# -----------------------------------------------------------------------------------------
def discriminator_cross_entropy(
    logit_negative: torch.Tensor, logit_expert: torch.Tensor, label_smoothing: float = 0.0
) -> torch.Tensor:
    """GAIL discriminator loss: binary cross-entropy, expert label 1, every negative label 0.

    ``mean over the concatenation [negatives, experts] of BCE(y, D)``, ``D = sigmoid(logit)``,
    with Keras' label smoothing ``y <- y (1 - ls) + ls / 2``. Source: ``disentangail_models.py``,
    ``_ce_gan_loss``; with ``negative_priors`` the
    negatives are the learner's and both domains' prior samples (``get_gan_probs``). Computed
    on logits: the original adds the stability constant to ``D`` and lets Keras clip it to
    ``[1e-7, 1 - 1e-7]``, which differs only for saturated ``D``.
    """
    logits = torch.cat([logit_negative.flatten(), logit_expert.flatten()])
    labels = torch.cat([logit_negative.new_zeros(logit_negative.numel()), logit_expert.new_ones(logit_expert.numel())])
    labels = labels * (1 - label_smoothing) + 0.5 * label_smoothing
    return F.binary_cross_entropy_with_logits(logits, labels)


def domain_label_pairs(
    z_source: torch.Tensor, z_target: torch.Tensor, permutation: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Samples of the joint ``p(z, d)`` and of the product of marginals ``p(z) p(d)``.

    ``z = [z_target; z_source]`` (frame latents ``[n, D]``), ``d = [0; 1]`` (target 0, source
    1), and the marginal labels ``d[permutation]``: the same latents with shuffled domain
    labels. Source: ``disentangail_models.py``, ``_get_mi_batches``.

    Returns:
        ``(z, d, d_marginal)``, with ``d`` and ``d_marginal`` of shape ``[n_t + n_s, 1]``.
    """
    z = torch.cat([z_target, z_source])
    d = torch.cat([z_target.new_zeros(z_target.shape[0], 1), z_source.new_ones(z_source.shape[0], 1)])
    return z, d, d[permutation]


def donsker_varadhan_mi(scores_joint: torch.Tensor, scores_marginal: torch.Tensor) -> torch.Tensor:
    """Donsker-Varadhan lower bound of ``I(z; d)`` in bits (MINE, Belghazi et al. 2018).

    ``(E_joint[T] - log E_marginal[exp T]) / ln 2``, with ``log E[exp T]`` computed as
    ``logsumexp(T) - log n``. Source: ``disentangail_models.py``, ``_dv_kl``.
    """
    n = scores_marginal.numel()
    log_mean_exp = torch.logsumexp(scores_marginal.flatten(), dim=0) - math.log(n)
    return (scores_joint.mean() - log_mean_exp) / LN2


def mine_bias_corrected_loss(
    scores_joint: torch.Tensor, scores_marginal: torch.Tensor, moving_average: torch.Tensor
) -> torch.Tensor:
    """The statistics network's training loss with MINE's bias-corrected gradient.

    ``-(E_joint[T] - E_marginal[exp T] / m) / ln 2`` with ``m`` a (detached) moving average of
    ``E_marginal[exp T]`` (:func:`mine_moving_average`): its gradient is the DV bound's with the
    denominator ``E[exp T]`` replaced by ``m``. Source: ``disentangail_models.py``,
    ``_make_mi_training_op`` (``unbiased_loss``), after Belghazi et al. 2018 §3.2.
    """
    return -(scores_joint.mean() - scores_marginal.exp().mean() / moving_average.detach()) / LN2


def mine_moving_average(moving_average: torch.Tensor, scores_marginal: torch.Tensor, decay: float) -> torch.Tensor:
    """``m <- decay * m + (1 - decay) * E_marginal[exp T]`` (detached). Source:
    ``disentangail_models.py``, ``_make_mi_training_op`` (``mi_ma.assign``)."""
    return (decay * moving_average + (1 - decay) * scores_marginal.detach().exp().mean()).detach()


def mi_penalty(estimates: list[torch.Tensor]) -> torch.Tensor:
    """The MI estimate the encoder minimises: ``max(max_k I_k, 0)`` over the statistics networks.

    With two networks the original keeps the larger (tighter) of the two lower bounds
    (``use_min_double_mi``: the minimum of their losses). Source: ``disentangail_models.py``,
    ``_make_disc_training_op``, ``get_mi`` / ``get_prior_mi``.
    """
    return torch.stack(estimates).max().clamp_min(0.0)


def adapt_mi_constant(
    constant: float,
    average_mi: float,
    *,
    max_mi: float,
    min_mi: float,
    min_constant: float,
    max_constant: float,
    factor: float = 1.5,
) -> float:
    """The expert demonstration constraint's adaptive penalty weight.

    ``lambda * factor`` if the recent average estimate exceeds ``max_mi``, ``lambda / factor``
    if it is below ``min_mi``, else unchanged; then clipped to ``[min_constant, max_constant]``.
    Source: ``disentangail_models.py``, ``DisentanGAIL.train`` (``adaptive_mi``, factor 1.5).
    """
    if average_mi > max_mi:
        constant = constant * factor
    elif average_mi < min_mi:
        constant = constant / factor
    return min(max(constant, min_constant), max_constant)


def dual_constant_loss(log_constant: torch.Tensor, mi_estimate: torch.Tensor, max_mi: float) -> torch.Tensor:
    """Dual (Lagrangian) loss of the prior data constraint ``I(z; d) <= max_mi``.

    ``log lambda * stopgrad(max_mi - I)``: descending it raises ``lambda`` while the estimate
    exceeds ``max_mi`` and lowers it otherwise. Source: ``disentangail_models.py``,
    ``_make_dual_mi_constant_update``.
    """
    return log_constant * (max_mi - mi_estimate).detach()


#: the reward from the discriminator's logit: :func:`~torchrl_diffil.objectives.common.gail_reward`
#: (the original's ``gail_models.py``, ``VisualDiscriminator.get_reward``)
degail_reward = gail_reward


# -----------------------------------------------------------------------------------------
# The loss module
# -----------------------------------------------------------------------------------------
def _detached_call(module: nn.Module, *args: torch.Tensor) -> torch.Tensor:
    """Calls ``module`` with detached parameters: gradients reach the inputs, never the module."""
    params = {name: p.detach() for name, p in module.named_parameters()}
    buffers = {name: b.clone() for name, b in module.named_buffers()}
    return torch.func.functional_call(module, (params, buffers), args)


class _Latents(NamedTuple):
    frame: torch.Tensor  # per-frame latents [N, L, D]; rows ordered SE, SR, TR, TL
    seq: torch.Tensor  # sequence latents [N, L * D]
    sizes: tuple[int, int, int, int]  # rows per buffer

    def of(self, buffer: str) -> torch.Tensor:
        """The per-frame latents of one buffer, flattened to ``[n * L, D]`` (each frame a sample
        of the MI estimators, as the original's ``_get_mi_batches``)."""
        part = self.frame.split(self.sizes)[BUFFER_NAMES.index(buffer)]
        return part.reshape(-1, part.shape[-1])


#: the two constraints: name -> (source buffer, target buffer), the source labelled 1
_CONSTRAINTS = {"expert": ("source_expert", "target_learner"), "prior": ("source_random", "target_random")}


class DeGAILLoss(BufferBatchLoss):
    """The DeGAIL (DisentanGAIL) model losses.

    Trains the :class:`~torchrl_diffil.modules.degail.DeGAILModels` on a batch of the four
    buffers: expert data ``B^SE``, learner data ``B^TL``, prior (random-policy) data ``B^SR``
    (source) and ``B^TR`` (target). Latents are sampled from the Gaussian encoder per frame;
    a sequence latent is its four frames' latents concatenated.

    Three separately optimised parts (the original's three optimizers):

    * :meth:`statistics_loss` (``loss_statistics``) trains only the statistics networks
      ``T_k(z, d)``, on detached latents: each estimates ``I(z; d)`` between a frame latent and
      its domain label for both constraints, the *expert demonstration constraint* on
      ``B^SE`` vs ``B^TL`` and the *prior data constraint* on ``B^SR`` vs ``B^TR``
      (one network serves both, as in the original). Also returns the estimates ``mi_expert``
      and ``mi_prior`` (the larger of the networks' bounds, clipped to ``[0, 1]`` bits) that
      drive the penalty weights, and updates the MINE moving averages (buffers).
    * :meth:`discriminator_loss` (``loss_discriminator``) trains the encoder and the
      discriminator together: ``BCE(B^SE -> 1; B^TL, B^SR, B^TR -> 0) + lambda_E * I_E +
      lambda_P * I_P``, the MI estimates taken through the statistics networks with detached
      parameters (the encoder minimises them, the networks are not changed by it).
    * :meth:`dual_loss` (``loss_prior_dual``) trains only ``log lambda_P`` (the prior
      constraint's Lagrange multiplier, clipped below by :meth:`clamp_prior_mi_constant`).
      ``lambda_E`` is not trained by gradient: :meth:`adapt_mi_constant` multiplies or divides
      it by 1.5 from the recent estimates.

    Hence the sum of the ``loss_*`` entries of :meth:`forward` is a valid single objective.
    The reward is :func:`degail_reward` of the discriminator on the latent *means* of the
    sequence ending at ``o_t+1`` (the original relabels with the mean, ``d_rew_noise=False``);
    ``SequenceReward.from_loss(loss)`` (:class:`~torchrl_diffil.transforms.SequenceReward`)
    builds its transform from :attr:`reward_encoder`, :meth:`reward_head` and
    :attr:`reward_modules`.

    Args:
        models (DeGAILModels): the networks.

    Keyword Args:
        label_smoothing (float): discriminator label smoothing. Defaults to ``0``.
        stability_constant (float): the reward's ``eps``. Defaults to ``1e-7``.
        reward (str): one of :data:`REWARD_FORMS`. Defaults to ``"mixed"``.
        negative_priors (bool): prior data of both domains as extra discriminator negatives.
            Defaults to ``True``.
        mi_constant (float): initial ``lambda_E``; ``0`` turns the expert constraint off.
            Defaults to ``0.5``.
        adaptive_mi (bool): adapt ``lambda_E`` (:meth:`adapt_mi_constant`). Defaults to ``True``.
        max_mi, min_mi (float): the adaptation's thresholds in bits. Defaults to ``0.99``, ``0.495``.
        max_mi_constant, min_mi_constant (float): ``lambda_E``'s range. Defaults to ``5``, ``1e-4``.
        mi_adapt_factor (float): Defaults to ``1.5``.
        prior_mi_constant (float): initial ``lambda_P``; ``0`` turns the prior constraint off.
            Defaults to ``1``.
        max_mi_prior (float): the prior constraint's bound in bits. Defaults to ``1e-3``.
        min_prior_mi_constant (float): ``lambda_P``'s floor. Defaults to ``1e-3``.
        unbiased_mi (bool): MINE's bias-corrected gradient. Defaults to ``True``.
        unbiased_mi_decay (float): its moving-average decay. Defaults to ``0.99``.
        clip_mi_estimates (bool): clip the reported estimates to ``[0, 1]``. Defaults to ``True``.

    Outputs: ``loss_statistics``, ``loss_discriminator``, ``loss_prior_dual`` and detached
    diagnostics: ``gan_loss`` (the BCE alone), ``mi_expert``/``mi_prior`` (statistics-step
    estimates), ``mi_penalty_expert``/``mi_penalty_prior`` (the estimates the encoder step
    minimised), ``acc_<buffer>`` (discriminator accuracy, threshold ``D = 0.5``, expert label
    for ``B^SE`` only), ``d_<buffer>`` (mean ``D``), ``mi_constant``, ``prior_mi_constant``
    (the current weights, ``0`` for a constraint that is off). The other entries of a
    constraint that is off are absent.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_diffil.modules.degail import make_degail_models
        >>> from torchrl_diffil.objectives.degail import DeGAILLoss
        >>> _ = torch.manual_seed(0)
        >>> loss_fn = DeGAILLoss(make_degail_models(32))
        >>> def buffer(b=4):
        ...     pixels = torch.randint(0, 256, (b, 4, 3, 32, 32), dtype=torch.uint8)
        ...     return TensorDict(pixels_seq=pixels, batch_size=[b])
        >>> td = TensorDict(source_expert=buffer(), source_random=buffer(), target_random=buffer(),
        ...                 target_learner=buffer(), batch_size=[])
        >>> losses = loss_fn(td)
        >>> sum(v for k, v in losses.items() if k.startswith("loss_")).backward()
        >>> sorted(k for k in losses.keys() if k.startswith("loss_"))
        ['loss_discriminator', 'loss_prior_dual', 'loss_statistics']
        >>> z_seq = torch.zeros(3, 4 * 32)
        >>> loss_fn.reward_head(z_seq).shape
        torch.Size([3, 1])
        >>> loss_fn.set_keys(pixels_seq="frames")  # read ("<buffer>", "frames") instead
        >>> loss_fn.in_keys[0]
        ('source_expert', 'frames')
        >>> loss_fn.set_keys()  # every key back to its default
        >>> loss_fn.in_keys[0]
        ('source_expert', 'pixels_seq')

    There is no ``reduction`` argument: every term is a mean over samples of *different*
    buffers (or a bound over them), which has no per-sample value to leave unreduced.
    """

    tensor_keys: BufferBatchLoss._AcceptedKeys
    models: DeGAILModels

    def __init__(
        self,
        models: DeGAILModels,
        *,
        label_smoothing: float = 0.0,
        stability_constant: float = 1e-7,
        reward: str = "mixed",
        negative_priors: bool = True,
        mi_constant: float = 0.5,
        adaptive_mi: bool = True,
        max_mi: float = 0.99,
        min_mi: float = 0.495,
        max_mi_constant: float = 5.0,
        min_mi_constant: float = 1e-4,
        mi_adapt_factor: float = 1.5,
        prior_mi_constant: float = 1.0,
        max_mi_prior: float = 1e-3,
        min_prior_mi_constant: float = 1e-3,
        unbiased_mi: bool = True,
        unbiased_mi_decay: float = 0.99,
        clip_mi_estimates: bool = True,
    ) -> None:
        super().__init__()
        if reward not in REWARD_FORMS:
            raise ValueError(f"reward must be one of {REWARD_FORMS}, got {reward!r}.")
        if not 0.0 <= label_smoothing < 1.0:
            raise ValueError(f"label_smoothing must lie in [0, 1), got {label_smoothing}.")
        if mi_constant < 0 or prior_mi_constant < 0:
            raise ValueError("mi_constant and prior_mi_constant must be >= 0 (0 turns a constraint off).")
        if adaptive_mi and mi_constant > 0 and not (max_mi > min_mi and max_mi_constant > min_mi_constant):
            raise ValueError("adaptive_mi needs max_mi > min_mi and max_mi_constant > min_mi_constant.")
        if not 0.0 <= unbiased_mi_decay < 1.0:
            raise ValueError(f"unbiased_mi_decay must lie in [0, 1), got {unbiased_mi_decay}.")
        self.models = models
        self.label_smoothing = label_smoothing
        self.stability_constant = stability_constant
        self.reward = reward
        self.negative_priors = negative_priors
        self.use_expert_constraint = mi_constant > 0
        self.use_prior_constraint = prior_mi_constant > 0
        self.adaptive_mi = adaptive_mi
        self.max_mi, self.min_mi = max_mi, min_mi
        self.max_mi_constant, self.min_mi_constant = max_mi_constant, min_mi_constant
        self.mi_adapt_factor = mi_adapt_factor
        self.max_mi_prior = max_mi_prior
        self.min_prior_mi_constant = min_prior_mi_constant
        self.unbiased_mi = unbiased_mi
        self.unbiased_mi_decay = unbiased_mi_decay
        self.clip_mi_estimates = clip_mi_estimates
        # lambda_E: set by adapt_mi_constant, not by gradients; a buffer so checkpoints keep it
        self.register_buffer("mi_constant", torch.tensor(float(mi_constant)))
        # log lambda_P: the dual variable, trained by dual_loss
        self.log_prior_mi_constant = (
            nn.Parameter(torch.tensor(math.log(prior_mi_constant))) if self.use_prior_constraint else None
        )
        # MINE moving averages of E[exp T], one per statistics network and constraint
        self.register_buffer("mine_average", torch.ones(len(models.statistics), len(_CONSTRAINTS)))
        self._in_keys = None
        self._out_keys = None

    # --- keys ------------------------------------------------------------------------------
    @property
    def constraints(self) -> tuple[str, ...]:
        """The constraints in use, of ``("expert", "prior")``."""
        on = {"expert": self.use_expert_constraint, "prior": self.use_prior_constraint}
        return tuple(c for c in _CONSTRAINTS if on[c])

    def _default_out_keys(self):
        keys = ["loss_discriminator"]
        if self.constraints:
            keys.insert(0, "loss_statistics")
        if self.use_prior_constraint:
            keys.append("loss_prior_dual")
        return keys


    # --- penalty weights ---------------------------------------------------------------------
    @property
    def prior_mi_constant(self) -> torch.Tensor:
        """``lambda_P = exp(log lambda_P)`` (``0`` when the prior constraint is off)."""
        if self.log_prior_mi_constant is None:
            return self.mi_constant.new_zeros(())
        return self.log_prior_mi_constant.exp()

    @torch.no_grad()
    def clamp_prior_mi_constant(self) -> None:
        """``log lambda_P <- max(log lambda_P, log min_prior_mi_constant)``, after each dual step
        (``disentangail_models.py``, ``DisentanGAIL.train``)."""
        if self.log_prior_mi_constant is not None:
            self.log_prior_mi_constant.clamp_(min=math.log(self.min_prior_mi_constant))

    @torch.no_grad()
    def adapt_mi_constant(self, average_mi: float) -> float:
        """Updates ``lambda_E`` from the average of recent ``mi_expert`` estimates
        (:func:`adapt_mi_constant`); returns the new value. No-op unless ``adaptive_mi``."""
        if self.adaptive_mi and self.use_expert_constraint:
            new = adapt_mi_constant(
                float(self.mi_constant), float(average_mi), max_mi=self.max_mi, min_mi=self.min_mi,
                min_constant=self.min_mi_constant, max_constant=self.max_mi_constant, factor=self.mi_adapt_factor,
            )
            self.mi_constant.fill_(new)
        return float(self.mi_constant)

    # --- encoding ----------------------------------------------------------------------------
    def encode(self, tensordict: TensorDictBase, *, sample: bool = True,
               generator: torch.Generator | None = None) -> _Latents:
        """Per-frame and sequence latents of the four buffers' ``pixels_seq`` (one encoder pass).

        ``sample=True``: reparameterised samples (training, with their graph); ``False``: the
        means (what the reward sees). Pass the result to :meth:`statistics_loss` and
        :meth:`discriminator_loss` (``features=``) to share one pass between them.
        """
        encoder = self.models.encoder
        expected = (self.models.seq_len, *encoder.image_shape)
        seqs = list(self.buffer_sequences(tensordict, expected).values())
        pixels = torch.cat(seqs)
        frame = (encoder.sample(pixels, generator) if sample else encoder(pixels)).float()
        return _Latents(frame, concat_sequence_features(frame), tuple(s.shape[0] for s in seqs))

    # --- the MI estimates --------------------------------------------------------------------
    def _pairs(self, feats: _Latents, constraint: str, generator: torch.Generator | None, detach: bool):
        source, target = (feats.of(b) for b in _CONSTRAINTS[constraint])
        if detach:
            source, target = source.detach(), target.detach()
        n = source.shape[0] + target.shape[0]
        device = generator.device if generator is not None else torch.device("cpu")
        perm = torch.randperm(n, generator=generator, device=device).to(source.device)
        return domain_label_pairs(source, target, perm)

    def reported_mi(self, estimate: torch.Tensor) -> torch.Tensor:
        """An estimate as the original reports it: clipped to ``[0, 1]`` bits (the most a
        binary domain label can share) with ``clip_mi_estimates``."""
        return estimate.clamp(0.0, 1.0) if self.clip_mi_estimates else estimate

    def statistics_loss(self, tensordict: TensorDictBase, features: _Latents | None = None,
                        generator: torch.Generator | None = None) -> TensorDict:
        """The statistics networks' loss for every constraint in use, on detached latents.

        ``loss_statistics``: the sum over networks and constraints of the MINE loss
        (:func:`mine_bias_corrected_loss`, or ``-`` :func:`donsker_varadhan_mi` without
        ``unbiased_mi``); ``mi_expert``/``mi_prior``: the larger of the networks' DV estimates
        (clipped to ``[0, 1]`` bits with ``clip_mi_estimates``). Each network sees its own
        shuffle of the domain labels. Updates the moving averages ``mine_average``.
        Gradients reach only the statistics networks.
        """
        if features is None:
            with torch.no_grad():
                features = self.encode(tensordict, generator=generator)
        out: dict[str, torch.Tensor] = {}
        total = 0.0
        for constraint in self.constraints:
            c = list(_CONSTRAINTS).index(constraint)
            estimates = []
            for k, net in enumerate(self.models.statistics):
                z, d, d_marginal = self._pairs(features, constraint, generator, detach=True)
                joint, marginal = net(z, d), net(z, d_marginal)
                estimates.append(donsker_varadhan_mi(joint, marginal).detach())
                if self.unbiased_mi:
                    average = mine_moving_average(self.mine_average[k, c], marginal, self.unbiased_mi_decay)
                    self.mine_average[k, c] = average
                    total = total + mine_bias_corrected_loss(joint, marginal, average)
                else:
                    total = total - donsker_varadhan_mi(joint, marginal)
            out[f"mi_{constraint}"] = self.reported_mi(torch.stack(estimates).max())
        if not self.constraints:
            raise RuntimeError("statistics_loss: both MI constraints are off (mi_constant = prior_mi_constant = 0).")
        out["loss_statistics"] = total
        return TensorDict(out, batch_size=[])

    def mi_penalties(self, features: _Latents, generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        """``{constraint: mi_penalty}`` (:func:`mi_penalty`) through the statistics networks
        with detached parameters: differentiable in the latents only."""
        out = {}
        for constraint in self.constraints:
            estimates = []
            for net in self.models.statistics:
                z, d, d_marginal = self._pairs(features, constraint, generator, detach=False)
                estimates.append(donsker_varadhan_mi(_detached_call(net, z, d), _detached_call(net, z, d_marginal)))
            out[constraint] = mi_penalty(estimates)
        return out

    # --- the discriminator and encoder -------------------------------------------------------
    def discriminator_loss(self, tensordict: TensorDictBase, features: _Latents | None = None,
                           generator: torch.Generator | None = None) -> TensorDict:
        """``loss_discriminator = BCE + lambda_E * I_E + lambda_P * I_P`` (weights held
        constant), trained by the encoder and the discriminator; the diagnostics
        ``gan_loss``, ``mi_penalty_<constraint>``, ``acc_<buffer>``, ``d_<buffer>``.

        The discriminator scores the rows of all four buffers in one call (one spectral-norm
        power iteration per step).
        """
        if features is None:
            features = self.encode(tensordict, generator=generator)
        logits = self.models.discriminator(features.seq)
        parts = dict(zip(BUFFER_NAMES, logits.split(features.sizes)))
        negatives = [parts["target_learner"]]
        if self.negative_priors:
            negatives += [parts["source_random"], parts["target_random"]]
        gan = discriminator_cross_entropy(torch.cat(negatives), parts["source_expert"], self.label_smoothing)
        total = gan
        out: dict[str, torch.Tensor] = {"gan_loss": gan.detach()}
        penalties = self.mi_penalties(features, generator)
        weights = {"expert": self.mi_constant, "prior": self.prior_mi_constant}
        for constraint, value in penalties.items():
            total = total + weights[constraint].detach() * value
            out[f"mi_penalty_{constraint}"] = value.detach()
        out["loss_discriminator"] = total
        with torch.no_grad():
            for buffer, logit in parts.items():
                correct = logit > 0 if buffer == "source_expert" else logit < 0
                out[f"acc_{buffer}"] = correct.float().mean()
                out[f"d_{buffer}"] = torch.sigmoid(logit).mean()
        out["mi_constant"] = self.mi_constant.detach().clone()
        out["prior_mi_constant"] = self.prior_mi_constant.detach().clone()
        return TensorDict(out, batch_size=[])

    def dual_loss(self, mi_prior: torch.Tensor) -> TensorDict:
        """``loss_prior_dual`` (:func:`dual_constant_loss`) from the statistics step's
        ``mi_prior`` estimate; trains only ``log lambda_P``."""
        if self.log_prior_mi_constant is None:
            raise RuntimeError("dual_loss: the prior data constraint is off (prior_mi_constant = 0).")
        return TensorDict(
            {"loss_prior_dual": dual_constant_loss(self.log_prior_mi_constant, mi_prior, self.max_mi_prior)},
            batch_size=[],
        )

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """All terms from one encoder pass; the sum of the ``loss_*`` entries is a valid objective."""
        feats = self.encode(tensordict)
        out = TensorDict({}, batch_size=[])
        if self.constraints:
            out.update(self.statistics_loss(tensordict, features=feats))
        out.update(self.discriminator_loss(tensordict, features=feats))
        if self.use_prior_constraint:
            out.update(self.dual_loss(out["mi_prior"]))
        return out

    # --- the reward --------------------------------------------------------------------------
    @property
    def reward_range(self) -> tuple[float, float]:
        """Bounds of the reward (:func:`~torchrl_diffil.objectives.common.gail_reward_range`), for the
        "saturated" health flags."""
        return gail_reward_range(self.reward, self.stability_constant)

    def reward_head(self, z_seq: torch.Tensor) -> torch.Tensor:
        """Rewards ``[N, 1]`` (:func:`degail_reward`) of sequence latents ``[N, L * D]``."""
        return degail_reward(self.models.discriminator(z_seq), self.reward, self.stability_constant)

    @property
    def reward_encoder(self) -> nn.Module:
        """The per-frame encoder of the reward: the Gaussian encoder, whose call gives the means."""
        return self.models.encoder

    @property
    def reward_modules(self) -> list[nn.Module]:
        """The networks :meth:`reward_head` uses (put in eval mode by the reward transform)."""
        return [self.models.discriminator]
