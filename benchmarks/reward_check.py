"""Does a DIFF-IL run's learned reward rank the target task's own expert above random behaviour?

An evaluation-only check of a checkpoint (nothing trains): the run's reward transform scores
whole episodes of the *target* expert dataset (collected with the target's shipped expert, a
policy the learner never sees), of the target random dataset ``B^TR`` and of the learner's own
newest episodes in ``B^TL``. ``reward/corr_true`` on ``B^TL`` cannot separate "the reward is
uninformative" from "the learner never reached the states it would reward": this can.

    .venv/bin/python benchmarks/reward_check.py runs/learning/pend-to-cs/diffil_stable/seed0 --name pend-to-cs_stable

Writes ``benchmarks/results/study/reward_check_<name>.json``: per group the mean learned reward per
step, the mean learned and true episode returns; the share of (expert, random) episode pairs
whose learned reward per step is ordered as their true reward per step (0.5: no better than
chance; per step because random episodes are shorter); and the rank correlation of the learned
with the true reward per step over all scored episodes. For a pole target (any cartpole or
pendulum view) each group's steps are also split by the pole's true state after the step, up
(cos θ > 0.8) / down (cos θ < −0.8) / between, still (|θ̇| < 1 rad/s) or moving, with the share
of steps and the mean learned reward, ``F_f`` and ``F_s`` in each: what the reward pays for, and
which label says so; for a pole source the same for the source expert's own episodes
(``source_expert_pole_states``). For a cartpole target the upright steps are also split by how far
the cart is from the rail's centre (|x| < 0.5 / 0.5–1.2 / > 1.2 m, ``upright_by_cart_position``):
the true reward's centring term against what the learned reward pays (a pendulum expert shows no
cart). ``--rollouts N`` also rolls the checkpoint's actor out deterministically N times (seeds
1000, 1001, ...) and stores the true state and reward every 50 steps (``rollouts``).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from torchrl_diffil.runtime import use_recipe_defaults  # noqa: E402

use_recipe_defaults()  # before the env modules import mujoco

#: where a pole task's dm_control observation holds cos θ (1: upright) and θ̇, by dm_control domain
POLE_STATE = {"cartpole": (1, 4), "pendulum": (0, 2)}
#: where a cart task's dm_control observation holds the cart's position
CART_POSITION = {"cartpole": 0}
#: bins of |cart position| (m) of the centring split
CART_BINS = (0.5, 1.2)


def _domain(env_id: str):
    from torchrl_diffil.envs.paper import make_backend

    return getattr(make_backend(env_id), "domain", None)


def pole_state_indices(env_id: str):
    """:data:`POLE_STATE` of ``env_id``'s dm_control domain (a registered view of it too), else None."""
    return POLE_STATE.get(_domain(env_id))


def cart_position_bins(next_obs, per_step: dict, cos_index: int, x_index: int) -> dict:
    """Of the steps after which the pole is up (cos θ > 0.8): share and the mean of each
    ``per_step`` series per |cart position| bin (:data:`CART_BINS`)."""
    import numpy as np

    up = next_obs[:, cos_index] > 0.8
    x = np.abs(next_obs[:, x_index])
    lo, hi = CART_BINS
    bins = {f"|x|<{lo}": x < lo, f"{lo}<=|x|<{hi}": (x >= lo) & (x < hi), f"|x|>={hi}": x >= hi}
    return {name: {"share_of_upright": float((sel & up).sum() / max(up.sum(), 1)),
                   **{k: float(v[sel & up].mean()) if (sel & up).any() else None for k, v in per_step.items()}}
            for name, sel in bins.items()}


def _per_step(episodes, analysed):
    """The steps' next observations and per-step series of the scored episodes."""
    import numpy as np

    next_obs = np.concatenate([e.buffer.data["next_observation"][e.rows].float().numpy() for e in episodes])
    # transition t is scored at o_t+1: the labels of the frames after each step
    per_step = {"learned_per_step": np.concatenate([r["reward"] for r in analysed]),
                "true_per_step": np.concatenate([r["true_reward"] for r in analysed]),
                "frame_label": np.concatenate([r["frame_label"][1:] for r in analysed]),
                "seq_label": np.concatenate([r["seq_label"][1:] for r in analysed])}
    return next_obs, per_step


def _pole_states(episodes, analysed, pole) -> dict:
    return pole_state_bins(*_per_step(episodes, analysed), *pole)


def pole_state_bins(next_obs, per_step: dict, cos_index: int, vel_index: int) -> dict:
    """Share of steps and the mean of each ``per_step`` series (e.g. the learned reward) per pole
    state after the step (up/down/between x still/moving)."""
    import numpy as np

    cos, vel = next_obs[:, cos_index], np.abs(next_obs[:, vel_index])
    height = np.where(cos > 0.8, "up", np.where(cos < -0.8, "down", "between"))
    motion = np.where(vel < 1.0, "still", "moving")
    out = {}
    for h in ("up", "between", "down"):
        for m in ("still", "moving"):
            sel = (height == h) & (motion == m)
            out[f"{h}_{m}"] = {"share": float(sel.mean()),
                               **{k: float(v[sel].mean()) if sel.any() else None for k, v in per_step.items()}}
    return out


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dir")
    p.add_argument("--name", required=True, help="result name: benchmarks/results/study/reward_check_<name>.json")
    p.add_argument("--episodes", type=int, default=10, help="complete episodes scored per group (default 10)")
    p.add_argument("--expert-steps", type=int, default=None,
                   help="size of the target expert dataset scored (default: the run's budget.dataset_size; a "
                        "smaller one is quicker to build, e.g. the run's budget.health_expert_steps)")
    p.add_argument("--rollouts", type=int, default=0, help="deterministic actor rollouts to record (default 0)")
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args(argv)
    import numpy as np
    import torch
    from scipy.stats import spearmanr  # scipy comes with POT (method=gwil's dependency)

    from torchrl_diffil.analysis.episodes import buffer_episodes, rollout_learner_episode
    from torchrl_diffil.analysis.features import episode_analysis
    from torchrl_diffil.analysis.runs import learner_rows, load_run
    from torchrl_diffil.trainers.imitation import load_static_datasets

    torch.set_num_threads(a.threads)
    run = load_run(a.run_dir)
    cfg, s = run.cfg, run.cfg.scenario
    expert = load_static_datasets(cfg, names=("target_expert",), size=a.expert_steps)["target_expert"]
    groups = {
        "target_expert": [e for e in buffer_episodes(expert) if e.complete][: a.episodes],
        "target_random": [e for e in buffer_episodes(run.buffers["target_random"]) if e.complete][: a.episodes],
        "target_learner": [e for e in buffer_episodes(run.buffers["target_learner"], learner_rows(run))
                           if e.complete][-a.episodes:],
    }
    out = {"run_dir": str(Path(a.run_dir)), "scenario": s.id, "seed": cfg.seed, "epoch": run.epoch, "groups": {}}
    scored = {}
    pole = pole_state_indices(run.target)
    cart = CART_POSITION.get(_domain(run.target))
    for name, episodes in groups.items():
        rows = [episode_analysis(run, e) for e in episodes]
        learned = np.array([r["reward"].sum() for r in rows])
        true = np.array([r["true_reward"].sum() for r in rows])
        steps = sum(len(r["reward"]) for r in rows)
        scored[name] = (np.array([r["reward"].mean() for r in rows]), np.array([r["true_reward"].mean() for r in rows]))
        out["groups"][name] = {
            "episodes": len(rows), "mean_length": steps / max(len(rows), 1),
            "learned_reward_per_step": float(learned.sum() / max(steps, 1)),
            "true_reward_per_step": float(true.sum() / max(steps, 1)),
            "learned_return_mean": float(learned.mean()) if len(rows) else None,
            "true_return_mean": float(true.mean()) if len(rows) else None,
        }
        if pole and rows:
            steps_of = _per_step(episodes, rows)  # once for both splits
            out["groups"][name]["pole_states"] = pole_state_bins(*steps_of, *pole)
            if cart is not None:
                out["groups"][name]["upright_by_cart_position"] = cart_position_bins(*steps_of, pole[0], cart)
    # the same breakdown on the source expert's own episodes: what the labels learned in its domain
    source_pole = pole_state_indices(run.source)
    if source_pole:
        episodes = [e for e in buffer_episodes(run.buffers["source_expert"]) if e.complete][: a.episodes]
        out["source_expert_pole_states"] = _pole_states(episodes, [episode_analysis(run, e) for e in episodes],
                                                        source_pole)
    le, te = scored["target_expert"]
    lr, tr = scored["target_random"]
    # pairs the true reward per step orders (expert above random): the share the learned one orders alike
    pairs = [(i, j) for i in range(len(le)) for j in range(len(lr)) if te[i] != tr[j]]
    agree = [np.sign(le[i] - lr[j]) == np.sign(te[i] - tr[j]) for i, j in pairs]
    out["expert_vs_random_pairs_ordered"] = float(np.mean(agree)) if agree else None
    learned_all = np.concatenate([v[0] for v in scored.values()])
    true_all = np.concatenate([v[1] for v in scored.values()])
    out["rank_correlation_all_episodes"] = float(spearmanr(learned_all, true_all).statistic) \
        if len(learned_all) > 2 and true_all.std() > 0 else None
    out["rollouts"] = []
    for i in range(a.rollouts):  # the actor's own behaviour, states the buffers' pixels do not show
        d = rollout_learner_episode(run, seed=1000 + i).buffer.data
        obs, r = d["next_observation"].float().numpy(), d["reward"].reshape(-1).float().numpy()
        out["rollouts"].append({"seed": 1000 + i, "true_return": float(r.sum()), "every": 50,
                                "next_observation": obs[::50].round(3).tolist(), "reward": r[::50].round(3).tolist()})
    path = ROOT / "benchmarks" / "results" / "study" / f"reward_check_{a.name}.json"
    path.write_text(json.dumps(out, indent=2))
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
