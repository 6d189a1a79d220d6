"""DIFF-IL losses (paper §4 and Appendix A.1-A.2).

Every equation of the paper lives in exactly one function of this module:

=====================================  ===========================================
paper                                  function
=====================================  ===========================================
``L_disc,f``, ``L_disc,s`` (Eq. A.1)   :func:`wgan_critic_loss`
``L_gen,f``, ``L_gen,s`` (Eq. A.2)     :func:`wgan_generator_loss`
GP (Eqs. A.7-A.9)                      :func:`gradient_penalty`
reconstruction term of Eq. (A.3)       :func:`reconstruction_loss`
feature-consistency term of Eq. (A.3)  :func:`feature_consistency_loss`
``L_label,s`` (Eq. A.4)                :func:`sequence_label_loss`
``L_label,f`` (Eq. A.5)                :func:`frame_time_label_loss`
time label ``y_t`` (§4.3)              :func:`time_labels`
reward ``R_t`` (Eq. A.6)               :func:`~torchrl_diffil.modules.reward.diffil_reward`
=====================================  ===========================================

:class:`DIFFILLoss` weighs and combines them (the ``alpha`` mixing of frame and sequence
terms, Eqs. A.1, A.2, A.7, is :meth:`DIFFILLoss._mix`) and routes gradients so that each
network is trained only by its own losses (docs/design.md#paper-readings).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn


from ..modules.networks import concat_sequence_features, DIFFILModels
from ..modules.reward import diffil_reward
from .common import BUFFER_NAMES, BufferBatchLoss
from .methods import METHODS

__all__ = [
    "DIFFILLoss",
    "wasserstein_estimate",
    "wgan_critic_loss",
    "wgan_generator_loss",
    "gradient_penalty",
    "reconstruction_loss",
    "feature_consistency_loss",
    "sequence_label_loss",
    "frame_time_label_loss",
    "time_labels",
    "diffil_reward",
    "CRITIC_ROWS",
    "FRAME_LABEL_TARGETS",
]

#: which rows the WGAN critics compare (DIFFILLoss ``critic_rows``): the paper's domains, or the random datasets only
CRITIC_ROWS = ("domains", "random")
#: what F_f regresses B^SE frames on (DIFFILLoss ``frame_label_target``): §4.3's time label, or 1
FRAME_LABEL_TARGETS = ("time", "expert")


# -----------------------------------------------------------------------------------------
# The equations
# -----------------------------------------------------------------------------------------
def wasserstein_estimate(score_source: torch.Tensor, score_target: torch.Tensor) -> torch.Tensor:
    """The critic's estimate of the Wasserstein-1 distance, ``E[D(z^S)] - E[D(z^T)]``.

    Positive when the critic scores source features above target features. It is the
    common term of Eqs. (A.1) and (A.2).
    """
    return score_source.mean() - score_target.mean()


def wgan_critic_loss(score_source: torch.Tensor, score_target: torch.Tensor) -> torch.Tensor:
    """Critic loss ``L_disc,f`` / ``L_disc,s`` of Eq. (A.1), without the gradient penalty.

    ``E[-D(z^S) + D(z^T)]``: minimising it trains the critic to score source features high
    and target features low.
    """
    return -wasserstein_estimate(score_source, score_target)


def wgan_generator_loss(score_source: torch.Tensor, score_target: torch.Tensor) -> torch.Tensor:
    """Generator loss ``L_gen,f`` / ``L_gen,s`` of Eq. (A.2): ``E[D(z^S) - D(z^T)]``.

    Minimised by the encoder (the critic held fixed), it pulls the two feature distributions
    together.
    """
    return wasserstein_estimate(score_source, score_target)


def gradient_penalty(
    critic: Callable[[torch.Tensor], torch.Tensor],
    source: torch.Tensor,
    target: torch.Tensor,
    delta: torch.Tensor | None = None,
) -> torch.Tensor:
    """WGAN-GP gradient penalty of one critic, Eqs. (A.7)-(A.9).

    ``mean_i (||grad_x D(x_i)||_2 - 1)^2`` at the interpolates
    ``x_i = delta_i * z^S_i + (1 - delta_i) * z^T_i`` with ``delta_i ~ U(0, 1)`` drawn per
    sample (Eqs. A.8, A.9). Eq. (A.7) sums the gradients of ``D_f`` and ``D_s`` taken with
    respect to inputs of different sizes; we read it as ``alpha * GP_f + (1 - alpha) * GP_s``
    of two such standard terms (docs/design.md#paper-readings), combined by :class:`DIFFILLoss`.

    ``source`` and ``target`` are treated as constants (detached): the penalty trains only the
    critic. The graph of the gradient is kept (``create_graph=True``) so that the penalty can
    be back-propagated into the critic's parameters.

    Args:
        critic: maps ``[N, D]`` to scores ``[N, 1]``.
        source, target (torch.Tensor): paired features ``[N, D]``.
        delta (torch.Tensor, optional): interpolation factors ``[N, 1]``; sampled from
            ``U(0, 1)`` if omitted.
    """
    if source.shape != target.shape:
        raise ValueError(
            f"gradient_penalty pairs source and target samples: shapes must match, got "
            f"{list(source.shape)} and {list(target.shape)}."
        )
    source, target = source.detach(), target.detach()
    if delta is None:
        delta = torch.rand(source.shape[0], 1, device=source.device, dtype=source.dtype)
    interpolates = (delta * source + (1 - delta) * target).requires_grad_(True)
    scores = critic(interpolates)
    (grad,) = torch.autograd.grad(
        scores, interpolates, grad_outputs=torch.ones_like(scores), create_graph=True
    )
    return (grad.flatten(1).norm(2, dim=1) - 1).pow(2).mean()


def reconstruction_loss(reconstruction: torch.Tensor, images: torch.Tensor, scale: float = 1.0) -> torch.Tensor:
    """Reconstruction term of Eq. (A.3), ``||o_t - q^d(z_t)||``: ``scale`` times the pixel-wise MSE.

    Both images are in the encoder's float scale (:meth:`Encoder.preprocess`, ``[-0.5, 0.5]``). The
    paper's ``||.||_2`` is the mean of squared errors, which keeps the scale of ``lambda_recon``
    independent of the image size; ``scale = 65536`` (= 256²) makes it a squared error on the
    0–255 pixel scale, as the authors' code computes it (docs/design.md#paper-readings). With
    ``scale = 1`` the term barely reaches the encoder (docs/stability.md).
    """
    return scale * F.mse_loss(reconstruction, images)


def feature_consistency_loss(re_encoded: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
    """Feature-consistency term of Eq. (A.3), ``||stopgrad(z_t) - p(q^{d'}(z_t))||``, as an MSE.

    ``features`` (``z_t``) is detached — the bar of the paper — so only the cross-domain
    reconstruction path ``p(q^{d'}(.))`` receives gradients from this term.
    """
    return F.mse_loss(re_encoded, features.detach())


def sequence_label_loss(
    logit_source: torch.Tensor,
    label_source: torch.Tensor,
    logit_target: torch.Tensor,
    lambda_source: float = 10.0,
    lambda_target: float = 1e-3,
    lambda_target_random: float | None = None,
    target_random_rows: int = 0,
) -> torch.Tensor:
    """Sequence label loss ``L_label,s`` of Eq. (A.4).

    ``lambda^S * E_S[BCE(1_SE, F_s(z_seq))] + lambda^T * E_T[BCE(0, F_s(z_seq))]``: the
    labels are one for sequences of ``B^SE`` and zero otherwise (``labels_expert_is_one``);
    every target sequence is labelled zero. BCE is computed on logits.

    Args:
        logit_source (torch.Tensor): ``F_s`` logits of the source batch ``B^SE U B^SR``.
        label_source (torch.Tensor): matching 0/1 labels (1 for ``B^SE``).
        logit_target (torch.Tensor): ``F_s`` logits of the target batch ``B^TR U B^TL``.
        lambda_source, lambda_target (float): ``lambda^S_label,s`` and ``lambda^T_label,s``.
        lambda_target_random (float, optional): not in the paper (pend-to-cs's setting,
            docs/stability.md): the weight of the ``B^TR`` rows' term instead of
            ``lambda_target``, those rows being the first ``target_random_rows`` of
            ``logit_target``; ``E_T`` stays the mean over all target rows, so
            ``lambda_target_random = lambda_target`` is Eq. (A.4). ``None``: Eq. (A.4).
    """
    bce_source = F.binary_cross_entropy_with_logits(logit_source, label_source)
    if lambda_target_random is None:
        bce_target = F.binary_cross_entropy_with_logits(logit_target, torch.zeros_like(logit_target))
        return lambda_source * bce_source + lambda_target * bce_target
    weight = torch.full_like(logit_target, lambda_target)
    weight[:target_random_rows] = lambda_target_random
    weighted = F.binary_cross_entropy_with_logits(logit_target, torch.zeros_like(logit_target), weight=weight)
    return lambda_source * bce_source + weighted


def frame_time_label_loss(logit: torch.Tensor, time_label: torch.Tensor) -> torch.Tensor:
    """Frame time-label loss ``L_label,f`` of Eq. (A.5), without ``lambda_label,f``.

    ``E_S[BCE(y_t, F_f(z_t))]`` on source frames only, with the soft targets ``y_t`` of
    :func:`time_labels`; BCE on logits.
    """
    return F.binary_cross_entropy_with_logits(logit, time_label)


def time_labels(
    step_count: torch.Tensor,
    episode_length: torch.Tensor,
    expert: bool | torch.Tensor = True,
) -> torch.Tensor:
    """Frame time labels ``y_t`` of §4.3: ``(t / H + 1) / 2`` for expert frames, ``0`` otherwise.

    Args:
        step_count (torch.Tensor): ``t``, the step of the frame within its episode (``0`` at
            the reset frame, as written by TorchRL's ``StepCounter``).
        episode_length (torch.Tensor): ``H`` of the episode the frame comes from.
        expert (bool or torch.Tensor, optional): whether each frame comes from ``B^SE``.

    Returns:
        float32 labels broadcast from the inputs: in ``[0.5, 1]`` for expert frames.
    """
    t = step_count.to(torch.float32)
    y = (t / episode_length.to(torch.float32) + 1) / 2
    if isinstance(expert, bool):
        return y if expert else torch.zeros_like(y)
    return torch.where(expert, y, torch.zeros_like(y))


# -----------------------------------------------------------------------------------------
# The loss module
# -----------------------------------------------------------------------------------------
#: the four buffers of a model batch (paper Appendix B.1), in the row order of every batch


def _frozen_call(module: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """Calls ``module`` with detached parameters and copied buffers.

    Gradients flow to ``x`` but never into the module's parameters, and BatchNorm running
    statistics are left untouched: the generator's view of a critic.
    """
    params = {name: p.detach() for name, p in module.named_parameters()}
    buffers = {name: b.clone() for name, b in module.named_buffers()}
    return torch.func.functional_call(module, (params, buffers), (x,))


class _Features(NamedTuple):
    frame: torch.Tensor  # z_t, [N, D]; rows ordered SE, SR, TR, TL
    seq: torch.Tensor  # z_seq,t, [N, L * D]
    pixels: torch.Tensor  # o_t, uint8 [N, 3, H, W]
    sizes: tuple[int, int, int, int]  # rows per buffer

    @property
    def n_source(self) -> int:
        return self.sizes[0] + self.sizes[1]


class DIFFILLoss(BufferBatchLoss):
    """The DIFF-IL model losses (paper §4, Appendix A.1).

    Trains the encoder ``p``, decoders ``q^S, q^T``, WGAN critics ``D_f, D_s`` and label nets
    ``F_f, F_s`` of a :class:`~torchrl_diffil.modules.DIFFILModels` from a batch drawn from
    the four buffers. Source batch = ``B^SE U B^SR``, target batch = ``B^TR U B^TL``.

    Who trains what (docs/design.md#paper-readings), enforced by the gradient routing:

    * ``loss_critic`` (Eq. A.1 with GP) trains only ``D_f``, ``D_s``: it sees detached
      features.
    * ``loss_generator`` (Eq. A.2), ``loss_reconstruction`` and ``loss_consistency`` (Eq. A.3),
      ``loss_label_seq`` (Eq. A.4) train ``p``, ``q^S``, ``q^T``, ``F_s``. The generator term
      calls the critics with detached parameters (and copied BatchNorm buffers), so it sends
      no gradient into them.
    * ``loss_label_frame`` (Eq. A.5) trains only ``F_f``, on stop-gradient features.

    Hence the sum of all ``loss_*`` entries of :meth:`forward` is a valid single objective:
    each parameter group receives only its own gradients. For the paper's 5:1 schedule, call
    :meth:`critic_loss` every model step (features under ``torch.no_grad()``, the cheap path)
    and :meth:`generator_loss` every fifth step, with separate optimizers over
    ``models.critic_parameters()``, ``models.generator_parameters()`` and
    ``models.frame_label_parameters()``.

    Weighting (Eqs. A.1-A.5), with ``(w_f, w_s) = (alpha, 1 - alpha)``:

    * ``loss_critic = lambda_disc * (w_f L_disc,f + w_s L_disc,s) + lambda_gp * (w_f GP_f + w_s GP_s)``
    * ``loss_generator = lambda_gen * (w_f L_gen,f + w_s L_gen,s)`` (the text's
      ``lambda_gen L_disc`` read as ``lambda_gen L_gen``)
    * ``loss_reconstruction = lambda_recon * reconstruction_scale * sum_d MSE``,
      ``loss_consistency = lambda_fcon * sum_d MSE``
    * ``loss_label_seq = lambda^S * BCE_S + lambda^T * BCE_T``, ``loss_label_frame = lambda_label_frame * BCE``

    BatchNorm: each critic and label net is called once on the rows of all four buffers
    together, so source and target features share normalisation statistics (normalising each
    domain separately would erase the mean shift the critic must see). The frame label loss
    uses the source rows only; the target rows are there for the statistics (the running
    statistics used at reward time then cover target-learner features) and the diagnostics.

    Args:
        models (DIFFILModels): the networks.

    Keyword Args (the defaults are the recipe's: the per-task weights those of the paper's
    pendulum reference task, cs-to-pend, Appendix B.3, the rest the run config's ``diffil.*``;
    a test holds the two together):
        lambda_disc (float): ``lambda_disc``. Defaults to ``50``.
        lambda_gen (float): ``lambda_gen``. Defaults to ``0.5`` (scenarios set it per task).
        lambda_recon (float): ``lambda_recon``. Defaults to ``0.5``.
        reconstruction_scale (float): multiplies the image MSE (:func:`reconstruction_loss`):
            ``65536`` (default) is the authors' squared error on the 0–255 scale, ``1`` reads
            ``||.||`` as the mean squared error of unit-range images (under which the term
            barely reaches the encoder, docs/stability.md).
        lambda_fcon (float): ``lambda_fcon``. Defaults to ``1``.
        lambda_gp (float): ``lambda_gp``. Defaults to ``10``.
        alpha (float): frame/sequence WGAN balance. Defaults to ``0.5``.
        lambda_label_seq_source (float): ``lambda^S_label,s``. Defaults to ``10``.
        lambda_label_seq_target (float): ``lambda^T_label,s``. Defaults to ``1e-3``.
        lambda_label_seq_target_random (float, optional): not in the paper (the recipe sets 10 on
            pend-to-cs, docs/stability.md):
            the ``B^TR`` rows' weight in the target term of Eq. (A.4) instead of
            ``lambda^T_label,s`` (:func:`sequence_label_loss`); ``B^TR`` is random behaviour by
            construction, so calling it non-expert as firmly as ``B^SR`` keeps the alignment from
            moving it onto the source expert's features. ``None`` (default): Eq. (A.4).
        lambda_label_frame (float): ``lambda_label,f``. Defaults to ``10``.
        use_seq_wgan (bool): ``False`` is 'W/O WGAN (Seq.)': no ``L_disc,s``, ``L_gen,s``,
            ``GP_s``; the frame terms then carry the whole WGAN weight (``w_f = 1``, our
            reading: dropping the sequence term should not also rescale ``lambda_disc``,
            ``lambda_gen`` by ``alpha``). Defaults to ``True``.
        use_frame_label (bool): ``False`` is 'W/O F_label,f': no ``loss_label_frame``; the
            reward uses the sequence label only. Defaults to ``True``.
        sequence_only (bool): ``True`` is 'Seq. Mapping Only': WGAN on sequences only
            (``w_s = 1``, no ``L_disc,f``, ``L_gen,f``, ``GP_f``) and no frame label;
            reconstruction and consistency stay per-frame (the encoder is still per-frame, and
            an encoder without them would be unconstrained). Defaults to ``False``.
        gp_scaled_by_disc (bool): where the gradient penalty sits. ``True`` (default): as
            §4.1 writes ``L_disc,f = E[...] + lambda_gp GP`` and then scales ``L_disc`` by
            ``lambda_disc``, i.e. ``lambda_disc * (E[...] + lambda_gp * GP)``: the standard
            WGAN-GP balance whatever ``lambda_disc``. ``False``: as Appendix Eq. A.1 writes it,
            ``lambda_disc * E[...] + lambda_gp * GP``, so a large ``lambda_disc`` (50 in several
            tasks) weakens the Lipschitz constraint relative to the Wasserstein term (every such
            run diverged, docs/stability.md).
        critic_rows (str): which rows the critics compare (both critics, their GP and the
            generator terms). ``"domains"`` (default): ``B^S = B^SE U B^SR`` against
            ``B^T = B^TR U B^TL``, as §4.1 defines them. ``"random"`` (not in the paper, a
            study variant): ``B^SR`` against ``B^TR`` only, the pair whose behaviour matches
            across domains; with ``"domains"`` the alignment asks the encoder to map as much
            target mass onto the source expert's features as ``B^SE`` has, and only ``B^TL``
            can supply it, whatever the learner does (docs/stability.md). The critics still
            see all four buffers' rows for their BatchNorm statistics.
        frame_label_target (str): what ``F_f`` regresses ``B^SE`` frames on in Eq. (A.5).
            ``"time"`` (default): §4.3's ``y_t = (t/H + 1)/2`` (:func:`time_labels`).
            ``"expert"`` (not in the paper, a study lever): 1 on every expert frame, so ``F_f``
            rates a frame expert-like or not without favouring late frames (the time label pays
            an episode's end poses most, which a learner can copy without the task: the
            re2-to-re3 screens, docs/stability.md). ``B^SR`` frames stay at 0.

    Input: a tensordict with one sub-tensordict per buffer (keys ``source_expert``,
    ``source_random``, ``target_random``, ``target_learner``), each holding ``pixels_seq``,
    uint8 ``[B, L, 3, H, W]`` (frames ``t-L+1 .. t``). ``source_expert`` also holds
    ``step_count`` (``t``) and ``episode_length`` (``H``) for the time labels. The frame
    ``o_t`` is the last frame of ``pixels_seq`` and ``z_t`` the last per-frame feature of the
    sequence, so one encoder pass gives both and they are consistent; a ``pixels`` entry is
    not read. The input is not modified.

    Outputs: ``loss_*`` scalars and detached diagnostics: ``wasserstein_frame``,
    ``wasserstein_seq`` (critic estimates, positive when the domains are separated),
    ``gradient_penalty`` (combined, before ``lambda_gp``), ``acc_seq_<buffer>`` (accuracy of
    ``F_s`` with threshold 0.5) and ``frame_label_<buffer>`` (mean ``sigmoid(F_f)``).
    Terms switched off by an ablation are absent.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_diffil.modules import make_diffil_models
        >>> from torchrl_diffil.objectives import DIFFILLoss
        >>> _ = torch.manual_seed(0)
        >>> models = make_diffil_models(image_size=32)
        >>> loss_fn = DIFFILLoss(models)
        >>> def buffer(b=4):
        ...     return TensorDict(
        ...         pixels_seq=torch.randint(0, 256, (b, 4, 3, 32, 32), dtype=torch.uint8),
        ...         step_count=torch.randint(0, 50, (b, 1)),
        ...         episode_length=torch.full((b, 1), 50),
        ...         batch_size=[b],
        ...     )
        >>> td = TensorDict(
        ...     source_expert=buffer(), source_random=buffer(),
        ...     target_random=buffer(), target_learner=buffer(), batch_size=[],
        ... )
        >>> losses = loss_fn(td)
        >>> sum(v for k, v in losses.items() if k.startswith("loss_")).backward()
        >>> sorted(k for k in losses.keys() if k.startswith("loss_"))
        ['loss_consistency', 'loss_critic', 'loss_generator', 'loss_label_frame', 'loss_label_seq', 'loss_reconstruction']
        >>> loss_fn.critic_loss(td)["loss_critic"].requires_grad
        True
        >>> loss_fn.set_keys(pixels_seq="frames")  # read ("<buffer>", "frames") instead
        >>> loss_fn.in_keys[0]
        ('source_expert', 'frames')
        >>> loss_fn.set_keys(pixels_seq=None)  # back to the default
        >>> loss_fn.in_keys[0]
        ('source_expert', 'pixels_seq')

    There is no ``reduction`` argument: every term is a mean over its buffers' samples, and
    the WGAN terms are differences of means over *different* buffers (source vs target),
    which have no per-sample value to leave unreduced.
    """

    @dataclass
    class _AcceptedKeys(BufferBatchLoss._AcceptedKeys):
        """Configurable tensordict keys: the four buffers' sub-tensordicts and ``pixels_seq``
        (:class:`~torchrl_diffil.objectives.BufferBatchLoss`), and:

        Attributes:
            step_count (NestedKey): ``t`` inside ``source_expert``. Defaults to ``"step_count"``.
            episode_length (NestedKey): ``H`` inside ``source_expert``. Defaults to ``"episode_length"``.
        """

        step_count: NestedKey = "step_count"
        episode_length: NestedKey = "episode_length"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    models: DIFFILModels

    def __init__(
        self,
        models: DIFFILModels,
        *,
        lambda_disc: float = 50.0,
        lambda_gen: float = 0.5,
        lambda_recon: float = 0.5,
        reconstruction_scale: float = 65536.0,
        lambda_fcon: float = 1.0,
        lambda_gp: float = 10.0,
        alpha: float = 0.5,
        lambda_label_seq_source: float = 10.0,
        lambda_label_seq_target: float = 1e-3,
        lambda_label_seq_target_random: float | None = None,
        lambda_label_frame: float = 10.0,
        use_seq_wgan: bool = True,
        use_frame_label: bool = True,
        sequence_only: bool = False,
        gp_scaled_by_disc: bool = True,
        critic_rows: str = "domains",
        frame_label_target: str = "time",
    ) -> None:
        super().__init__()
        if critic_rows not in CRITIC_ROWS:
            raise ValueError(f"critic_rows must be one of {CRITIC_ROWS}, got {critic_rows!r}.")
        if frame_label_target not in FRAME_LABEL_TARGETS:
            raise ValueError(f"frame_label_target must be one of {FRAME_LABEL_TARGETS}, got {frame_label_target!r}.")
        if sequence_only and not use_seq_wgan:
            raise ValueError("sequence_only=True needs the sequence WGAN (use_seq_wgan=True).")
        if not 0.0 <= alpha <= 1.0:
            raise ValueError(f"alpha must lie in [0, 1], got {alpha}.")
        self.models = models
        self.lambda_disc = lambda_disc
        self.lambda_gen = lambda_gen
        self.lambda_recon = lambda_recon
        self.reconstruction_scale = reconstruction_scale
        self.lambda_fcon = lambda_fcon
        self.lambda_gp = lambda_gp
        self.alpha = alpha
        self.lambda_label_seq_source = lambda_label_seq_source
        self.lambda_label_seq_target = lambda_label_seq_target
        self.lambda_label_seq_target_random = lambda_label_seq_target_random
        self.lambda_label_frame = lambda_label_frame
        self.use_seq_wgan = use_seq_wgan
        self.sequence_only = sequence_only
        self.use_frame_label = use_frame_label and not sequence_only
        self.gp_scaled_by_disc = gp_scaled_by_disc
        self.critic_rows = critic_rows
        self.frame_label_target = frame_label_target
        self._in_keys = None
        self._out_keys = None

    @classmethod
    def from_method(cls, name: str, models: DIFFILModels, **kwargs) -> DIFFILLoss:
        """Builds the loss of a method of the paper's component ablation (§5.4).

        ``name`` is one of :data:`METHODS`: ``"diffil"`` (full method), ``"no_seq_wgan"``
        ('W/O WGAN (Seq.)'), ``"no_frame_label"`` ('W/O F_label,f'), ``"seq_only"``
        ('Seq. Mapping Only'). ``kwargs`` are the loss weights.
        """
        if name not in METHODS or METHODS[name].learner != "diffil":
            valid = sorted(n for n, m in METHODS.items() if m.learner == "diffil")
            raise ValueError(f"Unknown DIFF-IL method {name!r}; choose from {valid}.")
        return cls(models, **METHODS[name].loss_flags, **kwargs)

    @property
    def wgan_weights(self) -> tuple[float, float]:
        """``(w_f, w_s)``, the weights of the frame and sequence WGAN terms."""
        if self.sequence_only:
            return 0.0, 1.0
        if not self.use_seq_wgan:
            return 1.0, 0.0
        return self.alpha, 1.0 - self.alpha

    def _default_in_keys(self):
        keys = super()._default_in_keys()
        if self.use_frame_label:
            keys += [self.buffer_key("source_expert", "step_count"), self.buffer_key("source_expert", "episode_length")]
        return keys

    def _default_out_keys(self):
        keys = ["loss_critic", "loss_generator", "loss_reconstruction", "loss_consistency", "loss_label_seq"]
        if self.use_frame_label:
            keys.append("loss_label_frame")
        return keys

    # --- helpers ---------------------------------------------------------------------------
    def _mix(self, frame_term: torch.Tensor | None, seq_term: torch.Tensor | None) -> torch.Tensor:
        """``w_f * frame_term + w_s * seq_term`` (the ``alpha`` mixing of Eqs. A.1, A.2, A.7)."""
        w_f, w_s = self.wgan_weights
        total = 0.0
        if w_f:
            total = total + w_f * frame_term
        if w_s:
            total = total + w_s * seq_term
        return total

    def encode(self, tensordict: TensorDictBase) -> _Features:
        """Per-frame and sequence features of the four buffers' ``pixels_seq`` (one encoder pass).

        Pass the result to :meth:`critic_loss` and :meth:`generator_loss` (``features=``) to
        share one pass between a critic step and the generator step on the same batch: the
        encoder does not change in between, and the critics only see detached features.
        """
        models = self.models
        expected = (models.seq_len, *models.encoder.image_shape)
        seqs = list(self.buffer_sequences(tensordict, expected).values())
        pixels_seq = torch.cat(seqs)
        frame_features = models.encoder(pixels_seq)  # [N, L, D]
        return _Features(
            frame=frame_features[:, -1],
            seq=concat_sequence_features(frame_features),
            pixels=pixels_seq[:, -1],
            sizes=tuple(s.shape[0] for s in seqs),
        )

    @staticmethod
    def _pair(source: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Pairs source and target rows for interpolation (random target rows if sizes differ)."""
        if source.shape[0] != target.shape[0]:
            target = target[torch.randint(target.shape[0], (source.shape[0],), device=target.device)]
        return source, target

    def _split(self, x: torch.Tensor, feats: _Features) -> tuple[torch.Tensor, ...]:
        return x.split(feats.sizes)

    def _critic_sides(self, x: torch.Tensor, feats: _Features) -> tuple[torch.Tensor, torch.Tensor]:
        """The (source, target) rows of ``x`` (ordered SE, SR, TR, TL) the critics compare
        (``critic_rows``): ``B^S`` and ``B^T``, or ``B^SR`` and ``B^TR``."""
        if self.critic_rows == "random":
            _, sr, tr, _ = self._split(x, feats)
            return sr, tr
        return x[: feats.n_source], x[feats.n_source:]

    # --- the three groups of terms ---------------------------------------------------------
    def _critic_terms(self, feats: _Features) -> dict[str, torch.Tensor]:
        w_f, w_s = self.wgan_weights
        out: dict[str, torch.Tensor] = {}
        disc, gp = {"frame": None, "seq": None}, {"frame": None, "seq": None}
        for name, weight, critic, z in (
            ("frame", w_f, self.models.critic_frame, feats.frame),
            ("seq", w_s, self.models.critic_seq, feats.seq),
        ):
            if not weight:
                continue
            z = z.detach()
            scores = critic(z)  # all four buffers' rows: one BatchNorm batch
            disc[name] = wgan_critic_loss(*self._critic_sides(scores, feats))
            gp[name] = gradient_penalty(critic, *self._pair(*self._critic_sides(z, feats)))
            out[f"wasserstein_{name}"] = -disc[name].detach()
        penalty = self._mix(gp["frame"], gp["seq"])
        if self.gp_scaled_by_disc:  # main text §4.1: GP inside L_disc,f / L_disc,s, all scaled by lambda_disc
            out["loss_critic"] = self.lambda_disc * (self._mix(disc["frame"], disc["seq"]) + self.lambda_gp * penalty)
        else:  # Appendix Eq. A.1: lambda_disc * E[...] + lambda_gp * GP
            out["loss_critic"] = self.lambda_disc * self._mix(disc["frame"], disc["seq"]) + self.lambda_gp * penalty
        out["gradient_penalty"] = penalty.detach()
        return out

    def _generator_terms(self, tensordict: TensorDictBase, feats: _Features) -> dict[str, torch.Tensor]:
        models, keys = self.models, self.tensor_keys
        w_f, w_s = self.wgan_weights
        n_s = feats.n_source
        out: dict[str, torch.Tensor] = {}

        # Eq. (A.2): the encoder against critics it cannot change.
        gen = {"frame": None, "seq": None}
        for name, weight, critic, z in (
            ("frame", w_f, models.critic_frame, feats.frame),
            ("seq", w_s, models.critic_seq, feats.seq),
        ):
            if weight:
                scores = _frozen_call(critic, z)
                gen[name] = wgan_generator_loss(*self._critic_sides(scores, feats))
        out["loss_generator"] = self.lambda_gen * self._mix(gen["frame"], gen["seq"])

        # Eq. (A.3): same-domain reconstruction and cross-domain feature consistency.
        z_source, z_target = feats.frame[:n_s], feats.frame[n_s:]
        images = models.encoder.preprocess(feats.pixels)
        out["loss_reconstruction"] = self.lambda_recon * (
            reconstruction_loss(models.decoder_source(z_source), images[:n_s], self.reconstruction_scale)
            + reconstruction_loss(models.decoder_target(z_target), images[n_s:], self.reconstruction_scale)
        )
        cross_images = torch.cat([models.decoder_target(z_source), models.decoder_source(z_target)])
        re_encoded = models.encoder.forward_preprocessed(cross_images)
        out["loss_consistency"] = self.lambda_fcon * (
            feature_consistency_loss(re_encoded[:n_s], z_source)
            + feature_consistency_loss(re_encoded[n_s:], z_target)
        )

        # Eq. (A.4): sequence expertise labels, 1 for B^SE only.
        n_se = feats.sizes[0]
        seq_logit = models.label_seq(feats.seq)
        seq_label = torch.zeros_like(seq_logit)
        seq_label[:n_se] = 1.0
        out["loss_label_seq"] = sequence_label_loss(
            seq_logit[:n_s],
            seq_label[:n_s],
            seq_logit[n_s:],
            self.lambda_label_seq_source,
            self.lambda_label_seq_target,
            self.lambda_label_seq_target_random,
            target_random_rows=feats.sizes[2],
        )
        correct = ((seq_logit.detach() > 0).float() == seq_label).float()
        for buffer, acc in zip(BUFFER_NAMES, self._split(correct, feats)):
            out[f"acc_seq_{buffer}"] = acc.mean()

        # Eq. (A.5): frame time labels on source frames; F_f sees stop-gradient features.
        if self.use_frame_label:
            frame_logit = models.label_frame(feats.frame.detach())
            expert = tensordict.get(keys.source_expert)
            y_expert = time_labels(
                expert.get(keys.step_count).reshape(-1, 1),
                expert.get(keys.episode_length).reshape(-1, 1),
            )
            if y_expert.shape[0] != n_se:
                raise ValueError(
                    f"source_expert: {y_expert.shape[0]} time labels for {n_se} sequences; "
                    f"{keys.step_count!r} and {keys.episode_length!r} need one entry per sample."
                )
            if self.frame_label_target == "expert":  # every expert frame 1: the time ordering dropped
                y_expert = torch.ones_like(y_expert)
            y_source = torch.cat([y_expert, frame_logit.new_zeros(feats.sizes[1], 1)])
            out["loss_label_frame"] = self.lambda_label_frame * frame_time_label_loss(
                frame_logit[:n_s], y_source
            )
            prob = torch.sigmoid(frame_logit.detach())
            for buffer, p in zip(BUFFER_NAMES, self._split(prob, feats)):
                out[f"frame_label_{buffer}"] = p.mean()
        return out

    # --- public entry points ---------------------------------------------------------------
    def critic_loss(self, tensordict: TensorDictBase, features: _Features | None = None) -> TensorDict:
        """Critic terms only (Eq. A.1 with GP), on features computed under ``torch.no_grad()``
        (or on ``features`` from :meth:`encode`, detached here).

        Returns ``loss_critic`` and the diagnostics ``wasserstein_frame``/``wasserstein_seq``
        and ``gradient_penalty``. Gradients reach only ``D_f`` and ``D_s``.
        """
        if features is None:
            with torch.no_grad():
                features = self.encode(tensordict)
        return TensorDict(self._critic_terms(features), batch_size=[])

    def generator_loss(self, tensordict: TensorDictBase, features: _Features | None = None) -> TensorDict:
        """Encoder-side terms (Eqs. A.2-A.5), on a fresh encoder pass or on ``features``
        from :meth:`encode` (with their graph).

        Returns ``loss_generator``, ``loss_reconstruction``, ``loss_consistency``,
        ``loss_label_seq`` (training ``p``, ``q^S``, ``q^T``, ``F_s``), ``loss_label_frame``
        (training ``F_f`` only) and the label diagnostics. No gradient reaches the critics.
        """
        if features is None:
            features = self.encode(tensordict)
        return TensorDict(self._generator_terms(tensordict, features), batch_size=[])

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """All terms from one encoder pass; the sum of the ``loss_*`` entries is a valid objective."""
        feats = self.encode(tensordict)
        out = self._critic_terms(feats)
        out.update(self._generator_terms(tensordict, feats))
        return TensorDict(out, batch_size=[])
