"""``d3il``: D3IL (Choi et al., NeurIPS 2023; code ``sunghochoi122/D3IL``) as an
:class:`~.base.ImitationLearner`, in the DIFF-IL paper's Table 1 setting.

Two schedules (``d3il.schedule``):

``pretrain`` (the default, the code's): before the first epoch, the feature model (encoders,
generators and their critics; :meth:`~torchrl_diffil.objectives.D3ILLoss.feature_loss`) trains
for ``d3il.feature_steps`` (50,000) steps on batches of ``d3il.feature_batch_size`` (8)
sequences of ``B^SE, B^SR, B^TR`` and a second draw of ``B^TR`` in the learner's slot (run_d3il.py:
no learner data exists yet), Adam at ``d3il.feature_lr`` (3e-4). That model is cached with a
manifest (:func:`pretrained_feature_model`: the datasets' checksums, the settings), built once
per scenario on the ``d3il.pretrain_seed`` datasets and shared by every seed of it, then frozen
(the code's ``it_updates = 0``). Each epoch then trains only the reward discriminator,
``d3il.reward_steps_per_epoch`` (20: the code's ``0.02 * episode length`` per 1,000-step
episode) steps on ``scenario.model_batch_size`` rows per buffer (128: the code's batch), before
SAC. While it pre-trains, every ``d3il.pretrain_check_every`` steps a probe reward discriminator
is fitted on the current features and its ``D`` on the target task's expert sequences is set
against ``B^TR``'s (they should separate; ``pretrain.json`` beside the cached model).

``joint``: the feature model and the reward discriminator train together from the first epoch
(one feature step on the first ``d3il.feature_batch_size`` rows, then one reward step on the
whole batch, every model step, until ``d3il.feature_steps`` feature steps), which is what the
first comparison runs used.

Rewards: every ``B^TL`` row is relabelled with :func:`~torchrl_diffil.objectives.d3il.d3il_reward`
of the reward discriminator on ``E_b^T(o_seq,t+1)``. SAC is the harness's (the paper's
shared learner, lr 1e-3 as the code's, α tuned from the harness's 1 where the code's
``run_d3il.py`` starts it at 0.1: one SAC for every method) on true target states; the code's 5,000
random steps are ``B^TL``'s random initial rows. Images: 32 px on the pendulum family, as the code's
DMC settings (``im_side``).
"""
from __future__ import annotations

import hashlib
import json
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from tensordict import TensorDict
from tqdm import tqdm

from ... import __version__
from ...data import atomic_save, dataset_checksum, default_data_dir, frame_replay_buffer, locked, safe_load
from ...data.experts import expert_info
from ...transforms.shifts import canonical_shifts
from ...modules.d3il import NETWORKS, REWARD_DISCRIMINATOR_HIDDEN, D3ILModels, make_d3il_models
from ...modules.networks import MLPHead
from ...objectives import BUFFER_NAMES
from ...objectives.d3il import D3ILLoss, REWARD_FORMS
from ...transforms import SequenceReward, StackedSequenceReward
from ..common import adam
from ..seeds import stream_seed
from .base import ImitationLearner, LossCheck, StaticDatasets, step_optimizers

__all__ = ["D3ILConfig", "D3ILLearner", "SCHEDULES", "build_d3il", "d3il_reward_transform", "pretrained_feature_model",
           "pretraining_datasets", "pretrain_check", "load_pretraining_checkpoint", "PRETRAIN_KEYS"]

#: ``d3il.schedule``: the code's pre-train-then-freeze, or everything from the first epoch
SCHEDULES = ("pretrain", "joint")


@dataclass
class D3ILConfig:
    """D3IL's hyperparameters (the recipe's ``d3il.<key>``). Loss weights and norms are the
    code's values for the DMC tasks (run_d3il.py); learning rates default to the shared
    ``scenario.model_lr``."""

    # schedule
    schedule: str = "pretrain"  # pretrain (the code's) | joint (module docstring)
    feature_steps: int = 50_000  # run_d3il.py pretrain_epochs: feature-model steps, then frozen (it_updates = 0)
    feature_batch_size: int = 8  # run_d3il.py it_batch_size: rows per buffer of a feature-model step
    feature_lr: float | None = 3e-4  # run_d3il.py it_lr; None: scenario.model_lr (the joint runs' 1e-3)
    reward_lr: float | None = None  # None: scenario.model_lr; run_d3il.py d_learning_rate = 1e-3, the same
    reward_steps_per_epoch: int = 20  # pretrain schedule: reward-discriminator steps an epoch (d3il.py 0.02 * 1000)
    pretrain_seed: int = 0  # pretrain schedule: the datasets' seed and RNG of the shared pre-training
    pretrain_check_every: int = 5_000  # pretrain schedule: feature steps between separation checks
    pretrain_probe_steps: int = 200  # pretrain schedule: steps of the probe discriminator at each check
    pretrain_from: str | None = None  # pretrain schedule: another pre-training's checkpoint to start from (_continued_from)
    # networks
    networks: str = "original"  # original (the code's CNNs) | shared (the DIFF-IL per-frame CNNs)
    domain_dim: int = 8  # run_d3il.py make_encoder_d: Dense(8)
    frame_dim: int = 32  # shared networks only: the DIFF-IL encoder's per-frame feature size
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

    for key in ("feature_batch_size", "domain_dim", "frame_dim", "reward_steps_per_epoch", "pretrain_check_every",
                "pretrain_probe_steps"):
        if getattr(cfg, key) <= 0:
            fail(key, "must be positive")
    if cfg.schedule not in SCHEDULES:
        fail("schedule", f"valid: {', '.join(SCHEDULES)}")
    if cfg.pretrain_from is not None and cfg.schedule != "pretrain":
        fail("pretrain_from", "only d3il.schedule=pretrain pre-trains (the joint schedule has no checkpoint to start from)")
    if cfg.networks not in NETWORKS:
        fail("networks", f"valid: {', '.join(NETWORKS)}")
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
                              channels_last=cfg.channels_last, networks=d.networks)
    loss = D3ILLoss(
        models, c_gan_image=d.c_gan_image, c_gan_feature=d.c_gan_feature, c_recon=d.c_recon, c_cycle=d.c_cycle,
        c_feature_mean=d.c_feature_mean, c_feature_recon=d.c_feature_recon, c_feature_reg=d.c_feature_reg,
        c_feature_cycle=d.c_feature_cycle, domain_norm=d.domain_norm, behaviour_norm=d.behaviour_norm,
        critic_scale=d.critic_scale, lambda_gp=d.lambda_gp, lambda_gp_reward=d.lambda_gp_reward,
        reward_form=d.reward_form, reward_eps=d.reward_eps, reward_target_random_share=d.reward_target_random_share,
    )
    return models, loss


def d3il_reward_transform(loss: D3ILLoss) -> SequenceReward:
    """The D3IL reward as a TorchRL transform: ``E_b^T`` (per frame for the shared CNNs, on the
    stacked sequence for the original ones), then :meth:`D3ILLoss.reward_head` (the networks by
    reference)."""
    if loss.models.networks == "original":
        return StackedSequenceReward.from_loss(loss)
    return SequenceReward.from_loss(loss)


#: the ``d3il.<key>`` settings a pre-trained feature model depends on (its cache manifest)
PRETRAIN_KEYS = ("networks", "feature_steps", "feature_batch_size", "feature_lr", "domain_dim", "frame_dim",
                 "c_gan_image", "c_gan_feature", "c_recon", "c_cycle", "c_feature_mean", "c_feature_recon",
                 "c_feature_reg", "c_feature_cycle", "domain_norm", "behaviour_norm", "critic_scale", "lambda_gp",
                 "pretrain_seed")
#: the pre-training's buffers: the code fills the learner's slot with a second draw of B^TR
_PRETRAIN_SLOTS = {"source_expert": "source_expert", "source_random": "source_random",
                   "target_random": "target_random", "target_learner": "target_random"}
_PROBE_ROWS = 64
#: pre-training steps between progress lines when there is no progress bar (a check every 5,000 is ~45 min apart)
PRETRAIN_LINE_EVERY = 1_000
#: pre-training steps between checkpoints (~9 min of a core: a killed job loses at most that)
PRETRAIN_SAVE_EVERY = 1_000


def _pretrain_manifest(learner: "D3ILLearner", cfg, datasets: dict) -> dict:
    """What a pre-trained feature model depends on, as JSON reads it back (so a stored manifest
    compares equal to a requested one): versions, the networks' architecture (a hash of their
    printed layers), the envs and their shifts, the precision, the settings, the datasets."""
    d, s = cfg.d3il, cfg.scenario
    expect = {"format": 2, "code_version": __version__, "torch": torch.__version__.split("+")[0],
              "architecture": hashlib.sha256(repr(learner.models).encode()).hexdigest()[:16],
              "source": s.source, "target": s.target, "source_shifts": canonical_shifts(s.source_shifts),
              "target_shifts": canonical_shifts(s.target_shifts), "bf16": bool(learner.bf16),
              "model_lr": s.model_lr if d.feature_lr is None else None,
              "settings": {k: asdict(d)[k] for k in PRETRAIN_KEYS},
              "datasets": {n: dataset_checksum(datasets[n].data)
                           for n in ("source_expert", "source_random", "target_random")}}
    return json.loads(json.dumps(expect))


def _rng_devices(device: torch.device) -> list:
    return [device] if device.type == "cuda" else []


def pretrained_feature_model(learner: "D3ILLearner", cfg, datasets: dict, *, root: str | Path | None = None,
                             log=print, progress: bool = False, logger=None) -> dict:
    """The learner's feature model (encoders, generators, their critics) pre-trained as the D3IL
    code does, from the cache when a model with the same manifest is there, else trained,
    checkpointed every :data:`PRETRAIN_SAVE_EVERY` steps and at each check (a killed pre-training
    continues from its last checkpoint, RNG state included, to the same model; with
    ``d3il.pretrain_from`` it starts from another pre-training's checkpoint,
    :func:`_continued_from`) and stored with its manifest last. Returns the manifest (with
    ``wall_time_s``, the steps' time wherever they ran, and the probe checks). ``datasets``: ``B^SE, B^SR, B^TR`` of
    seed ``d3il.pretrain_seed`` and, for the probe only (never trained on), ``target_expert``
    when the target has a shipped expert. The RNGs are left as they were. A pre-training shows a
    tqdm bar (``progress``) or else a line every :data:`PRETRAIN_LINE_EVERY` steps, and gives
    each check's probe values and step time to ``logger`` (a torchrl logger, at the step) as
    ``d3il_pretrain/<key>``.

    The cache lives under ``<data_dir>/d3il_pretrained/<scenario>_<hash of the manifest>``; a
    stored manifest that differs from the requested one (another dataset, setting, architecture
    or version) is never loaded: the model is trained again. Jobs of other seeds wait for the
    one that trains it.
    """
    root = Path(root) if root is not None else Path(cfg.data_dir or default_data_dir())
    expect = _pretrain_manifest(learner, cfg, datasets)
    digest = hashlib.sha256(json.dumps(expect, sort_keys=True).encode()).hexdigest()[:12]
    path = root / "d3il_pretrained" / f"{cfg.scenario.id}_{digest}"
    path.mkdir(parents=True, exist_ok=True)
    with locked(path.parent / f".{path.name}.lock",
                waiting=lambda: log(f"d3il: waiting for another job pre-training {path}")):
        done = path / "manifest.json"
        if done.exists():
            try:
                stored = json.loads(done.read_text())
            except json.JSONDecodeError:
                stored = {}
            bad = [k for k in expect if stored.get(k) != expect[k]]
            if not bad:
                learner.load_feature_model(safe_load(path / "feature_model.pt"))
                log(f"d3il: pre-trained feature model from {path} ({stored['settings']['feature_steps']} steps, "
                    f"{stored['wall_time_s'] / 3600:.1f} h)")
                return stored
            log(f"d3il: cached feature model at {path} not reusable (manifest differs on {', '.join(bad)}): "
                "training again")
            done.unlink()
        with torch.random.fork_rng(devices=_rng_devices(learner.device)):
            manifest = _pretrain(learner, cfg, datasets, path, expect, log, progress, logger)
        atomic_save(learner.feature_model_state(), path / "feature_model.pt")
        tmp = done.with_name(done.name + ".tmp")  # the manifest last, and whole: it marks the model complete
        tmp.write_text(json.dumps(manifest, indent=2))
        tmp.replace(done)
        (path / "partial.pt").unlink(missing_ok=True)
        return manifest


def pretraining_datasets(cfg, static_datasets: StaticDatasets) -> dict:
    """What the shared pre-training reads: ``B^SE, B^SR, B^TR`` of seed ``d3il.pretrain_seed`` and,
    for its probe only (never trained on), ``target_expert`` when the target has a shipped
    expert. Building a missing one draws from the global RNG."""
    d = cfg.d3il
    datasets = static_datasets(d.pretrain_seed, ("source_expert", "source_random", "target_random"))
    try:
        expert_info(cfg.scenario.target)
    except FileNotFoundError:  # e.g. acrobot: the probe then sets translated expert against B^TR only
        warnings.warn(f"no expert shipped for the target {cfg.scenario.target!r}: the pre-training "
                      "probe cannot score the target expert's own sequences", stacklevel=2)
    else:
        datasets.update(static_datasets(d.pretrain_seed, ("target_expert",),
                                        size=max(cfg.budget.health_expert_steps, _PROBE_ROWS)))
    return datasets


def _initial_feature_model(learner: "D3ILLearner", cfg) -> dict:
    """The feature model's weights as the run of seed ``d3il.pretrain_seed`` starts them (a run
    seeds torch with its ``global`` stream, then builds its networks:
    :func:`~torchrl_diffil.trainers.imitation.make_learner`), so the pre-trained model is a
    function of its manifest whichever seed's job trains it. The torch RNG is left as it was."""
    with torch.random.fork_rng(devices=_rng_devices(learner.device)):
        torch.manual_seed(stream_seed(cfg.d3il.pretrain_seed, "global"))
        models, _ = build_d3il(cfg, learner.models.image_size)
    return {k: v for k, v in models.state_dict().items() if not k.startswith("reward_discriminator.")}


def pretrain_check(learner: "D3ILLearner", cfg, datasets: dict, step: int) -> dict:
    """The pre-training's check at ``step`` (``pretrain.json``'s rows): :meth:`D3ILLearner.probe_separation`
    on the current features, from streams of its own (how often it runs does not change the
    model; the same model and step give the same values)."""
    seed = cfg.d3il.pretrain_seed + step
    with torch.random.fork_rng(devices=_rng_devices(learner.device)):
        torch.manual_seed(seed)
        return {"step": step, **learner.probe_separation(datasets, seed=seed)}


def load_pretraining_checkpoint(learner: "D3ILLearner", cfg, datasets: dict, checkpoint: str | Path) -> tuple:
    """Loads into ``learner`` the feature model of a pre-training checkpoint (a ``partial.pt`` or
    a copy of one) of ``cfg``'s pre-training, or of one that differs only in ``feature_steps``
    (:func:`_continued_from`); returns its step and the checks it had stored."""
    state = _continued_from(checkpoint, _pretrain_manifest(learner, cfg, datasets), limit=False)
    learner.load_feature_model(state["models"])
    return int(state["step"]), json.loads(state["checks"])


def _flat(manifest: dict) -> dict:
    return {**{k: v for k, v in manifest.items() if k != "settings"},
            **{f"settings.{k}": v for k, v in manifest.get("settings", {}).items()}}


def _continued_from(source: str | Path, expect: dict, limit: bool = True) -> dict:
    """The checkpoint (a ``partial.pt``, or a copy of one) of another pre-training that
    ``d3il.pretrain_from`` names, checked to be one this pre-training may start from: its manifest
    is this one's but for ``feature_steps``, and it was taken at a step no later than this one's
    ``feature_steps``. Its model at that step is this pre-training's at that step, since nothing a
    step does depends on the total (so a 20K pre-training can start from a 50K one's 20K
    checkpoint and is then finished, with the same model and checks as one trained from step 0)."""
    source = Path(source)
    if not source.is_file():
        raise FileNotFoundError(f"d3il.pretrain_from={str(source)!r}: no such file")
    state = safe_load(source)
    if not isinstance(state, dict) or not {"expect", "step", "models", "opts"} <= set(state):
        raise ValueError(f"d3il.pretrain_from={str(source)!r} is not a D3IL pre-training checkpoint (a partial.pt)")
    theirs, ours = _flat(json.loads(state["expect"])), _flat(expect)
    bad = sorted(k for k in set(theirs) | set(ours) if k != "settings.feature_steps" and theirs.get(k) != ours.get(k))
    if bad:
        raise ValueError(f"d3il.pretrain_from={str(source)!r} is a checkpoint of another pre-training: it differs on "
                         f"{', '.join(bad)} (only d3il.feature_steps may differ)")
    if limit and int(state["step"]) > expect["settings"]["feature_steps"]:
        raise ValueError(f"d3il.pretrain_from={str(source)!r} was taken at step {int(state['step'])}, past "
                         f"d3il.feature_steps={expect['settings']['feature_steps']}")
    return state


def _pretrain(learner: "D3ILLearner", cfg, datasets: dict, path: Path, expect: dict, log, progress: bool,
              logger) -> dict:
    d = cfg.d3il
    g = torch.Generator().manual_seed(d.pretrain_seed)
    views = {slot: frame_replay_buffer(datasets[name], keys=("pixels_seq",), generator=g)
             for slot, name in _PRETRAIN_SLOTS.items()}
    step, wall, checks = 0, 0.0, []
    torch.manual_seed(d.pretrain_seed)
    partial, state, origin = path / "partial.pt", None, {}
    if partial.exists():
        state = safe_load(partial)
        if state["expect"] != json.dumps(expect, sort_keys=True):
            state = None
        elif "continued_from" in state:
            origin = json.loads(state["continued_from"])
    if state is None and d.pretrain_from:
        state = _continued_from(d.pretrain_from, expect)
        origin = {"continued_from": str(d.pretrain_from), "continued_from_step": int(state["step"])}
    if state is not None:
        learner.load_feature_model(state["models"], state["opts"])
        step, wall, checks = int(state["step"]), float(state["wall"]), json.loads(state["checks"])
        g.set_state(state["generator"])
        torch.set_rng_state(state["rng"])
        log(f"d3il: pre-training continues at step {step}"
            + (f" (started from {origin['continued_from']})" if origin else ""))
    if step == 0:
        learner.load_feature_model(_initial_feature_model(learner, cfg))
    learner.train()
    t0, last, last_step = time.time() - wall, time.time(), step

    def save():  # the whole state a killed pre-training continues from
        atomic_save({"models": learner.feature_model_state(), "opts": learner.feature_optimizer_state(),
                     "step": step, "wall": time.time() - t0, "checks": json.dumps(checks), "generator": g.get_state(),
                     "rng": torch.get_rng_state(), "expect": json.dumps(expect, sort_keys=True),
                     **({"continued_from": json.dumps(origin)} if origin else {})}, partial)
    bar = tqdm(total=d.feature_steps, initial=step, disable=not progress, desc=f"D3IL pre-training {cfg.scenario.id}")
    while step < d.feature_steps:
        batch = TensorDict({slot: views[slot].sample(d.feature_batch_size).to(learner.device) for slot in views},
                           batch_size=[])
        learner.feature_step(batch, where=f"D3IL pre-training step {step + 1}")
        step += 1
        bar.update(1)
        checking = step % d.pretrain_check_every == 0 or step == d.feature_steps
        if not progress and not checking and step % PRETRAIN_LINE_EVERY == 0:
            rate = (time.time() - last) / max(step - last_step, 1)
            log(f"d3il pre-training step {step}/{d.feature_steps} ({rate:.2f} s/step, "
                f"{rate * (d.feature_steps - step) / 3600:.1f} h left)")
        if not checking and step % PRETRAIN_SAVE_EVERY == 0:
            save()
        if checking:
            check = pretrain_check(learner, cfg, datasets, step)
            checks.append(check)
            (path / "pretrain.json").write_text(json.dumps({"manifest": expect, "checks": checks}, indent=2))
            save()
            target = check.get("probe_d_target_expert")
            rate = (time.time() - last) / max(step - last_step, 1)
            if logger is not None:
                for key, value in {**check, "s_per_step": rate}.items():
                    if key != "step" and value is not None:
                        logger.log_scalar(f"d3il_pretrain/{key}", value, step=step)
            log(
                f"d3il pre-training step {step}/{d.feature_steps} ({rate:.2f} s/step): probe D target expert "
                f"{'-' if target is None else f'{target:.3f}'}, B^TR {check['probe_d_target_random']:.3f}, "
                f"translated expert {check['probe_d_translated_expert']:.3f}"
                + (f", translated random {check['probe_d_translated_random']:.3f}"
                   if "probe_d_translated_random" in check else ""))
            last, last_step = time.time(), step
    bar.close()
    return {**expect, "wall_time_s": time.time() - t0, "checks": checks, **origin}


class D3ILLearner(ImitationLearner):
    """D3IL's networks, its three Adam optimizers (feature model, its critics, the reward
    discriminator) and the schedule of the module docstring.

    With ``d3il.networks=shared`` every image network is the DIFF-IL per-frame
    :class:`~torchrl_diffil.modules.networks.Encoder` or :class:`~torchrl_diffil.modules.networks.Decoder`
    (:mod:`torchrl_diffil.modules.d3il`), so the image methods compare on the same CNNs; with
    ``original`` (the default) they are the D3IL code's. 32x32 frames, SAC on true target
    states and the per-epoch schedule are the DIFF-IL paper's shared setting.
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
        self.pretrain_wall_s = 0.0
        with self.autocast():
            self.bf16 = torch.is_autocast_enabled(device.type)

    def optimizers(self):
        return self._opts

    @property
    def feature_model_frozen(self) -> bool:
        return self.feature_steps_done >= self.cfg.d3il.feature_steps

    # -- the pre-training (schedule "pretrain") ----------------------------------------------
    def prepare(self, static_datasets: StaticDatasets, logger=None) -> None:
        """Before a fresh run's first epoch: the pre-trained feature model (cached, shared by
        seeds; :func:`pretrained_feature_model`), then frozen."""
        d = self.cfg.d3il
        if d.schedule != "pretrain" or self.feature_model_frozen:
            return
        # building another seed's datasets draws from the global RNG: the run must not depend on the cache
        threads = torch.get_num_threads()
        with torch.random.fork_rng(devices=_rng_devices(self.device)):
            torch.set_num_threads(self.cfg.threads_model)
            datasets = pretraining_datasets(self.cfg, static_datasets)
            manifest = pretrained_feature_model(self, self.cfg, datasets, progress=self.cfg.progress, logger=logger)
        # frozen from here: the feature optimizers never step again, and a run that trained the
        # model itself must checkpoint as one that found it cached (the cache keeps no optimizer)
        for name in ("feature_model", "feature_critic"):
            self._opts[name].state.clear()
        torch.set_num_threads(threads)
        self.feature_steps_done = d.feature_steps
        self.pretrain_wall_s = float(manifest["wall_time_s"])

    def model_steps(self, scheduled: int) -> int:
        """Pre-trained and frozen: ``d3il.reward_steps_per_epoch`` reward steps an epoch."""
        if self.cfg.d3il.schedule == "pretrain" and self.feature_model_frozen:
            return self.cfg.d3il.reward_steps_per_epoch
        return scheduled

    def feature_step(self, batch: TensorDict, check: LossCheck | None = None, *, where: str = "feature_loss") -> bool:
        """One feature-model step (critics, encoders and generators from one pass, as the code
        updates them); ``False`` when ``check`` skipped it (without ``check`` a non-finite loss
        raises, naming ``where``). The logged terms are kept in :attr:`last_feature_terms`."""
        with self.autocast():
            feat = self.loss.feature_loss(batch)
        self.last_feature_terms = feat
        if check is not None and not check(feat, where):
            return False
        if check is None:
            bad = [k for k, v in feat.items() if k.startswith("loss_") and not torch.isfinite(v).all()]
            if bad:
                raise FloatingPointError(f"non-finite {', '.join(bad)} at {where}")
        total = sum(v for key, v in feat.items() if key.startswith("loss_"))
        step_optimizers(total, self._opts["feature_model"], self._opts["feature_critic"])
        return True

    def feature_model_state(self) -> dict:
        """The feature model and its critics (everything but the reward discriminator)."""
        return {k: v for k, v in self.models.state_dict().items() if not k.startswith("reward_discriminator.")}

    def feature_optimizer_state(self) -> dict:
        return {n: self._opts[n].state_dict() for n in ("feature_model", "feature_critic")}

    def load_feature_model(self, state: dict, optimizers: dict | None = None) -> None:
        missing, unexpected = self.models.load_state_dict(state, strict=False)
        if unexpected or any(not k.startswith("reward_discriminator.") for k in missing):
            raise ValueError(f"not a D3IL feature model of these networks: missing {missing}, unexpected {unexpected}")
        for n, st in (optimizers or {}).items():
            self._opts[n].load_state_dict(st)

    def probe_separation(self, datasets: dict, seed: int = 0) -> dict:
        """Does the feature model separate the target expert from ``B^TR`` yet? A fresh reward
        discriminator (the run's architecture) fitted for ``d3il.pretrain_probe_steps`` BCE steps
        (without phase 2's gradient penalty) on translated expert against ``B^TR`` features, then
        its mean ``D`` on translated expert sequences, on ``B^TR`` and, when ``datasets`` has them,
        on the target task's own expert sequences (``target_expert``, never trained on) and on
        translated source *random* sequences (``source_random`` through the same translation,
        never an expert row: a ``D`` as high as the translated expert's says ``D`` reads
        "translated", not "expert"; drawn last, so the other values are those of a probe without
        it). Its draws come from a generator seeded with ``seed``."""
        g = torch.Generator().manual_seed(seed)
        views = {n: frame_replay_buffer(datasets[n], keys=("pixels_seq",), generator=g)
                 for n in ("source_expert", "source_random", "target_random", "target_expert") if n in datasets}
        probe = MLPHead(self.models.behaviour_dim, REWARD_DISCRIMINATOR_HIDDEN).to(self.device)
        opt = adam(probe.parameters(), 1e-3)
        enc = self.models.behaviour_encoder("target")

        def draw(name):
            return views[name].sample(_PROBE_ROWS)["pixels_seq"].to(self.device)

        def features(source="source_expert"):  # the phase-2 discriminator's inputs, as reward_features builds them
            se, tr = draw(source), draw("target_random")
            batch = TensorDict({"source_expert": {"pixels_seq": se}, "target_random": {"pixels_seq": tr},
                                "target_learner": {"pixels_seq": tr}}, batch_size=[])
            with torch.no_grad(), self.autocast():
                z_e, z_n, _ = self.loss.reward_features(batch, target_random_share=1.0)
            return z_e.float(), z_n.float()

        was = self.models.training
        self.models.eval()
        try:
            for _ in range(self.cfg.d3il.pretrain_probe_steps):
                z_e, z_n = features()
                logits = probe(torch.cat([z_e, z_n]))
                labels = torch.cat([torch.ones(len(z_e), 1), torch.zeros(len(z_n), 1)]).to(logits)
                step_optimizers(torch.nn.functional.binary_cross_entropy_with_logits(logits, labels), opt)
            with torch.no_grad():
                z_e, z_n = features()
                groups = [("probe_d_translated_expert", z_e), ("probe_d_target_random", z_n)]
                if "target_expert" in views:
                    with self.autocast():
                        groups.append(("probe_d_target_expert", enc(draw("target_expert")).flatten(1)))
                if "source_random" in views:
                    groups.append(("probe_d_translated_random", features("source_random")[0]))
                out = {k: float(torch.sigmoid(probe(z.float())).mean()) for k, z in groups}
        finally:
            self.models.train(was)
        return out

    # -- the epoch's model steps --------------------------------------------------------------
    def model_step(self, batch: TensorDict, step: int, check: LossCheck) -> dict:
        out: dict[str, torch.Tensor] = {}
        trains_features = not self.feature_model_frozen
        if trains_features:  # the joint schedule (or a pretrain schedule run without prepare())
            n = self.cfg.d3il.feature_batch_size
            small = TensorDict({name: batch[name][:n] for name in BUFFER_NAMES}, batch_size=[])
            if self.feature_step(small, check, where="feature_loss"):
                self.feature_steps_done += 1  # a skipped (non-finite) step does not count
            out.update(self.last_feature_terms.items())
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
            "d3il/pretrain_wall_s": self.pretrain_wall_s,
        }

    # the feature-model step count belongs to the run's state: a resumed run freezes on time
    def state_dict(self) -> dict:
        return {**super().state_dict(), "d3il_feature_steps_done": torch.tensor(self.feature_steps_done),
                "d3il_pretrain_wall_s": torch.tensor(self.pretrain_wall_s)}

    def load_state_dict(self, state) -> None:
        super().load_state_dict(state)
        self.feature_steps_done = int(state["d3il_feature_steps_done"])
        self.pretrain_wall_s = float(state.get("d3il_pretrain_wall_s", 0.0))
