"""DIFF-IL (and its component ablations) as an :class:`~.base.ImitationLearner`: paper
Algorithm 1's model step and the reward of Eq. (A.6)."""
from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Optional

import torch
from tensordict import TensorDict
from torch import nn

from ...modules import DIFFILModels, make_diffil_models
from ...modules.reward import REWARD_FORMS
from ...objectives import BUFFER_NAMES, DIFFILLoss
from ...objectives.diffil import CRITIC_ROWS, FRAME_LABEL_TARGETS
from ...transforms import DIFFILReward
from ..common import adam
from .base import ImitationLearner, LossCheck, step_optimizers

__all__ = ["SCENARIO_SETTING", "DIFFILConfig", "DIFFILLearner", "build_models_and_losses", "label_means_by_mode", "feature_scale",
           "encoder_gradient_norms"]

#: an option left to the scenario: the run config replaces it by the scenario's value
SCENARIO_SETTING = "scenario"


@dataclass
class DIFFILConfig:
    """DIFF-IL's run-level settings (the recipe's ``diffil.<key>``; its ablations read them too).
    The paper's per-scenario values (the λ weights, α, the model batch and learning rate) are the
    scenario's (``scenario.<key>``). Each default equals the library's (``DIFFILLoss``,
    ``make_diffil_models``, ``DIFFILReward``; a test holds them together); the evidence for the
    study's choices is in docs/stability.md."""

    #: the paper's critic:generator ratio (Algorithm 1, n = 5)
    critic_steps_per_generator_step: int = 5
    #: image error x 256^2: a squared error on the 0-255 scale, as the authors' code computes it
    #: (1: plain MSE, under which the term barely reaches the encoder)
    reconstruction_scale: float = 65536.0
    #: rows the WGAN critics compare: domains (B^SE+B^SR vs B^TR+B^TL, paper §4.1) or random
    #: (B^SR vs B^TR only; a study variant)
    critic_rows: str = "domains"
    #: B^TR rows' weight in Eq. A.4's target term; None: the paper's lambda^T for every target row;
    #: "scenario" (default): the scenario's setting (trainers.config.DIFFIL_SCENARIO_SETTINGS: 10 on
    #: pend-to-cs, where it kept seed 1 learning; elsewhere None, docs/stability.md)
    lambda_label_seq_target_random: Any = SCENARIO_SETTING
    #: F_f sees o_{t+1} (main text, "next") or o_t (appendix, "current")
    reward_frame_index: str = "next"
    #: the reward form of the label product p = F_s*F_f: "positive" -log(1 - p) (Eq. A.6), or
    #: "negative" log p / "mixed" log p - log(1 - p) (not in the paper: a study lever for rewards
    #: near 0 on every learner state, docs/stability.md)
    reward_form: str = "positive"
    #: the label nets' BatchNorm statistics for the reward: recalibrated on the current features
    #: each epoch, or running (torch's EMA, which lagged the features)
    reward_batchnorm: str = "recalibrated"
    #: recalibrated: model batches of all four buffers the statistics come from
    batchnorm_recalibration_batches: int = 4
    #: the critics' and label nets' input BatchNorm: torch's defaults (the authors' Keras layers:
    #: eps 1e-3, momentum 0.99, i.e. 0.01 in torch's convention)
    batchnorm_eps: float = 1e-5
    batchnorm_momentum: float = 0.1
    #: every n epochs (and the first) the gradient each loss term sends into the encoder (0: off)
    health_grad_every: int = 5
    #: not in the paper: after this many epochs' model steps the encoder, critics and label nets
    #: stop training and the reward's BatchNorm statistics stay as they are, so SAC goes on with a
    #: fixed reward (the default: the critics' late swings and the learners' collapses went away on
    #: pend-to-cs and cs-to-pend, docs/stability.md); None: they train to the end (the paper)
    freeze_after_epochs: Optional[int] = 50
    #: not in the paper: rows of each buffer's model batch (and of the reward's BatchNorm
    #: recalibration batches) drawn among the episodes' first frames (``step_count`` 0) rather
    #: than uniformly. The authors' model file sets ``batch // 32`` rows of each buffer apart in
    #: its critic batches (``init_num``) without saying what they are (docs/design.md reads them
    #: as episode starts); 0: uniform batches (the paper)
    start_rows_per_buffer: int = 0
    #: what F_f regresses B^SE frames on: "time" (§4.3's y_t = (t/H + 1)/2) or "expert" (1 on
    #: every expert frame; not in the paper, a study lever: DIFFILLoss ``frame_label_target``)
    frame_label_target: str = "time"

    def check(self) -> None:
        """Raises ``ValueError`` naming the first invalid key (the run config's validation calls it)."""
        def fail(key, why):
            raise ValueError(f"config key 'diffil.{key}' = {getattr(self, key)!r}: {why}")

        if self.critic_steps_per_generator_step <= 0:
            fail("critic_steps_per_generator_step", "must be positive")
        if self.reconstruction_scale <= 0:
            fail("reconstruction_scale", "must be > 0")
        if self.critic_rows not in CRITIC_ROWS:
            fail("critic_rows", f"valid: {', '.join(CRITIC_ROWS)}")
        v = self.lambda_label_seq_target_random
        if v is not None and v != SCENARIO_SETTING and not (isinstance(v, (int, float)) and not isinstance(v, bool)
                                                            and v >= 0):
            fail("lambda_label_seq_target_random", f"must be >= 0, null (Eq. A.4) or {SCENARIO_SETTING!r}")
        if self.reward_frame_index not in ("next", "current"):
            fail("reward_frame_index", "valid: next, current")
        if self.reward_form not in REWARD_FORMS:
            fail("reward_form", f"valid: {', '.join(REWARD_FORMS)}")
        if self.reward_batchnorm not in ("running", "recalibrated"):
            fail("reward_batchnorm", "valid: running, recalibrated")
        if self.batchnorm_recalibration_batches <= 0:
            fail("batchnorm_recalibration_batches", "must be positive")
        if not self.batchnorm_eps > 0:
            fail("batchnorm_eps", "must be > 0")
        if not 0 < self.batchnorm_momentum <= 1:
            fail("batchnorm_momentum", "must be in (0, 1] (torch's convention: the weight of the new batch)")
        if self.health_grad_every < 0:
            fail("health_grad_every", "must be >= 0 (0 turns the gradient diagnostic off)")
        if self.freeze_after_epochs is not None and self.freeze_after_epochs < 1:
            fail("freeze_after_epochs", "must be >= 1 or null (never frozen)")
        if self.start_rows_per_buffer < 0:
            fail("start_rows_per_buffer", "must be >= 0 (0: uniform model batches)")
        if self.frame_label_target not in FRAME_LABEL_TARGETS:
            fail("frame_label_target", f"valid: {', '.join(FRAME_LABEL_TARGETS)}")


def build_models_and_losses(cfg, image_size: int) -> tuple[DIFFILModels, DIFFILLoss, DIFFILReward]:
    """The networks, the model losses and the reward transform of a DIFF-IL run, as its config
    says (on CPU). Shared by the learner and the analysis that rebuilds a run from its directory."""
    s, d = cfg.scenario, cfg.diffil
    # channels_last: same numbers (to float rounding, tested), faster CNNs on CPU
    models = make_diffil_models(image_size, channels_last=cfg.channels_last, batchnorm_eps=d.batchnorm_eps,
                                batchnorm_momentum=d.batchnorm_momentum)
    loss = DIFFILLoss.from_method(
        cfg.method, models, lambda_disc=s.lambda_disc, lambda_gen=s.lambda_gen,
        lambda_recon=s.lambda_recon, reconstruction_scale=d.reconstruction_scale, lambda_fcon=s.lambda_fcon,
        lambda_gp=s.lambda_gp, alpha=s.alpha, lambda_label_seq_source=s.lambda_label_seq_source,
        lambda_label_seq_target=s.lambda_label_seq_target,
        lambda_label_seq_target_random=d.lambda_label_seq_target_random, lambda_label_frame=s.lambda_label_frame,
        gp_scaled_by_disc=s.gp_scaled_by_disc, critic_rows=d.critic_rows, frame_label_target=d.frame_label_target,
    )
    return models, loss, DIFFILReward.from_loss(loss, frame_index=d.reward_frame_index, form=d.reward_form)


class DIFFILLearner(ImitationLearner):
    """The seven DIFF-IL networks, their three Adam optimizers and Algorithm 1's model step.

    Each model step updates the WGAN critics on features computed without encoder gradients;
    every ``diffil.critic_steps_per_generator_step``-th step (the paper's n = 5) also the encoder,
    decoders and label nets. Rewards: optionally the label nets' BatchNorm statistics are
    recalibrated on fresh features (``diffil.reward_batchnorm=recalibrated``, docs/stability.md),
    then ``B^TL`` is relabelled from features encoded once per frame.
    """

    batch_keys = ("pixels_seq", "step_count", "episode_length")

    def __init__(self, cfg, image_size: int, device: torch.device, autocast=None, buffers=None):
        self.models, self.loss, self.reward = build_models_and_losses(cfg, image_size)
        super().__init__(self.models.to(device), autocast=autocast)
        self.cfg = cfg
        self.device = device
        self.reward_range = self.reward.reward_range
        lr = cfg.scenario.model_lr
        self._opts = {"critic": adam(self.models.critic_parameters(), lr),
                      "generator": adam(self.models.generator_parameters(), lr),
                      "frame_label": adam(self.models.frame_label_parameters(), lr)}
        self.model_steps_done = 0  # over the whole run (checkpointed): diffil.freeze_after_epochs counts them

    def optimizers(self):
        return self._opts

    @property
    def frozen(self) -> bool:
        """``diffil.freeze_after_epochs`` epochs of model steps have run: no more model steps."""
        after = self.cfg.diffil.freeze_after_epochs
        return after is not None and self.model_steps_done >= after * self.cfg.scenario.model_train_num

    def model_step(self, batch: TensorDict, step: int, check: LossCheck) -> dict:
        self.model_steps_done += 1
        generator_step = step % self.cfg.diffil.critic_steps_per_generator_step == 0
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
        """``diffil.reward_batchnorm=recalibrated``: before relabelling, set the label nets' BatchNorm
        running statistics to those of features of fresh batches of all four buffers (the
        statistics the losses train the label nets with), so the reward's eval mode reads as
        the training mode does (``docs/stability.md``)."""
        seq, frame = [], []
        with self.autocast():
            for _ in range(self.cfg.diffil.batchnorm_recalibration_batches):
                feats = self.loss.encode(sample_batch())
                seq.append(feats.seq.float())
                frame.append(feats.frame.float())
        self.models.label_seq.set_batchnorm_statistics(torch.cat(seq))
        self.models.label_frame.set_batchnorm_statistics(torch.cat(frame))

    @torch.no_grad()
    def rewards(self, buffer, sample_batch) -> torch.Tensor:
        if self.cfg.diffil.reward_batchnorm == "recalibrated" and not self.frozen:
            self.recalibrate_label_batchnorm(sample_batch)
        return self.score_rows(buffer)

    def diagnostics(self, batch, epoch: int) -> dict:
        """Label means in both BatchNorm modes, the features' spread; every ``diffil.health_grad_every``
        epochs (and at the first) the gradient each loss term sends into the encoder."""
        with self.autocast():
            with torch.no_grad():
                feats = self.loss.encode(batch)  # the encoder has no BatchNorm: one pass serves both
            row = label_means_by_mode(self.loss, batch, features=feats)
            row.update(feature_scale(self.loss, batch, features=feats))
            k = self.cfg.diffil.health_grad_every
            if k and (epoch == 1 or epoch % k == 0):
                row.update(encoder_gradient_norms(self.loss, batch))
        row["diffil/frozen"] = float(self.frozen)
        return row

    # the model-step count belongs to the run's state: a resumed run freezes on time
    def state_dict(self) -> dict:
        return {**super().state_dict(), "diffil_model_steps_done": torch.tensor(self.model_steps_done)}

    def load_state_dict(self, state) -> None:
        super().load_state_dict(state)
        if "diffil_model_steps_done" in state:
            self.model_steps_done = int(state["diffil_model_steps_done"])
        elif self.cfg.diffil.freeze_after_epochs is not None:
            raise ValueError("this checkpoint predates diffil.freeze_after_epochs (it does not count the model "
                             "steps run): resume it with diffil.freeze_after_epochs=null, or start a new run")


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
