"""Episodes of a run's buffers, and the two episodes the figures draw.

* **The target-learner (TL) episode** (:func:`learner_episode`) is, by default
  (``mode="auto"``), the newest complete episode the learner collected into ``B^TL``; if the
  learner has not completed an episode yet (short runs), the SAC actor of the checkpoint is
  rolled out deterministically in the target env instead (``"rollout"``; ``"buffer"`` forces
  the buffer, taking the newest, possibly incomplete, episode).
* **The target-random (TR) episode** (:func:`random_episode`) is the first complete episode
  of ``B^TR``.
"""
from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass

import torch

from ..data import FrameBuffer
from ..envs import ENV_SPECS
from .runs import RunAnalysis, learner_rows, time_ordered_rows

__all__ = ["Episode", "buffer_episodes", "select_episode", "rollout_learner_episode", "learner_episode",
           "random_episode", "TL_EPISODE_MODES"]

log = logging.getLogger(__name__)

#: the choices of :func:`learner_episode` (and ``recipes/analyze.py --tl-episode``)
TL_EPISODE_MODES = ("auto", "buffer", "rollout")


@dataclass
class Episode:
    """Contiguous rows of one episode in a :class:`FrameBuffer` (time order)."""

    buffer: FrameBuffer
    rows: torch.Tensor
    complete: bool
    description: str = ""

    def __len__(self) -> int:
        return int(self.rows.numel())


def buffer_episodes(buf: FrameBuffer, rows: torch.Tensor | None = None) -> list[Episode]:
    """Split time-ordered ``rows`` (default: the whole buffer, oldest first) into episodes.

    An episode starts where ``step_count`` is 0 or does not continue the previous row, and
    after a ``done`` row. It is ``complete`` when it starts at step 0 and its last row is done.
    """
    rows = time_ordered_rows(buf) if rows is None else rows
    if rows.numel() == 0:
        return []
    data = buf.data
    step = data["step_count"].reshape(-1)[rows].long()
    done = data["done"].reshape(-1)[rows].bool()
    new = torch.ones_like(done)
    new[1:] = (step[1:] != step[:-1] + 1) | done[:-1]
    starts = torch.nonzero(new).reshape(-1).tolist() + [rows.numel()]
    return [Episode(buf, rows[a:b], complete=bool(step[a] == 0 and done[b - 1]))
            for a, b in zip(starts[:-1], starts[1:])]


def select_episode(buf: FrameBuffer, which: str | int = "first", *, rows: torch.Tensor | None = None,
                   complete_only: bool = True, description: str = "") -> Episode | None:
    """The ``"first"`` / ``"newest"`` / ``k``-th episode of a buffer (complete ones only unless
    ``complete_only=False``); ``None`` when there is none."""
    eps = [e for e in buffer_episodes(buf, rows) if e.complete or not complete_only]
    if not eps:
        return None
    ep = eps[0] if which == "first" else eps[-1] if which == "newest" else eps[int(which) % len(eps)]
    ep.description = description
    return ep


def rollout_learner_episode(run: RunAnalysis, max_steps: int | None = None, seed: int | None = None) -> Episode:
    """Roll the checkpoint's SAC actor out deterministically in the target env (with pixels).

    ``max_steps`` defaults to the learner episode length; ``seed`` to the run's ``analysis_env``
    seed stream (:mod:`~torchrl_diffil.trainers.seeds`: distinct from the training and evaluation envs).
    """
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from ..data.buffer import transitions_from_rollout
    from ..envs import make_env
    from ..modules.sac import make_sac_actor, make_sac_critic, make_sac_loss

    spec = ENV_SPECS[run.target]
    steps = int(max_steps or spec.expert_episode_length)
    from ..trainers.seeds import stream_seed

    env = make_env(run.target, seed=stream_seed(run.seed, "analysis_env") if seed is None else seed, episode=steps,
                   image_size=run.image_size, shifts=run.cfg.scenario.target_shifts)
    actor = make_sac_actor(spec.state_dim, env.action_spec)
    loss, _ = make_sac_loss(actor, make_sac_critic(spec.state_dim, spec.action_dim),
                            gamma=run.cfg.sac.gamma, tau=run.cfg.sac.tau)
    loss.load_state_dict(run.sac_state)  # the actor shares its parameters with the loss
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.rollout(steps, actor, break_when_any_done=True)
    env.close()
    rows = transitions_from_rollout(td)
    buf = FrameBuffer(capacity=rows.shape[0], data=rows)
    return Episode(buf, torch.arange(rows.shape[0]), complete=True,
                   description=f"deterministic rollout of the checkpoint's SAC actor ({rows.shape[0]} steps)")


def learner_episode(run: RunAnalysis, mode: str = "auto", rollout_steps: int | None = None) -> Episode:
    """The TL episode of the figures: ``"auto"``, ``"buffer"`` or ``"rollout"`` (module docstring)."""
    if mode not in TL_EPISODE_MODES:
        raise ValueError(f"tl_episode must be one of {', '.join(TL_EPISODE_MODES)}, got {mode!r}")
    if mode == "rollout":
        return rollout_learner_episode(run, rollout_steps)
    buf = run.buffers["target_learner"]
    ep = select_episode(buf, "newest", rows=learner_rows(run),
                        description="newest complete learner episode in $B^{TL}$")
    if ep is not None:
        return ep
    if mode == "auto":
        log.info("no complete learner episode in B^TL: rolling out the SAC actor")
        return rollout_learner_episode(run, rollout_steps)
    ep = select_episode(buf, "newest", rows=learner_rows(run), complete_only=False)
    warnings.warn("B^TL holds no complete learner episode: using the newest, incomplete one", stacklevel=2)
    ep.description = f"newest learner episode in $B^{{TL}}$ (incomplete: {len(ep)} steps)"
    return ep


def random_episode(run: RunAnalysis, which: str | int = "first") -> Episode:
    """A complete target-random (TR) episode of ``B^TR`` (the first one by default; an
    incomplete one when ``B^TR`` holds no complete episode)."""
    buf = run.buffers["target_random"]
    ep = select_episode(buf, which, description="target random episode from $B^{TR}$")
    if ep is None:
        ep = select_episode(buf, which, complete_only=False, description="target random episode from $B^{TR}$")
    return ep
