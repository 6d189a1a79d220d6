"""Learning curves: evaluation return against environment steps."""
from __future__ import annotations

from pathlib import Path

from .plotting import pyplot, save_figure


def plot_learning_curve(metrics: dict, path: str | Path, references: dict | None = None) -> Path:
    """Plot ``eval/return`` of a run's history against env steps, with reference lines.

    Args:
        metrics: the ``metrics.json`` content of a run.
        references: optional ``{label: value}`` horizontal lines (expert, random, paper).
    """
    plt = pyplot()

    rows = [r for r in metrics["history"] if "eval/return" in r]
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.plot([r["env_steps"] for r in rows], [r["eval/return"] for r in rows], marker="o", ms=3,
            label=f"{metrics['method']} (seed {metrics['seed']})")
    for i, (label, value) in enumerate((references or {}).items()):
        ax.axhline(value, ls="--", lw=1, color=f"C{i + 1}", label=f"{label}: {value:.1f}")
    ax.set_xlabel("target env steps (learner)")
    ax.set_ylabel("evaluation return (true target reward)")
    ax.set_title(f"{metrics['scenario']}: DIFF-IL learning curve")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, path)
