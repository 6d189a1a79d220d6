"""Multi-seed reports of DIFF-IL runs: a Table-1-style markdown table and learning curves.

``python recipes/report.py <runs...> --out <dir>`` (or :func:`write_report`) searches the
given paths for ``metrics.json`` files written by ``recipes/diffil.py`` (and takes, given by
name, the result JSONs ``benchmarks/learning.py summarize`` writes of long runs, whose run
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
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..envs import ALL_SCENARIOS, ENV_SPECS, changed_renderings
from ..envs.scenarios import scenario_envs
from ..objectives import METHOD_NAMES, METHODS
from ..trainers.config import variant_options
from .common import json_safe, method_label, scenario_title
from .curves import target_references
from .paper import PAPER_RESULTS
from .plotting import figure_factory, save_figure

__all__ = ["find_runs", "run_value", "run_budget", "uses_per_step", "summarize", "markdown_table", "runs_table",
           "cells_text", "cost_table", "equal_steps_table", "last10_at_steps", "plot_scenario_curves", "write_report", "CellSummary", "OUR_METHODS",
           "PAPER_BASELINES", "CURVE_SIZE"]

#: our methods in table order (``recipes/diffil.py method=...``): the registry's order
OUR_METHODS = METHOD_NAMES
#: the comparison methods of the paper's Table 1, in its column order (their paper numbers are
#: shown even where we have no run of them)
PAPER_BASELINES = tuple(n for n, m in METHODS.items() if m.paper_column and m.learner != "diffil")
CURVE_SIZE = (900, 540)  # PNG pixels (width, height) at dpi 100
_REQUIRED = ("scenario", "method", "seed", "eval_returns", "history")


def _as_metrics(m: dict) -> dict:
    """A learning result JSON (``benchmarks/learning.py summarize``: the run's metrics with its
    per-epoch rows under ``per_epoch``) read as the run's ``metrics.json``; other dicts as they are."""
    if isinstance(m, dict) and "history" not in m and isinstance(m.get("per_epoch"), list):
        return {**m, "history": m["per_epoch"]}
    return m


def earlier_renderings(metrics: dict) -> dict[str, int]:
    """The run's paper envs that render differently today (``envs.RENDER_REVISIONS``), with the
    revision the run saw (``metrics["render_revisions"]``; runs from before it was recorded: 1).
    Empty for a method that never sees frames (``MethodSpec.from_pixels``): its runs hold as they are."""
    spec = METHODS.get(metrics.get("method"))
    if spec is not None and not spec.from_pixels:
        return {}
    scenario = (metrics.get("config") or {}).get("scenario") or {}
    envs = [e for e in (scenario.get("source"), scenario.get("target")) if e]
    return changed_renderings(metrics.get("render_revisions") or {}, envs)


def run_budget(metrics: dict) -> str:
    """The budget a run was planned with, as grouped and shown: ``"<name>, <epochs> epochs"``
    (the budget name of its config and the epochs it planned), plus the earlier rendering of an
    env it ran on (``"; cs rendering 1"``) and each method option it changed from the defaults
    (``"; sac_lr=0.0003"``, :func:`~torchrl_diffil.trainers.config.variant_options`), so such runs
    are never averaged with today's defaults."""
    config = metrics.get("config") or {}
    name = (config.get("budget") or {}).get("name", "?")
    epochs = metrics.get("epochs_planned", "?")
    earlier = "".join(f"; {e} rendering {r}" for e, r in earlier_renderings(metrics).items())
    variant = "".join(f"; {k}={v}" for k, v in variant_options(config).items())
    return f"{name}, {epochs} epoch{'' if epochs == 1 else 's'}{earlier}{variant}"


def _run_key(m: dict) -> tuple:
    return m["scenario"], m["method"], run_budget(m), int(m["seed"])


def uses_per_step(scenario: str) -> bool:
    """MuJoCo targets are compared per step (return / episode length), as Table 1 appears to."""
    spec = ENV_SPECS.get(scenario_envs(scenario)[1])
    return spec is not None and spec.family == "mujoco"


def _scale(scenario: str) -> float:
    return 1.0 / ENV_SPECS[scenario_envs(scenario)[1]].expert_episode_length if uses_per_step(scenario) else 1.0


# -------------------------------------------------------------------------------------------
# Finding runs
# -------------------------------------------------------------------------------------------
def _shown(path: Path) -> str:
    """A path as the report shows it: relative to the working directory when under it (a report
    committed from a clone names its files as a reader's clone has them)."""
    try:
        return str(path.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def find_runs(paths, *, scenarios=None, methods=None) -> list[dict]:
    """Every ``metrics.json`` under ``paths`` (files, run directories or trees), loaded; a file
    given by name may also be a learning result JSON (:func:`_as_metrics`).

    Each returned dict is the metrics content plus ``"run_dir"``. Files that are not DIFF-IL
    run metrics (other keys, unreadable JSON) are skipped with a warning. Duplicates of
    (scenario, method, budget, seed) are counted once, with a warning naming both copies and
    the one kept: the copy with the most epochs done, the first found when they tie.
    """
    files: list[Path] = []
    for p in map(Path, paths):
        if p.is_file():
            files.append(p)
        elif (p / "metrics.json").is_file():
            files.append(p / "metrics.json")
        elif p.is_dir():
            files += sorted(p.rglob("metrics.json"))
        else:
            warnings.warn(f"{p}: no such file or directory", stacklevel=2)
    runs: dict[tuple, dict] = {}
    for f in dict.fromkeys(x.resolve() for x in files):
        try:
            m = _as_metrics(json.loads(f.read_text()))
        except (OSError, json.JSONDecodeError) as err:
            warnings.warn(f"{f}: skipped, unreadable ({err})", stacklevel=2)
            continue
        if not isinstance(m, dict) or any(k not in m for k in _REQUIRED) or not _known_scenario(m.get("scenario")):
            warnings.warn(f"{f}: skipped, neither a recipes/diffil.py metrics.json nor a learning result JSON",
                          stacklevel=2)
            continue
        if (scenarios and m["scenario"] not in scenarios) or (methods and m["method"] not in methods):
            continue
        m["run_dir"] = _shown(f.parent if f.name == "metrics.json" else f)
        key = _run_key(m)
        if key in runs:
            old = runs[key]
            new_done, old_done = m.get("epochs_done", 0), old.get("epochs_done", 0)
            keep = m if new_done > old_done else old
            why = (f"it has more epochs done ({max(new_done, old_done)} vs {min(new_done, old_done)})"
                   if new_done != old_done else f"both have {old_done} epochs done: the first found is kept")
            warnings.warn(f"{key[0]} / {key[1]} / seed {key[3]} ({key[2]}) found twice, in {old['run_dir']} and "
                          f"{m['run_dir']}: counting {keep['run_dir']} only, because {why}", stacklevel=2)
            runs[key] = keep
        else:
            runs[key] = m
    return [runs[k] for k in sorted(runs)]


def _known_scenario(scenario) -> bool:
    try:
        scenario_envs(scenario)
    except KeyError:
        return False
    return True


def run_value(metrics: dict, last: int = 10) -> float | None:
    """The run's number for the table: mean of its last ``last`` evaluation episodes (per step
    for MuJoCo targets); ``None`` when it has no evaluation yet."""
    rets = metrics["eval_returns"][-last:]
    if not rets:
        return None
    return float(np.mean(rets)) * _scale(metrics["scenario"])


# -------------------------------------------------------------------------------------------
# The table
# -------------------------------------------------------------------------------------------
@dataclass
class CellSummary:
    """One cell of the table: the runs of one (scenario, method, budget), over seeds."""

    scenario: str
    method: str
    budget: str = ""
    run_dirs: list = field(default_factory=list)
    seeds: list = field(default_factory=list)
    values: list = field(default_factory=list)
    mean: float = float("nan")
    std: float = float("nan")
    incomplete: int = 0
    env_steps: list = field(default_factory=list)
    per_step: bool = False
    paper: tuple | None = None

    @property
    def n(self) -> int:
        return len(self.values)


def summarize(runs: list[dict], last: int = 10) -> dict[tuple[str, str, str], CellSummary]:
    """``{(scenario, method, budget): CellSummary}``: per-seed values, mean and population std
    (runs without an evaluation yet are left out)."""
    cells: dict[tuple[str, str, str], CellSummary] = {}
    for m in runs:
        v = run_value(m, last)
        if v is None:
            continue
        key = (m["scenario"], m["method"], run_budget(m))
        c = cells.setdefault(key, CellSummary(*key, per_step=uses_per_step(m["scenario"]),
                                              paper=PAPER_RESULTS.get(m["scenario"], {}).get(m["method"])))
        c.run_dirs.append(m["run_dir"])
        c.seeds.append(int(m["seed"]))
        c.values.append(v)
        c.env_steps.append(int(m.get("env_steps", 0)))
        if m.get("epochs_done", 0) < m.get("epochs_planned", 0):
            c.incomplete += 1
    for c in cells.values():
        c.mean = float(np.mean(c.values))
        c.std = float(np.std(c.values))  # ddof=0
    return cells


def _fmt(mean: float, std: float) -> str:
    return f"{mean:.2f} ± {std:.2f}"


def _scenario_order(scenarios) -> list[str]:
    """The paper's scenarios in Table 1 order, then user scenarios by id."""
    scenarios = set(scenarios)
    return [s for s in ALL_SCENARIOS if s in scenarios] + sorted(scenarios - set(ALL_SCENARIOS))


def _method_order(methods) -> list[str]:
    """Our methods in registry order, then any other method name found, sorted."""
    methods = set(methods)
    return [m for m in OUR_METHODS if m in methods] + sorted(methods - set(OUR_METHODS))


def markdown_table(cells: dict, baselines: bool = True) -> str:
    """Table 1 layout: a row per scenario and budget, for each method we ran ``ours`` then
    ``paper`` columns (in registry order: DIFF-IL, its ablations, the comparison methods, the
    oracle SAC line), then the paper numbers of the comparison methods we did not run
    (``baselines``)."""
    ours = _method_order(k[1] for k in cells)
    cols: list[tuple[str, str]] = []
    for m in ours:
        cols.append((m, "ours"))
        if any(m in PAPER_RESULTS[s] for s in PAPER_RESULTS):
            cols.append((m, "paper"))
    if baselines:
        cols += [(m, "paper") for m in PAPER_BASELINES if m not in ours]
    header = ["scenario", "budget"] + [f"{method_label(m)} ({kind})" for m, kind in cols]
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join(["---", "---"] + ["---:"] * len(cols)) + " |"]
    for s in _scenario_order({k[0] for k in cells}):
        for budget in sorted({k[2] for k in cells if k[0] == s}):
            row = [scenario_title(s) + (" †" if uses_per_step(s) else ""), budget]
            for m, kind in cols:
                if kind == "paper":
                    p = PAPER_RESULTS.get(s, {}).get(m)
                    row.append(_fmt(*p) if p else "—")
                else:
                    c = cells.get((s, m, budget))
                    row.append("—" if c is None else
                               f"**{_fmt(c.mean, c.std)}** (n={c.n}{'*' if c.incomplete else ''})")
            lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def cells_text(cells: dict, markdown: bool = False) -> str:
    """Which runs went into each cell, one line per cell (``markdown``: a bullet list)."""
    scenarios, methods = _scenario_order({k[0] for k in cells}), _method_order({k[1] for k in cells})
    lines = []
    for s, m, budget in sorted(cells, key=lambda k: (scenarios.index(k[0]), methods.index(k[1]), k[2])):
        c = cells[s, m, budget]
        dirs = ", ".join(f"`{d}`" if markdown else d for d in c.run_dirs)
        line = (f"{scenario_title(s)} / {method_label(m)} / {budget}: {c.n} run{'s' * (c.n != 1)} "
                f"(seeds {', '.join(map(str, c.seeds))}): {dirs}")
        lines.append(f"- {line}" if markdown else line)
    return "\n".join(lines)


def run_cost(metrics: dict) -> tuple[float | None, float | None]:
    """``(seconds per epoch, peak memory in MiB)`` of a run: its wall time over its epochs, and
    the largest process peak resident memory its epochs recorded (``None`` when unrecorded)."""
    done = metrics.get("epochs_done") or 0
    per_epoch = metrics["wall_time_s"] / done if done and metrics.get("wall_time_s") is not None else None
    peaks = [r["memory/peak_rss_mib"] for r in metrics["history"] if r.get("memory/peak_rss_mib") is not None]
    return per_epoch, (max(peaks) if peaks else None)


def cost_table(runs: list[dict]) -> str:
    """Compute cost beside accuracy: per scenario, method and budget, the mean wall time per
    epoch and the largest peak memory over its runs, and the runs' device and threads."""
    groups: dict[tuple, list] = {}
    for m in runs:
        groups.setdefault((m["scenario"], m["method"], run_budget(m)), []).append(m)
    scenarios, methods = _scenario_order({k[0] for k in groups}), _method_order({k[1] for k in groups})
    lines = ["| scenario | method | budget | runs | s / epoch | peak memory (MiB) | device, precision, threads "
             "(model/RL) | CPU (torch kernels) |", "| --- | --- | --- | ---: | ---: | ---: | --- | --- |"]
    for key in sorted(groups, key=lambda k: (scenarios.index(k[0]), methods.index(k[1]), k[2])):
        costs = [run_cost(m) for m in groups[key]]
        secs = [c[0] for c in costs if c[0] is not None]
        mems = [c[1] for c in costs if c[1] is not None]
        lines.append(f"| {scenario_title(key[0])} | {method_label(key[1])} | {key[2]} | {len(groups[key])} | "
                     f"{f'{np.mean(secs):.1f}' if secs else '—'} | {f'{max(mems):.0f}' if mems else '—'} | "
                     f"{'; '.join(sorted({_run_settings(m) for m in groups[key]}))} | "
                     f"{'; '.join(sorted({_run_cpu(m) for m in groups[key]}))} |")
    return "\n".join(lines)


def _run_settings(metrics: dict) -> str:
    """A run's device, precision and threads, as its config records them."""
    c = metrics.get("config") or {}
    precision = "?" if "bf16" not in c else ("bf16" if c["bf16"] else "fp32")
    return f"{c.get('device', '?')}, {precision}, {c.get('threads_model', '?')}/{c.get('threads_rl', '?')}"


def _run_cpu(metrics: dict) -> str:
    """The CPU a summarized run was timed on (``machine`` of a result JSON; ``—`` when unrecorded):
    bf16 autocast is fast only with AVX-512 bf16 kernels, so costs differ several-fold by CPU."""
    mach = metrics.get("machine") or {}
    if not mach.get("cpu"):
        return "—"
    return f"{mach['cpu']} ({mach['torch_cpu_capability']})" if mach.get("torch_cpu_capability") else mach["cpu"]


def last10_at_steps(metrics: dict, env_steps: int) -> float | None:
    """A run's running last-10 mean at its last evaluated epoch with at most ``env_steps`` learner
    env steps (per step for MuJoCo targets); ``None`` when it had no evaluation by then."""
    rows = [r for r in metrics["history"] if r.get("eval/last10_mean") is not None and r["env_steps"] <= env_steps]
    return rows[-1]["eval/last10_mean"] * _scale(metrics["scenario"]) if rows else None


def equal_steps_table(runs: list[dict], reference: str = "diffil", last: int = 10) -> str:
    """Each other method's runs beside the ``reference`` method's runs at the same number of
    learner env steps (same scenario and seed): the comparison at equal cost in env steps, where
    budgets differ (e.g. a 50-epoch baseline beside a 150-epoch DIFF-IL run)."""
    refs = {(m["scenario"], int(m["seed"])): m for m in runs if m["method"] == reference}
    lines = [f"| scenario | method | seed | learner env steps | last-{last} mean | {method_label(reference)} "
             "at the same env steps |", "| --- | --- | ---: | ---: | ---: | ---: |"]
    for m in runs:
        if m["method"] == reference or run_value(m, last) is None:
            continue
        ref = refs.get((m["scenario"], int(m["seed"])))
        at = last10_at_steps(ref, m["env_steps"]) if ref is not None else None
        lines.append(f"| {scenario_title(m['scenario'])} | {method_label(m['method'])} | {m['seed']} | "
                     f"{m['env_steps']:,} | {run_value(m, last):.2f} | {'—' if at is None else f'{at:.2f}'} |")
    return "\n".join(lines)


def runs_table(runs: list[dict], last: int = 10) -> str:
    """One row per run: seed, budget, epochs, env steps, the run's value, its directory."""
    lines = ["| scenario | method | seed | budget | epochs | learner env steps | eval episodes | "
             f"last-{last} mean | run directory |", "| --- | --- | ---: | --- | ---: | ---: | ---: | ---: | --- |"]
    for m in runs:
        v = run_value(m, last)
        budget = run_budget(m)
        lines.append(f"| {scenario_title(m['scenario'])} | {method_label(m['method'])} | "
                     f"{m['seed']} | {budget} | {m.get('epochs_done', '?')}/{m.get('epochs_planned', '?')} | "
                     f"{m.get('env_steps', 0):,} | {len(m['eval_returns'])} | "
                     f"{'—' if v is None else f'{v:.2f}'} | `{m['run_dir']}` |")
    return "\n".join(lines)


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
        f"training never sees). Paper cells: Table 1 of the paper (5 seeds).",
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
