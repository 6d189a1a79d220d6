"""What the epoch loop needs from an imitation method: the :class:`ImitationLearner` interface.

The epoch loop (``recipes/diffil.py``, with the pieces of :mod:`torchrl_diffil.trainers.imitation`)
owns everything every method shares on equal footing (paper Appendix "Other Cross-Domain IL Methods": all methods use the same
SAC learner): the static datasets and ``B^TL``, the collector, the SAC updates on true target
states, evaluation, logging, health flags and checkpoints. A learner owns the rest: its
networks and optimizers, what one model step does with a batch of the four buffers, and the
reward it gives every ``B^TL`` row.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from contextlib import AbstractContextManager, nullcontext

import torch
from tensordict import TensorDict
from torch import nn

from ...data.buffer import relabel_frame_buffer

__all__ = ["ImitationLearner", "LossCheck", "StaticDatasets", "step_optimizers"]

#: ``check(losses, where) -> bool``: ``True`` when every ``loss_*`` entry is finite; on a
#: non-finite one it raises or (``on_nan=skip``) returns ``False`` and the step is skipped
LossCheck = Callable[[TensorDict, str], bool]
#: ``datasets(seed, names, size=None) -> {name: FrameBuffer}``: a run's static datasets as
#: another seed's run would load them (cached; e.g. D3IL's pre-training, shared by seeds)
StaticDatasets = Callable[..., dict]


def step_optimizers(total: torch.Tensor, *optimizers: torch.optim.Optimizer) -> None:
    """One gradient step of ``optimizers`` on ``total`` (their gradients zeroed first)."""
    for opt in optimizers:
        opt.zero_grad(set_to_none=True)
    total.backward()
    for opt in optimizers:
        opt.step()


class ImitationLearner:
    """One imitation method as the epoch loop runs it.

    Subclasses set the class attributes and implement :meth:`model_step` and :meth:`rewards`;
    the defaults describe a method with no networks.

    Attributes:
        static_buffers: which static datasets the method reads (``source_expert``,
            ``source_random``, ``target_random``): only those are loaded or built.
        batch_keys: the keys of the model batches (:meth:`model_step`); empty: the method
            takes no model steps and the trainer samples nothing for it.
        reward_range: the bounds ``(low, high)`` of a bounded learned reward (for the "saturated"
            health flags), or ``None``.
        fixed_reward: the reward is not learned (the true reward, the constant control), so a
            constant one is no failure of the run (ip's true reward is its alive bonus).
        reward: the method's per-row reward ``Transform`` (as a replay buffer applies it), or
            ``None`` when its reward is not a function of one row (GWIL's couples whole episodes).
        modules: every network of the method in one module (checkpointed as ``models``).
    """

    static_buffers: tuple[str, ...] = ("source_expert", "source_random", "target_random")
    batch_keys: tuple[str, ...] = ()
    reward_range: tuple[float, float] | None = None
    fixed_reward: bool = False
    reward = None
    device = torch.device("cpu")
    #: the model phase has nothing left to train (e.g. ``diffil.freeze_after_epochs``): it is skipped
    frozen: bool = False

    def __init__(self, modules: nn.Module | None = None, *, autocast: Callable[[], AbstractContextManager] | None = None):
        self.modules = modules if modules is not None else nn.Module()
        self._autocast = autocast or nullcontext

    def autocast(self) -> AbstractContextManager:
        """The run's autocast context for the CNN work (bf16 when ``bf16=true``)."""
        return self._autocast()

    # -- the per-epoch work ---------------------------------------------------------------------
    def prepare(self, static_datasets: StaticDatasets, logger=None) -> None:
        """Work a fresh run does once before its first epoch (D3IL's pre-training); a resumed
        run skips it (its checkpoint holds the result). ``logger``: the run's torchrl logger,
        for the progress of that work. Default: nothing."""

    def model_steps(self, scheduled: int) -> int:
        """How many model steps this epoch takes, of the ``scheduled`` (``scenario.model_train_num``)."""
        return scheduled

    def optimizers(self) -> Mapping[str, torch.optim.Optimizer]:
        """The method's optimizers by name (checkpointed as ``opt_<name>``)."""
        return {}

    def model_step(self, batch: TensorDict, step: int, check: LossCheck) -> dict[str, torch.Tensor]:
        """One model update on ``batch`` (a sub-tensordict per buffer, keys :attr:`batch_keys`);
        ``step`` counts from 1 within the epoch. Returns the scalars to log (losses, estimates)."""
        return {}

    def rewards(self, buffer, sample_batch: Callable[[], TensorDict]) -> torch.Tensor:
        """The learned reward ``[N, 1]`` of every row of ``buffer`` (``B^TL``) with the current
        models; ``sample_batch()`` draws a fresh model batch from its own RNG stream (for
        methods that calibrate something before relabelling). Default: :meth:`score_rows`."""
        out = self.score_rows(buffer)
        if out is None:
            raise NotImplementedError(f"{type(self).__name__} has no per-row reward: "
                                      "it must implement rewards()")
        return out

    @torch.no_grad()
    def score_rows(self, buffer) -> torch.Tensor | None:
        """The reward ``[N, 1]`` that :attr:`reward` gives every row of ``buffer`` (any frame
        buffer, e.g. the target expert's for the "reward exploited" check), with the models as
        they are: nothing is calibrated and no RNG stream is drawn from. ``None`` without a
        per-row reward."""
        if self.reward is None:
            return None
        return relabel_frame_buffer(buffer, self.reward, device=self.device, autocast=self.autocast())

    def diagnostics(self, batch: TensorDict | None, epoch: int) -> dict:
        """The method's own health diagnostics for epoch ``epoch`` (1-based) on a diagnostic
        batch (``None`` when :attr:`batch_keys` is empty)."""
        return {}

    # -- checkpoints ------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        out = {"models": self.modules.state_dict()}
        out.update({f"opt_{name}": opt.state_dict() for name, opt in self.optimizers().items()})
        return out

    def load_state_dict(self, state: Mapping) -> None:
        self.modules.load_state_dict(state["models"])
        for name, opt in self.optimizers().items():
            opt.load_state_dict(state[f"opt_{name}"])

    def train(self) -> None:
        self.modules.train()
