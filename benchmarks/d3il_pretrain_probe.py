"""The D3IL pre-training's probe, again, on checkpoints of it: what did its features separate at
each step?

The pre-training's check (:func:`~torchrl_diffil.trainers.learners.d3il.pretrain_check`) fits a
fresh probe discriminator on translated expert against ``B^TR`` features and reports its mean
``D`` on each group. This script runs that check on pre-training checkpoints (``partial.pt``, or
copies of it kept at the checks) with today's probe, which also scores translated source
*random* sequences: a ``D`` on them as high as on the translated expert says the features tell
"translated" from "real", not expert from non-expert. The check draws from streams of its own,
so on the step's model it gives the values the pre-training stored; each row says whether it
did (``reproduces_stored``).

    .venv/bin/python benchmarks/d3il_pretrain_probe.py runs/learning/pend-to-cs/d3il_pretrain/seed2 \\
        runs/d3il_snapshots/pend-to-cs_669611c7513b/step*.pt --name pend-to-cs

The run directory gives the config (any D3IL run of the scenario on the pre-training's
settings). Writes ``benchmarks/results/study/d3il_pretrain_probe_<name>.json``, keeping the rows
it already has of the scenario's steps not probed this time.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from torchrl_diffil.runtime import use_recipe_defaults  # noqa: E402

use_recipe_defaults()  # before the env modules import mujoco


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dir", help="a D3IL run of the scenario (its config.yaml)")
    p.add_argument("checkpoints", nargs="+", help="pre-training checkpoints (partial.pt or copies)")
    p.add_argument("--name", required=True, help="result name: benchmarks/results/study/d3il_pretrain_probe_<name>.json")
    p.add_argument("--out", default=None, help="result path (default: the study result of --name)")
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args(argv)
    import torch

    from torchrl_diffil.analysis.runs import read_run_config
    from torchrl_diffil.objectives import METHODS
    from torchrl_diffil.trainers.imitation import make_learner, static_dataset_loader
    from torchrl_diffil.trainers.learners.d3il import load_pretraining_checkpoint, pretrain_check, pretraining_datasets

    torch.set_num_threads(a.threads)
    cfg = read_run_config(a.run_dir)
    if METHODS[cfg.method].learner != "d3il" or cfg.d3il.schedule != "pretrain":
        raise SystemExit(f"{a.run_dir} is not a D3IL run on the pretrain schedule")
    learner = make_learner(cfg, None, torch.device(cfg.device))
    datasets = pretraining_datasets(cfg, static_dataset_loader(cfg))
    rows = []
    for path in a.checkpoints:
        step, stored = load_pretraining_checkpoint(learner, cfg, datasets, path)
        t0 = time.time()
        check = pretrain_check(learner, cfg, datasets, step)
        before = next((c for c in stored if c["step"] == step), None)
        same = None if before is None else all(before[k] == check.get(k) for k in before)
        rows.append({**check, "reproduces_stored": same, "seconds": round(time.time() - t0, 1)})
        print(json.dumps(rows[-1]), flush=True)
    out = Path(a.out) if a.out else ROOT / "benchmarks" / "results" / "study" / f"d3il_pretrain_probe_{a.name}.json"
    if out.exists():  # keep the rows of the steps not probed this time
        old = json.loads(out.read_text())
        if (old.get("scenario"), old.get("pretrain_seed")) == (cfg.scenario.id, cfg.d3il.pretrain_seed):
            rows += [r for r in old["checks"] if r["step"] not in {x["step"] for x in rows}]
    rows.sort(key=lambda r: r["step"])
    result = {"run_dir": a.run_dir, "scenario": cfg.scenario.id, "pretrain_seed": cfg.d3il.pretrain_seed,
              "bf16": bool(learner.bf16), "checks": rows}
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")
    return result


if __name__ == "__main__":
    main()
