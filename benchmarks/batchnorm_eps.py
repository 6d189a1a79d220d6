"""Could the BatchNorm eps matter? torch's 1e-5 against Keras' 1e-3 (the authors' TF code).

DIFF-IL's critics and label nets start with a BatchNorm over the encoder's features, which
divides by ``sqrt(var + eps)``. An eps matters only for a feature dimension whose batch variance
is near it. This evaluation-only check loads a run's checkpoint, draws ``--batches`` model batches
of all four buffers (the rows the losses see), and reports per feature kind (frame features: the
frame critic and ``F_f``; 4-frame sequence features: the sequence critic and ``F_s``) the
smallest and the 1st-percentile per-dimension variance and the largest relative change of a
normalised feature that eps 1e-3 instead of 1e-5 would make, ``1 - sqrt((v + 1e-5) / (v + 1e-3))``.
(The BatchNorm momentum plays no part in the default runs: the losses normalise with batch
statistics and the reward's statistics are recalibrated from batches before each relabel.)

    .venv/bin/python benchmarks/batchnorm_eps.py runs/learning/pend-to-cs/diffil_fp32/seed0 --name pend-to-cs_fp32

Writes ``benchmarks/results/study/batchnorm_eps_<name>.json``.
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

TORCH_EPS, KERAS_EPS = 1e-5, 1e-3


def eps_effect(var):
    """Largest relative change of a normalised feature, eps TORCH_EPS -> KERAS_EPS, per dimension."""
    return 1.0 - ((var + TORCH_EPS) / (var + KERAS_EPS)).sqrt()


def main(argv=None) -> dict:
    import torch

    from torchrl_diffil.trainers import imitation as il
    from torchrl_diffil.trainers.common import safe_load
    from torchrl_diffil.trainers.config import config_from_dict

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dir")
    p.add_argument("--name", required=True, help="result name: benchmarks/results/study/batchnorm_eps_<name>.json")
    p.add_argument("--batches", type=int, default=8)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    run = Path(a.run_dir).resolve()
    metrics = json.loads((run / "metrics.json").read_text())
    cfg = config_from_dict(metrics["config"])
    cfg.progress = False
    buffers = il.make_buffers(cfg)
    learner = il.make_learner(cfg, buffers, torch.device("cpu"))
    ck = safe_load(run / "checkpoint.pt", map_location="cpu")
    learner.load_state_dict(ck)
    buffers["target_learner"].load_state_dict(ck["target_learner"])
    views = il.make_replay_buffers(cfg, buffers, learner.batch_keys).diagnostics
    if views and "diag_generator" in ck:  # the run's own diagnostic stream, where it stopped
        next(iter(views.values())).sampler.generator.set_state(ck["diag_generator"])
    if not learner.batch_keys or not hasattr(learner.loss, "encode"):
        raise SystemExit(f"{run}: method {cfg.method!r} has no BatchNorm'd feature nets to check")
    out = {"run": str(run.relative_to(ROOT) if run.is_relative_to(ROOT) else run),
           "epoch": int(metrics["epochs_done"]), "batches": a.batches,
           "rows_per_batch": 4 * cfg.scenario.model_batch_size}
    feats = {"frame": [], "seq": []}
    with torch.no_grad():
        learner.loss.models.eval()  # the encoder has no BatchNorm: the mode does not change its features
        for _ in range(a.batches):
            f = learner.loss.encode(il.model_batch(views, cfg.scenario.model_batch_size, torch.device("cpu")))
            feats["frame"].append(f.frame.float().var(dim=0, unbiased=False))
            feats["seq"].append(f.seq.float().var(dim=0, unbiased=False))
    for kind, vs in feats.items():
        v = torch.stack(vs)  # [batches, dims]: each batch's per-dimension variance, as BatchNorm sees it
        out[kind] = {"dims": v.shape[1], "var_min": float(v.min()), "var_p01": float(v.flatten().quantile(0.01)),
                     "var_median": float(v.median()), "max_change_keras_eps": float(eps_effect(v).max()),
                     "median_change_keras_eps": float(eps_effect(v).median())}
    dest = ROOT / "benchmarks" / "results" / "study" / f"batchnorm_eps_{a.name}.json"
    dest.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
