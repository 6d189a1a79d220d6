"""The harness's two reference lines, with no imitation model: the same ``B^TL``, SAC updates,
collection and evaluation as every imitation method, no static dataset and no model steps.

* ``oracle_sac`` (:class:`OracleSACLearner`): SAC on the true target reward, which ``B^TL``
  stores for evaluation. The upper line of every report and curve (the paper's reviewers asked
  for it).
* ``constant_reward`` (:class:`ConstantRewardLearner`): SAC on a reward of 1 on every step,
  which tells nothing of the task. On a target whose episodes end when it fails (ip, idp) a
  reward that is positive on every step pays staying alive (the survival bias of GAIL-type
  rewards, Kostrikov et al., ICLR 2019, "Discriminator-Actor-Critic"); DIFF-IL's
  ``-log(1 - F_s F_f + eps)`` (Eq. 5) is positive everywhere. What this line reaches is the
  part of an imitation method's return it does not owe to imitation.
"""
from __future__ import annotations

import torch

from .base import ImitationLearner

__all__ = ["OracleSACLearner", "ConstantRewardLearner", "CONSTANT_REWARD"]

#: the reward ``constant_reward`` pays each step (its sign is what matters: positive, as Eq. 5's)
CONSTANT_REWARD = 1.0


class OracleSACLearner(ImitationLearner):
    """The true target reward of every ``B^TL`` row (no networks, no datasets)."""

    static_buffers = ()
    batch_keys = ()
    fixed_reward = True

    def __init__(self, cfg=None, image_size: int | None = None, device=None, autocast=None, buffers=None):
        super().__init__(autocast=autocast)
        self.device = torch.device("cpu") if device is None else torch.device(device)

    def rewards(self, buffer, sample_batch=None) -> torch.Tensor:
        return buffer.data["reward"].float().reshape(-1, 1).to(self.device)


class ConstantRewardLearner(OracleSACLearner):
    """:data:`CONSTANT_REWARD` on every ``B^TL`` row (no networks, no datasets)."""

    def rewards(self, buffer, sample_batch=None) -> torch.Tensor:
        return torch.full_like(super().rewards(buffer), CONSTANT_REWARD)
