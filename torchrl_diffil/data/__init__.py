"""Experts, offline pixel datasets and frame buffers (paper Appendix B.1)."""
from .buffer import TRANSITION_KEYS, FrameBuffer, transitions_from_rollout  # noqa: F401
from .datasets import (  # noqa: F401
    DatasetError, collect_transitions, default_data_dir, load_dataset, load_or_build_dataset, save_dataset,
)
from .experts import EXPERTS_DIR, PendulumSwingUp, expert_info, load_expert  # noqa: F401
