"""torchrl_diffil: DIFF-IL (ICML 2025) cross-domain imitation learning from pixels, on TorchRL."""
import os

os.environ.setdefault("MUJOCO_GL", "egl")
# Mesa's software rasteriser (llvmpipe, what EGL gives on a CPU-only machine) hands every
# frame to worker threads by default. For our 32-64 px frames the hand-off costs more than the
# rasterisation: rendering in the calling thread gives the same pixels 1.2-1.9x faster
# (docs/measurements.md) and leaves the other core to the learner. Ignored by GPU drivers;
# set LP_NUM_THREADS yourself to override.
os.environ.setdefault("LP_NUM_THREADS", "0")

from . import _fastpath  # noqa: E402

_fastpath.install()

__version__ = "0.1.0"
