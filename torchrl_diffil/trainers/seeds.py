"""The named random streams of a run: every seed a run uses is its ``seed`` plus one offset of
this table, so the streams' seeds are read in one place and a new stream is one line here.

A run draws from these streams and nothing else: turning a diagnostic on or off, or resuming
from a checkpoint, leaves every other stream's draws unchanged (tested).
"""
from __future__ import annotations

import torch

__all__ = ["SEED_STREAMS", "stream_seed", "stream_generator"]

#: stream name -> offset from the run's seed
SEED_STREAMS = {
    # the global torch / numpy / python RNGs at start-up: network initialisation, GP interpolation,
    # SAC's action noise (re-seeded after the datasets are built, so a cached dataset changes nothing)
    "global": 0,
    # rows of every training batch: model steps, SAC updates (torch.Generator)
    "batches": 0,
    # the initial random transitions of B^TL
    "target_learner_init": 1,
    # the diagnostic batches of the health check (torch.Generator)
    "diagnostics": 7,
    # the batches the label nets' BatchNorm statistics are recalibrated on (torch.Generator)
    "recalibration": 8,
    # the learner's pixel env (its shifts' noise; plus the epoch at each collector start)
    "learner_env": 1000,
    # the state-only evaluation env (plus the epoch at each evaluation)
    "eval_env": 10_000,
    # episodes the analysis rolls out of a finished run (analysis.episodes)
    "analysis_env": 20_000,
}


def stream_seed(seed: int, stream: str, offset: int = 0) -> int:
    """The seed of ``stream`` in a run of seed ``seed`` (``offset``: e.g. the epoch)."""
    if stream not in SEED_STREAMS:
        raise KeyError(f"unknown seed stream {stream!r}; valid: {', '.join(SEED_STREAMS)}")
    return seed + SEED_STREAMS[stream] + offset


def stream_generator(seed: int, stream: str) -> torch.Generator:
    """A CPU ``torch.Generator`` seeded for ``stream``."""
    return torch.Generator().manual_seed(stream_seed(seed, stream))
