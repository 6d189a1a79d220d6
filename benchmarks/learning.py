"""Learning evidence: run (or resume) a long DIFF-IL run and commit a small summary of it.

    # start / continue (resumable: run the same command again after a kill)
    python benchmarks/learning.py run --scenario cs-to-pend -- budget=paper budget.tl_init_size=10000
    # summarise what the run has done so far (any time, also while it runs)
    python benchmarks/learning.py summarize --scenario cs-to-pend
    # the README table from committed results
    python benchmarks/learning.py table -- cs-to-pend_gp_in_disc pend-to-cs pend-to-pend

Writes ``benchmarks/results/learning_<scenario>.json`` (returns per epoch, env steps, wall
time, config, seed, random-policy and expert returns of the target for reference, how far
the run got) and ``benchmarks/results/learning_<scenario>.png``.
"""
from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"


def run_dir(scenario: str, method: str, seed: int, tag: str = "") -> Path:
    return ROOT / "runs" / "learning" / scenario / (method + (f"_{tag}" if tag else "")) / f"seed{seed}"


def _name(a) -> str:
    return a.scenario + (f"_{a.tag}" if a.tag else "")


def cmd_run(a, extra):
    out = run_dir(a.scenario, a.method, a.seed, a.tag)
    args = [sys.executable, str(ROOT / "recipes" / "diffil.py"), f"scenario={a.scenario}", f"method={a.method}",
            f"seed={a.seed}", f"out_dir={out}", *extra]
    if (out / "checkpoint.pt").exists():
        args.append("resume=true")
    return subprocess.call(args, cwd=ROOT)


def cmd_summarize(a, extra):
    sys.path.insert(0, str(ROOT))
    import torchrl_diffil  # noqa: F401
    from torchrl_diffil.analysis.curves import plot_learning_curve
    from torchrl_diffil.data.experts import expert_info
    from torchrl_diffil.envs import ALL_SCENARIOS, PAPER_RESULTS

    out = run_dir(a.scenario, a.method, a.seed, a.tag)
    m = json.loads((out / "metrics.json").read_text())
    target = ALL_SCENARIOS[a.scenario][1]
    refs = {}
    try:
        info = expert_info(target)
        refs = {"target expert": info["expert_return_mean"], "target random policy": info["random_return_mean"]}
    except FileNotFoundError:
        pass
    paper = PAPER_RESULTS.get(a.scenario, {})  # none for the same-domain sanity scenarios
    summary = {
        "scenario": a.scenario, "method": a.method, "tag": a.tag, "seed": m["seed"],
        "epochs_done": m["epochs_done"], "epochs_planned": m["epochs_planned"],
        "complete": m["epochs_done"] >= m["epochs_planned"], "env_steps": m["env_steps"],
        "wall_time_s": m["wall_time_s"], "final_return_last10_mean": m["final_return_last10_mean"],
        "best_epoch_return": max((r["eval/return"] for r in m["history"] if "eval/return" in r), default=None),
        "per_epoch": [{k: r.get(k) for k in ("epoch", "env_steps", "eval/return", "reward/mean", "time/epoch_s",
                                              "time/wall_s", "model/wasserstein_frame", "model/wasserstein_seq",
                                              "model/acc_seq_source_expert", "model/acc_seq_target_learner",
                                              "model/frame_label_target_learner")} for r in m["history"]],
        "eval_returns": m["eval_returns"], "references": refs,
        "paper": {k: paper[k] for k in ("diffil", "d3il") if k in paper},
        "config": m["config"], "machine": {"platform": platform.platform(), "processor": platform.machine()},
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"learning_{_name(a)}.json").write_text(json.dumps(summary, indent=2))
    if "diffil" in paper:
        refs["paper DIFF-IL"] = paper["diffil"][0]
    plot_learning_curve(m, RESULTS / f"learning_{_name(a)}.png", refs)
    print(json.dumps({k: summary[k] for k in ("scenario", "epochs_done", "env_steps", "wall_time_s",
                                              "final_return_last10_mean", "best_epoch_return")}, indent=1))
    return 0


def cmd_table(a, extra):
    """The README's learning-evidence table from the committed result JSONs (``extra``: names)."""
    print("| run | epochs done (of 300) | learner env steps | wall time | mean of last 10 eval episodes "
          "| best epoch | target random / expert | paper DIFF-IL |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for name in extra:
        r = json.loads((RESULTS / f"learning_{name}.json").read_text())
        refs, paper = r["references"], r["paper"].get("diffil")
        ref = f"{refs.get('target random policy', float('nan')):.1f} / {refs.get('target expert', float('nan')):.1f}"
        print(f"| {name} | {r['epochs_done']} | {r['env_steps']:,} | {r['wall_time_s'] / 60:.0f} min "
              f"| {r['final_return_last10_mean']:.1f} | {r['best_epoch_return']:.0f} | {ref} "
              f"| {f'{paper[0]:.1f} ± {paper[1]:.1f}' if paper else '— (sanity run)'} |")
    return 0


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("command", choices=["run", "summarize", "table"])
    p.add_argument("--scenario", default="cs-to-pend")
    p.add_argument("--method", default="diffil")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tag", default="", help="names a variant run (its own run dir and result files)")
    argv = sys.argv[1:]
    extra = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
    a = p.parse_args(argv)
    sys.exit({"run": cmd_run, "summarize": cmd_summarize, "table": cmd_table}[a.command](a, extra))


if __name__ == "__main__":
    main()
