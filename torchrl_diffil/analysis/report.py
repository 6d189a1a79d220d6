"""Multi-seed reports of DIFF-IL runs: a Table-1-style markdown table and learning curves.

``python recipes/report.py <runs...> --out <dir>`` (or :func:`write_report`) searches the
given paths for ``metrics.json`` files written by ``recipes/diffil.py`` (and takes, given by
name, the result JSONs ``recipes/results.py summarize`` writes of long runs, whose run
directories may be gone), groups the runs by (scenario, method, budget) as recorded **in** the
file (never from the path), and writes

* ``report.md``: the table, which runs went into each cell, a per-run table, notes and
  links to the curves;
* ``table.md``: the table alone; ``summary.json``: every number of the table, with the run
  directories of each cell;
* ``curves/<scenario>.png``: evaluation return against learner env steps, one line per
  method and budget (mean over seeds, shaded ± std band), the paper's final DIFF-IL /
  ablation number and the shipped target expert for reference.

A run's **budget** is its budget name and the epochs it planned (``quick, 6 epochs``):
runs of different budgets are different cells, never averaged together (a 1-epoch smoke
run beside 6-epoch quick runs is its own row).

What a cell is (paper §5, Table 1): for each run, the mean of its last ``last`` (10)
evaluation episodes (``eval_returns[-10:]``, all evaluation episodes in order); then the mean
± std over the seeds of that (scenario, method, budget). The std is the population std (``ddof=0``,
numpy's default; 0 for one seed) — the paper does not say which it uses. For MuJoCo targets
(Cheetah, Walker, Hopper) the table and curves show the return divided by the episode
length (the mean forward velocity per step), which is what Table 1's 0-5 values look like
(docs/design.md, paper readings); they are marked †. A run found twice (same scenario,
method, budget and seed, e.g. a copied directory) is counted once, keeping the copy with the
most epochs done (the first found when they tie), with a warning that names both and says
which is kept and why.
"""
from __future__ import annotations

import json
import warnings
from dataclasses import asdict
from pathlib import Path

import numpy as np

from .common import json_safe, method_label, scenario_title
from .curves import target_references
from .paper import PAPER_RESULTS
from .plotting import figure_factory, save_figure

from .results import _scale, find_runs, run_budget, run_value, uses_per_step
from .tables import _method_order, _scenario_order, cells_text, cost_table, equal_steps_table, markdown_table, \
    protocol_table, runs_table, summarize

__all__ = ["plot_scenario_curves", "write_report", "seed_band", "CURVE_SIZE"]

CURVE_SIZE = (900, 540)  # PNG pixels (width, height) at dpi 100


# -------------------------------------------------------------------------------------------
# Learning curves
# -------------------------------------------------------------------------------------------
def _curve(m: dict) -> tuple[np.ndarray, np.ndarray]:
    rows = [r for r in m["history"] if "eval/return" in r and r["eval/return"] is not None]
    x = np.array([r["env_steps"] for r in rows], dtype=float)
    y = np.array([r["eval/return"] for r in rows], dtype=float) * _scale(m["scenario"])
    return x, y


def seed_band(runs: list[dict]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mean, std (ddof=0) and seed count of the runs' curves on the union of their env steps.

    Each run is linearly interpolated inside its own range only: where fewer seeds reached a
    step, mean and std are over those seeds (``n`` says how many).
    """
    curves = [c for c in map(_curve, runs) if c[0].size]
    if not curves:
        return (np.zeros(0),) * 4
    grid = np.unique(np.concatenate([x for x, _ in curves]))
    ys = np.full((len(curves), grid.size), np.nan)
    for i, (x, y) in enumerate(curves):
        inside = (grid >= x.min()) & (grid <= x.max())
        ys[i, inside] = np.interp(grid[inside], x, y)
    n = (~np.isnan(ys)).sum(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return grid, np.nanmean(ys, 0), np.nanstd(ys, 0), n


def plot_scenario_curves(runs: list[dict], scenario: str, out: str | Path, last: int = 10) -> Path:
    """Learning curves of every method (and budget) of ``scenario`` on one plot (mean ± std
    over seeds; runs of different budgets are separate lines)."""
    plt = figure_factory()

    fig, ax = plt.subplots(figsize=(CURVE_SIZE[0] / 100, CURVE_SIZE[1] / 100))
    runs = [m for m in runs if m["scenario"] == scenario]
    budgets = sorted({run_budget(r) for r in runs})
    groups = [(method, budget) for method in _method_order(r["method"] for r in runs) for budget in budgets
              if any(r["method"] == method and run_budget(r) == budget for r in runs)]
    paper_drawn = set()
    for i, (method, budget) in enumerate(groups):
        group = [r for r in runs if r["method"] == method and run_budget(r) == budget]
        x, mean, std, n = seed_band(group)
        color = f"C{i}"
        of_budget = f", {budget}" if len(budgets) > 1 else ""
        label = f"{method_label(method)} (ours{of_budget}, {len(group)} seed{'s' * (len(group) != 1)})"
        if x.size == 1:
            ax.errorbar(x, mean, yerr=std, fmt="o", color=color, label=label, capsize=3)
        else:
            ax.plot(x, mean, color=color, lw=1.6, label=label)
            ax.fill_between(x, mean - std, mean + std, color=color, alpha=0.2, lw=0)
        paper = PAPER_RESULTS.get(scenario, {}).get(method)
        if paper and method not in paper_drawn:
            paper_drawn.add(method)
            ax.axhline(paper[0], color=color, ls="--", lw=1, label=f"{method_label(method)} paper final: {paper[0]:.2f}")
    for j, (label, v) in enumerate(target_references(scenario, _scale(scenario)).items()):
        ax.axhline(v, color="0.3" if j == 0 else "0.6", ls="-." if j == 0 else ":", lw=1, label=f"{label}: {v:.2f}")
    per_step = uses_per_step(scenario)
    ax.set_xlabel("learner env steps in the target env")
    ax.set_ylabel("evaluation return per step (true target reward / H)" if per_step
                  else "evaluation return (true target reward, episode sum)")
    ax.set_title(f"{scenario_title(scenario)}: learning curves, mean ± std over seeds "
                 f"(shaded), deterministic evaluation episodes", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return save_figure(fig, out, dpi=100)


# -------------------------------------------------------------------------------------------
# The report
# -------------------------------------------------------------------------------------------
def write_report(paths, out_dir: str | Path, *, last: int = 10, baselines: bool = True, scenarios=None,
                 methods=None) -> dict:
    """Find the runs under ``paths`` and write ``report.md``, ``table.md``, ``summary.json`` and
    ``curves/<scenario>.png`` into ``out_dir``. Returns the summary (also in summary.json);
    its ``"cells_text"`` says which run directories went into each cell."""
    out_dir = Path(out_dir)
    runs = find_runs(paths, scenarios=scenarios, methods=methods)
    if not runs:
        raise FileNotFoundError(f"no recipes/diffil.py metrics.json found under {', '.join(map(str, paths))}")
    cells = summarize(runs, last)
    table = markdown_table(cells, baselines)
    curves = {}
    for s in _scenario_order({m["scenario"] for m in runs}):
        curves[s] = plot_scenario_curves(runs, s, out_dir / "curves" / f"{s}.png", last)
    out_dir.mkdir(parents=True, exist_ok=True)
    notes = [
        f"Each of our cells: mean ± std over seeds (n = seeds; population std, ddof=0) of each run's mean "
        f"return over its last {last} evaluation episodes (deterministic policy, true target reward, which "
        f"training never sees), then the runs' mean wall time and any one-off pre-training they share (D3IL's "
        f"feature model, once per scenario; per epoch: cost.md). Paper cells: Table 1 of the paper (5 seeds).",
        "† MuJoCo targets: return per step (episode sum / episode length, the mean forward velocity), "
        "the scale Table 1's values appear to use; the learning curves use the same scale.",
        "\\* at least one run of the cell is incomplete (fewer epochs than planned): its last evaluation "
        "episodes are from where it stopped.",
        "Runs are grouped by scenario, method and budget (budget name and epochs planned): runs of "
        "different budgets are separate rows, never averaged together. Which runs went into each cell: "
        "below.",
        "Our budgets are usually far below the paper's (see the env steps per run below): compare the "
        "numbers with that in mind.",
    ]
    cost = cost_table(runs)
    md = ["# DIFF-IL report", "", table, "", *[f"- {n}" for n in notes], "", "## Compute cost", "",
          "Wall time per epoch (everything: model steps, relabelling, SAC, collection, evaluation) and the "
          "process's peak resident memory; runs that shared the machine with other runs are slower.", "",
          cost, "", "## At equal learner env steps", "",
          "Each other method's run beside the DIFF-IL run of the same scenario and seed, at the same number "
          "of learner env steps (DIFF-IL's running last-10 mean at that point).", "",
          equal_steps_table(runs, last=last), "",
          "## Fixed-budget protocol", "",
          "The runs that ran their whole budget or stopped for a failure (a run stopped on success or still "
          "running is left out), with how many learned, the IQM and whether their curves held over the budget's "
          "last third: [docs/learning/protocol.md](../protocol.md).", "",
          protocol_table(runs, last), "",
          "## Cells", "", cells_text(cells, markdown=True), "", "## Learning curves", ""]
    md += [f"![{scenario_title(s)}](curves/{p.name})" for s, p in curves.items()]
    md += ["", "## Runs", "", runs_table(runs, last), ""]
    (out_dir / "report.md").write_text("\n".join(md))
    (out_dir / "table.md").write_text(table + "\n")
    (out_dir / "cost.md").write_text(cost + "\n")
    summary = {"last": last, "std": "population (ddof=0)",
               "cells": [{**asdict(c), "n": c.n} for c in cells.values()],
               "runs": [{k: m.get(k) for k in ("scenario", "method", "seed", "epochs_done", "epochs_planned",
                                               "env_steps", "run_dir")} | {"budget": run_budget(m),
                                                                           "value": run_value(m, last)}
                        for m in runs],
               "curves": {s: str(p) for s, p in curves.items()}, "cells_text": cells_text(cells)}
    summary = json_safe(summary)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
