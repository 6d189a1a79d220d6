"""The report's tables: Table-1-style cells over seeds, the cost, equal-env-steps and per-run
tables (what a cell is: :mod:`~torchrl_diffil.analysis.report`)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..envs import ALL_SCENARIOS
from .common import method_label, scenario_title
from .paper import PAPER_RESULTS, scenario_target

from .results import OUR_METHODS, PAPER_BASELINES, _scale, earlier_renderings, run_budget, run_value, uses_per_step

__all__ = ["CellSummary", "summarize", "markdown_table", "cells_text", "cost_table", "equal_steps_table",
           "runs_table", "last10_at_steps", "run_cost", "reference_run", "run_protocol", "iqm_with_ci",
           "protocol_table", "run_pretrain_s", "IQM_FROM_RUNS"]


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
    wall_s: list = field(default_factory=list)  # each run's wall time, where recorded
    pretrain_s: float = 0.0  # a one-off pre-training the runs share (D3IL's), not in their wall times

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
        if m.get("wall_time_s") is not None:
            c.wall_s.append(float(m["wall_time_s"]))
        c.pretrain_s = max(c.pretrain_s, run_pretrain_s(m))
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


def _hours(seconds: float) -> str:
    return f"{seconds / 3600:.1f} h" if seconds >= 360 else f"{seconds / 60:.0f} min"


def _cell(c: CellSummary) -> str:
    """``**mean ± std** (n=k, cost)``, ``*`` when a run stopped early, the cost the runs' mean wall
    time and any one-off pre-training they share; from :data:`IQM_FROM_RUNS` runs on also the IQM
    with its stratified-bootstrap 95 % interval (:func:`iqm_with_ci`)."""
    cost = f", {_hours(float(np.mean(c.wall_s)))}/run" if c.wall_s else ""
    if c.pretrain_s:
        cost += f" + {_hours(c.pretrain_s)} pre-training"
    text = f"**{_fmt(c.mean, c.std)}** (n={c.n}{'*' if c.incomplete else ''}{cost})"
    if c.n >= IQM_FROM_RUNS:
        q, lo, hi = iqm_with_ci(c.values)
        text += f"; IQM {q:.2f} [{lo:.2f}, {hi:.2f}]"
    return text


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
                    row.append("—" if c is None else _cell(c))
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
    epoch and the largest peak memory over its runs, the runs' device and threads, and a one-off
    pre-training they share (D3IL's), which their epochs do not include."""
    groups: dict[tuple, list] = {}
    for m in runs:
        groups.setdefault((m["scenario"], m["method"], run_budget(m)), []).append(m)
    scenarios, methods = _scenario_order({k[0] for k in groups}), _method_order({k[1] for k in groups})
    lines = ["| scenario | method | budget | runs | s / epoch | peak memory (MiB) | device, precision, threads "
             "(model/RL) | CPU (torch kernels) | one-off pre-training (h) |",
             "| --- | --- | --- | ---: | ---: | ---: | --- | --- | ---: |"]
    for key in sorted(groups, key=lambda k: (scenarios.index(k[0]), methods.index(k[1]), k[2])):
        costs = [run_cost(m) for m in groups[key]]
        secs = [c[0] for c in costs if c[0] is not None]
        mems = [c[1] for c in costs if c[1] is not None]
        lines.append(f"| {scenario_title(key[0])} | {method_label(key[1])} | {key[2]} | {len(groups[key])} | "
                     f"{f'{np.mean(secs):.1f}' if secs else '—'} | {f'{max(mems):.0f}' if mems else '—'} | "
                     f"{'; '.join(sorted({_run_settings(m) for m in groups[key]}))} | "
                     f"{'; '.join(sorted({_run_cpu(m) for m in groups[key]}))} | "
                     f"{_pretrain_hours(groups[key])} |")
    return "\n".join(lines)


def run_pretrain_s(metrics: dict) -> float:
    """The wall time of a one-off pre-training a run used (D3IL's feature model, built once per
    scenario and cached, shared by its seeds), in seconds; 0 for methods without one."""
    return max((r["d3il/pretrain_wall_s"] for r in metrics["history"] if r.get("d3il/pretrain_wall_s")), default=0.0)


def _pretrain_hours(runs: list[dict]) -> str:
    """:func:`run_pretrain_s` of runs that share it, in hours; ``—`` for methods without one."""
    secs = max(run_pretrain_s(m) for m in runs)
    return f"{secs / 3600:.1f}" if secs else "—"


def _run_settings(metrics: dict) -> str:
    """A run's device, precision and threads, as its config records them."""
    c = metrics.get("config") or {}
    precision = "?" if "bf16" not in c else ("bf16" if c["bf16"] else "fp32")
    return f"{c.get('device', '?')}, {precision}, {c.get('threads_model', '?')}/{c.get('threads_rl', '?')}"


def _run_cpu(metrics: dict) -> str:
    """The CPU(s) a summarized run was timed on: its ``segments``' machines (``?`` for a process
    that went unrecorded, e.g. before a resume under newer code), else ``machine``; ``—`` when
    unrecorded. bf16 autocast is fast only with AVX-512 bf16 kernels, so costs differ several-fold by CPU."""
    segments = metrics.get("segments") or []
    names = []
    for mach in [seg.get("machine") or {} for seg in segments] or [metrics.get("machine") or {}]:
        if mach.get("cpu"):
            name = f"{mach['cpu']} ({mach['torch_cpu_capability']})" if mach.get("torch_cpu_capability") else mach["cpu"]
        elif segments:
            name = "?"
        else:
            continue
        if name not in names:
            names.append(name)
    return " + ".join(names) or "—"


def last10_at_steps(metrics: dict, env_steps: int) -> float | None:
    """A run's running last-10 mean at its last evaluated epoch with at most ``env_steps`` learner
    env steps (per step for MuJoCo targets); ``None`` when it had no evaluation by then."""
    rows = [r for r in metrics["history"] if r.get("eval/last10_mean") is not None and r["env_steps"] <= env_steps]
    return rows[-1]["eval/last10_mean"] * _scale(metrics["scenario"]) if rows else None


def reference_run(candidates: list[dict], run: dict) -> dict | None:
    """The run of ``candidates`` (the reference method's) that ``run`` is compared with at equal
    env steps: the same scenario and seed, its envs rendered as ``run``'s were (a state-based
    method's run, which sees no frames, is compared with a run on today's renderings), and at
    least ``run``'s env steps done; of several, the one with the most env steps."""
    want = earlier_renderings(run)
    fits = [r for r in candidates if r["scenario"] == run["scenario"] and int(r["seed"]) == int(run["seed"])
            and earlier_renderings(r) == want and r.get("env_steps", 0) >= run.get("env_steps", 0)]
    return max(fits, key=lambda r: r.get("env_steps", 0), default=None)


def equal_steps_table(runs: list[dict], reference: str = "diffil", last: int = 10) -> str:
    """Each other method's runs beside a ``reference`` method's run at the same number of learner
    env steps (:func:`reference_run`: same scenario, seed and rendering): the comparison at equal
    cost in env steps, where budgets differ (e.g. a 50-epoch baseline beside a 150-epoch DIFF-IL
    run). The last column names the reference run's budget."""
    refs = [m for m in runs if m["method"] == reference]
    lines = [f"| scenario | method | seed | learner env steps | last-{last} mean | {method_label(reference)} "
             f"at the same env steps | {method_label(reference)} run |",
             "| --- | --- | ---: | ---: | ---: | ---: | --- |"]
    for m in runs:
        if m["method"] == reference or run_value(m, last) is None:
            continue
        ref = reference_run(refs, m)
        at = last10_at_steps(ref, m["env_steps"]) if ref is not None else None
        lines.append(f"| {scenario_title(m['scenario'])} | {method_label(m['method'])} | {m['seed']} | "
                     f"{m['env_steps']:,} | {run_value(m, last):.2f} | {'—' if at is None else f'{at:.2f}'} | "
                     f"{'—' if ref is None else run_budget(ref)} |")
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
# The fixed-budget protocol
# -------------------------------------------------------------------------------------------
#: runs a cell needs before it shows an IQM with its bootstrap interval (fewer: mean ± std only)
IQM_FROM_RUNS = 3


def run_protocol(metrics: dict, last: int = 10) -> dict:
    """A run's numbers under the fixed-budget protocol (docs/learning/protocol.md):
    ``counts``: it ran its whole budget, or stopped early for a failure (``stopped_for_failure``,
    counted with its value at the stop); a run stopped for any other reason (a success stop, the
    machine's time) or still running does not count. ``value``: the paper's measure (its last
    ``last`` evaluation episodes); ``last_third_mean`` / ``_best`` / ``_worst``: over the
    10-episode deterministic evaluations of the budget's last third (epochs past two thirds of
    those planned), ``None`` without one; ``holds``: that mean within one paper σ of ``value``
    (``None`` without both)."""
    planned = metrics.get("epochs_planned") or 0
    complete = (metrics.get("epochs_done") or 0) >= planned > 0
    scale = _scale(metrics["scenario"])
    third = [r["eval/final_mean"] * scale for r in metrics["history"]
             if r.get("eval/final_mean") is not None and r["epoch"] > 2 * planned / 3]
    value = run_value(metrics, last)
    mean = float(np.mean(third)) if third else None
    paper = PAPER_RESULTS.get(metrics["scenario"], {}).get(metrics["method"])
    return {"counts": complete or bool(metrics.get("stopped_for_failure")), "complete": complete, "value": value,
            "last_third_mean": mean, "last_third_best": max(third) if third else None,
            "last_third_worst": min(third) if third else None, "last_third_evaluations": len(third),
            "holds": None if mean is None or value is None or paper is None else bool(abs(mean - value) <= paper[1])}


def iqm_with_ci(values, reps: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """The interquartile mean of ``values`` (one score per run) and its 95 % bootstrap interval
    over runs, as rliable computes them (Agarwal et al., 2021; one task, so the stratified
    bootstrap resamples runs): ``(iqm, low, high)``."""
    from rliable import library as rly
    from rliable import metrics as rm

    scores = {"runs": np.asarray(values, dtype=float).reshape(-1, 1)}
    point, interval = rly.get_interval_estimates(scores, lambda x: np.array([rm.aggregate_iqm(x)]), reps=reps,
                                                 random_state=np.random.RandomState(seed))
    return float(point["runs"][0]), float(interval["runs"][0, 0]), float(interval["runs"][1, 0])


def _learned_bar(metrics: dict) -> float | None:
    """Midway between the target's random policy and the scenario's DIFF-IL target
    (:func:`~torchrl_diffil.analysis.paper.scenario_target`), for every method alike: a method's
    own paper number can sit at random level (DeGAIL on CS-to-Pend 6.0 ± 17.5), which would count
    a run that learned nothing."""
    target = scenario_target(metrics["scenario"])
    random = (metrics.get("references") or {}).get("target random policy")
    if target is None or random is None:
        return None
    return (random * _scale(metrics["scenario"]) + target) / 2


def protocol_table(runs: list[dict], last: int = 10) -> str:
    """Per scenario, method and budget, the runs that count under the fixed-budget protocol
    (:func:`run_protocol`): their mean ± std, how many learned (ended above midway between
    random and the target), the IQM with its 95 % interval from :data:`IQM_FROM_RUNS` runs on,
    the last third's mean and how many runs held their level; and the runs left out."""
    groups: dict[tuple, list] = {}
    for m in runs:
        groups.setdefault((m["scenario"], m["method"], run_budget(m)), []).append(m)
    scenarios, methods = _scenario_order({k[0] for k in groups}), _method_order({k[1] for k in groups})
    lines = [f"| scenario | method | budget | runs (left out) | last-{last} mean ± std | learned | IQM [95 % CI] "
             "| last third: mean (worst) | curve held | paper |",
             "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for key in sorted(groups, key=lambda k: (scenarios.index(k[0]), methods.index(k[1]), k[2])):
        rows = [(m, run_protocol(m, last)) for m in groups[key]]
        counted = [(m, p) for m, p in rows if p["counts"] and p["value"] is not None]
        left_out = len(rows) - len(counted)
        values = [p["value"] for _, p in counted]
        bars = [_learned_bar(m) for m, _ in counted]
        learned = "—" if not counted or None in bars else \
            f"{sum(v > b for v, b in zip(values, bars))} of {len(counted)}"
        iqm = "—"
        if len(values) >= IQM_FROM_RUNS:
            q, lo, hi = iqm_with_ci(values)
            iqm = f"{q:.2f} [{lo:.2f}, {hi:.2f}]"
        thirds = [p["last_third_mean"] for _, p in counted if p["last_third_mean"] is not None]
        worst = [p["last_third_worst"] for _, p in counted if p["last_third_worst"] is not None]
        held = [p["holds"] for _, p in counted if p["holds"] is not None]
        paper = PAPER_RESULTS.get(key[0], {}).get(key[1])
        lines.append(f"| {scenario_title(key[0])} | {method_label(key[1])} | {key[2]} | {len(counted)} ({left_out}) "
                     f"| {_fmt(np.mean(values), np.std(values)) if values else '—'} | {learned} | {iqm} "
                     f"| {f'{np.mean(thirds):.2f} ({min(worst):.2f})' if thirds else '—'} "
                     f"| {f'{sum(held)} of {len(held)}' if held else '—'} | {_fmt(*paper) if paper else '—'} |")
    return "\n".join(lines)
