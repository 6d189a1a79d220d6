"""The paper's analysis figures for a trained run: t-SNE (Fig. 1), image mapping (Fig. 2 / 7),
reward analysis (Fig. 7, Appendix D).

Everything starts from a run directory written by ``recipes/diffil.py`` (``config.yaml``,
``metrics.json``, ``checkpoint.pt``)::

    run = load_run("runs/diffil/cs-to-pend/diffil/seed0")
    plot_tsne(run, "tsne.png")
    plot_image_mapping(run, "image_mapping.png")
    plot_reward_analysis(run, "reward_analysis.png")

(or ``python recipes/analyze.py <run_dir>``). :func:`load_run` rebuilds the seven networks
from the checkpoint (``eval()`` mode: BatchNorm running statistics), reloads the static
datasets ``B^SE, B^SR, B^TR`` the run used (same env, size, seed and image size: they are
cached, so this is instant on the machine that trained; elsewhere they are rebuilt from the
shipped experts) and ``B^TL`` as it was at the checkpoint.

Conventions shared by the figures:

* **Features.** ``z_t`` is the encoder output of frame ``o_t``; a sequence feature
  ``z_seq,t`` is the features of ``o_t-3 .. o_t`` concatenated (the library's single
  definition, :func:`~torchrl_diffil.modules.concat_sequence_features`).
* **Labels and reward along an episode** are indexed by the frame step ``τ`` (``o_τ``):
  ``F_f(z_τ)``, ``F_s(z_seq,τ)`` (sigmoids of the label nets' logits). The reward of
  transition ``t`` is computed from ``o_t+1`` (paper Eq. A.6; the run's
  ``reward_frame_index`` is respected), so ``R̂_t`` is drawn at ``τ = t + 1``. For
  ``no_frame_label`` / ``seq_only`` runs the reward uses ``F_s`` only and the (untrained)
  frame label is drawn dashed.
* **The target-learner (TL) episode** is, by default (``tl_episode="auto"``), the newest
  complete episode the learner collected into ``B^TL``; if the learner has not completed an
  episode yet (short runs), the SAC actor of the checkpoint is rolled out deterministically
  in the target env instead (``"rollout"``; ``"buffer"`` forces the buffer, taking the
  newest, possibly incomplete, episode).
* **TL points of the t-SNE** are drawn from the rows the learner collected (the newest
  ``env_steps`` rows of ``B^TL``), not from its random initial fill (when there are any).
"""
from __future__ import annotations

import json
import logging
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..data import FrameBuffer
from ..envs import ALL_SCENARIOS, ENV_SPECS
from ..modules import DIFFILModels, concat_sequence_features, make_diffil_models
from ..objectives.diffil import METHODS, diffil_reward
from .plotting import pyplot, save_figure
from .tsne import tsne

__all__ = ["RunAnalysis", "Episode", "load_run", "buffer_episodes", "select_episode", "learner_episode",
           "rollout_learner_episode", "episode_analysis", "encode_frames", "encode_sequences",
           "plot_tsne", "plot_image_mapping", "plot_reward_analysis", "BUFFER_LABELS", "BUFFER_COLORS",
           "METHOD_LABELS", "TSNE_SIZE", "REWARD_SIZE", "image_mapping_size", "FIGURE_DPI", "json_safe",
           "source_expert_bank", "random_episode"]

log = logging.getLogger(__name__)

BUFFER_LABELS = {
    "source_expert": "source expert (SE)", "source_random": "source random (SR)",
    "target_random": "target random (TR)", "target_learner": "target learner (TL)",
}
BUFFER_COLORS = {"source_expert": "#d62728", "source_random": "#ff9896",
                 "target_random": "#9ecae1", "target_learner": "#1f4e9c"}
METHOD_LABELS = {"diffil": "DIFF-IL", "no_seq_wgan": "W/O WGAN (Seq.)", "no_frame_label": "W/O F_label,f",
                 "seq_only": "Seq. Mapping Only", "d3il": "D3IL", "degail": "DeGAIL", "gwil": "GWIL",
                 "tpil": "TPIL"}
FIGURE_DPI = 100
#: pixel sizes of the saved PNGs (width, height)
TSNE_SIZE = (1200, 560)
REWARD_SIZE = (1300, 780)


def image_mapping_size(n_frames: int, with_random: bool = True) -> tuple[int, int]:
    """Pixel size ``(width, height)`` of :func:`plot_image_mapping`'s PNG."""
    rows = 3 if with_random else 2
    return 120 + 135 * n_frames, 90 + 185 * rows


def _scenario_title(scenario: str) -> str:
    s, t = ALL_SCENARIOS[scenario]
    return f"{ENV_SPECS[s].name}-to-{ENV_SPECS[t].name}"


# -------------------------------------------------------------------------------------------
# Loading a run
# -------------------------------------------------------------------------------------------
@dataclass
class RunAnalysis:
    """A trained run rebuilt for analysis (see :func:`load_run`)."""

    run_dir: Path
    config: dict
    scenario: str
    source: str
    target: str
    method: str
    seed: int
    epoch: int
    env_steps: int
    image_size: int
    models: DIFFILModels
    buffers: dict
    sac_state: dict
    use_frame_label: bool
    frame_index: str
    eval_returns: list = field(default_factory=list)
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def title(self) -> str:
        return (f"{_scenario_title(self.scenario)} ({METHOD_LABELS.get(self.method, self.method)}, seed "
                f"{self.seed}, epoch {self.epoch}, {self.env_steps:,} learner env steps)")


def _read_config(run_dir: Path) -> dict:
    import yaml

    if (run_dir / "config.yaml").exists():
        return yaml.safe_load((run_dir / "config.yaml").read_text())
    if (run_dir / "metrics.json").exists():
        return json.loads((run_dir / "metrics.json").read_text())["config"]
    raise FileNotFoundError(f"{run_dir}: no config.yaml or metrics.json: not a recipes/diffil.py run directory")


def load_run(run_dir: str | Path, *, checkpoint: str | Path | None = None, data_dir: str | Path | None = None,
             progress: bool = False) -> RunAnalysis:
    """Rebuild a run from its directory for analysis.

    Args:
        run_dir: a directory written by ``recipes/diffil.py``.
        checkpoint: defaults to ``run_dir / "checkpoint.pt"``.
        data_dir: where the static datasets are cached; defaults to the run's ``data_dir``
            (then ``$TORCHRL_DIFFIL_DATA`` / ``~/.cache/torchrl_diffil/datasets``). Missing
            datasets are rebuilt (same env, policy, size, seed, image size as the run).
    """
    from ..data import load_or_build_dataset

    run_dir = Path(run_dir)
    cfg = _read_config(run_dir)
    ckpt = Path(checkpoint) if checkpoint is not None else run_dir / "checkpoint.pt"
    if not ckpt.exists():
        raise FileNotFoundError(f"{ckpt}: no checkpoint (the run has not finished an epoch)")
    ck = torch.load(ckpt, map_location="cpu", weights_only=True, mmap=True)
    scen = cfg["scenario"]
    source, target = scen["source"], scen["target"]
    image_size = max(ENV_SPECS[source].image_size, ENV_SPECS[target].image_size)
    models = make_diffil_models(image_size, channels_last=bool(cfg.get("channels_last", False)))
    models.load_state_dict(ck["models"])
    models.eval()
    ds = dict(size=cfg["budget"]["dataset_size"], seed=cfg["seed"], image_size=image_size,
              data_dir=data_dir if data_dir is not None else cfg.get("data_dir"), progress=progress)
    buffers = {
        "source_expert": load_or_build_dataset(source, "expert", **ds),
        "source_random": load_or_build_dataset(source, "random", **ds),
        "target_random": load_or_build_dataset(target, "random", **ds),
    }
    tl = FrameBuffer(capacity=int(ck["target_learner"]["capacity"]))
    tl.load_state_dict(ck["target_learner"])
    buffers["target_learner"] = tl
    method = cfg["method"]
    flags = METHODS[method]
    use_frame_label = flags.get("use_frame_label", True) and not flags.get("sequence_only", False)
    evals = ck["eval_returns"].tolist() if "eval_returns" in ck else []
    return RunAnalysis(
        run_dir=run_dir, config=cfg, scenario=scen["id"], source=source, target=target, method=method,
        seed=int(cfg["seed"]), epoch=int(ck["epoch"]), env_steps=int(ck.get("env_steps", 0)),
        image_size=image_size, models=models, buffers=buffers, sac_state=ck["sac"],
        use_frame_label=use_frame_label, frame_index=cfg.get("reward_frame_index", "next"), eval_returns=evals,
    )


# -------------------------------------------------------------------------------------------
# Features
# -------------------------------------------------------------------------------------------
@torch.no_grad()
def encode_frames(models: DIFFILModels, pixels: torch.Tensor, batch_size: int = 1024) -> torch.Tensor:
    """Per-frame features ``[N, D]`` of uint8 frames ``[N, 3, H, W]`` (eval mode, no grad)."""
    models.eval()
    if pixels.shape[0] == 0:
        return torch.zeros(0, models.feature_dim)
    return torch.cat([models.encoder(chunk).float() for chunk in pixels.split(batch_size)])


@torch.no_grad()
def encode_sequences(models: DIFFILModels, pixels_seq: torch.Tensor, batch_size: int = 256) -> torch.Tensor:
    """Sequence features ``[N, L*D]`` of uint8 frame sequences ``[N, L, 3, H, W]``."""
    models.eval()
    return torch.cat([concat_sequence_features(models.encoder(chunk).float())
                      for chunk in pixels_seq.split(batch_size)])


def _time_ordered_rows(buf: FrameBuffer) -> torch.Tensor:
    return (buf.oldest + torch.arange(len(buf))) % buf.capacity


def _learner_rows(run: RunAnalysis) -> torch.Tensor:
    """Rows of ``B^TL`` collected by the learner (the newest ``env_steps``), oldest first; all
    rows when the learner has collected none."""
    order = _time_ordered_rows(run.buffers["target_learner"])
    k = min(run.env_steps, order.numel())
    return order[order.numel() - k:] if k > 0 else order


def source_expert_bank(run: RunAnalysis) -> dict:
    """Features of every ``B^SE`` frame (cached on ``run``), with their step and episode length."""
    if "se_bank" not in run._cache:
        data = run.buffers["source_expert"].data
        run._cache["se_bank"] = {
            "features": encode_frames(run.models, data["pixels"]),
            "step": data["step_count"].reshape(-1).long(),
            "episode_length": data["episode_length"].reshape(-1).long(),
        }
    return run._cache["se_bank"]


# -------------------------------------------------------------------------------------------
# Episodes
# -------------------------------------------------------------------------------------------
@dataclass
class Episode:
    """Contiguous rows of one episode in a :class:`FrameBuffer` (time order)."""

    buffer: FrameBuffer
    rows: torch.Tensor
    complete: bool
    description: str = ""

    def __len__(self) -> int:
        return int(self.rows.numel())


def buffer_episodes(buf: FrameBuffer, rows: torch.Tensor | None = None) -> list[Episode]:
    """Split time-ordered ``rows`` (default: the whole buffer, oldest first) into episodes.

    An episode starts where ``step_count`` is 0 or does not continue the previous row, and
    after a ``done`` row. It is ``complete`` when it starts at step 0 and its last row is done.
    """
    rows = _time_ordered_rows(buf) if rows is None else rows
    if rows.numel() == 0:
        return []
    data = buf._data
    step = data["step_count"].reshape(-1)[rows].long()
    done = data["done"].reshape(-1)[rows].bool()
    new = torch.ones_like(done)
    new[1:] = (step[1:] != step[:-1] + 1) | done[:-1]
    starts = torch.nonzero(new).reshape(-1).tolist() + [rows.numel()]
    out = []
    for a, b in zip(starts[:-1], starts[1:]):
        out.append(Episode(buf, rows[a:b], complete=bool(step[a] == 0 and done[b - 1])))
    return out


def select_episode(buf: FrameBuffer, which: str | int = "first", *, rows: torch.Tensor | None = None,
                   complete_only: bool = True, description: str = "") -> Episode | None:
    """The ``"first"`` / ``"newest"`` / ``k``-th episode of a buffer (complete ones only unless
    ``complete_only=False``); ``None`` when there is none."""
    eps = [e for e in buffer_episodes(buf, rows) if e.complete or not complete_only]
    if not eps:
        return None
    ep = eps[0] if which == "first" else eps[-1] if which == "newest" else eps[int(which) % len(eps)]
    ep.description = description
    return ep


def rollout_learner_episode(run: RunAnalysis, max_steps: int | None = None, seed: int | None = None) -> Episode:
    """Roll the checkpoint's SAC actor out deterministically in the target env (with pixels).

    ``max_steps`` defaults to the learner episode length; ``seed`` to the run's seed + 20,000
    (distinct from the training and evaluation envs).
    """
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from ..data.buffer import transitions_from_rollout
    from ..envs import make_env
    from ..modules.sac import init_lazy, make_sac_actor, make_sac_critic, make_sac_loss

    spec = ENV_SPECS[run.target]
    steps = int(max_steps or spec.expert_episode_length)
    env = make_env(run.target, seed=run.seed + 20_000 if seed is None else seed, episode=steps,
                   image_size=run.image_size)
    actor = make_sac_actor(spec.state_dim, env.action_spec)
    init_lazy(actor, spec.state_dim, env.action_spec)
    loss, _ = make_sac_loss(actor, make_sac_critic(spec.state_dim, spec.action_dim),
                            gamma=run.config.get("gamma", 0.99), tau=run.config.get("tau", 0.005))
    loss.load_state_dict(run.sac_state)  # the actor shares its parameters with the loss
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.rollout(steps, actor, break_when_any_done=True)
    env.close()
    rows = transitions_from_rollout(td)
    buf = FrameBuffer(capacity=rows.shape[0], data=rows)
    return Episode(buf, torch.arange(rows.shape[0]), complete=True,
                   description=f"deterministic rollout of the checkpoint's SAC actor ({rows.shape[0]} steps)")


def learner_episode(run: RunAnalysis, mode: str = "auto", rollout_steps: int | None = None) -> Episode:
    """The TL episode of the figures: ``"auto"``, ``"buffer"`` or ``"rollout"`` (module docstring)."""
    if mode not in ("auto", "buffer", "rollout"):
        raise ValueError(f"tl_episode must be 'auto', 'buffer' or 'rollout', got {mode!r}")
    if mode == "rollout":
        return rollout_learner_episode(run, rollout_steps)
    buf = run.buffers["target_learner"]
    ep = select_episode(buf, "newest", rows=_learner_rows(run),
                        description="newest complete learner episode in $B^{TL}$")
    if ep is not None:
        return ep
    if mode == "auto":
        log.info("no complete learner episode in B^TL: rolling out the SAC actor")
        return rollout_learner_episode(run, rollout_steps)
    ep = select_episode(buf, "newest", rows=_learner_rows(run), complete_only=False)
    warnings.warn("B^TL holds no complete learner episode: using the newest, incomplete one", stacklevel=2)
    ep.description = f"newest learner episode in $B^{{TL}}$ (incomplete: {len(ep)} steps)"
    return ep


def random_episode(run: RunAnalysis, which: str | int = "first") -> Episode:
    """A complete target-random (TR) episode of ``B^TR`` (the first one by default)."""
    buf = run.buffers["target_random"]
    ep = select_episode(buf, which, description="target random episode from $B^{TR}$")
    if ep is None:
        ep = select_episode(buf, which, complete_only=False, description="target random episode from $B^{TR}$")
    return ep


@torch.no_grad()
def episode_analysis(run: RunAnalysis, episode: Episode) -> dict:
    """Frames, features, labels and rewards along an episode of ``k`` transitions.

    Returns numpy arrays: ``steps`` (frame steps ``τ`` of ``o_τ``, ``k + 1``), ``frames``
    (uint8 ``[k+1, 3, H, W]``), ``features`` (``[k+1, D]``), ``frame_label`` = ``F_f(z_τ)``
    and ``seq_label`` = ``F_s(z_seq,τ)`` (``k + 1``), ``reward`` = ``R̂_t`` and
    ``true_reward`` = ``r_t`` (``k``, transition ``t`` ends at ``o_t+1``).
    """
    td = episode.buffer.gather(episode.rows)
    seqs = torch.cat([td["pixels_seq"], td["next", "pixels_seq"][-1:]])  # o_seq,0 .. o_seq,k
    models = run.models
    models.eval()
    per_frame = torch.cat([models.encoder(c).float() for c in seqs.split(256)])  # [k+1, L, D]
    frame_logit = models.label_frame(per_frame[:, -1])
    seq_logit = models.label_seq(concat_sequence_features(per_frame))
    if not run.use_frame_label:
        reward = diffil_reward(seq_logit[1:])
    elif run.frame_index == "current":
        reward = diffil_reward(seq_logit[1:], frame_logit[:-1])
    else:
        reward = diffil_reward(seq_logit[1:], frame_logit[1:])
    step0 = int(td["step_count"][0])
    return {
        "steps": np.arange(step0, step0 + len(episode) + 1),
        "frames": seqs[:, -1].numpy(),
        "features": per_frame[:, -1].numpy(),
        "frame_label": torch.sigmoid(frame_logit).reshape(-1).numpy(),
        "seq_label": torch.sigmoid(seq_logit).reshape(-1).numpy(),
        "reward": reward.reshape(-1).numpy(),
        "true_reward": td["next", "reward"].reshape(-1).float().numpy(),
    }


# -------------------------------------------------------------------------------------------
# Figures
# -------------------------------------------------------------------------------------------
def _plt():
    return pyplot()


def _save(fig, out: str | Path) -> Path:
    return save_figure(fig, out, dpi=FIGURE_DPI)


def _img(frame: np.ndarray) -> np.ndarray:
    return np.transpose(frame, (1, 2, 0))


def _cross_domain_nn_rate(features: torch.Tensor, groups: np.ndarray) -> float:
    """Fraction of target points (TR, TL) whose nearest other point is a source point (SE, SR)."""
    d = torch.cdist(features, features)
    d.fill_diagonal_(float("inf"))
    nn = d.argmin(1).numpy()
    is_source = np.isin(groups, ["source_expert", "source_random"])
    target = ~is_source
    return float(is_source[nn][target].mean()) if target.any() else float("nan")


def plot_tsne(run: RunAnalysis, out: str | Path, *, n_per_buffer: int = 400, perplexity: float = 30.0,
              n_iter: int = 1000, seed: int = 0) -> dict:
    """Paper Fig. 1: t-SNE of 4-frame sequence features (left) and per-frame features (right)
    of ``n_per_buffer`` random rows of each of ``B^SE, B^SR, B^TR, B^TL``.

    Both panels embed the same rows (the sequence ending at a row, and the row's frame).
    Returns a summary: the rows drawn, each embedding's KL divergence and the share of target
    points whose nearest neighbour in feature space is a source point (a domain-mixing
    score: near 0 when the domains separate, about the source share of the pool, here ~0.5,
    when they are indistinguishable).
    """
    plt = _plt()
    gen = torch.Generator().manual_seed(seed)
    frames, seqs, groups = [], [], []
    counts = {}
    for name in BUFFER_LABELS:
        buf = run.buffers[name]
        pool = _learner_rows(run) if name == "target_learner" else torch.arange(len(buf))
        idx = pool[torch.randperm(pool.numel(), generator=gen)[:n_per_buffer]]
        td = buf.gather(idx, keys=["pixels", "pixels_seq"])
        frames.append(encode_frames(run.models, td["pixels"]))
        seqs.append(encode_sequences(run.models, td["pixels_seq"]))
        groups += [name] * idx.numel()
        counts[name] = int(idx.numel())
    groups = np.array(groups)
    feats = {"sequence": torch.cat(seqs), "frame": torch.cat(frames)}
    fig, axes = plt.subplots(1, 2, figsize=(TSNE_SIZE[0] / FIGURE_DPI, TSNE_SIZE[1] / FIGURE_DPI))
    summary = {"n_points": counts, "perplexity": perplexity, "n_iter": n_iter, "seed": seed}
    panels = (("sequence", "(a) 4-frame sequence features $z_{seq,t}$"),
              ("frame", "(b) per-frame features $z_t$ (what DIFF-IL aligns)"))
    for ax, (kind, title) in zip(axes, panels):
        res = tsne(feats[kind], perplexity=perplexity, n_iter=n_iter, seed=seed)
        emb = res.embedding.numpy()
        mix = _cross_domain_nn_rate(feats[kind], groups)
        summary[kind] = {"kl_divergence": res.kl_divergence, "cross_domain_nn_rate": mix}
        for name, label in BUFFER_LABELS.items():
            m = groups == name
            ax.scatter(emb[m, 0], emb[m, 1], s=7, alpha=0.65, color=BUFFER_COLORS[name], label=label,
                       linewidths=0)
        ax.set_title(f"{title}\ntarget points with a source nearest neighbour: {100 * mix:.0f}%", fontsize=9)
        ax.set_xlabel("t-SNE dimension 1")
        ax.set_ylabel("t-SNE dimension 2")
        ax.legend(fontsize=7, markerscale=2, loc="best")
    fig.suptitle(f"{run.title}: t-SNE of encoder features, {n_per_buffer} random rows per buffer "
                 f"(perplexity {summary['perplexity']:g})", fontsize=9)
    fig.tight_layout()
    _save(fig, out)
    return summary


def _label_text(a: dict, i: int, with_reward: bool) -> str:
    txt = f"$F_f$={a['frame_label'][i]:.2f}  $F_s$={a['seq_label'][i]:.2f}"
    if with_reward and i > 0:
        txt += f"\n$\\hat R$={a['reward'][i - 1]:.2f}"
    return txt


def plot_image_mapping(run: RunAnalysis, out: str | Path, *, n_frames: int = 8, tl_episode: str = "auto",
                       rollout_steps: int | None = None, with_random: bool = True, episode: Episode | None = None) -> dict:
    """Paper Fig. 2 / Fig. 7: frames of a TL episode over time (middle row), above each the
    ``B^SE`` frame whose per-frame feature is nearest (Euclidean) to the TL frame's, and below
    a TR episode at evenly spaced steps; under every target frame its labels and reward.

    Returns the mapping: TL steps, matched SE rows with their step / episode length, distances.
    """
    plt = _plt()
    ep = episode or learner_episode(run, tl_episode, rollout_steps)
    a = episode_analysis(run, ep)
    pick = np.unique(np.linspace(0, len(a["steps"]) - 1, n_frames).round().astype(int))
    bank = source_expert_bank(run)
    q = torch.from_numpy(a["features"][pick])
    dist = torch.cdist(q, bank["features"])
    nearest = dist.argmin(1)
    se_pix = run.buffers["source_expert"].data["pixels"]
    rows = [("SE", "nearest source-\nexpert frame"), ("TL", "target learner\nframe")]
    r_ep = None
    if with_random:
        r_ep = random_episode(run)
        ra = episode_analysis(run, r_ep)
        rpick = np.unique(np.linspace(0, len(ra["steps"]) - 1, n_frames).round().astype(int))
        rows.append(("TR", "target random\nframe"))
    w, h = image_mapping_size(n_frames, with_random)
    fig, axes = plt.subplots(len(rows), n_frames, figsize=(w / FIGURE_DPI, h / FIGURE_DPI), squeeze=False)
    for ax in axes.flat:
        ax.set_xticks([]), ax.set_yticks([])
    for c in range(n_frames):
        if c < len(pick):
            i, j = pick[c], int(nearest[c])
            axes[0, c].imshow(_img(se_pix[j].numpy()), interpolation="nearest")
            axes[0, c].set_title(f"SE t={int(bank['step'][j])}/{int(bank['episode_length'][j])}", fontsize=7)
            axes[0, c].set_xlabel(f"feature dist {float(dist[c, j]):.2f}", fontsize=7)
            axes[1, c].imshow(_img(a["frames"][i]), interpolation="nearest")
            axes[1, c].set_title(f"TL t={int(a['steps'][i])}", fontsize=7)
            axes[1, c].set_xlabel(_label_text(a, i, True), fontsize=7)
        else:
            axes[0, c].axis("off"), axes[1, c].axis("off")
        if with_random:
            if c < len(rpick):
                i = rpick[c]
                axes[2, c].imshow(_img(ra["frames"][i]), interpolation="nearest")
                axes[2, c].set_title(f"TR t={int(ra['steps'][i])}", fontsize=7)
                axes[2, c].set_xlabel(_label_text(ra, i, True), fontsize=7)
            else:
                axes[2, c].axis("off")
    for r, (_, label) in enumerate(rows):
        axes[r, 0].set_ylabel(label, fontsize=8)
    fig.suptitle(f"{run.title}: image mapping\nTL: {ep.description}. Each SE frame is the $B^{{SE}}$ frame "
                 f"with the nearest encoder feature $z_t$; $F_f$, $F_s$: frame / sequence labels, "
                 f"$\\hat R$: reward of the step into this frame", fontsize=8)
    fig.tight_layout()
    _save(fig, out)
    return {
        "tl_episode": ep.description, "tl_steps": a["steps"][pick].tolist(),
        "se_rows": nearest.tolist(), "se_steps": bank["step"][nearest].tolist(),
        "se_episode_length": bank["episode_length"][nearest].tolist(),
        "feature_distance": dist.gather(1, nearest[:, None]).reshape(-1).tolist(),
        "tr_episode": r_ep.description if r_ep is not None else None,
    }


def _episode_summary(a: dict) -> dict:
    r, tr = a["reward"], a["true_reward"]
    corr = float(np.corrcoef(r, tr)[0, 1]) if len(r) > 2 and r.std() > 0 and tr.std() > 0 else float("nan")
    return {"steps": int(len(r)), "true_return": float(tr.sum()), "learned_return": float(r.sum()),
            "mean_frame_label": float(a["frame_label"].mean()), "mean_seq_label": float(a["seq_label"].mean()),
            "mean_reward": float(r.mean()), "reward_true_reward_corr": corr}


def plot_reward_analysis(run: RunAnalysis, out: str | Path, *, tl_episode: str = "auto",
                         rollout_steps: int | None = None, n_thumbs: int = 6, episode: Episode | None = None) -> dict:
    """Paper Fig. 7 / Appendix D: frame label, sequence label and reward along a TL episode
    (left) and a TR episode (right), with thumbnails of the frames and the true target
    reward (never used in training) for reference.

    Returns per-episode summaries (returns, mean labels, correlation of learned and true reward).
    """
    plt = _plt()
    from matplotlib.gridspec import GridSpec

    episodes = {"TL": episode or learner_episode(run, tl_episode, rollout_steps), "TR": random_episode(run)}
    fig = plt.figure(figsize=(REWARD_SIZE[0] / FIGURE_DPI, REWARD_SIZE[1] / FIGURE_DPI))
    gs = GridSpec(3, 2, figure=fig, height_ratios=[0.55, 1, 1], hspace=0.45, wspace=0.42)
    summary = {}
    names = {"TL": "target learner (TL)", "TR": "target random (TR)"}
    for col, (key, ep) in enumerate(episodes.items()):
        a = episode_analysis(run, ep)
        summary[key] = {"episode": ep.description, **_episode_summary(a)}
        steps = a["steps"]
        thumbs = gs[0, col].subgridspec(1, n_thumbs, wspace=0.05)
        pick = np.linspace(0, len(steps) - 1, n_thumbs).round().astype(int)
        for k, i in enumerate(pick):
            ax = fig.add_subplot(thumbs[0, k])
            ax.imshow(_img(a["frames"][i]), interpolation="nearest")
            ax.set_xticks([]), ax.set_yticks([])
            ax.set_xlabel(f"t={int(steps[i])}", fontsize=7)
            if k == 0:
                ax.set_title(f"{names[key]}: {ep.description}", fontsize=8, loc="left")
        ax1 = fig.add_subplot(gs[1, col])
        fl_style = "-" if run.use_frame_label else "--"
        fl_note = "" if run.use_frame_label else " (not used by this method)"
        ax1.plot(steps, a["frame_label"], fl_style, color="C0", lw=1.2, label=f"frame label $F_f(z_t)${fl_note}")
        ax1.plot(steps, a["seq_label"], color="C3", lw=1.2, label="sequence label $F_s(z_{seq,t})$")
        ax1.set_ylim(-0.03, 1.03)
        ax1.set_xlabel("episode step t (frame $o_t$)")
        ax1.set_ylabel("label (sigmoid output)")
        ax1.set_title(f"{names[key]}: labels along the episode", fontsize=9)
        ax1.legend(fontsize=7, loc="best")
        ax1.grid(alpha=0.3)
        ax2 = fig.add_subplot(gs[2, col], sharex=ax1)
        ax2.plot(steps[1:], a["reward"], color="C2", lw=1.2, label=r"DIFF-IL reward $\hat R_t$ (from $o_{t+1}$)")
        ax2.set_xlabel("episode step t+1")
        ax2.set_ylabel(r"learned reward $\hat R_t$")
        ax3 = ax2.twinx()
        ax3.plot(steps[1:], a["true_reward"], color="0.45", ls=":", lw=1.2,
                 label="true target reward $r_t$ (evaluation only)")
        ax3.set_ylabel("true target reward", color="0.35")
        s = summary[key]
        corr = s["reward_true_reward_corr"]
        corr = "n/a" if not math.isfinite(corr) else f"{corr:.2f}"
        ax2.set_title(f"{names[key]}: rewards (learned sum {s['learned_return']:.1f}, true return "
                      f"{s['true_return']:.1f}, correlation {corr})", fontsize=9)
        lines = ax2.get_legend_handles_labels()
        lines3 = ax3.get_legend_handles_labels()
        ax2.legend(lines[0] + lines3[0], lines[1] + lines3[1], fontsize=7, loc="best")
        ax2.grid(alpha=0.3)
    eq = r"$\hat R_t = -\log(1 - F_s \cdot F_f + \epsilon)$" if run.use_frame_label else \
        r"$\hat R_t = -\log(1 - F_s + \epsilon)$"
    fig.suptitle(f"{run.title}: reward analysis, {eq}", fontsize=9)
    fig.subplots_adjust(left=0.06, right=0.93, top=0.91, bottom=0.07)
    _save(fig, out)
    return summary


def json_safe(obj):
    """JSON-safe: NaN/inf -> None, numpy scalars -> Python."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj
