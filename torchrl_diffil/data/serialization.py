"""Saving and loading tensors safely: atomic checkpoint writes, weights-only loads, TensorDict state.

Shared by the data layer (buffers, shipped experts) and the training loops above it
(:mod:`torchrl_diffil.trainers.common` re-exports these names).
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import torch
from tensordict import TensorDict

__all__ = ["atomic_save", "safe_load", "td_from_state"]


def atomic_save(obj, path: str | Path) -> Path:
    """``torch.save`` to a temp file in the same directory, then rename: a kill mid-write never
    leaves a corrupt file at ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as err:  # full disk, permissions: name the file we could not write
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise OSError(err.errno, f"could not write checkpoint {path}: {err.strerror or err}") from err
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def safe_load(path: str | Path, map_location="cpu"):
    """``torch.load(weights_only=True)``; a file that is not one of ours fails with its path named."""
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # pickle/zip errors differ across torch versions
        raise ValueError(f"cannot load {path}: not a valid torchrl_diffil checkpoint ({err})") from err


def td_from_state(d: dict) -> TensorDict:
    """Rebuild a TensorDict saved as ``td.to_dict()`` (batch = the leading dim of its tensors)."""
    first = d
    while isinstance(first, dict):
        first = next(iter(first.values()))
    return TensorDict(d, batch_size=[first.shape[0]])
