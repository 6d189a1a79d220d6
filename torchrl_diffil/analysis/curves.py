"""Learning curves: evaluation return against environment steps, with reference lines."""
from __future__ import annotations

from pathlib import Path

from ..envs.scenarios import scenario_envs
from ..objectives import method_label
from .paper import PAPER_RESULTS
from .plotting import figure_factory, save_figure

__all__ = ["plot_learning_curve", "target_returns", "target_references", "run_references", "paper_reference", "plot_run_learning_curve"]


def _target_records(scenario: str) -> tuple[dict, dict | None]:
    """The scenario's target expert's record (``{}`` when none ships) and its random policy's
    (:func:`~torchrl_diffil.data.experts.random_reference`, also for a target without an expert)."""
    from ..data.experts import expert_info, random_reference

    target = scenario_envs(scenario)[1]
    try:
        info = expert_info(target)
    except FileNotFoundError:
        info = {}
    return info, random_reference(target)


def target_returns(scenario: str) -> dict[str, float]:
    """``{"target expert": return, "target random policy": return}``, those known: a result's
    ``references``."""
    info, random = _target_records(scenario)
    refs = {}
    if info.get("expert_return_mean") is not None:
        refs["target expert"] = info["expert_return_mean"]
    if random is not None:
        refs["target random policy"] = random["random_return_mean"]
    return refs


def target_references(scenario: str, scale: float = 1.0) -> dict[str, float]:
    """``{label: return}`` of the shipped target expert and of the target's random policy
    (times ``scale``; :func:`target_returns`), the expert labelled with its kind; empty when
    neither is known."""
    info, _ = _target_records(scenario)
    return {(f"{k} ({info.get('kind', 'shipped')})" if k == "target expert" else k): v * scale
            for k, v in target_returns(scenario).items()}


def paper_reference(scenario: str, paper: dict | None = None) -> dict[str, float]:
    """``{"paper DIFF-IL": value}``: Table 1's DIFF-IL number for ``scenario`` (or of ``paper``, a
    result JSON's ``paper`` entry) on a curve's episode-return scale (a MuJoCo number is per
    step: times the episode length); empty when Table 1 has none."""
    from .results import _scale

    value = (PAPER_RESULTS.get(scenario, {}) if paper is None else paper).get("diffil")
    return {"paper DIFF-IL": value[0] / _scale(scenario)} if value else {}


def run_references(scenario: str) -> dict[str, float]:
    """The reference lines of one run's learning curve: the paper's final DIFF-IL return (when
    Table 1 has the scenario) and :func:`target_references`."""
    return {**paper_reference(scenario), **target_references(scenario)}


def plot_learning_curve(metrics: dict, path: str | Path, references: dict | None = None) -> Path:
    """Plot ``eval/return`` of a run's history against env steps, with reference lines.

    Args:
        metrics: the ``metrics.json`` content of a run.
        references: optional ``{label: value}`` horizontal lines (expert, random, paper).
    """
    plt = figure_factory()

    rows = [r for r in metrics["history"] if "eval/return" in r]
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.plot([r["env_steps"] for r in rows], [r["eval/return"] for r in rows], marker="o", ms=3,
            label=f"{method_label(metrics['method'])} (seed {metrics['seed']})")
    for i, (label, value) in enumerate((references or {}).items()):
        ax.axhline(value, ls="--", lw=1, color=f"C{i + 1}", label=f"{label}: {value:.1f}")
    ax.set_xlabel("target env steps (learner)")
    ax.set_ylabel("evaluation return (true target reward)")
    ax.set_title(f"{metrics['scenario']}: {method_label(metrics['method'])} learning curve")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_run_learning_curve(metrics: dict, run_dir: str | Path) -> Path:
    """``<run_dir>/learning_curve.png``: the run's curve with :func:`run_references`."""
    return plot_learning_curve(metrics, Path(run_dir) / "learning_curve.png", run_references(metrics["scenario"]))
