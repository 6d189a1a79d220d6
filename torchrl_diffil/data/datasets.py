"""The offline pixel datasets ``B^SE``, ``B^SR``, ``B^TR`` (paper Appendix B.1).

Each dataset is a directory holding a memmapped TensorDict of :data:`TRANSITION_KEYS` rows
(frames stored once as uint8, with state, action, true reward, done flags, step index and
episode length) and a ``manifest.json``::

    {"format": 1, "env_id": "cs", "policy": "expert", "policy_hash": "...", "seed": 0,
     "size": 50000, "image_size": 32, "episode_length": 1000, "code_version": "0.1.0",
     "shifts": null,
     "checksum": "<sha256 of every stored tensor>", "frames_per_s": ...}

:func:`load_or_build_dataset` reuses a valid dataset, rebuilds one whose manifest does not
match the request (other env, policy, expert, seed, size, image size, visual shifts or code
version), and
never uses a corrupt or truncated one silently: it warns, naming the problem, and rebuilds.
Data directory: ``$TORCHRL_DIFFIL_DATA`` or ``~/.cache/torchrl_diffil/datasets``, or the
``data_dir`` argument.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import shutil
import time
import warnings
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm import tqdm

from .. import __version__
from ..envs import ENV_SPECS, check_env_id, make_env, registered_description, render_revision
from ..transforms.shifts import canonical_shifts
from .buffer import TRANSITION_KEYS, FrameBuffer, transitions_from_rollout

__all__ = ["default_data_dir", "dataset_checksum", "locked", "collect_transitions", "save_dataset", "load_dataset", "load_or_build_dataset",
           "DatasetError", "FORMAT_VERSION"]

log = logging.getLogger(__name__)
FORMAT_VERSION = 1


class DatasetError(RuntimeError):
    """A dataset on disk is missing, truncated, corrupt or not the one requested."""


def default_data_dir() -> Path:
    return Path(os.environ.get("TORCHRL_DIFFIL_DATA", Path.home() / ".cache" / "torchrl_diffil" / "datasets"))


@torch.no_grad()
def collect_transitions(env_id: str, policy, size: int, *, episode: str = "expert", seed: int = 0,
                        image_size: int | None = None, progress: bool = True, desc: str = "",
                        shifts=None, whole_episodes: bool = True) -> TensorDict:
    """Roll out ``policy`` (``None``: uniform random actions) for ``size`` transitions.

    Whole episodes of the table's length for ``episode`` (``"expert"`` or ``"random"``)
    are collected; the last one is cut to reach exactly ``size`` rows, keeping its true
    ``episode_length`` (so the time label ``t/H`` stays right). Expert policies act
    deterministically (the mean action of a SAC expert). ``shifts``: the visual shifts of the
    rendered frames (:func:`~torchrl_diffil.envs.make_env`). ``whole_episodes=False`` stops the
    last episode at the last row kept (the same rows; its ``episode_length`` is then the rows
    seen): for rows that carry no time label, such as ``B^TL``'s.
    """
    env = make_env(env_id, seed=seed, episode=episode, image_size=image_size, shifts=shifts)
    H = ENV_SPECS[env_id].episode_length(episode)
    if policy is None:
        from ..modules.sac import make_random_policy

        policy = make_random_policy(env.action_spec)
    torch.manual_seed(seed)
    chunks, n = [], 0
    bar = tqdm(total=size, disable=not progress, desc=desc or f"{env_id} {episode}", unit="frame")
    t0 = time.time()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        while n < size:
            td = env.rollout(H if whole_episodes else min(H, size - n), policy, break_when_any_done=True)
            rows = transitions_from_rollout(td)
            chunks.append(rows)
            n += rows.shape[0]
            bar.update(min(rows.shape[0], size - bar.n))
    bar.close()
    env.close()
    data = torch.cat(chunks)[:size]
    fps = size / max(time.time() - t0, 1e-9)
    log.info("collected %d frames of %s (%s) at %.0f frames/s", size, env_id, episode, fps)
    return data


def dataset_checksum(data: TensorDict) -> str:
    """SHA-256 of a dataset's transition entries (its manifest's ``checksum``): what identifies
    the data a derived artefact (e.g. a pre-trained D3IL feature model) was made from."""
    h = hashlib.sha256()
    for key in TRANSITION_KEYS:
        t = data[key].contiguous()
        h.update(key.encode())
        h.update(t.numpy().tobytes() if t.dtype != torch.bool else t.to(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def save_dataset(data: TensorDict, path: str | Path, manifest: dict) -> Path:
    """Write ``data`` memmapped under ``path`` and its manifest last (so a killed write leaves
    no manifest and is never mistaken for a complete dataset)."""
    path = Path(path)
    if path.exists():
        shutil.rmtree(path)
    tmp = path.with_name(path.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    data.select(*TRANSITION_KEYS).memmap(tmp / "data")
    manifest = {**manifest, "format": FORMAT_VERSION, "size": int(data.shape[0]), "checksum": dataset_checksum(data)}
    (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2))
    os.replace(tmp, path)
    return path


def load_dataset(path: str | Path, expect: dict | None = None, verify: bool = True) -> TensorDict:
    """Load a dataset; raise :class:`DatasetError` naming the problem when it is missing,
    truncated, corrupt, or its manifest differs from ``expect``."""
    path = Path(path)
    mf = path / "manifest.json"
    if not mf.exists():
        raise DatasetError(f"{path}: no manifest.json (missing or incomplete dataset)")
    try:
        manifest = json.loads(mf.read_text())
    except json.JSONDecodeError as err:
        raise DatasetError(f"{path}: manifest.json is corrupt ({err})") from err
    for key, value in (expect or {}).items():
        if manifest.get(key) != value:
            raise DatasetError(f"{path}: manifest mismatch on {key!r}: stored {manifest.get(key)!r}, requested {value!r}")
    try:
        data = TensorDict.load_memmap(path / "data")
    except Exception as err:  # truncated or missing memmap files
        raise DatasetError(f"{path}: cannot read the stored tensors ({err})") from err
    if data.shape[0] != manifest["size"]:
        raise DatasetError(f"{path}: {data.shape[0]} rows stored, manifest says {manifest['size']}")
    if verify and dataset_checksum(data) != manifest["checksum"]:
        raise DatasetError(f"{path}: checksum mismatch (the stored data were modified or are corrupt)")
    return data


def load_or_build_dataset(env_id: str, policy_name: str, *, size: int = 50_000, seed: int = 0,
                          image_size: int | None = None, data_dir: str | Path | None = None,
                          progress: bool = True, shifts=None) -> FrameBuffer:
    """A static dataset as a :class:`FrameBuffer`, collected if needed.

    Args:
        env_id: the env to collect in.
        policy_name: ``"expert"`` (the shipped source expert of ``env_id``, episodes of the
            expert length) or ``"random"`` (uniform actions, random episode length).
        shifts: visual shifts of the frames (:mod:`torchrl_diffil.transforms.shifts`). The
            manifest records them in canonical form and the directory name carries their
            hash, so a shifted dataset is never mistaken for the plain one (a stored manifest
            with other shifts is rejected and rebuilt).
    """
    from .experts import expert_fingerprint

    env_id = check_env_id(env_id)
    if policy_name not in ("expert", "random"):
        raise ValueError(f"policy_name must be 'expert' or 'random', got {policy_name!r}")
    if size <= 0:
        raise ValueError(f"dataset size must be positive, got {size}")
    image_size = image_size or ENV_SPECS[env_id].image_size
    shifts = canonical_shifts(shifts)
    expect = {
        "env_id": env_id, "policy": policy_name, "seed": seed, "size": size, "image_size": image_size,
        "policy_hash": expert_fingerprint(env_id) if policy_name == "expert" else "uniform",
        "episode_length": ENV_SPECS[env_id].episode_length(policy_name), "code_version": __version__,
    }
    # plain datasets: no "shifts" in their manifest (null), so a shifted one never passes for them
    expect["shifts"] = shifts or None
    # a registered env: what it renders and simulates (another camera under the same id is
    # another dataset); null for the paper's envs, whose manifests stay as they were
    expect["env_description"] = registered_description(env_id)
    # a paper env whose rendering changed: its older datasets fail this key and keep their name
    revision = render_revision(env_id)
    if revision > 1:
        expect["render_revision"] = revision
    name = f"{env_id}_{policy_name}_{size}_s{seed}_{image_size}px" + (f"_r{revision}" if revision > 1 else "")
    if shifts:
        name += "_shift" + hashlib.sha256(json.dumps(shifts, sort_keys=True).encode()).hexdigest()[:10]
    if expect["env_description"] is not None:
        name += "_env" + hashlib.sha256(expect["env_description"].encode()).hexdigest()[:10]
    root = Path(data_dir) if data_dir is not None else default_data_dir()
    path = root / name
    root.mkdir(parents=True, exist_ok=True)
    # Jobs of a sweep share datasets: one builds, the others wait and then reuse it.
    with locked(root / f".{path.name}.lock"):
        return _load_or_build(path, env_id, policy_name, size, seed, image_size, expect, progress, shifts)


@contextlib.contextmanager
def locked(lock_path: Path, waiting=None):
    """An exclusive ``flock`` on ``lock_path`` for the block: jobs sharing a cache build an entry
    once. ``waiting()`` is called first when another job holds the lock (e.g. to say so)."""
    import fcntl

    with open(lock_path, "w") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if waiting is not None:
                waiting()
            fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _load_or_build(path, env_id, policy_name, size, seed, image_size, expect, progress, shifts) -> FrameBuffer:
    from .experts import load_expert

    if path.exists():
        try:
            return FrameBuffer(data=load_dataset(path, expect))
        except DatasetError as err:
            warnings.warn(f"dataset not reusable, rebuilding it: {err}", stacklevel=2)
    policy = load_expert(env_id) if policy_name == "expert" else None
    t0 = time.time()
    data = collect_transitions(env_id, policy, size, episode=policy_name, seed=seed, image_size=image_size,
                               progress=progress, desc=f"B {env_id} {policy_name}", shifts=shifts)
    expect["frames_per_s"] = size / max(time.time() - t0, 1e-9)
    expect["mean_episode_return"] = _mean_episode_return(data)
    save_dataset(data, path, expect)
    return FrameBuffer(data=load_dataset(path, verify=False))


def _mean_episode_return(data: TensorDict) -> float:
    step = data["step_count"].reshape(-1)
    ep = torch.cumsum((step == 0).long(), 0)
    sums = torch.zeros(int(ep.max()) + 1).index_add_(0, ep, data["reward"].reshape(-1))
    return float(sums[1:].mean())
