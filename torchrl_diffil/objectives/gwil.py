"""GWIL: Gromov-Wasserstein imitation learning (Fickinger, Cohen, Russell, Amos, ICLR 2022,
"Cross-Domain Imitation Learning via Optimal Transport"; code ``facebookresearch/gwil``), a
comparison method of the DIFF-IL paper's Table 1 ("a state-based approach ... serves as a
baseline", paper §5.1 "Experimental Setup").

GWIL learns no network. An agent trajectory ``y_1..y_M`` (target state-action pairs) and one
expert trajectory ``x_1..x_N`` (source state-action pairs, another dimension) are compared
through their intra-domain distance matrices only: the Gromov-Wasserstein (GW) optimal coupling
``T*`` between the two uniform distributions over their points matches pairs whose distances to
the other points agree, and each agent step is rewarded with minus the GW cost attributed to it,
so the rewards of a trajectory sum to minus its GW distance to the expert. No cross-domain
correspondence is needed. The solvers are POT's (``ot.gromov``); nothing here solves GW itself.

Every equation lives in exactly one function:

======================================================  ===================================
GWIL (``replay_buffer.py`` of its code)                 function
======================================================  ===================================
points ``x = (s, a)`` (``gw_include_actions_*``)        :func:`state_action_points`
distances ``d(x, x') / max d`` (``compute_gw_reward``)  :func:`normalized_distance_matrix`
optimal coupling ``T*`` (the GW problem)                :func:`gromov_wasserstein_coupling`
pseudo-reward ``r_GW`` (``compute_gw_reward``)          :func:`gw_rewards_from_coupling`
standardised reward (``gw_normalize``, ``sample``)      :func:`standardize_rewards`
======================================================  ===================================

:class:`GWILLoss` holds the expert trajectory and the solver settings and scores whole
trajectories (``loss_gw``: the GW distance GWIL's policy minimises; nothing is differentiable,
the policy improves through RL on the reward); :class:`~torchrl_diffil.transforms.GWILReward` (in the transforms layer) is the TorchRL
:class:`~torchrl.envs.Transform` a user reuses: it writes the GWIL reward of every step of a
trajectory tensordict (e.g. an ``env.rollout`` output).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey

from .common import KeyedLoss

__all__ = [
    "GWILLoss",
    "state_action_points",
    "normalized_distance_matrix",
    "gromov_wasserstein_coupling",
    "gw_rewards_from_coupling",
    "standardize_rewards",
]


# -----------------------------------------------------------------------------------------
# The equations
# -----------------------------------------------------------------------------------------
def state_action_points(observation: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
    """The points a trajectory is compared by: ``x_t = (s_t, a_t)`` (``[..., T, ds + da]``,
    float64), or ``s_t`` alone when ``action`` is ``None``.

    Source: GWIL compares state-action distributions of the two agents; the code concatenates
    ``obs`` and ``action`` of every step for both agents (``imitate.py`` /
    ``replay_buffer.process_trajectory``, ``gw_include_actions_expert`` /
    ``gw_include_actions_agent: true`` in ``config/imitate.yaml``).
    """
    points = observation.double()
    if action is not None:
        points = torch.cat([points, action.double()], -1)
    return points


def normalized_distance_matrix(points: torch.Tensor) -> torch.Tensor:
    """The intra-domain metric of one trajectory: Euclidean distances ``[T, T]`` between its
    points, divided by their maximum (a trajectory that never moves keeps all zeros).

    Source: ``replay_buffer.compute_gw_reward``: ``cdist(..., metric='euclidean')`` (GWIL's
    ``metric_expert`` / ``metric_agent: euclidean``), then ``distances /= distances.max()``
    for the expert and the agent alike, which puts the two domains' scales on ``[0, 1]``.
    """
    d = torch.cdist(points, points, compute_mode="donot_use_mm_for_euclid_dist")
    top = d.max()
    return d / top if top > 0 else d


def gromov_wasserstein_coupling(c_expert: torch.Tensor, c_agent: torch.Tensor, *, entropic: bool = False,
                                epsilon: float = 5e-3, max_iter: int = 1000, tol: float = 1e-9) -> torch.Tensor:
    """The optimal GW coupling ``T* [N, M]`` between uniform distributions over the expert's
    ``N`` and the agent's ``M`` points, for the square loss:

    ``T* = argmin_{T in Pi(1/N, 1/M)} sum_{i,k,j,l} (C^E_ik - C^A_jl)^2 T_ij T_kl``.

    Source: GWIL's GW distance (Mémoli 2011) as ``replay_buffer.compute_gw_reward``
    solves it with POT: ``ot.gromov.gromov_wasserstein(..., 'square_loss')`` (conditional
    gradient; ``entropic=False``, the README's imitation runs: ``gw_entropic=false``) with
    POT's default iterations, or ``ot.gromov.entropic_gromov_wasserstein(..., epsilon=
    sinkhorn_reg, max_iter=1000, tol=1e-9)`` (``entropic=True``; ``sinkhorn_reg: 5e-3``).
    """
    import ot  # POT: imported here so the package imports without it until GWIL runs

    p = torch.full((c_expert.shape[0],), 1.0 / c_expert.shape[0], dtype=c_expert.dtype, device=c_expert.device)
    q = torch.full((c_agent.shape[0],), 1.0 / c_agent.shape[0], dtype=c_agent.dtype, device=c_agent.device)
    if entropic:
        return ot.gromov.entropic_gromov_wasserstein(c_expert, c_agent, p, q, "square_loss", epsilon=epsilon,
                                                     max_iter=max_iter, tol=tol)
    return ot.gromov.gromov_wasserstein(c_expert, c_agent, p, q, "square_loss")


def gw_rewards_from_coupling(c_expert: torch.Tensor, c_agent: torch.Tensor, coupling: torch.Tensor) -> torch.Tensor:
    """The pseudo-reward of each agent step ``j`` ``[M]``: minus the GW cost the coupling
    attributes to it,

    ``r_j = -sum_i T_ij sum_{k,l} (C^E_ik - C^A_jl)^2 T_kl``,

    so ``-sum_j r_j`` is the GW objective of ``T`` (the GW distance at ``T*``).

    Source: GWIL's pseudo-reward ``r_GW`` as ``replay_buffer.compute_gw_reward`` computes
    it: ``-(tensor_product(constC, hC1, hC2, T) * T).sum(axis=0)``. Here the inner sum is
    expanded as ``(C^E)^2 T 1 + ((C^A)^2 T^T 1) - 2 C^E T (C^A)^T`` with the coupling's own
    marginals (POT's ``constC`` uses the target marginals; equal for a feasible ``T``).
    """
    cost = ((c_expert ** 2) @ coupling.sum(1)).unsqueeze(1) + ((c_agent ** 2) @ coupling.sum(0)).unsqueeze(0) \
        - 2.0 * c_expert @ coupling @ c_agent.T
    return -(cost * coupling).sum(0)


def standardize_rewards(rewards: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    """Rewards standardised over the set they are drawn from: ``(r - mean) / (eps + std)``
    (population std).

    Source: ``replay_buffer.sample`` with ``normalize_reward`` (the README's imitation runs:
    ``gw_normalize=true``): the GW rewards of every processed row of the replay buffer,
    ``(r - r.mean()) / (1e-5 + r.std())`` (numpy's std, ``ddof=0``).
    """
    return (rewards - rewards.mean()) / (eps + rewards.std(unbiased=False))


# -----------------------------------------------------------------------------------------
# The loss module and the reward transform
# -----------------------------------------------------------------------------------------
class GWILLoss(KeyedLoss):
    """GWIL's comparison of trajectories with one expert trajectory (no networks).

    Holds the expert trajectory (its points and normalised distance matrix, computed once) and
    the GW solver settings. :meth:`trajectory_rewards` gives the per-step pseudo-rewards
    ``r_GW`` of one agent trajectory and :meth:`forward` the GW distance ``loss_gw`` of a
    batch of trajectories: the quantity GWIL's policy minimises. It is not differentiable
    (GWIL optimises it by RL on ``r_GW``, not by gradients), so it has no parameters and its
    outputs carry no graph. :class:`~torchrl_diffil.transforms.GWILReward` (a TorchRL transform)
    writes ``r_GW`` into trajectory tensordicts.

    State-based: GWIL reads true states, never pixels (the DIFF-IL paper runs it as the
    state-based baseline of Table 1), so unlike the image methods it uses no encoder.

    Args:
        expert_observation (torch.Tensor): ``[N, ds]`` states of the expert trajectory (source
            domain), in time order.
        expert_action (torch.Tensor, optional): ``[N, da]`` its actions. Required when
            ``include_actions``.

    Keyword Args:
        include_actions (bool): compare state-action pairs (GWIL's default) or states only.
            Defaults to ``True``.
        entropic (bool): the entropic GW solver instead of the exact (conditional gradient)
            one. Defaults to ``False`` (the README's imitation runs).
        epsilon (float): entropic regularisation (``sinkhorn_reg``). Defaults to ``5e-3``.
        max_iter (int), tol (float): the entropic solver's iterations and tolerance.
            Default to ``1000``, ``1e-9`` (the code's).

    Input (:meth:`forward`): a tensordict ``[..., T]`` whose last batch dimension is time
    (one trajectory per leading index, e.g. an ``env.rollout`` output; split episodes first),
    holding ``observation`` ``[..., T, ds']`` and ``action`` ``[..., T, da']`` of the agent's
    domain. Output: ``loss_gw`` (the mean GW distance over the trajectories) and
    ``gw_reward_mean`` (the mean per-step ``r_GW``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_diffil.objectives.gwil import GWILLoss
        >>> t = torch.linspace(0, 6.28, 50).unsqueeze(-1)
        >>> loss_fn = GWILLoss(torch.cat([t.cos(), t.sin()], -1), 0.1 * t.cos())
        >>> agent = TensorDict(observation=torch.cat([t.sin(), t.cos(), 0 * t], -1), action=t.cos(),
        ...                    batch_size=[50])
        >>> out = loss_fn(agent)
        >>> sorted(out.keys()), out["loss_gw"].requires_grad
        (['gw_reward_mean', 'loss_gw'], False)
        >>> from torchrl_diffil.transforms import GWILReward
        >>> GWILReward(loss_fn)(agent)["next", "reward"].shape  # writes ("next", "reward") of every step
        torch.Size([50, 1])
        >>> loss_fn.set_keys(observation="state")  # read "state" instead of "observation"
        >>> loss_fn.in_keys
        ['state', 'action']
        >>> loss_fn.set_keys()  # back to the defaults
        >>> loss_fn.in_keys
        ['observation', 'action']
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys.

        Attributes:
            observation (NestedKey): the agent's true state ``s_t``. Defaults to ``"observation"``.
            action (NestedKey): the agent's action ``a_t``. Defaults to ``"action"``.
            reward (NestedKey): where :class:`~torchrl_diffil.transforms.GWILReward` writes ``r_GW`` (inside ``"next"``).
                Defaults to ``"reward"``.
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        reward: NestedKey = "reward"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(self, expert_observation: torch.Tensor, expert_action: torch.Tensor | None = None, *,
                 include_actions: bool = True, entropic: bool = False, epsilon: float = 5e-3,
                 max_iter: int = 1000, tol: float = 1e-9) -> None:
        super().__init__()
        if include_actions and expert_action is None:
            raise ValueError("include_actions=True needs the expert's actions (expert_action).")
        if expert_observation.ndim != 2 or expert_observation.shape[0] < 1:
            raise ValueError(f"expert_observation must be [N, ds] with N >= 1, got {list(expert_observation.shape)}.")
        if epsilon <= 0:
            raise ValueError(f"epsilon must be > 0, got {epsilon}.")
        self.include_actions = include_actions
        self.entropic = entropic
        self.epsilon = epsilon
        self.max_iter = max_iter
        self.tol = tol
        points = state_action_points(expert_observation, expert_action if include_actions else None)
        self.register_buffer("expert_points", points)
        self.register_buffer("expert_distances", normalized_distance_matrix(points), persistent=False)

    def _default_in_keys(self) -> list[NestedKey]:
        keys = [self.tensor_keys.observation]
        return keys + [self.tensor_keys.action] if self.include_actions else keys

    def _default_out_keys(self) -> list[str]:
        return ["loss_gw", "gw_reward_mean"]

    @property
    def expert_length(self) -> int:
        return self.expert_points.shape[0]

    # --- the computation -------------------------------------------------------------------
    @torch.no_grad()
    def trajectory_rewards(self, observation: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        """``r_GW`` ``[T]`` (float64) of every step of one agent trajectory (``observation``
        ``[T, ds']``, ``action`` ``[T, da']``, time order)."""
        points = state_action_points(observation, action if self.include_actions else None)
        c_agent = normalized_distance_matrix(points.to(self.expert_distances.device))
        coupling = gromov_wasserstein_coupling(self.expert_distances, c_agent, entropic=self.entropic,
                                               epsilon=self.epsilon, max_iter=self.max_iter, tol=self.tol)
        return gw_rewards_from_coupling(self.expert_distances, c_agent, coupling).to(observation.device)

    def batch_rewards(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``r_GW`` ``[..., T]`` of each trajectory of a tensordict ``[..., T]`` (time last)."""
        if tensordict.batch_dims < 1:
            raise ValueError("GWIL scores trajectories: the tensordict needs a time dimension (its last).")
        keys = self.tensor_keys
        obs = tensordict.get(keys.observation)
        act = tensordict.get(keys.action) if self.include_actions else None
        flat_obs = obs.reshape(-1, *obs.shape[tensordict.batch_dims - 1:])
        flat_act = None if act is None else act.reshape(-1, *act.shape[tensordict.batch_dims - 1:])
        rewards = [self.trajectory_rewards(flat_obs[b], None if flat_act is None else flat_act[b])
                   for b in range(flat_obs.shape[0])]
        return torch.stack(rewards).reshape(tensordict.batch_size)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        rewards = self.batch_rewards(tensordict)
        return TensorDict({"loss_gw": -rewards.sum(-1).mean().float(), "gw_reward_mean": rewards.mean().float()},
                          batch_size=[])
