"""The DIFF-IL reward formula (paper Eq. A.6), below both of its users: the model losses'
diagnostics and the reward transform."""
from __future__ import annotations

import torch

__all__ = ["diffil_reward"]


def diffil_reward(
    seq_logit: torch.Tensor,
    frame_logit: torch.Tensor | None = None,
    eps: float = 1e-12,
) -> torch.Tensor:
    """DIFF-IL reward of Eq. (A.6): ``R_t = -log(1 - F_s(z_seq) * F_f(z) + eps)``.

    Args:
        seq_logit (torch.Tensor): logit of ``F_s(z_seq,t+1)``.
        frame_logit (torch.Tensor, optional): logit of ``F_f`` on the frame feature; ``None``
            drops the frame label (the 'W/O F_label,f' and 'Seq. Mapping Only' ablations):
            ``R_t = -log(1 - F_s + eps)``.
        eps (float, optional): the appendix's ``1e-12``.
    """
    label = torch.sigmoid(seq_logit)
    if frame_logit is not None:
        label = label * torch.sigmoid(frame_logit)
    return -torch.log(1 - label + eps)
