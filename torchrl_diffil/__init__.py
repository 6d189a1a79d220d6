"""torchrl_diffil: DIFF-IL (ICML 2025) cross-domain imitation learning from pixels, on TorchRL."""
import os

os.environ.setdefault("MUJOCO_GL", "egl")

from . import _fastpath  # noqa: E402

_fastpath.install()

__version__ = "0.1.0"
