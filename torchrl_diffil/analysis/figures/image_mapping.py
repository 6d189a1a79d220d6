"""Paper Fig. 2 / Fig. 7: what the learner's frames map to in the source expert's data."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..episodes import Episode, learner_episode, random_episode
from ..features import episode_analysis, source_expert_bank
from ..plotting import figure_factory
from ..runs import RunAnalysis
from ._style import FIGURE_DPI, as_image, save

__all__ = ["plot_image_mapping", "image_mapping_size", "label_text"]


def image_mapping_size(n_frames: int, with_random: bool = True) -> tuple[int, int]:
    """Pixel size ``(width, height)`` of :func:`plot_image_mapping`'s PNG."""
    rows = 3 if with_random else 2
    return 120 + 135 * n_frames, 90 + 185 * rows


def label_text(a: dict, i: int, with_reward: bool) -> str:
    """The caption under frame ``i`` of an :func:`episode_analysis`: its labels and the
    reward of the step into it."""
    txt = f"$F_f$={a['frame_label'][i]:.2f}  $F_s$={a['seq_label'][i]:.2f}"
    if with_reward and i > 0:
        txt += f"\n$\\hat R$={a['reward'][i - 1]:.2f}"
    return txt


def plot_image_mapping(run: RunAnalysis, out: str | Path, *, n_frames: int = 8, tl_episode: str = "auto",
                       rollout_steps: int | None = None, with_random: bool = True,
                       episode: Episode | None = None) -> dict:
    """Frames of a TL episode over time (middle row), above each the ``B^SE`` frame whose
    per-frame feature is nearest (Euclidean) to the TL frame's, and below a TR episode at
    evenly spaced steps; under every target frame its labels and reward.

    ``episode`` (default: :func:`~torchrl_diffil.analysis.episodes.learner_episode` with
    ``tl_episode`` and ``rollout_steps``) is the TL episode. Returns the mapping: TL steps,
    matched SE rows with their step / episode length, distances.
    """
    plt = figure_factory()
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
            axes[0, c].imshow(as_image(se_pix[j].numpy()), interpolation="nearest")
            axes[0, c].set_title(f"SE t={int(bank['step'][j])}/{int(bank['episode_length'][j])}", fontsize=7)
            axes[0, c].set_xlabel(f"feature dist {float(dist[c, j]):.2f}", fontsize=7)
            axes[1, c].imshow(as_image(a["frames"][i]), interpolation="nearest")
            axes[1, c].set_title(f"TL t={int(a['steps'][i])}", fontsize=7)
            axes[1, c].set_xlabel(label_text(a, i, True), fontsize=7)
        else:
            axes[0, c].axis("off"), axes[1, c].axis("off")
        if with_random:
            if c < len(rpick):
                i = rpick[c]
                axes[2, c].imshow(as_image(ra["frames"][i]), interpolation="nearest")
                axes[2, c].set_title(f"TR t={int(ra['steps'][i])}", fontsize=7)
                axes[2, c].set_xlabel(label_text(ra, i, True), fontsize=7)
            else:
                axes[2, c].axis("off")
    for r, (_, label) in enumerate(rows):
        axes[r, 0].set_ylabel(label, fontsize=8)
    fig.suptitle(f"{run.title}: image mapping\nTL: {ep.description}. Each SE frame is the $B^{{SE}}$ frame "
                 f"with the nearest encoder feature $z_t$; $F_f$, $F_s$: frame / sequence labels, "
                 f"$\\hat R$: reward of the step into this frame", fontsize=8)
    fig.tight_layout()
    save(fig, out)
    return {
        "tl_episode": ep.description, "tl_steps": a["steps"][pick].tolist(),
        "se_rows": nearest.tolist(), "se_steps": bank["step"][nearest].tolist(),
        "se_episode_length": bank["episode_length"][nearest].tolist(),
        "feature_distance": dist.gather(1, nearest[:, None]).reshape(-1).tolist(),
        "tr_episode": r_ep.description if r_ep is not None else None,
    }
