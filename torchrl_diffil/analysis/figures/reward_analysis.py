"""Paper Fig. 7 / Appendix D: frame label, sequence label and reward along an episode."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..episodes import Episode, learner_episode, random_episode
from ..features import episode_analysis
from ..plotting import figure_factory
from ..runs import RunAnalysis
from ._style import FIGURE_DPI, as_image, save

__all__ = ["plot_reward_analysis", "episode_summary", "REWARD_SIZE"]

#: pixel size (width, height) of the PNG
REWARD_SIZE = (1300, 780)


def episode_summary(a: dict) -> dict:
    """Returns, mean labels and the correlation of learned and true reward of an
    :func:`~torchrl_diffil.analysis.features.episode_analysis` (NaN when undefined)."""
    r, tr = a["reward"], a["true_reward"]
    corr = float(np.corrcoef(r, tr)[0, 1]) if len(r) > 2 and r.std() > 0 and tr.std() > 0 else float("nan")
    return {"steps": int(len(r)), "true_return": float(tr.sum()), "learned_return": float(r.sum()),
            "mean_frame_label": float(a["frame_label"].mean()), "mean_seq_label": float(a["seq_label"].mean()),
            "mean_reward": float(r.mean()), "reward_true_reward_corr": corr}


def plot_reward_analysis(run: RunAnalysis, out: str | Path, *, tl_episode: str = "auto",
                         rollout_steps: int | None = None, n_thumbs: int = 6, episode: Episode | None = None) -> dict:
    """Frame label, sequence label and reward along a TL episode (left) and a TR episode
    (right), with thumbnails of the frames and the true target reward (never used in
    training) for reference. For runs whose reward does not use ``F_f`` the (untrained) frame
    label is drawn dashed.

    Returns per-episode summaries (:func:`episode_summary`).
    """
    plt = figure_factory()
    from matplotlib.gridspec import GridSpec

    episodes = {"TL": episode or learner_episode(run, tl_episode, rollout_steps), "TR": random_episode(run)}
    fig = plt.figure(figsize=(REWARD_SIZE[0] / FIGURE_DPI, REWARD_SIZE[1] / FIGURE_DPI))
    gs = GridSpec(3, 2, figure=fig, height_ratios=[0.55, 1, 1], hspace=0.45, wspace=0.42)
    summary = {}
    names = {"TL": "target learner (TL)", "TR": "target random (TR)"}
    for col, (key, ep) in enumerate(episodes.items()):
        a = episode_analysis(run, ep)
        summary[key] = {"episode": ep.description, **episode_summary(a)}
        steps = a["steps"]
        thumbs = gs[0, col].subgridspec(1, n_thumbs, wspace=0.05)
        pick = np.linspace(0, len(steps) - 1, n_thumbs).round().astype(int)
        for k, i in enumerate(pick):
            ax = fig.add_subplot(thumbs[0, k])
            ax.imshow(as_image(a["frames"][i]), interpolation="nearest")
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
    save(fig, out)
    return summary
