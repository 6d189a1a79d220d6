"""Source experts: shipped checkpoints (SAC) and scripted controllers, behind one loader.

``torchrl_diffil/experts/<env_id>.json`` records for every shipped expert how it was
obtained (``kind``: ``sac`` or ``scripted``), its training budget and its measured return
next to a random policy's. SAC weights sit beside it as ``<env_id>.pt`` and load with
``torch.load(weights_only=True)``.

Where SAC could not produce an expert that clearly solves its task within an affordable CPU
budget (DMC pendulum swing-up, a sparse-reward exploration failure:
docs/measurements.md#source-experts), the expert is a scripted controller that
does; its JSON says so.

The markdown table of the shipped experts is rendered by
:func:`torchrl_diffil.analysis.paper.expert_table`.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch
from tensordict.nn import TensorDictModuleBase
from torch import nn

from ..envs import ENV_SPECS, check_env_id, make_env
from ..modules.sac import DirectPolicy, deterministic_policy, make_sac_actor
from .serialization import safe_load

__all__ = ["EXPERTS_DIR", "PendulumSwingUp", "load_expert", "load_expert_actor", "expert_info", "expert_fingerprint"]

EXPERTS_DIR = Path(__file__).resolve().parent.parent / "experts"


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


def expert_info(env_id: str) -> dict:
    """The JSON record of the shipped expert of ``env_id``; a clear error when none ships."""
    env_id = check_env_id(env_id)
    path = EXPERTS_DIR / f"{env_id}.json"
    if not path.exists():
        shipped = sorted(p.stem for p in EXPERTS_DIR.glob("*.json"))
        raise FileNotFoundError(
            f"no expert shipped for env {env_id!r} (looked for {path}); shipped experts: {shipped}. "
            f"Train one with `python recipes/train_expert.py env={env_id}` and install it with "
            f"`python recipes/install_expert.py --env {env_id} --from runs/expert/{env_id}`."
        )
    return json.loads(path.read_text())


def expert_fingerprint(env_id: str) -> str:
    """A hash identifying the expert (its weights, or its scripted definition)."""
    info = expert_info(env_id)
    h = hashlib.sha256(json.dumps({k: info.get(k) for k in ("kind", "controller", "params")}, sort_keys=True).encode())
    weights = EXPERTS_DIR / f"{env_id}.pt"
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
    info = expert_info(env_id)
    if info["kind"] == "scripted":
        return DirectPolicy(_SCRIPTED[info["controller_env"]](**info.get("params", {})))
    if info["kind"] == "sac":
        actor = load_expert_actor(env_id, EXPERTS_DIR / f"{env_id}.pt")
        return deterministic_policy(actor) if deterministic else actor
    raise ValueError(f"expert {env_id}: unknown kind {info['kind']!r}")
