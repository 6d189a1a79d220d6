"""What a DIFF-IL run's frame features encode of the true state: linear probes on a checkpoint.

An evaluation-only check (nothing trains). The run's encoder maps frames of each buffer to
``z_t``; two probes on standardised features are fitted from ``z_t`` to quantities of the true
state stored beside the frames — a ridge regression (``RidgeCV``: linearly readable) and a
10-nearest-neighbour regression (``knn``: readable by nearness, as the image mapping reads the
features) — and scored by R² on rows they were not fitted on (0: no better than the mean):

- ``within``: 5-fold cross-validated R² inside each buffer (is the quantity in the features?);
- ``source_to_target``: fitted on the source's rows (``B^SE`` + ``B^SR``), scored on the target's
  (``B^TR`` + ``B^TL``) — the same quantity read the same way in both domains, i.e. encoded
  domain-invariantly, which the reward's labels need to rate the target's behaviour as the
  source's.

Quantities (``source_to_target``: those both domains of the scenario have): for reachers (the observation layout of
``torchrl_diffil.envs.backends.ReacherBackend``) the goal's position (``target_xy``), the
fingertip's (``fingertip_xy``), the fingertip's offset from the goal (``tip_minus_target``) and
its distance to the goal (``tip_distance``: minus the true reward); for pole tasks (cartpole and
pendulum views, ``reward_check.POLE_STATE``) the pole's ``cos θ`` and ``θ̇``, and for a cart task
the cart's position (``cart_position``, probed within its buffers only: the pendulum has no cart).

    .venv/bin/python benchmarks/feature_probe.py runs/learning/re2-to-re3/diffil_ltr10_neg/seed0 --name re2-to-re3_ltr10_neg_e21

Writes ``benchmarks/results/study/feature_probe_<name>.json``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))  # reward_check's pole and cart indices, also when imported

from torchrl_diffil.runtime import use_recipe_defaults  # noqa: E402

use_recipe_defaults()  # before the env modules import mujoco

SOURCE, TARGET = ("source_expert", "source_random"), ("target_random", "target_learner")


def state_quantities(env_id: str, obs) -> dict:
    """The probed quantities of ``env_id``'s observations ``[N, d]``, by name."""
    from reward_check import CART_POSITION, _domain, pole_state_indices

    pole = pole_state_indices(env_id)
    if pole is not None:
        out = {"pole_cos": obs[:, pole[0]:pole[0] + 1], "pole_velocity": obs[:, pole[1]:pole[1] + 1]}
        cart = CART_POSITION.get(_domain(env_id))
        if cart is not None:  # a cart task only: probed within its buffers, not from a cartless source
            out["cart_position"] = obs[:, cart:cart + 1]
        return out
    return reacher_quantities(obs)


def reacher_quantities(obs):
    """Named state quantities of reacher observations ``[N, 3n + 5]`` (``n`` arm joints: ``cos q``,
    ``sin q``, goal ``xy``, joint velocities, fingertip minus goal ``xyz``)."""
    import numpy as np

    n = (obs.shape[1] - 5) // 3
    if obs.shape[1] != 3 * n + 5 or n < 1:
        raise ValueError(f"not a reacher observation: {obs.shape[1]} dims (3 per joint + 5 expected)")
    goal, offset = obs[:, 2 * n:2 * n + 2], obs[:, -3:-1]
    return {"target_xy": goal, "fingertip_xy": goal + offset, "tip_minus_target": offset,
            "tip_distance": np.linalg.norm(offset, axis=1, keepdims=True)}


def probe_scores(features: dict, quantities: dict, kind: str = "ridge", folds: int = 5, seed: int = 0) -> dict:
    """R² of ``kind`` probes (``ridge`` / ``knn``) from ``features[buffer]`` ``[N, D]`` to
    ``quantities[buffer][name]`` ``[N, k]``: per buffer cross-validated (``within``), and fitted
    on the source buffers, scored on the target ones (``source_to_target``, for the quantities
    every buffer has)."""
    import numpy as np
    from sklearn.linear_model import RidgeCV
    from sklearn.model_selection import KFold, cross_val_score
    from sklearn.neighbors import KNeighborsRegressor
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    def probe():
        head = RidgeCV(alphas=np.logspace(-3, 3, 13)) if kind == "ridge" else KNeighborsRegressor(10)
        return make_pipeline(StandardScaler(), head)

    names = sorted(set.intersection(*(set(q) for q in quantities.values())))
    out = {"within": {}, "source_to_target": {}}
    for buf, z in features.items():
        cv = KFold(folds, shuffle=True, random_state=seed)
        out["within"][buf] = {q: float(np.mean(cross_val_score(probe(), z, quantities[buf][q], cv=cv, scoring="r2")))
                              for q in sorted(quantities[buf])}
    src = [b for b in SOURCE if b in features]
    tgt = [b for b in TARGET if b in features]
    if src and tgt:
        z_s = np.concatenate([features[b] for b in src])
        z_t = np.concatenate([features[b] for b in tgt])
        for q in names:
            fitted = probe().fit(z_s, np.concatenate([quantities[b][q] for b in src]))
            out["source_to_target"][q] = float(fitted.score(z_t, np.concatenate([quantities[b][q] for b in tgt])))
    return out


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dir")
    p.add_argument("--name", required=True, help="result name: benchmarks/results/study/feature_probe_<name>.json")
    p.add_argument("--rows", type=int, default=3000, help="rows drawn per buffer (default 3000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args(argv)
    import torch

    from torchrl_diffil.analysis.runs import load_run

    torch.set_num_threads(a.threads)
    run = load_run(a.run_dir)
    g = torch.Generator().manual_seed(a.seed)
    features, quantities = {}, {}
    for name, buf in run.buffers.items():
        rows = torch.randperm(len(buf), generator=g)[: a.rows]
        data = buf.data
        with torch.no_grad():
            features[name] = run.reward.encode_frames(data["pixels"][rows]).float().numpy()
        env_id = run.source if name in SOURCE else run.target
        quantities[name] = state_quantities(env_id, data["observation"][rows].float().numpy())
    out = {"run_dir": str(Path(a.run_dir)), "scenario": run.scenario, "seed": run.seed, "epoch": run.epoch,
           "rows_per_buffer": a.rows, "probes": {"ridge": "RidgeCV, alphas 1e-3..1e3", "knn": "10 neighbours"},
           **{kind: probe_scores(features, quantities, kind, seed=a.seed) for kind in ("ridge", "knn")}}
    path = ROOT / "benchmarks" / "results" / "study" / f"feature_probe_{a.name}.json"
    path.write_text(json.dumps(out, indent=2))
    print(json.dumps(out, indent=2))
    print(f"wrote {path}")
    return out


if __name__ == "__main__":
    main()
