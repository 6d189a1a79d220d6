"""Random DIFF-IL model batches for the loss tests (one builder, shared)."""
import torch
from tensordict import TensorDict

BUFFERS = ("source_expert", "source_random", "target_random", "target_learner")


def diffil_buffer(b: int = 4, H: int = 50, size: int = 32) -> TensorDict:
    """One buffer's samples: uint8 ``pixels_seq`` [b, 4, 3, size, size], ``step_count``, ``episode_length``."""
    return TensorDict(
        pixels_seq=torch.randint(0, 256, (b, 4, 3, size, size), dtype=torch.uint8),
        step_count=torch.randint(0, H, (b, 1)),
        episode_length=torch.full((b, 1), H),
        batch_size=[b],
    )


def diffil_batch(b: int = 4, size: int = 32) -> TensorDict:
    """A model batch: one :func:`diffil_buffer` per buffer, in the order of ``BUFFERS``."""
    return TensorDict({name: diffil_buffer(b, size=size) for name in BUFFERS}, batch_size=[])
