"""``degail``: DisentanGAIL (Cetin & Celiktutan, ICLR 2021) as an :class:`~.base.ImitationLearner`.

GAIL on encoded frame sequences whose features carry no domain information: a Gaussian
per-frame encoder and an invariant discriminator ``D(expert | z_seq)`` trained together on the
GAIL loss plus two mutual-information penalties between a frame latent and its domain label,
estimated by statistics networks (MINE): the *expert demonstration constraint* on ``B^SE``
(source) vs ``B^TL`` (target) with an adaptive penalty weight, and the *prior data constraint*
on the random-policy data ``B^SR`` vs ``B^TR`` with a dual (Lagrangian) weight. The learner's
reward is the discriminator's ``log D - log(1 - D)`` (:mod:`torchrl_diffil.objectives.degail`).

Variant (the DIFF-IL paper does not say which one its Table 1 ran): the full method of the
original code's ``training_notebook.ipynb``, the configuration it gives for replicating the
paper: both constraints, two statistics networks (the larger of their bounds is the estimate),
prior data as extra discriminator negatives, bias-corrected MINE gradients, a spectrally
normalised discriminator, a Gaussian latent. It is the variant that uses all the data the
DIFF-IL harness gives every method (``B^SR`` and ``B^TR`` included). Each part can be switched
off in :class:`DeGAILConfig` (``mi_constant=0``, ``prior_mi_constant=0``,
``double_statistics=false``, ``negative_priors=false``) to run the original's other variants.

Where this follows the DIFF-IL paper's shared setting instead of the original (Appendix
"Other Cross-Domain IL Methods", Appendix B):

* **Encoder**: DIFF-IL's per-frame CNN (:class:`~torchrl_diffil.modules.networks.Encoder`),
  the same for every image method so that they compare on equal footing, with
  ``2 * latent_dim`` outputs (mean and log-scale); the original has three tanh/max-pool
  convolutions and an 8-dimensional latent.
* **Images and sequences**: the run's image size (32x32 for the pendulum tasks) and 4-frame
  sequences (``pixels_seq``), as the original (``im_side=32``, ``past_frames=4``).
* **Schedule**: the shared per-epoch loop (``model_train_num`` model steps on batches of
  ``model_batch_size`` per buffer at ``model_lr``, then ``B^TL`` relabelled once, then
  ``rl_train_num`` SAC updates) instead of one discriminator, MI and SAC update per
  environment step with rewards recomputed at every SAC batch. One model step = one
  statistics step on both constraints, one encoder+discriminator step and one dual step, all
  on the same batch (the original draws a fresh batch for each).
* **Learner**: the shared SAC on true target states (the notebook's learner is SAC on states too).
* **Health**: :attr:`reward_range` is the form's bounds (mixed: ``(ln eps, -ln eps)``), so a
  discriminator that rates every learner row ``D ~ 0`` reads "reward saturated at ln eps"; the
  model step logs the discriminator's accuracy and mean ``D`` per buffer and the MI estimates, :meth:`DeGAILLearner.diagnostics` their held-out values.

Kept from the original: the reward scores the sequence ending at ``o_t+1`` (its sampler stores
the frames observed after each action), on the encoder's means.

Departures from the original code: the domain label is 1 for the source and 0 for the target in
*both* constraints (the original's prior batches arrive through buffers whose names are
swapped, labelling the source prior 0 and the source expert 1, so one statistics network would
learn opposite conventions for its two data sets); one MINE moving average per network and
constraint (the original keeps one per network for both constraints, an average over two
different distributions that mis-scales both corrected gradients); the statistics step comes
before the encoder step on the same batch (the original: after it, on fresh batches; in a loop
the order only shifts by one step); the BCE is computed on logits.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict

from ...modules.degail import make_degail_models
from ...objectives import BUFFER_NAMES
from ...objectives.degail import DeGAILLoss, REWARD_FORMS
from ...transforms import SequenceReward
from ..common import adam
from .base import ImitationLearner, LossCheck, step_optimizers

__all__ = ["DeGAILConfig", "DeGAILLearner", "build_degail"]


@dataclass
class DeGAILConfig:
    """DeGAIL's hyperparameters (the recipe's ``degail.<key>``).

    "notebook" is the original code's ``training_notebook.ipynb`` (its DisentanGAIL
    ``discriminator_params``), "code" its ``disentangail_models.py`` / ``run_experiment.py``.
    The learning rate of the encoder and discriminator and the batch sizes are the scenario's
    shared ``model_lr`` and ``model_batch_size`` (the notebook's ``d_learning_rate`` is 1e-3,
    DIFF-IL's too).
    """

    latent_dim: int = 32  # our choice: DIFF-IL's frame feature size, the shared encoder's (the original's is 8)
    stddev_scale: float = 0.5  # notebook: d_pre_scale_stddev (0 makes the encoder deterministic)
    disc_hidden: int = 32  # notebook: d_hidden_units = [32, 32]
    disc_layers: int = 2  # notebook: d_hidden_units = [32, 32]
    spectral_norm: bool = True  # notebook: d_sn_discriminator
    statistics_hidden: int = 32  # notebook: d_mi_hidden_units = [32, 32]
    statistics_layers: int = 2  # notebook: d_mi_hidden_units = [32, 32]
    double_statistics: bool = True  # notebook: d_double_mi, d_use_min_double_mi
    statistics_lr: float = 1e-3  # notebook: d_mi_learning_rate
    label_smoothing: float = 0.0  # notebook/code: d_label_smoothing defaults to 0
    stability_constant: float = 1e-7  # notebook: d_stability_constant
    reward: str = "mixed"  # notebook: d_rew (log D - log(1 - D)); positive | negative are the code's others
    negative_priors: bool = True  # notebook: d_negative_priors
    mi_constant: float = 0.5  # notebook: d_mi_constant (initial expert-constraint weight; 0: off)
    adaptive_mi: bool = True  # notebook: d_adaptive_mi
    max_mi: float = 0.99  # notebook: d_max_mi (bits)
    min_mi: float = 0.495  # notebook: d_min_mi = 0.99 / 2
    max_mi_constant: float = 5.0  # notebook: d_max_mi_constant
    min_mi_constant: float = 1e-4  # notebook: d_min_mi_constant
    mi_adapt_factor: float = 1.5  # code: DisentanGAIL.train multiplies / divides by 1.5
    # our choice: the original adapts once per collected episode (every 50 discriminator steps in the
    # notebook's 50-step episodes); the shared schedule's 50-100 model steps per epoch would otherwise
    # adapt at most once or twice an epoch, so it adapts every 10 steps (and at an epoch's last step)
    mi_adapt_every: int = 10
    prior_mi_constant: float = 1.0  # notebook: d_prior_mi_constant (initial prior-constraint weight; 0: off)
    max_mi_prior: float = 1e-3  # notebook: d_max_mi_prior (bits)
    min_prior_mi_constant: float = 1e-3  # notebook: d_min_mi_prior_constant
    dual_lr: float = 1e-3  # notebook: d_mi_lagrangian_lr
    unbiased_mi: bool = True  # notebook: d_unbiased_mi
    unbiased_mi_decay: float = 0.99  # notebook: d_unbiased_mi_decay
    clip_mi_estimates: bool = True  # notebook: d_clip_mi_predictions

    def check(self) -> None:
        """Raises ``ValueError`` naming the first invalid key (the run config's validation calls it)."""
        _check(self)

def _check(c: DeGAILConfig) -> None:
    def fail(key, why):
        raise ValueError(f"config key 'degail.{key}' = {getattr(c, key)!r}: {why}")

    if c.reward not in REWARD_FORMS:
        fail("reward", f"valid: {', '.join(REWARD_FORMS)}")
    for key in ("latent_dim", "disc_hidden", "disc_layers", "statistics_hidden", "statistics_layers",
                "mi_adapt_every", "statistics_lr", "dual_lr", "stability_constant"):
        if getattr(c, key) <= 0:
            fail(key, "must be > 0")
    for key in ("stddev_scale", "mi_constant", "prior_mi_constant"):
        if getattr(c, key) < 0:
            fail(key, "must be >= 0")
    if c.prior_mi_constant > 0 and c.min_prior_mi_constant <= 0:
        fail("min_prior_mi_constant", "must be > 0 (the floor of a log-parametrised weight)")
    if not 0.0 <= c.label_smoothing < 1.0:
        fail("label_smoothing", "must lie in [0, 1)")
    if not 0.0 <= c.unbiased_mi_decay < 1.0:
        fail("unbiased_mi_decay", "must lie in [0, 1)")
    if c.adaptive_mi and c.mi_constant > 0:
        if c.max_mi <= c.min_mi:
            fail("max_mi", f"must exceed degail.min_mi = {c.min_mi} (adaptive_mi)")
        if c.max_mi_constant <= c.min_mi_constant:
            fail("max_mi_constant", f"must exceed degail.min_mi_constant = {c.min_mi_constant} (adaptive_mi)")


def build_degail(cfg, image_size: int) -> DeGAILLoss:
    """The networks and the loss of a DeGAIL run, as its config says (on CPU)."""
    c = cfg.degail
    _check(c)
    models = make_degail_models(
        image_size, latent_dim=c.latent_dim, stddev_scale=c.stddev_scale, disc_hidden=c.disc_hidden,
        disc_layers=c.disc_layers, spectral_norm=c.spectral_norm, statistics_hidden=c.statistics_hidden,
        statistics_layers=c.statistics_layers, n_statistics=2 if c.double_statistics else 1,
        channels_last=cfg.channels_last,
    )
    return DeGAILLoss(
        models, label_smoothing=c.label_smoothing, stability_constant=c.stability_constant, reward=c.reward,
        negative_priors=c.negative_priors, mi_constant=c.mi_constant, adaptive_mi=c.adaptive_mi, max_mi=c.max_mi,
        min_mi=c.min_mi, max_mi_constant=c.max_mi_constant, min_mi_constant=c.min_mi_constant,
        mi_adapt_factor=c.mi_adapt_factor, prior_mi_constant=c.prior_mi_constant, max_mi_prior=c.max_mi_prior,
        min_prior_mi_constant=c.min_prior_mi_constant, unbiased_mi=c.unbiased_mi,
        unbiased_mi_decay=c.unbiased_mi_decay, clip_mi_estimates=c.clip_mi_estimates,
    )


class DeGAILLearner(ImitationLearner):
    """The DeGAIL networks, their three optimizers and one model step per batch.

    Per model step, on one encoder pass (Gaussian samples) of the batch:

    1. the statistics networks take one step on both constraints (detached latents);
    2. the encoder and the discriminator take one step on ``BCE + lambda_E I_E + lambda_P I_P``
       (the MI estimates through the just-updated statistics networks);
    3. the dual variable ``log lambda_P`` takes one step on the statistics step's prior
       estimate and is clipped at its floor; every ``mi_adapt_every`` steps (and at an epoch's
       last step) ``lambda_E`` adapts to the average expert estimate since the last adaptation.

    Rewards: :class:`~torchrl_diffil.transforms.SequenceReward` with the encoder's means and
    the discriminator (``SequenceReward.from_loss``), every ``B^TL`` row relabelled
    from frames encoded once. Everything that changes in training (networks, ``lambda_E``,
    ``log lambda_P``, MINE moving averages) lives in the loss module, checkpointed whole.
    """

    batch_keys = ("pixels_seq",)

    def __init__(self, cfg, image_size: int, device: torch.device, autocast=None, buffers=None):
        self.loss = build_degail(cfg, image_size).to(device)
        super().__init__(self.loss, autocast=autocast)
        self.cfg = cfg
        self.device = device
        self.models = self.loss.models
        self.reward = SequenceReward.from_loss(self.loss)
        self.reward_range = self.loss.reward_range
        c = cfg.degail
        self._opts = {"discriminator": adam(self.models.discriminator_parameters(), cfg.scenario.model_lr),
                      "statistics": adam(self.models.statistics_parameters(), c.statistics_lr)}
        if self.loss.use_prior_constraint:
            self._opts["dual"] = adam([self.loss.log_prior_mi_constant], c.dual_lr)
        self._mi_window: list[float] = []

    def optimizers(self):
        return self._opts

    def model_step(self, batch: TensorDict, step: int, check: LossCheck) -> dict:
        loss = self.loss
        if step == 1:
            self._mi_window.clear()  # the adaptation window never spans epochs (nor a resume)
        with self.autocast():
            feats = loss.encode(batch)
        out: dict[str, torch.Tensor] = {}
        stats = None
        if loss.constraints:
            stats = loss.statistics_loss(batch, features=feats)
            if check(stats, "statistics_loss"):
                step_optimizers(stats["loss_statistics"], self._opts["statistics"])
            out.update(stats.items())
        disc = loss.discriminator_loss(batch, features=feats)
        if check(disc, "discriminator_loss"):
            step_optimizers(disc["loss_discriminator"], self._opts["discriminator"])
        out.update(disc.items())
        if loss.use_prior_constraint:
            dual = loss.dual_loss(stats["mi_prior"])
            if check(dual, "dual_loss"):
                step_optimizers(dual["loss_prior_dual"], self._opts["dual"])
                loss.clamp_prior_mi_constant()
            out.update(dual.items())
        if loss.use_expert_constraint and loss.adaptive_mi:
            self._mi_window.append(float(stats["mi_expert"]))
            if step % self.cfg.degail.mi_adapt_every == 0 or step == self.cfg.scenario.model_train_num:
                loss.adapt_mi_constant(sum(self._mi_window) / len(self._mi_window))
                self._mi_window.clear()
        return {k: v.detach() for k, v in out.items()}

    @torch.no_grad()
    def diagnostics(self, batch, epoch: int) -> dict:
        """On the diagnostic batch, with the networks in eval mode and a generator of their own
        (the training's RNG streams and the spectral-norm state are left untouched):

        * ``degail/d_<buffer>``: mean ``D`` on the latent means, as the reward sees them;
        * ``degail/reward_<buffer>``: the mean reward of each buffer's sequences;
        * ``degail/mi_<constraint>``: held-out MI estimates (bits, the larger of the networks'
          bounds, clipped as in training), whether the constraints hold on fresh data.
        """
        loss, models = self.loss, self.models
        modes = {name: m.training for name, m in models.named_modules()}
        generator = torch.Generator(device=self.device).manual_seed(10_007 * epoch)
        row: dict[str, float] = {}
        try:
            models.eval()
            with self.autocast():
                means = loss.encode(batch, sample=False)
                samples = loss.encode(batch, sample=True, generator=generator)
            logits = models.discriminator(means.seq)
            rewards = loss.reward_head(means.seq)
            for buffer, lg, r in zip(BUFFER_NAMES, logits.split(means.sizes), rewards.split(means.sizes)):
                row[f"degail/d_{buffer}"] = float(torch.sigmoid(lg).mean())
                row[f"degail/reward_{buffer}"] = float(r.mean())
            for constraint, value in loss.mi_penalties(samples, generator).items():
                row[f"degail/mi_{constraint}"] = float(loss.reported_mi(value))
        finally:
            for name, m in models.named_modules():
                m.train(modes[name])
        return row
