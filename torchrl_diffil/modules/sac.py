"""SAC actor and twin critics on the true state (paper Appendix A.3-A.4, network table).

Critic and policy: Dense(256, ReLU) x2; the policy outputs ``2 x action_dim`` (mean and a
positive scale, ``NormalParamExtractor``) for a tanh-squashed Gaussian bounded by the
env's action spec. Used for the source experts and for the target learner.
"""
from __future__ import annotations

from collections.abc import Mapping

import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate

__all__ = ["make_sac_actor", "make_sac_critic", "make_sac_loss", "make_random_policy", "deterministic_policy",
           "DirectPolicy", "UniformRandomPolicy", "SAC_HIDDEN"]

SAC_HIDDEN = (256, 256)


def make_sac_actor(obs_dim: int, action_spec: Bounded, hidden=SAC_HIDDEN, obs_key="observation", *,
                   weights: Mapping[str, torch.Tensor] | None = None) -> ProbabilisticActor:
    """A ready tanh-Gaussian policy ``pi(a|s)``; keys ``obs_key`` -> ``loc, scale, action``.

    Ready: its layers have their shapes (``obs_dim`` is given, nothing is lazy), it has run
    one forward pass on a zero observation (which checks the key and spec wiring before any
    optimizer is built, and draws one action from the global torch RNG: seeded runs depend on
    that draw, keep it), and, with ``weights``, it holds that state dict (e.g. the
    ``actor.pt`` of :func:`~torchrl_diffil.trainers.expert.train_sac_expert`, loaded with
    ``torch.load(weights_only=True)``); a state dict of another shape raises.
    """
    act_dim = action_spec.shape[-1]
    net = nn.Sequential(
        MLP(in_features=obs_dim, out_features=2 * act_dim, num_cells=list(hidden), activation_class=nn.ReLU),
        NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=1e-4),
    )
    module = TensorDictModule(net, in_keys=[obs_key], out_keys=["loc", "scale"])
    actor = ProbabilisticActor(
        module, spec=action_spec, in_keys=["loc", "scale"], distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high, "tanh_loc": False},
        default_interaction_type="random", return_log_prob=False,
    )
    with torch.no_grad():
        actor(TensorDict({obs_key: torch.zeros(1, obs_dim)}, [1]))
    if weights is not None:
        actor.load_state_dict(weights)
    return actor


def make_sac_critic(obs_dim: int, act_dim: int, hidden=SAC_HIDDEN, obs_key="observation") -> ValueOperator:
    """``Q(s, a)``; keys ``(obs_key, action)`` -> ``state_action_value``."""
    net = MLP(in_features=obs_dim + act_dim, out_features=1, num_cells=list(hidden), activation_class=nn.ReLU)
    return ValueOperator(net, in_keys=[obs_key, "action"])


def make_sac_loss(actor, critic, *, gamma: float = 0.99, tau: float = 0.005, alpha_init: float = 1.0,
                  target_entropy="auto", vmap: bool = False):
    """TorchRL ``SACLoss`` (twin Q, auto-tuned entropy) and its EMA target updater.

    ``vmap=False`` (default) evaluates the two Q-nets in a loop, ``vmap=True`` with
    ``torch.vmap``: the same values (tested). For two small 256-unit nets on CPU the loop is
    the faster one: vmap's batching overhead outweighs what it saves (docs/measurements.md;
    ``benchmarks/throughput.py`` measures both)."""
    loss = SACLoss(actor_network=actor, qvalue_network=critic, num_qvalue_nets=2, loss_function="l2",
                   delay_actor=False, delay_qvalue=True, alpha_init=alpha_init, target_entropy=target_entropy,
                   deactivate_vmap=not vmap)
    loss.make_value_estimator(gamma=gamma)
    return loss, SoftUpdate(loss, tau=tau)


class UniformRandomPolicy(nn.Module):
    """Uniform random actions in the box of ``action_spec`` (the paper's random policies).

    Cheaper than letting TorchRL draw from the spec (``Composite.rand`` builds a tensordict
    per draw, a sizeable share of a rendered step, docs/measurements.md): one ``torch.rand``
    per call.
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
    ``TensorDict.from_any``, whose ``importlib`` lookup is a sizeable share of a rendered env
    step (docs/measurements.md).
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
    building a ``TanhNormal`` per step, which matters when an expert generates 50K frames one
    step at a time (docs/measurements.md).
    """
    net = actor.module[0].module  # Sequential(MLP, NormalParamExtractor)
    spec = actor.spec["action"] if "action" in actor.spec.keys() else actor.spec
    return DirectPolicy(_TanhMean(net, spec.space.low, spec.space.high), obs_key)
