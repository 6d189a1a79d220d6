"""The epoch a run pays: the recipe's own epochs, timed by the trainer, against a baseline commit.

    .venv/bin/python benchmarks/epoch_cost.py                          # baseline: the previous main
    .venv/bin/python benchmarks/epoch_cost.py --baseline 9a8cd20 --settings pend-to-cs --modes beside

Each measurement runs ``recipes/diffil.py`` itself (the recipe's defaults at ``budget=paper``:
health diagnostics, evaluation, relabelling, CSV logging and the per-epoch checkpoint), one
thread for the model phase and one for SAC, for ``--epochs`` epochs, and reads the trainer's own
per-phase timers from its ``metrics.json``. Both code states run from git worktrees of their
commits (``--baseline``, ``--new``: the checkout can change while the benchmark runs), with the
same virtualenv and datasets, so the speed-up is a ratio on one machine state. Modes: ``alone`` (one process on an otherwise idle machine) and ``beside`` (two
identical processes at once, as two runs share this 2-core machine). The measurements of one
setting alternate between the two code states (baseline beside, new beside, baseline alone, new
alone) so slow drift of the machine hits both.

Amortisation over a run's schedule (the paper budget's): epoch 1 is a warm-up and not counted;
every measured epoch runs the 10-episode final evaluation (``final_eval_every=1``), so the eval
phase is rescaled per episode to one episode an epoch plus the final evaluation every 10th; the
encoder-gradient diagnostic runs on the even epochs (``diffil.health_grad_every=2``) and is rescaled
to every 5th. The per-epoch checkpoint, metrics file and logging are the wall time an epoch
takes beyond its phases. ``B^TL`` holds ``--tl-rows`` rows (relabelling scales with it).

Writes ``benchmarks/results/epoch_cost.json`` (per setting: ``baseline_commit``,
``baseline_epoch_s``, ``epoch_s``, ``speedup``, ``phases``, ``model_gflop``,
``model_gflops_per_s``, ``matmul_peak_gflops``, per mode) and prints a table.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: what each setting runs: the scenario, B^TL rows (rendering them is each process's start-up)
SETTINGS = {"pend-to-cs": {"tl_rows": 20000}, "cheetah-to-walker": {"tl_rows": 10000}}
PHASES = ("model", "relabel", "health", "rl", "collect", "eval")
#: the paper budget's schedule the measured epochs are rescaled to
FINAL_EVAL_EVERY, HEALTH_GRAD_EVERY = 10, 5


def worktree(commit: str, where: Path) -> Path:
    """A detached git worktree of ``commit`` (made once, reused)."""
    path = where / f"tree-{commit[:12]}"
    if not path.exists():
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(path), commit], check=True,
                       stdout=subprocess.DEVNULL)
    return path


def recipe_command(tree: Path, scenario: str, out_dir: Path, data_dir: Path, epochs: int, tl_rows: int,
                   dataset_size: int, overrides=()) -> list[str]:
    # the diagnostic's key has its section in code states since the method sections (a baseline may predate them)
    sectioned = "class DIFFILConfig" in (tree / "torchrl_diffil" / "trainers" / "learners" / "diffil.py").read_text()
    grad_every = "diffil.health_grad_every=2" if sectioned else "health_grad_every=2"
    return [sys.executable, str(tree / "recipes" / "diffil.py"), f"scenario={scenario}", "budget=paper",
            f"budget.epochs={epochs}", f"budget.dataset_size={dataset_size}", f"budget.tl_init_size={tl_rows}",
            "budget.final_eval_every=1", grad_every, "threads_model=1", "threads_rl=1",
            *(() if any(o.startswith("bf16=") for o in overrides) else ("bf16=false",)),
            "progress=false", "logger=csv", f"out_dir={out_dir}", f"data_dir={data_dir}", *overrides]


def run_processes(commands: list[list[str]], logs: list[Path]) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "MUJOCO_GL": "egl", "WANDB_MODE": "offline"}
    procs = []
    for cmd, log in zip(commands, logs):
        log.parent.mkdir(parents=True, exist_ok=True)
        procs.append(subprocess.Popen(cmd, stdout=log.open("w"), stderr=subprocess.STDOUT, env=env, cwd=str(ROOT)))
    for p, log in zip(procs, logs):
        if p.wait() != 0:
            raise RuntimeError(f"{' '.join(commands[0][:3])} failed (exit {p.returncode}); see {log}")


def epoch_cost(metrics: dict) -> dict:
    """One process's amortised epoch (module docstring) from its ``metrics.json``."""
    rows, cfg = metrics["history"], metrics["config"]
    b = cfg["budget"]
    if len(rows) < 3:
        raise ValueError("need at least 3 epochs: a warm-up, one with the gradient diagnostic, one without")
    measured = rows[1:]
    phases = {p: statistics.median(r[f"time/{p}_s"] for r in measured) for p in PHASES}
    per_episode = statistics.median(r["time/eval_s"] / (b["eval_episodes"] + b["final_eval_episodes"])
                                    for r in measured)
    phases["eval"] = per_episode * (b["eval_episodes"] + b["final_eval_episodes"] / FINAL_EVAL_EVERY)
    with_grad = [r["time/health_s"] for r in measured if r["epoch"] % 2 == 0]
    without = [r["time/health_s"] for r in measured if r["epoch"] % 2 == 1]
    plain = statistics.median(without)
    phases["health"] = plain + (statistics.median(with_grad) - plain) / HEALTH_GRAD_EVERY
    walls = [r["time/wall_s"] for r in rows]
    phases["checkpoint_log"] = statistics.median(walls[i] - walls[i - 1] - rows[i]["time/epoch_s"]
                                                 for i in range(1, len(rows)))
    return {"epoch_s": sum(phases.values()), "phases": phases, "bf16": bool(cfg.get("bf16")),
            "model_gflop": measured[-1].get("perf/model_gflop"), "b_tl_rows": b["tl_init_size"]}


def matmul_gflops(processes: int, n: int = 2048, seconds: float = 5.0, dtype: str = "float32") -> float:
    """Per-process GFLOP/s of ``n x n`` matmuls in ``dtype`` on one thread, ``processes`` at once."""
    code = (f"import torch, time; torch.set_num_threads(1); a = torch.randn({n}, {n}).to(torch.{dtype}); "
            f"b = a.clone(); a @ b\n"
            f"t = time.perf_counter(); k = 0\n"
            f"while time.perf_counter() - t < {seconds}: a @ b; k += 1\n"
            f"print(2 * {n}**3 * k / (time.perf_counter() - t) / 1e9)")
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                              env={**os.environ, "OMP_NUM_THREADS": "1"}) for _ in range(processes)]
    return statistics.median(float(p.communicate()[0]) for p in procs)


def measure(tree: Path, label: str, scenario: str, mode: str, a, work: Path, data_dir: Path) -> list[dict]:
    n = 2 if mode == "beside" else 1
    stamp = time.strftime("%H%M%S")
    dirs = [work / f"{scenario}_{label}_{mode}_{k}_{stamp}" for k in range(n)]
    tl_rows = SETTINGS[scenario]["tl_rows"] if a.tl_rows is None else a.tl_rows
    overrides = [*a.override, *(a.new_override if label == "new" else ())]
    cmds = [recipe_command(tree, scenario, d, data_dir, a.epochs, tl_rows, a.dataset_size, overrides) for d in dirs]
    t = time.time()
    run_processes(cmds, [d.with_suffix(".log") for d in dirs])
    print(f"  {scenario} {label:8s} {mode:6s} done in {time.time() - t:.0f} s", flush=True)
    return [epoch_cost(json.loads((d / "metrics.json").read_text())) for d in dirs]


def summarise(base: list[dict], new: list[dict], matmul: dict, commit: str) -> dict:
    b = statistics.median(r["epoch_s"] for r in base)
    e = statistics.median(r["epoch_s"] for r in new)
    phases = {p: statistics.median(r["phases"][p] for r in new) for p in new[0]["phases"]}
    base_phases = {p: statistics.median(r["phases"][p] for r in base) for p in base[0]["phases"]}
    gflop = new[0]["model_gflop"]
    rate = gflop / phases["model"] if gflop else None
    peak = matmul["bfloat16" if new[0]["bf16"] else "float32"]
    return {"baseline_commit": commit, "baseline_epoch_s": b, "epoch_s": e, "speedup": b / e,
            "phases": phases, "baseline_phases": base_phases, "model_gflop": gflop,
            "model_gflops_per_s": rate, "baseline_model_gflops_per_s": gflop / base_phases["model"] if gflop else None,
            "bf16": new[0]["bf16"], "baseline_bf16": base[0]["bf16"],
            "matmul_peak_gflops": peak, "matmul_peak_gflops_by_dtype": matmul,
            "model_share_of_peak": rate / peak if rate else None,
            "b_tl_rows": new[0]["b_tl_rows"], "processes": len(new),
            "epoch_s_per_process": {"baseline": [r["epoch_s"] for r in base], "new": [r["epoch_s"] for r in new]}}


def table(res: dict) -> str:
    lines = ["| setting | mode | baseline epoch (s) | epoch (s) | speed-up | model phase GFLOP/s | matmul peak | share |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for scenario, modes in res["settings"].items():
        for mode, r in modes.items():
            lines.append(f"| {scenario} | {mode} | {r['baseline_epoch_s']:.1f} | {r['epoch_s']:.1f} | "
                         f"{r['speedup']:.2f}x | {r['model_gflops_per_s']:.1f} (was {r['baseline_model_gflops_per_s']:.1f}) | "
                         f"{r['matmul_peak_gflops']:.1f} | {r['model_share_of_peak']:.2f} |")
    lines += ["", "| setting | mode | " + " | ".join(PHASES + ("checkpoint_log",)) + " |",
              "| --- | --- | " + " | ".join("---" for _ in range(len(PHASES) + 1)) + " |"]
    for scenario, modes in res["settings"].items():
        for mode, r in modes.items():
            cells = [f"{r['baseline_phases'][p]:.1f} → {r['phases'][p]:.1f}" for p in PHASES + ("checkpoint_log",)]
            lines.append(f"| {scenario} | {mode} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--baseline", default="9a8cd20", help="the commit to compare with (a git worktree of it is made)")
    p.add_argument("--new", default="HEAD", help="the commit measured against it (a git worktree too)")
    p.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    p.add_argument("--modes", nargs="+", default=["beside", "alone"], choices=["beside", "alone"])
    p.add_argument("--epochs", type=int, default=3, help="epochs per process (>= 3: the first is a warm-up)")
    p.add_argument("--tl-rows", type=int, default=None, help="B^TL rows (default: per setting)")
    p.add_argument("--dataset-size", type=int, default=5000, help="static dataset rows (per-epoch work does not "
                                                                   "depend on it)")
    p.add_argument("--work", type=Path, default=ROOT / "runs" / "epoch_cost")
    p.add_argument("--data-dir", type=Path, default=None, help="dataset cache shared by every process")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "epoch_cost.json")
    p.add_argument("--override", nargs="*", default=[], help="extra hydra overrides for both code states (e.g. a "
                                                               "check of this script: scenario.model_train_num=5)")
    p.add_argument("--new-override", nargs="*", default=[], help="hydra overrides for the new code state only "
                                                                   "(e.g. bf16=auto)")
    p.add_argument("--table", action="store_true", help="print the table of an existing --out JSON")
    a = p.parse_args()
    if a.table:
        print(table(json.loads(a.out.read_text())))
        return 0
    if a.epochs < 3:
        p.error("--epochs must be >= 3")
    from torchrl_diffil.runtime import machine_info

    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", a.baseline], check=True, capture_output=True,
                            text=True).stdout.strip()
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", a.new], check=True, capture_output=True,
                          text=True).stdout.strip()
    a.work.mkdir(parents=True, exist_ok=True)
    base_tree, new_tree = worktree(commit, a.work), worktree(head, a.work)
    data_dir = a.data_dir or a.work / "datasets"
    res = {"machine": machine_info(), "baseline_commit": commit, "new_commit": head, "epochs_per_process": a.epochs,
           "overrides": a.override, "new_overrides": a.new_override, "load_average_1min_before": os.getloadavg()[0], "settings": {}}
    if a.out.exists():  # settings measured by an earlier invocation with the same commits and CPU are kept
        old = json.loads(a.out.read_text())
        if (old.get("baseline_commit"), old.get("new_commit"), old.get("machine", {}).get("cpu")) == \
                (commit, head, res["machine"]["cpu"]) and old.get("new_overrides", []) == a.new_override:
            res["settings"] = {k: v for k, v in old["settings"].items() if k not in a.settings}
    for scenario in a.settings:
        res["settings"][scenario] = {}
        for mode in a.modes:
            n = 2 if mode == "beside" else 1
            base = measure(base_tree, "baseline", scenario, mode, a, a.work, data_dir)
            new = measure(new_tree, "new", scenario, mode, a, a.work, data_dir)
            dtypes = ("float32", "bfloat16") if new[0]["bf16"] else ("float32",)
            res["settings"][scenario][mode] = summarise(base, new, {d: matmul_gflops(n, dtype=d) for d in dtypes},
                                                        commit)
            a.out.parent.mkdir(parents=True, exist_ok=True)
            a.out.write_text(json.dumps(res, indent=2))  # each result as it lands
    print(table(res))
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
