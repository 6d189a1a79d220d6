"""The runs a report reads: finding ``metrics.json`` files (and result JSONs), and what one run is
worth (its budget, its last-10 value, its cost); how they are grouped and shown:
:mod:`~torchrl_diffil.analysis.report`."""
from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np

from ..envs import ENV_SPECS, changed_renderings
from ..envs.scenarios import scenario_envs
from ..objectives import METHOD_NAMES, METHODS
from ..trainers.config import variant_options

__all__ = ["find_runs", "run_value", "run_budget", "uses_per_step", "earlier_renderings", "OUR_METHODS",
           "PAPER_BASELINES"]

#: our methods in table order (``recipes/diffil.py method=...``): the registry's order
OUR_METHODS = METHOD_NAMES
#: the comparison methods of the paper's Table 1, in its column order (their paper numbers are
#: shown even where we have no run of them)
PAPER_BASELINES = tuple(n for n, m in METHODS.items() if m.paper_column and m.learner != "diffil")
_REQUIRED = ("scenario", "method", "seed", "eval_returns", "history")


def _as_metrics(m: dict) -> dict:
    """A learning result JSON (``recipes/results.py summarize``: the run's metrics with its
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
    (``"; sac.lr=0.0003"``, :func:`~torchrl_diffil.trainers.config.variant_options`), so such runs
    are never averaged with today's defaults."""
    config = metrics.get("config") or {}
    name = (config.get("budget") or {}).get("name", "?")
    epochs = metrics.get("epochs_planned", "?")
    earlier = "".join(f"; {e} rendering {r}" for e, r in earlier_renderings(metrics).items())
    variant = "".join(f"; {k}={v}" for k, v in variant_options(config, metrics.get("scenario")).items())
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
