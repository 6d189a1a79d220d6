"""SAC actor and twin critics on the true state (paper Appendix A.3-A.4, network table).

Critic and policy: Dense(256, ReLU) x2; the policy outputs ``2 x action_dim`` (mean and a
positive scale, ``NormalParamExtractor``) for a tanh-squashed Gaussian bounded by the
env's action spec. Used for the source experts and for the target learner.
"""
from __future__ import annotations

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate

__all__ = ["make_sac_actor", "make_sac_critic", "make_sac_loss", "make_random_policy", "SAC_HIDDEN"]

SAC_HIDDEN = (256, 256)


def make_sac_actor(obs_dim: int, action_spec: Bounded, hidden=SAC_HIDDEN, obs_key="observation") -> ProbabilisticActor:
    """Tanh-Gaussian policy ``pi(a|s)``; keys ``obs_key`` -> ``loc, scale, action``."""
    act_dim = action_spec.shape[-1]
    net = nn.Sequential(
        MLP(in_features=obs_dim, out_features=2 * act_dim, num_cells=list(hidden), activation_class=nn.ReLU),
        NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=1e-4),
    )
    module = TensorDictModule(net, in_keys=[obs_key], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module, spec=action_spec, in_keys=["loc", "scale"], distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high, "tanh_loc": False},
        default_interaction_type="random", return_log_prob=False,
    )


def make_sac_critic(obs_dim: int, act_dim: int, hidden=SAC_HIDDEN, obs_key="observation") -> ValueOperator:
    """``Q(s, a)``; keys ``(obs_key, action)`` -> ``state_action_value``."""
    net = MLP(in_features=obs_dim + act_dim, out_features=1, num_cells=list(hidden), activation_class=nn.ReLU)
    return ValueOperator(net, in_keys=[obs_key, "action"])


def make_sac_loss(actor, critic, *, gamma: float = 0.99, tau: float = 0.005, alpha_init: float = 1.0,
                  target_entropy="auto", vmap: bool = False):
    """TorchRL ``SACLoss`` (twin Q, auto-tuned entropy) and its EMA target updater.

    ``vmap=False`` (default) evaluates the two Q-nets in a loop, ``vmap=True`` with
    ``torch.vmap``: the same values (tested). For these 256-unit nets on CPU the loop is the
    faster one (e.g. 70 vs 65 updates/s, interleaved in one run; ``benchmarks/throughput.py``
    measures both)."""
    loss = SACLoss(actor_network=actor, qvalue_network=critic, num_qvalue_nets=2, loss_function="l2",
                   delay_actor=False, delay_qvalue=True, alpha_init=alpha_init, target_entropy=target_entropy,
                   deactivate_vmap=not vmap)
    loss.make_value_estimator(gamma=gamma)
    return loss, SoftUpdate(loss, tau=tau)


def init_lazy(actor, obs_dim: int, action_spec) -> None:
    """Run one forward pass so every parameter is materialised (before building optimizers)."""
    from tensordict import TensorDict

    with torch.no_grad():
        actor(TensorDict({"observation": torch.zeros(1, obs_dim)}, [1]))


class UniformRandomPolicy(nn.Module):
    """Uniform random actions in the box of ``action_spec`` (the paper's random policies).

    Cheaper than letting TorchRL draw from the spec (``Composite.rand`` costs ~0.4 ms per
    step here, a third of a rendered step): one ``torch.rand`` per call.
    """

    def __init__(self, action_spec: Bounded):
        super().__init__()
        self.register_buffer("low", action_spec.space.low.clone())
        self.register_buffer("high", action_spec.space.high.clone())

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        shape = (*observation.shape[:-1], *self.low.shape)
        return self.low + (self.high - self.low) * torch.rand(shape, device=self.low.device)


class DirectPolicy(TensorDictModuleBase):
    """``td[out_key] = module(td[in_key])``: a one-input, one-output tensordict policy.

    Same role as ``TensorDictModule(module, [in_key], [out_key])`` for per-step policies, but
    it writes the action directly: ``TensorDictModule`` wraps every output with
    ``TensorDict.from_any``, which costs ~0.2 ms per call here (an ``importlib`` lookup),
    a sixth of a rendered env step.
    """

    def __init__(self, module: nn.Module, in_key="observation", out_key="action"):
        super().__init__()
        self.module = module
        self.in_keys, self.out_keys = [in_key], [out_key]

    def forward(self, tensordict):
        return tensordict.set(self.out_keys[0], self.module(tensordict.get(self.in_keys[0])))


def make_random_policy(action_spec: Bounded, obs_key="observation") -> DirectPolicy:
    """:class:`UniformRandomPolicy` as a tensordict policy ``obs_key -> action``."""
    return DirectPolicy(UniformRandomPolicy(action_spec), obs_key)


class _TanhMean(nn.Module):
    def __init__(self, net: nn.Module, low: torch.Tensor, high: torch.Tensor):
        super().__init__()
        self.net = net
        self.register_buffer("low", low.clone())
        self.register_buffer("high", high.clone())

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        loc = self.net(observation)[0]
        return self.low + (self.high - self.low) * (torch.tanh(loc) + 1) / 2


def deterministic_policy(actor: ProbabilisticActor, obs_key="observation") -> DirectPolicy:
    """The mean action of a :func:`make_sac_actor` policy as a plain ``TensorDictModule``.

    Same actions as ``actor`` under ``ExplorationType.DETERMINISTIC`` (tested), without
    building a ``TanhNormal`` per step: ~10x cheaper per call, which matters when an expert
    generates 50K frames one step at a time.
    """
    net = actor.module[0].module  # Sequential(MLP, NormalParamExtractor)
    spec = actor.spec["action"] if "action" in actor.spec.keys() else actor.spec
    return DirectPolicy(_TanhMean(net, spec.space.low, spec.space.high), obs_key)
