"""TorchRL transforms: pixel rendering, frame sequences, visual domain shifts, learned rewards (DIFF-IL and sequence discriminators)."""
from .pixels import SEQ_LEN, MujocoRender, frame_sequence, frame_sequence_transforms  # noqa: F401
from .shifts import (ColourPermute, ColourTint, DistractorPatches, GaussianNoise, PixelShift,  # noqa: F401
                     canonical_shifts, shift_transforms)
from .reward import DIFFILReward, relabel_rewards_from_features, SequenceReward, StackedSequenceReward  # noqa
from .gwil import GWILReward  # noqa: F401
