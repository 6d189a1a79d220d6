"""torchrl_diffil: DIFF-IL (ICML 2025) cross-domain imitation learning from pixels, on TorchRL."""
import os

os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
