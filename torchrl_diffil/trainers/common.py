"""Pieces every training loop shares: evaluation, atomic checkpoints, seeding, RNG state."""
from __future__ import annotations

import os
import random
import tempfile
from pathlib import Path

import numpy as np
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

__all__ = ["adam", "td_from_state", "evaluate_policy", "atomic_save", "safe_load", "seed_everything", "rng_state", "set_rng_state"]


def adam(params, lr: float) -> torch.optim.Adam:
    """Adam with the fused kernel (one kernel per step instead of a Python loop over the
    parameters; on CPU torch otherwise picks the per-tensor loop, ~15% of a SAC update here).
    Same update rule; results differ from the loop only by float rounding."""
    return torch.optim.Adam(params, lr=lr, fused=True)


@torch.no_grad()
def evaluate_policy(env, policy, episodes: int, max_steps: int) -> list[float]:
    """Returns of ``episodes`` deterministic episodes (true env reward, summed)."""
    returns = []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            td = env.rollout(max_steps, policy, break_when_any_done=True)
            returns.append(float(td["next", "reward"].sum()))
    return returns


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


def td_from_state(d: dict):
    """Rebuild a TensorDict saved as ``td.to_dict()`` (batch = the leading dim of its tensors)."""
    from tensordict import TensorDict

    first = d
    while isinstance(first, dict):
        first = next(iter(first.values()))
    return TensorDict(d, batch_size=[first.shape[0]])


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def rng_state() -> dict:
    """Torch / numpy / python RNG states as tensors (loadable with ``weights_only=True``)."""
    np_state = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "numpy_keys": torch.from_numpy(np_state[1].astype(np.int64)),
        "numpy_pos": torch.tensor([np_state[2], np_state[3]], dtype=torch.int64),
        "numpy_gauss": torch.tensor(np_state[4], dtype=torch.float64),
        "python": torch.tensor(random.getstate()[1], dtype=torch.int64),
    }


def set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    pos, has_gauss = state["numpy_pos"].tolist()
    np.random.set_state(("MT19937", state["numpy_keys"].numpy().astype(np.uint32), pos, has_gauss,
                         float(state["numpy_gauss"])))
    random.setstate((3, tuple(int(x) for x in state["python"].tolist()), None))
