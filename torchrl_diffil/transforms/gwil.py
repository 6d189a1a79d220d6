"""GWIL's pseudo-reward as a TorchRL transform over whole trajectories (the equations and the
loss module: :mod:`torchrl_diffil.objectives.gwil`)."""
from __future__ import annotations

from tensordict import TensorDictBase
from torchrl.envs.transforms import Transform

from ..objectives.gwil import GWILLoss

__all__ = ["GWILReward"]


class GWILReward(Transform):
    """Writes GWIL's pseudo-reward ``r_GW`` of every step of whole trajectories.

    ``forward(td)`` on a tensordict ``[..., T]`` (time last, one trajectory per leading index:
    an ``env.rollout`` output, a collector batch split into episodes) reads the loss's
    ``observation`` / ``action`` keys and writes ``("next", reward)`` ``[..., T, 1]``
    (float32). The reward of a step depends on the whole trajectory it belongs to, so there is
    no per-step (``TransformedEnv``) use, and a batch of unrelated sampled transitions is no
    trajectory: score stored episodes once and keep their rewards, as
    :class:`~torchrl_diffil.trainers.learners.GWILLearner` does for ``B^TL``.

    Args:
        loss (GWILLoss): the expert trajectory, the solver settings and the keys.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_diffil.objectives import GWILLoss
        >>> from torchrl_diffil.transforms import GWILReward
        >>> loss_fn = GWILLoss(torch.randn(20, 3), torch.randn(20, 1))
        >>> trajectories = TensorDict(observation=torch.randn(2, 30, 5), action=torch.randn(2, 30, 1),
        ...                           batch_size=[2, 30])
        >>> GWILReward(loss_fn)(trajectories)["next", "reward"].shape
        torch.Size([2, 30, 1])
    """

    def __init__(self, loss: GWILLoss) -> None:
        super().__init__(in_keys=list(loss.in_keys), out_keys=[("next", loss.tensor_keys.reward)])
        self.loss = loss

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        rewards = self.loss.batch_rewards(tensordict)
        tensordict.set(self.out_keys[0], rewards.unsqueeze(-1).float())
        return tensordict

    def _call(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self.forward(tensordict)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError("GWILReward scores whole trajectories: apply it to a rollout, not inside an env.")
