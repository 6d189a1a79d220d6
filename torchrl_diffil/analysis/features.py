"""Features, labels and rewards of a rebuilt run, for the figures.

Conventions:

* **Features.** ``z_t`` is the encoder output of frame ``o_t``; a sequence feature
  ``z_seq,t`` is the features of ``o_t-3 .. o_t`` concatenated (the library's single
  definition, :func:`~torchrl_diffil.modules.concat_sequence_features`).
* **Labels and reward along an episode** are indexed by the frame step ``τ`` (``o_τ``):
  ``F_f(z_τ)``, ``F_s(z_seq,τ)`` (sigmoids of the label nets' logits). The reward of
  transition ``t`` comes from the run's own reward transform
  (:meth:`~torchrl_diffil.transforms.DIFFILReward.rewards_from_features`, the path the
  trainer relabels ``B^TL`` with): ``F_s`` of the sequence ending at ``o_t+1`` and ``F_f`` of
  the frame the run's ``diffil.reward_frame_index`` names, so ``R̂_t`` is drawn at ``τ = t + 1``.
  For ``no_frame_label`` / ``seq_only`` runs the reward uses ``F_s`` only.
"""
from __future__ import annotations

import numpy as np
import torch

from ..modules import DIFFILModels, concat_sequence_features
from .episodes import Episode
from .runs import RunAnalysis

__all__ = ["encode_sequences", "source_expert_bank", "episode_analysis", "cross_domain_nn_rate",
           "nearest_buffer_shares", "SOURCE_BUFFERS"]

#: the buffers of the source domain (the others are the target's)
SOURCE_BUFFERS = ("source_expert", "source_random")


@torch.no_grad()
def encode_sequences(models: DIFFILModels, pixels_seq: torch.Tensor, batch_size: int = 256) -> torch.Tensor:
    """Sequence features ``[N, L*D]`` of uint8 frame sequences ``[N, L, 3, H, W]``."""
    models.eval()
    return torch.cat([concat_sequence_features(models.encoder(chunk).float())
                      for chunk in pixels_seq.split(batch_size)])


def source_expert_bank(run: RunAnalysis) -> dict:
    """Features of every ``B^SE`` frame (cached on ``run``), with their step and episode length."""
    if "se_bank" not in run.cache:
        data = run.buffers["source_expert"].data
        run.cache["se_bank"] = {
            "features": run.reward.encode_frames(data["pixels"]).float(),
            "step": data["step_count"].reshape(-1).long(),
            "episode_length": data["episode_length"].reshape(-1).long(),
        }
    return run.cache["se_bank"]


def _episode_frame_table(episode: Episode) -> tuple[torch.Tensor, torch.Tensor]:
    """The frames an episode of ``k`` transitions needs, each once, and where its sequences are.

    Returns ``(frames [M, 3, H, W], seq_at [k+1, L])``: ``seq_at[τ]`` indexes the frames of
    ``o_seq,τ`` (oldest first, so ``seq_at[τ, -1]`` is ``o_τ``) for ``τ = 0 .. k``. The table
    is the stored frames of the rows' sequences (``pixels``) and ``o_k``, the last row's
    ``next_pixels``; ``o_seq,k`` is ``o_seq,k-1`` shifted by ``o_k`` (as ``("next",
    "pixels_seq")`` is).
    """
    buf, rows = episode.buffer, episode.rows
    data = buf.data
    seq_rows = buf.sequence_indices(rows)  # [k, L] storage rows of o_seq,0 .. o_seq,k-1
    table_rows, inverse = torch.unique(seq_rows.reshape(-1), return_inverse=True)
    frames = torch.cat([data["pixels"][table_rows], data["next_pixels"][rows[-1:]]])
    seq_at = inverse.reshape(seq_rows.shape)
    last = torch.cat([seq_at[-1, 1:], torch.tensor([table_rows.numel()])])  # o_seq,k
    return frames, torch.cat([seq_at, last[None]])


@torch.no_grad()
def episode_analysis(run: RunAnalysis, episode: Episode) -> dict:
    """Frames, features, labels and rewards along an episode of ``k`` transitions.

    Returns numpy arrays: ``steps`` (frame steps ``τ`` of ``o_τ``, ``k + 1``), ``frames``
    (uint8 ``[k+1, 3, H, W]``), ``features`` (``[k+1, D]``), ``frame_label`` = ``F_f(z_τ)``
    and ``seq_label`` = ``F_s(z_seq,τ)`` (``k + 1``), ``reward`` = ``R̂_t`` and
    ``true_reward`` = ``r_t`` (``k``, transition ``t`` ends at ``o_t+1``).
    """
    frames, seq_at = _episode_frame_table(episode)
    frame_at = seq_at[:, -1]  # o_0 .. o_k
    models = run.models
    models.eval()
    feats = run.reward.encode_frames(frames).float()
    frame_logit = models.label_frame(feats[frame_at])
    seq_logit = models.label_seq(concat_sequence_features(feats[seq_at]))
    # transition t: the sequence ending at o_t+1; o_t for a run whose F_f sees the current frame
    reward = run.reward.rewards_from_features(feats, seq_at[1:], current_index=frame_at[:-1])
    data = episode.buffer.data
    step0 = int(data["step_count"].reshape(-1)[episode.rows[0]])
    return {
        "steps": np.arange(step0, step0 + len(episode) + 1),
        "frames": frames[frame_at].numpy(),
        "features": feats[frame_at].numpy(),
        "frame_label": torch.sigmoid(frame_logit).reshape(-1).numpy(),
        "seq_label": torch.sigmoid(seq_logit).reshape(-1).numpy(),
        "reward": reward.reshape(-1).numpy(),
        "true_reward": data["reward"][episode.rows].reshape(-1).float().numpy(),
    }


def _nearest(features: torch.Tensor, candidates: np.ndarray) -> np.ndarray:
    """Index of each point's nearest other point (Euclidean) among the ``candidates`` mask."""
    d = torch.cdist(features, features)
    d.fill_diagonal_(float("inf"))
    d[:, torch.as_tensor(~candidates)] = float("inf")
    return d.argmin(1).numpy()


def nearest_buffer_shares(features: torch.Tensor, groups: np.ndarray, among: tuple[str, ...] | None = None) -> dict:
    """For each buffer, the share of its points whose nearest other point (in feature space)
    lies in each buffer: ``{buffer: {neighbour buffer: share}}``, rows summing to 1.

    ``among`` restricts the neighbours to those buffers (e.g. :data:`SOURCE_BUFFERS`: does a
    target-learner frame land on the source expert's frames or on the source random ones?),
    and the rows to the other buffers' points.
    """
    names = list(dict.fromkeys(groups.tolist()))
    allowed = names if among is None else [n for n in names if n in among]
    nn = groups[_nearest(features, np.isin(groups, allowed))]
    rows = names if among is None else [n for n in names if n not in among]
    return {a: {b: float((nn[groups == a] == b).mean()) for b in allowed} for a in rows if allowed}


def cross_domain_nn_rate(features: torch.Tensor, groups: np.ndarray) -> float:
    """Fraction of target points (TR, TL) whose nearest other point (Euclidean, in feature
    space) is a source point (SE, SR): near 0 when the domains separate, about the source
    share of the points when they are indistinguishable. Independent of any embedding."""
    nn = _nearest(features, np.ones(len(groups), dtype=bool))
    is_source = np.isin(groups, SOURCE_BUFFERS)
    target = ~is_source
    return float(is_source[nn][target].mean()) if target.any() else float("nan")
