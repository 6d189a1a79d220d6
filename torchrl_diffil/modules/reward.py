"""The imitation rewards from a probability that a sample is expert-like, below their users:
DIFF-IL's label product (paper Eq. A.6), the GAIL discriminators of DeGAIL and D3IL, the model
losses' diagnostics and the reward transform."""
from __future__ import annotations

import math

import torch

__all__ = ["REWARD_FORMS", "reward_from_probability", "reward_form_range", "diffil_reward"]

#: the reward forms of a probability ``p`` of "expert": ``positive`` ``-log(1 - p)`` (GAIL's, and
#: DIFF-IL's Eq. A.6), ``negative`` ``log p``, ``mixed`` ``log p - log(1 - p)`` (the logit: DeGAIL's
#: and D3IL's code default, ``d_rew``)
REWARD_FORMS = ("positive", "negative", "mixed")


def reward_from_probability(p: torch.Tensor, form: str = "positive", eps: float = 1e-12) -> torch.Tensor:
    """``positive``: ``-log(1 - p + eps)``; ``negative``: ``log(p + eps)``; ``mixed``:
    ``log(p + eps) - log(1 - p + eps)``. ``eps`` keeps the logarithms finite.

    The positive form is 0 wherever ``p`` is small and linear in it there, so a learner among
    states all rated near 0 gets no signal towards the better-rated ones; the negative and mixed
    forms rank those states (by ``log p``)."""
    if form not in REWARD_FORMS:
        raise ValueError(f"reward form must be one of {REWARD_FORMS}, got {form!r}.")
    if form == "positive":
        return -torch.log(1 - p + eps)
    if form == "negative":
        return torch.log(p + eps)
    return torch.log(p + eps) - torch.log(1 - p + eps)


def reward_form_range(form: str, eps: float = 1e-12) -> tuple[float, float]:
    """The bounds of :func:`reward_from_probability` over ``p`` in ``[0, 1]``, to within ``eps``:
    ``positive`` ``(0, -ln eps)``, ``negative`` ``(ln eps, 0)``, ``mixed`` ``(ln eps, -ln eps)``
    (what the health flags call a saturated reward is measured against them)."""
    if form not in REWARD_FORMS:
        raise ValueError(f"reward form must be one of {REWARD_FORMS}, got {form!r}.")
    top = -math.log(eps)
    return {"mixed": (-top, top), "positive": (0.0, top), "negative": (-top, 0.0)}[form]


def diffil_reward(
    seq_logit: torch.Tensor,
    frame_logit: torch.Tensor | None = None,
    eps: float = 1e-12,
    form: str = "positive",
) -> torch.Tensor:
    """DIFF-IL reward of Eq. (A.6): ``R_t = -log(1 - F_s(z_seq) * F_f(z) + eps)``.

    Args:
        seq_logit (torch.Tensor): logit of ``F_s(z_seq,t+1)``.
        frame_logit (torch.Tensor, optional): logit of ``F_f`` on the frame feature; ``None``
            drops the frame label (the 'W/O F_label,f' and 'Seq. Mapping Only' ablations):
            ``R_t = -log(1 - F_s + eps)``.
        eps (float, optional): the appendix's ``1e-12``.
        form (str, optional): ``"positive"`` (Eq. A.6, default) or another of
            :data:`REWARD_FORMS` applied to the same label product (``diffil.reward_form``, not
            in the paper: docs/stability.md).
    """
    label = torch.sigmoid(seq_logit)
    if frame_logit is not None:
        label = label * torch.sigmoid(frame_logit)
    return reward_from_probability(label, form, eps)
