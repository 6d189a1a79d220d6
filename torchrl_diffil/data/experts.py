"""Source experts: shipped checkpoints (SAC) and scripted controllers, behind one loader.

``torchrl_diffil/experts/<env_id>.json`` records for every shipped expert how it was
obtained (``kind``: ``sac`` or ``scripted``), its training budget and its measured return
next to a random policy's. SAC weights sit beside it as ``<env_id>.pt`` and load with
``torch.load(weights_only=True)``.

Where SAC could not produce an expert that clearly solves its task within an affordable CPU
budget (DMC pendulum swing-up, a sparse-reward exploration failure:
docs/measurements.md#source-experts), the expert is a scripted controller that
does; its JSON says so.

A target env that ships no expert (acrobot: the paper uses it only as a target) can still ship
its random policy's return, the reference a run's "learned" bar and curve need:
``torchrl_diffil/experts/random/<env_id>.json`` (:data:`RANDOM_REFERENCES`, written by
``recipes/install_expert.py --random-only``). :func:`random_reference` reads an env's from its
expert's record first, so each env's random return has one home.

The markdown table of the shipped experts is rendered by
:func:`torchrl_diffil.analysis.paper.expert_table`.

Experts outside the package (a registered env's, or one you trained for a paper env that ships
none), never written into the installed package. The expert of an env is the first of:

1. the ``expert`` path it was registered with (:func:`~torchrl_diffil.envs.register_env`, the
   ``expert:`` key of an ``envs:`` entry): an ``actor.pt`` written by
   ``recipes/train_expert.py``, or the directory holding it;
2. the shipped one, ``torchrl_diffil/experts/<env_id>.json`` (+ ``.pt``);
3. in the directory ``$TORCHRL_DIFFIL_EXPERTS`` (:data:`EXPERTS_VARIABLE`):
   ``<env_id>.json`` (+ ``.pt``), laid out as the shipped ones, or ``<env_id>.pt``, or
   ``<env_id>/actor.pt`` (so ``TORCHRL_DIFFIL_EXPERTS=runs/expert`` finds what
   ``recipes/train_expert.py env=<env_id>`` writes by default).

A SAC expert found beside a ``training.json`` (what ``train_expert.py`` writes) reports that
record from :func:`expert_info`. :func:`expert_fingerprint` hashes the weights wherever they
lie (the same ``actor.pt`` anywhere has one fingerprint), so a dataset collected with another
expert is rebuilt (its manifest's ``policy_hash``).
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import torch
from tensordict.nn import TensorDictModuleBase
from torch import nn

from ..envs import ENV_SPECS, check_env_id, make_env, registered_env_ids, registered_expert
from ..modules.sac import DirectPolicy, deterministic_policy, make_sac_actor
from .serialization import safe_load

__all__ = ["EXPERTS_DIR", "EXPERTS_VARIABLE", "PendulumSwingUp", "load_expert", "load_expert_actor", "expert_info",
           "expert_fingerprint", "expert_weights", "RANDOM_REFERENCES", "random_reference"]

EXPERTS_DIR = Path(__file__).resolve().parent.parent / "experts"

#: random-policy returns of target envs that ship no expert, ``<env_id>.json`` (see the module docstring)
RANDOM_REFERENCES = EXPERTS_DIR / "random"

#: a directory of experts outside the package (see the module docstring)
EXPERTS_VARIABLE = "TORCHRL_DIFFIL_EXPERTS"


class PendulumSwingUp(nn.Module):
    """Energy-pumping swing-up with a PD balance near the top, for dm_control pendulum.

    Observation ``(cos th, sin th, th_dot)`` with ``th = 0`` upright. Far from the top the
    torque pushes along the velocity while the energy ``0.5 th_dot^2 + g cos th`` is below
    its upright value ``g`` (and brakes gently above it); within ``cos th > 0.8`` a PD law
    balances. Gains found by a small grid search (returns 685-936 over seeds 0-4).
    """

    def __init__(self, kp: float = 10.0, kd: float = 2.0, threshold: float = 0.8, g: float = 30.0):
        super().__init__()
        self.kp, self.kd, self.threshold, self.g = kp, kd, threshold, g

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        c, s, w = obs[..., 0], obs[..., 1], obs[..., 2]
        th = torch.atan2(s, c)
        balance = (-self.kp * th - self.kd * w).clamp(-1, 1)
        direction = torch.where(w.abs() > 1e-3, torch.sign(w), torch.ones_like(w))
        energy = 0.5 * w * w + self.g * c
        pump = torch.where(energy < self.g, direction, -0.5 * direction)
        return torch.where(c > self.threshold, balance, pump).unsqueeze(-1)


_SCRIPTED = {"pend": PendulumSwingUp}


def _user_info(weights: Path, source: str) -> dict:
    """The record of a SAC expert outside the package: its ``training.json`` (or
    ``<name>.json``) beside the weights when there is one."""
    info = {}
    for record in (weights.with_suffix(".json"), weights.parent / "training.json"):
        if record.is_file():
            info = json.loads(record.read_text())
            break
    return {**info, "kind": "sac", "weights": str(weights), "source": source}


def _in_dir(directory: Path, env_id: str, source: str) -> tuple[dict, Path | None] | None:
    """The expert of ``env_id`` in ``directory`` (the shipped layout first), or ``None``."""
    record = directory / f"{env_id}.json"
    if record.is_file():
        info = json.loads(record.read_text())
        return info, (directory / f"{env_id}.pt" if info.get("kind") == "sac" else None)
    for weights in (directory / f"{env_id}.pt", directory / env_id / "actor.pt"):
        if weights.is_file():
            return _user_info(weights, source), weights
    return None


def _find(env_id: str) -> tuple[dict, Path | None]:
    """``(record, SAC weights or None)`` of the expert of ``env_id``; a clear error when none."""
    env_id = check_env_id(env_id)
    registered = registered_expert(env_id)
    if registered is not None:
        weights = registered / "actor.pt" if registered.is_dir() else registered
        if not weights.is_file():
            raise FileNotFoundError(
                f"env {env_id!r} was registered with expert={str(registered)!r}, which does not exist. Train it "
                f"with `python recipes/train_expert.py env={env_id} envs=<your envs file> "
                f"out_dir={weights.parent}` (it writes actor.pt there).")
        return _user_info(weights, "registered"), weights
    found = _in_dir(EXPERTS_DIR, env_id, "shipped")
    user_dir = os.environ.get(EXPERTS_VARIABLE)
    if found is None and user_dir:
        found = _in_dir(Path(user_dir).expanduser(), env_id, EXPERTS_VARIABLE)
    if found is not None:
        return found
    shipped = sorted(p.stem for p in EXPERTS_DIR.glob("*.json"))
    where = (f"${EXPERTS_VARIABLE}={user_dir!r} holds no {env_id}.json, {env_id}.pt or {env_id}/actor.pt"
             if user_dir else f"${EXPERTS_VARIABLE} is unset")
    if env_id in registered_env_ids():
        raise FileNotFoundError(
            f"no expert for the registered env {env_id!r}: it was registered without an expert path and {where}. "
            f"Train one with `python recipes/train_expert.py env={env_id} envs=<your envs file>` and give its "
            f"actor.pt as the entry's `expert:` (or set {EXPERTS_VARIABLE}=runs/expert).")
    raise FileNotFoundError(
        f"no expert shipped for env {env_id!r} (looked for {EXPERTS_DIR / f'{env_id}.json'}; {where}); shipped "
        f"experts: {shipped}. Train one with `python recipes/train_expert.py env={env_id}` and install it with "
        f"`python recipes/install_expert.py --env {env_id} --from runs/expert/{env_id}`, or point "
        f"{EXPERTS_VARIABLE} at the directory holding {env_id}/actor.pt (e.g. runs/expert)."
    )


def expert_info(env_id: str) -> dict:
    """The record of the expert of ``env_id`` (see the module docstring for where it is looked
    up): a shipped expert's JSON; for one outside the package its ``training.json`` (if any)
    with ``kind``, ``weights`` (the path) and ``source`` (``"registered"`` or
    ``"TORCHRL_DIFFIL_EXPERTS"``). A clear ``FileNotFoundError`` when there is none."""
    return _find(env_id)[0]


def random_reference(env_id: str) -> dict | None:
    """``{"random_return_mean", "random_return_std", "eval_episodes", "episode_length", ...}`` of
    a uniform random policy on ``env_id``: its expert's record when an expert is found (the
    fields :func:`expert_info` returns), else its :data:`RANDOM_REFERENCES` entry; ``None`` when
    neither has one."""
    try:
        info = expert_info(env_id)
    except FileNotFoundError:
        info = None
    if info is not None and info.get("random_return_mean") is not None:
        return info
    record = RANDOM_REFERENCES / f"{check_env_id(env_id)}.json"
    if info is None and record.is_file():
        return json.loads(record.read_text())
    return None


def expert_weights(env_id: str) -> Path | None:
    """The SAC weights :func:`load_expert` loads for ``env_id`` (``None`` for a scripted expert)."""
    return _find(env_id)[1]


def expert_fingerprint(env_id: str) -> str:
    """A hash identifying the expert (its weights, or its scripted definition)."""
    info, weights = _find(env_id)
    h = hashlib.sha256(json.dumps({k: info.get(k) for k in ("kind", "controller", "params")}, sort_keys=True).encode())
    if info["kind"] == "sac":
        h.update(weights.read_bytes())
    return h.hexdigest()[:16]


def load_expert_actor(env_id: str, path: str | Path):
    """The SAC actor of ``env_id`` (:func:`~torchrl_diffil.modules.sac.make_sac_actor`) holding
    the weights at ``path`` (an ``actor.pt`` written by
    :func:`~torchrl_diffil.trainers.expert.train_sac_expert`, or a shipped ``<env_id>.pt``)."""
    env_id = check_env_id(env_id)
    action_spec = make_env(env_id, from_pixels=False).action_spec
    return make_sac_actor(ENV_SPECS[env_id].state_dim, action_spec, weights=safe_load(path))


def load_expert(env_id: str, deterministic: bool = True) -> TensorDictModuleBase:
    """The source expert of ``env_id`` as a tensordict policy ``observation -> action``.

    ``deterministic=True`` (how ``B^SE`` is collected): a SAC expert's mean action, as a
    plain module (:func:`~torchrl_diffil.modules.sac.deterministic_policy`: no distribution
    built per step, so cheaper than the ``ProbabilisticActor``, docs/measurements.md). ``deterministic=False`` returns the TorchRL
    ``ProbabilisticActor`` itself (stochastic under ``ExplorationType.RANDOM``).
    """
    info, weights = _find(env_id)
    if info["kind"] == "scripted":
        return DirectPolicy(_SCRIPTED[info["controller_env"]](**info.get("params", {})))
    if info["kind"] == "sac":
        actor = load_expert_actor(env_id, weights)
        return deterministic_policy(actor) if deterministic else actor
    raise ValueError(f"expert {env_id}: unknown kind {info['kind']!r}")
