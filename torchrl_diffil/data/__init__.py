"""Experts, offline pixel datasets and frame buffers (paper Appendix B.1)."""
from .buffer import (  # noqa: F401
    STATE_ROWS, TRANSITION_KEYS, FrameBuffer, FrameSampler, FrameStorage, FrameWriter, frame_replay_buffer, relabel_frame_buffer,
    transitions_from_rollout,
)
from .datasets import (  # noqa: F401
    DatasetError, collect_transitions, dataset_checksum, default_data_dir, load_dataset, load_or_build_dataset, locked,
    save_dataset,
)
from .experts import EXPERTS_DIR, PendulumSwingUp, expert_info, load_expert, load_expert_actor  # noqa: F401
from .serialization import atomic_save, safe_load, td_from_state  # noqa: F401
