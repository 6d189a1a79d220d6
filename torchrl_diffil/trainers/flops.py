"""FLOPs of a learner's model phase, counted from the shapes of the ops it runs.

A run reports how close its model phase ran to the machine: the FLOPs of one epoch's model
steps (this module) over the phase's wall time, beside a large matmul's rate on the same CPU
(``benchmarks/epoch_cost.py``, docs/measurements.md). The count is torch's FLOP formulas
(``torch.utils.flop_counter``: matmuls and convolutions, forward and backward, from their shapes) over one cycle of model
steps with the plain convolution modules (the fused oneDNN op does the same arithmetic but the
counter does not know it); the learner's state is restored afterwards.
"""
from __future__ import annotations

import copy

import torch
from tensordict import TensorDict
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import flop_registry

from ..modules.fused import unfused_convolutions
from .learners import ImitationLearner

__all__ = ["model_step_flops", "FlopCount"]


class FlopCount(TorchDispatchMode):
    """Sums torch's FLOP formulas over the ops run inside the block (``.total``).

    ``FlopCounterMode`` with its per-module tracking cannot run under ``torch.autograd.grad``
    (the gradient penalty), so this mode applies the same formulas without the module hooks.
    """

    def __init__(self):
        super().__init__()
        self.total = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        formula = flop_registry.get(func._overloadpacket)
        if formula is not None:
            self.total += int(formula(*args, **kwargs, out_val=out))
        return out


def model_step_flops(learner: ImitationLearner, batch: TensorDict, steps: int) -> float:
    """Mean FLOPs of one of the learner's model steps ``1 .. steps`` (one cycle of its schedule,
    e.g. DIFF-IL's four critic steps and a generator step) on ``batch``.

    The learner's networks (BatchNorm statistics included), its optimizers and the global RNG
    are restored afterwards, so counting changes nothing in a run.
    """
    rng = torch.get_rng_state()
    state = copy.deepcopy(learner.state_dict())
    try:
        learner.train()
        with unfused_convolutions(), FlopCount() as counter:
            for k in range(1, steps + 1):
                learner.model_step(batch, k, lambda losses, where: True)
        return counter.total / steps
    finally:
        learner.load_state_dict(state)
        torch.set_rng_state(rng)
