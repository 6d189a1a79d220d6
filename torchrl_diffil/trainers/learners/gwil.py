"""``gwil``: Gromov-Wasserstein imitation (Fickinger et al., ICLR 2022; code
``facebookresearch/gwil``) as an :class:`~.base.ImitationLearner`.

GWIL learns no network and takes no model steps. Each learner episode stored in ``B^TL`` is
compared with one expert episode of ``B^SE`` through the Gromov-Wasserstein coupling of their
state-action points (:mod:`torchrl_diffil.objectives.gwil`), each step is rewarded with minus the
GW cost attributed to it, and SAC trains on those rewards standardised over ``B^TL``. It reads
true states, never pixels: the DIFF-IL paper runs GWIL as its state-based baseline (§5.1), so
unlike the image methods it uses no :class:`~torchrl_diffil.modules.networks.Encoder`.

Departures from the original, all imposed by the DIFF-IL paper's shared setting (Appendix
"Other Cross-Domain IL Methods": every method on the same SAC learner and schedule):

* The original scores an episode when it ends and trains SAC only on scored rows of a replay
  buffer as large as the run (1e6). Here ``B^TL`` is the shared 50K FIFO, rewards are produced
  once per epoch, and SAC samples every ``B^TL`` row, so rows of unfinished episodes need a
  reward too (see :class:`GWILLearner`); the standardisation statistics are those of ``B^TL``.
* SAC's settings, the collection schedule (1,000 learner steps per epoch) and the random
  initial ``B^TL`` are the shared ones, not those of GWIL's own SAC (pytorch_sac).

The expert is one episode, as in GWIL's experiments (a single expert trajectory): the
``gwil.expert_episode``-th episode of ``B^SE``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import torch

from ...objectives.gwil import GWILLoss, standardize_rewards, state_action_points
from .base import ImitationLearner

__all__ = ["GWILConfig", "GWILLearner", "episode_segments"]


@dataclass
class GWILConfig:
    """GWIL's hyperparameters (the recipe's ``gwil.<key>``)."""

    include_actions: bool = True  # config/imitate.yaml: gw_include_actions_expert/agent: true (state-action points)
    entropic: bool = False  # README's imitation commands: gw_entropic=false (exact GW, conditional gradient)
    sinkhorn_reg: float = 5e-3  # config/imitate.yaml: sinkhorn_reg, the epsilon imitate.py passes when entropic
    entropic_max_iter: int = 1000  # replay_buffer.compute_gw_reward: max_iter=1000 (entropic solver)
    entropic_tol: float = 1e-9  # replay_buffer.compute_gw_reward: tol=1e-9 (entropic solver)
    normalize: bool = True  # README's imitation commands: gw_normalize=true (standardise over the buffer)
    normalize_eps: float = 1e-5  # replay_buffer.sample: (r - mean) / (1e-5 + std)
    expert_episode: int = 0  # our choice: GWIL uses one expert trajectory; which episode of B^SE is it

    def check(self) -> None:
        """Raises ``ValueError`` naming the first invalid key (the run config's validation calls it)."""
        for key in ("sinkhorn_reg", "normalize_eps", "entropic_tol", "entropic_max_iter"):
            if getattr(self, key) <= 0:
                raise ValueError(f"config key 'gwil.{key}' = {getattr(self, key)!r}: must be > 0")
        if self.expert_episode < 0:
            raise ValueError(f"config key 'gwil.expert_episode' = {self.expert_episode!r}: must be >= 0")

def episode_segments(step: torch.Tensor, done: torch.Tensor) -> list[tuple[int, int]]:
    """``[start, end)`` of each episode in time-ordered rows: a new one starts where
    ``step_count`` does not continue the previous row's or the previous row ended (``done``)."""
    step, done = step.reshape(-1).long(), done.reshape(-1).bool()
    n = step.shape[0]
    if n == 0:
        return []
    starts = torch.ones(n, dtype=torch.bool)
    starts[1:] = (step[1:] != step[:-1] + 1) | done[:-1]
    bounds = torch.nonzero(starts).flatten().tolist() + [n]
    return list(zip(bounds[:-1], bounds[1:]))


class GWILLearner(ImitationLearner):
    """GWIL rewards of every ``B^TL`` row, one GW problem per new learner episode.

    Episodes of ``B^TL`` are the runs of rows (in time order, from the oldest) delimited by
    ``step_count`` resets and ``done`` (:func:`episode_segments`). Each gets the GWIL rewards of
    its own state-action points against the expert episode's, and the rewards of all rows are
    standardised over ``B^TL`` (``gwil.normalize``). The special episodes:

    * the oldest one, cut at its start by the FIFO: its surviving rows keep the rewards the
      whole episode gave them (a step's reward is fixed once its episode is complete, as in
      the original's per-row store);
    * an unfinished one (the newest, when an epoch's collection ends inside an episode, or
      the random initial fill cut at ``tl_init_size``): the GWIL rewards of the steps so far,
      as a trajectory of its own; recomputed once it grows, kept once a newer episode follows.

    Cache: each row's raw reward is kept with a copy of the row it was computed from
    (``step_count``, ``done``, the GW points) and of its episode's extent then; an episode is
    reused when every row still matches and it was complete (or is exactly the run it was
    scored as), so each epoch solves only the new episodes. The cache is part of
    :meth:`state_dict` (a resumed run keeps it; one whose expert episode or solver settings
    differ rebuilds it).
    """

    static_buffers = ("source_expert",)
    batch_keys = ()
    reward_range = None

    def __init__(self, cfg, image_size: int | None = None, device=None, autocast=None, buffers=None):
        super().__init__(autocast=autocast)
        self.cfg = cfg
        self.gcfg: GWILConfig = cfg.gwil
        self.device = torch.device("cpu") if device is None else torch.device(device)
        g = self.gcfg
        g.check()
        if not buffers or "source_expert" not in buffers:
            raise ValueError("GWILLearner needs the source expert dataset (buffers['source_expert']).")
        obs, act = self.expert_episode(buffers["source_expert"], g.expert_episode)
        self.loss = GWILLoss(obs, act, include_actions=g.include_actions, entropic=g.entropic,
                             epsilon=g.sinkhorn_reg, max_iter=g.entropic_max_iter, tol=g.entropic_tol)
        self._cache: dict[str, torch.Tensor] | None = None
        self._stats: dict[str, float] = {}

    @staticmethod
    def expert_episode(buffer, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``(observation, action)`` of episode ``index`` of a static dataset (in storage
        order; the last one may be cut where the dataset ends)."""
        data = buffer.data
        segs = episode_segments(data["step_count"], data["done"])
        if not 0 <= index < len(segs):
            raise ValueError(f"gwil.expert_episode = {index}: the source expert dataset has {len(segs)} episodes")
        s, e = segs[index]
        return data["observation"][s:e], data["action"][s:e]

    # -- the cache ------------------------------------------------------------------------------
    def _points(self, data) -> torch.Tensor:
        act = data["action"] if self.gcfg.include_actions else None
        return state_action_points(data["observation"], act)

    def _empty_cache(self, capacity: int, dim: int) -> dict[str, torch.Tensor]:
        return {"raw": torch.zeros(capacity, dtype=torch.float64), "points": torch.zeros(capacity, dim, dtype=torch.float64),
                "step": torch.full((capacity,), -1, dtype=torch.long), "done": torch.zeros(capacity, dtype=torch.bool),
                "valid": torch.zeros(capacity, dtype=torch.bool), "final": torch.zeros(capacity, dtype=torch.bool),
                "seg_start": torch.full((capacity,), -1, dtype=torch.long),
                "seg_len": torch.zeros(capacity, dtype=torch.long),
                "expert": self.loss.expert_points.clone(), "settings": self._settings()}

    def _settings(self) -> torch.Tensor:
        """What a raw reward depends on besides the two trajectories: the solver settings."""
        g = self.gcfg
        return torch.tensor([float(g.include_actions), float(g.entropic), g.sinkhorn_reg, float(g.entropic_max_iter),
                             g.entropic_tol], dtype=torch.float64)

    def _cache_fits(self, capacity: int, dim: int) -> bool:
        c = self._cache
        return (c is not None and c["raw"].shape[0] == capacity and c["points"].shape[1] == dim
                and torch.equal(c["expert"], self.loss.expert_points) and torch.equal(c["settings"], self._settings()))

    @torch.no_grad()
    def raw_rewards(self, buffer) -> torch.Tensor:
        """Unstandardised GWIL rewards ``[N]`` (float64) of every row of ``buffer``, in storage
        order, solving GW only for episodes the cache cannot vouch for."""
        n = len(buffer)
        data = buffer.data
        points = self._points(data)
        if not self._cache_fits(buffer.capacity, points.shape[1]):
            self._cache = self._empty_cache(buffer.capacity, points.shape[1])
        c = self._cache
        # time order: storage rows from the oldest one still stored
        order = (torch.arange(n) + buffer.oldest) % buffer.capacity
        step = data["step_count"].reshape(-1).long()
        done = data["done"].reshape(-1).bool()
        match = (c["valid"][:n] & (c["step"][:n] == step) & (c["done"][:n] == done)
                 & (c["points"][:n] == points).all(1))
        solved, solved_gw, t0 = 0, [], time.perf_counter()
        segments = episode_segments(step[order], done[order])
        for k, (s, e) in enumerate(segments):
            pos = order[s:e]
            closed = bool(done[pos[-1]]) or k < len(segments) - 1
            same_run = bool((c["seg_start"][pos] == pos[0]).all() and (c["seg_len"][pos] == e - s).all())
            if bool(match[pos].all()) and (bool(c["final"][pos].all()) or same_run):
                c["final"][pos] |= closed
                continue
            raw = self.loss.trajectory_rewards(data["observation"][pos], data["action"][pos])
            c["raw"][pos], c["points"][pos], c["step"][pos], c["done"][pos] = raw, points[pos], step[pos], done[pos]
            c["valid"][pos], c["final"][pos] = True, closed
            c["seg_start"][pos], c["seg_len"][pos] = pos[0], e - s
            solved += 1
            solved_gw.append(-float(raw.sum()))
        raw = c["raw"][:n].clone()
        # the GW distance of the newest whole episode in B^TL (the policy's latest complete trajectory)
        complete = [(s, e) for s, e in segments if int(step[order[s]]) == 0 and bool(done[order[e - 1]])]
        self._stats = {"gwil/episodes": float(len(segments)), "gwil/episodes_solved": float(solved),
                       "gwil/solve_s": time.perf_counter() - t0,
                       "gwil/raw_reward_mean": float(raw.mean()) if n else 0.0,
                       "gwil/raw_reward_std": float(raw.std(unbiased=False)) if n else 0.0}
        if solved_gw:
            self._stats["gwil/gw_distance_solved_mean"] = sum(solved_gw) / len(solved_gw)
        if complete:
            s, e = complete[-1]
            self._stats["gwil/gw_distance_newest"] = -float(raw[order[s:e]].sum())
        return raw

    # -- the per-epoch work -----------------------------------------------------------------------
    @torch.no_grad()
    def rewards(self, buffer, sample_batch=None) -> torch.Tensor:
        raw = self.raw_rewards(buffer)
        if self.gcfg.normalize and raw.numel():
            raw = standardize_rewards(raw, self.gcfg.normalize_eps)
        return raw.float().reshape(-1, 1).to(self.device)

    def diagnostics(self, batch, epoch: int) -> dict:
        """The last relabelling's numbers: episodes in ``B^TL`` and solved, solve time, the raw
        rewards' mean and std, the GW distance of the newest complete episode (falls as the
        policy imitates) and the mean over the episodes solved."""
        return dict(self._stats)

    # -- checkpoints ------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        out = super().state_dict()
        if self._cache is not None:
            out["gwil_cache"] = {k: v.clone() for k, v in self._cache.items()}
        return out

    def load_state_dict(self, state) -> None:
        super().load_state_dict(state)
        cache = state.get("gwil_cache")
        # a cache scored against another expert episode or solver is dropped: raw_rewards rebuilds it
        self._cache = {k: v.clone() for k, v in cache.items()} if cache is not None else None
