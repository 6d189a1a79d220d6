"""What every loss module of this package shares: the four buffers' names, the key plumbing
of a TorchRL ``LossModule`` that reads a batch with one sub-tensordict per buffer, the reward
protocol of the comparison methods' losses, and the GAIL discriminator reward that DeGAIL and
D3IL both take from their code."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import torch
from tensordict.utils import NestedKey, unravel_key
from torch import nn
from torchrl.objectives.common import LossModule

from ..modules.reward import reward_form_range, reward_from_probability

__all__ = ["BUFFER_NAMES", "KeyedLoss", "BufferBatchLoss", "GAIL_REWARD_FORMS", "gail_reward", "gail_reward_range",
           "RewardSource"]


@runtime_checkable
class RewardSource(Protocol):
    """What a loss module with a per-row learned reward exposes (TPIL, DeGAIL, D3IL), and
    :meth:`~torchrl_diffil.transforms.SequenceReward.from_loss` and the learners read: the
    per-frame encoder the reward looks through, the head from a sequence of frame features to
    the reward, the networks that head uses, and the reward's bounds (``None``: unbounded), which
    the health check's saturation flags need. DIFF-IL's reward has its own transform
    (:class:`~torchrl_diffil.transforms.DIFFILReward`) over its models."""

    @property
    def reward_encoder(self) -> nn.Module: ...

    @property
    def reward_modules(self) -> list[nn.Module]: ...

    def reward_head(self, seq_features: torch.Tensor) -> torch.Tensor: ...

    @property
    def reward_range(self) -> tuple[float, float] | None: ...

#: the four buffers of paper Appendix B.1, in the order every batch and table uses:
#: ``B^SE``, ``B^SR`` (source expert / random), ``B^TR``, ``B^TL`` (target random / learner)
BUFFER_NAMES = ("source_expert", "source_random", "target_random", "target_learner")

#: the reward forms of a GAIL discriminator in DeGAIL's and D3IL's code (``d_rew``): ``mixed``
#: (both codes' default), ``positive`` (GAIL's ``-log(1 - D)``), ``negative`` (``log D``)
GAIL_REWARD_FORMS = ("mixed", "positive", "negative")


def gail_reward(logit: torch.Tensor, form: str = "mixed", eps: float = 1e-7) -> torch.Tensor:
    """The imitation reward from a discriminator's logit, ``D = sigmoid(logit)`` (computed in fp32):
    :func:`~torchrl_diffil.modules.reward.reward_from_probability` of ``D``.

    ``mixed``: ``log(D + eps) - log(1 - D + eps)``; ``positive``: ``-log(1 - D + eps)``;
    ``negative``: ``log(D + eps)``. ``eps`` is the stability constant (``1e-7`` in both codes).
    Sources: DeGAIL ``gail_models.py`` ``VisualDiscriminator.get_reward`` (``d_stability_constant``),
    D3IL ``D3ILModelwithPolicy.get_reward`` (``_epsilon``).
    """
    return reward_from_probability(torch.sigmoid(logit.float()), form, eps)


def gail_reward_range(form: str, eps: float = 1e-7) -> tuple[float, float]:
    """The bounds of :func:`gail_reward` over ``D`` in ``[0, 1]``, to within ``eps``: ``mixed``
    ``(ln eps, -ln eps)``, ``positive`` ``(0, -ln eps)``, ``negative`` ``(ln eps, 0)`` (what the
    health flags call a saturated reward is measured against them)."""
    return reward_form_range(form, eps)


class KeyedLoss(LossModule):
    """A ``LossModule`` with no value estimator whose ``in_keys`` / ``out_keys`` follow its
    :class:`_AcceptedKeys`: subclasses define :meth:`_default_in_keys` and
    :meth:`_default_out_keys`; :meth:`set_keys` renames keys (``None`` restores one default; no
    argument restores them all) and recomputes ``in_keys``."""

    _in_keys = None
    _out_keys = None

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass  # no value estimator

    def _default_in_keys(self) -> list[NestedKey]:
        raise NotImplementedError

    def _default_out_keys(self) -> list[str]:
        raise NotImplementedError

    @property
    def in_keys(self):
        if self._in_keys is None:
            self._in_keys = self._default_in_keys()
        return self._in_keys

    @in_keys.setter
    def in_keys(self, value):
        self._in_keys = value

    @property
    def out_keys(self):
        if self._out_keys is None:
            self._out_keys = self._default_out_keys()
        return self._out_keys

    @out_keys.setter
    def out_keys(self, value):
        self._out_keys = value

    def set_keys(self, **kwargs) -> None:
        """Renames the keys of :class:`_AcceptedKeys` (``None`` restores one default); with no
        argument every key is restored."""
        if not kwargs:
            kwargs = dict.fromkeys(self._AcceptedKeys.__dataclass_fields__)
        super().set_keys(**kwargs)
        self._in_keys = None


class BufferBatchLoss(KeyedLoss):
    """A :class:`KeyedLoss` whose input is a batch of sub-tensordicts, one per buffer.

    :class:`_AcceptedKeys` names the four sub-tensordicts and the ``pixels_seq`` entry inside
    each (a subclass reading more entries extends it); subclasses define
    :meth:`_default_out_keys`; by default :attr:`in_keys` are each buffer's ``pixels_seq``.
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys (a subclass that reads more entries extends this class).

        Attributes:
            source_expert (NestedKey): sub-tensordict of ``B^SE`` samples. Defaults to ``"source_expert"``.
            source_random (NestedKey): sub-tensordict of ``B^SR`` samples. Defaults to ``"source_random"``.
            target_random (NestedKey): sub-tensordict of ``B^TR`` samples. Defaults to ``"target_random"``.
            target_learner (NestedKey): sub-tensordict of ``B^TL`` samples. Defaults to ``"target_learner"``.
            pixels_seq (NestedKey): uint8 frame sequence ``[B, L, 3, H, W]`` inside each
                sub-tensordict. Defaults to ``"pixels_seq"``.
        """

        source_expert: NestedKey = "source_expert"
        source_random: NestedKey = "source_random"
        target_random: NestedKey = "target_random"
        target_learner: NestedKey = "target_learner"
        pixels_seq: NestedKey = "pixels_seq"

    default_keys = _AcceptedKeys

    def buffer_key(self, buffer: str, entry: str = "pixels_seq") -> NestedKey:
        """The nested key of ``entry`` in ``buffer``'s sub-tensordict, as renamed by :meth:`set_keys`."""
        keys = self.tensor_keys
        return unravel_key((getattr(keys, buffer), getattr(keys, entry)))

    def buffer_sequences(self, tensordict, expected: tuple[int, ...], buffers=BUFFER_NAMES) -> dict:
        """Each buffer's ``pixels_seq`` flattened to ``[n, *expected]`` (``expected``: ``(L, 3,
        H, W)``), in ``buffers`` order; a missing entry is a ``KeyError`` and a wrong shape a
        ``ValueError``, each naming the buffer and the key."""
        out = {}
        for buffer in buffers:
            key = self.buffer_key(buffer)
            pixels_seq = tensordict.get(key, None)
            if pixels_seq is None:
                raise KeyError(f"{buffer}: the batch has no {key!r} entry (keys renamed with set_keys?).")
            if pixels_seq.ndim < 5 or tuple(pixels_seq.shape[-4:]) != tuple(expected):
                raise ValueError(f"{buffer}: expected {self.tensor_keys.pixels_seq!r} of shape "
                                 f"[..., {', '.join(map(str, expected))}], got {list(pixels_seq.shape)}.")
            out[buffer] = pixels_seq.reshape(-1, *expected)
        return out

    def _default_in_keys(self) -> list[NestedKey]:
        return [self.buffer_key(b) for b in BUFFER_NAMES]
