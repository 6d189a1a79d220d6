"""Paper Fig. 1: t-SNE of the encoder's features of the four buffers.

The TL points are drawn from the rows the learner collected (the newest ``env_steps`` rows
of ``B^TL``), not from its random initial fill (when there are any). Needs scikit-learn
(the ``analysis`` extra, :mod:`torchrl_diffil.analysis.tsne`).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..common import BUFFER_COLORS, BUFFER_LABELS
from ..features import SOURCE_BUFFERS, cross_domain_nn_rate, encode_sequences, nearest_buffer_shares
from ..plotting import figure_factory
from ..runs import RunAnalysis, learner_rows
from ..tsne import require_sklearn, tsne
from ._style import FIGURE_DPI, save

__all__ = ["plot_tsne", "TSNE_SIZE"]

#: pixel size (width, height) of the PNG
TSNE_SIZE = (1200, 560)


def plot_tsne(run: RunAnalysis, out: str | Path, *, n_per_buffer: int = 400, perplexity: float = 30.0,
              n_iter: int = 1000, seed: int = 0) -> dict:
    """t-SNE of 4-frame sequence features (left) and per-frame features (right) of
    ``n_per_buffer`` random rows of each of ``B^SE, B^SR, B^TR, B^TL``.

    Both panels embed the same rows (the sequence ending at a row, and the row's frame).
    Returns a summary: the rows drawn, each embedding's KL divergence and the share of target
    points whose nearest neighbour in feature space is a source point
    (:func:`~torchrl_diffil.analysis.features.cross_domain_nn_rate`, computed on the features,
    not on the embedding), and per buffer pair the share of each buffer's points whose nearest
    neighbour is in each buffer, among all points and among the source's only
    (:func:`~torchrl_diffil.analysis.features.nearest_buffer_shares`): the paper's one-to-one
    mapping puts TL frames beside SE frames and TR frames beside SR frames.
    """
    require_sklearn()  # before any encoding: a missing extra fails at once
    plt = figure_factory()
    gen = torch.Generator().manual_seed(seed)
    frames, seqs, groups = [], [], []
    counts = {}
    for name in BUFFER_LABELS:
        buf = run.buffers[name]
        pool = learner_rows(run) if name == "target_learner" else torch.arange(len(buf))
        idx = pool[torch.randperm(pool.numel(), generator=gen)[:n_per_buffer]]
        td = buf.gather(idx, keys=["pixels", "pixels_seq"])
        frames.append(run.reward.encode_frames(td["pixels"]).float())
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
        mix = cross_domain_nn_rate(feats[kind], groups)
        summary[kind] = {"kl_divergence": res.kl_divergence, "cross_domain_nn_rate": mix,
                         "nearest_buffer_shares": nearest_buffer_shares(feats[kind], groups),
                         "nearest_source_buffer_shares": nearest_buffer_shares(feats[kind], groups, SOURCE_BUFFERS)}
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
    save(fig, out)
    return summary
