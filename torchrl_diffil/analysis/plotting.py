"""Headless figures: one place for how a figure is made and written.

Figures are :class:`matplotlib.figure.Figure` objects made without ``pyplot``, so drawing one
neither switches the user's matplotlib backend nor touches pyplot's global state (a notebook
keeps its inline backend).
"""
from __future__ import annotations

from pathlib import Path

__all__ = ["figure_factory", "save_figure"]


class _Figures:
    """The two pyplot-style constructors the figures use, on ``matplotlib.figure.Figure``."""

    @staticmethod
    def figure(figsize=None, **kwargs):
        from matplotlib.figure import Figure

        return Figure(figsize=figsize, **kwargs)

    @staticmethod
    def subplots(*args, figsize=None, dpi=None, **kwargs):
        fig = _Figures.figure(figsize=figsize, dpi=dpi)
        return fig, fig.subplots(*args, **kwargs)


def figure_factory() -> type[_Figures]:
    """``figure(...)`` and ``subplots(...)`` as in pyplot, returning backend-free figures."""
    return _Figures


def save_figure(fig, path: str | Path, dpi: int = 110) -> Path:
    """Write ``fig`` to ``path`` (parents created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path
