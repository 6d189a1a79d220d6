"""What the three run figures share: resolution, saving, frame display."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..plotting import save_figure

__all__ = ["FIGURE_DPI", "save", "as_image"]

#: dots per inch of the saved PNGs (their pixel sizes are set in each figure's module)
FIGURE_DPI = 100


def save(fig, out: str | Path) -> Path:
    return save_figure(fig, out, dpi=FIGURE_DPI)


def as_image(frame: np.ndarray) -> np.ndarray:
    """A ``[3, H, W]`` frame as ``[H, W, 3]`` for ``imshow``."""
    return np.transpose(frame, (1, 2, 0))
