"""Objectives: the DIFF-IL model losses of paper §4 / Appendix A.1 and the reward of Eq. (A.6),
and the loss modules of the comparison methods (TPIL, DeGAIL, D3IL, GWIL)."""
from .methods import BASELINE_NAMES, METHOD_NAMES, METHODS, MethodSpec, method_label
from .common import BUFFER_NAMES, BufferBatchLoss, RewardSource
from .diffil import (
    diffil_reward,
    DIFFILLoss,
    feature_consistency_loss,
    frame_time_label_loss,
    gradient_penalty,
    reconstruction_loss,
    sequence_label_loss,
    time_labels,
    wasserstein_estimate,
    wgan_critic_loss,
    wgan_generator_loss,
)
from .d3il import D3ILLoss
from .degail import DeGAILLoss
from .gwil import GWILLoss
from .tpil import TPILLoss

__all__ = [
    "TPILLoss",
    "DeGAILLoss",
    "D3ILLoss",
    "GWILLoss",
    "DIFFILLoss",
    "BUFFER_NAMES",
    "BufferBatchLoss",
    "RewardSource",
    "METHODS",
    "METHOD_NAMES",
    "BASELINE_NAMES",
    "MethodSpec",
    "method_label",
    "wasserstein_estimate",
    "wgan_critic_loss",
    "wgan_generator_loss",
    "gradient_penalty",
    "reconstruction_loss",
    "feature_consistency_loss",
    "sequence_label_loss",
    "frame_time_label_loss",
    "time_labels",
    "diffil_reward",
]
