"""Learned rewards as TorchRL transforms: the DIFF-IL reward (paper Eq. A.6), the reward of any
encoder-and-discriminator method (:class:`SequenceReward`), and bulk relabelling.

``R_t = -log(1 - F_s(z_seq,t+1) * F_f(z_t+1) + 1e-12)`` where ``z_seq,t+1`` encodes the frame
sequence ending at ``o_t+1`` and ``z_t+1`` the frame ``o_t+1`` (our default: the main text
puts both at ``t+1``; the appendix writes ``F_f(z_t)``, available as ``frame_index="current"``,
docs/design.md#paper-readings).

Two paths compute the same numbers:

* :class:`DIFFILReward`, a :class:`~torchrl.envs.Transform` that encodes the pixels of each
  batch: in a :class:`~torchrl.data.ReplayBuffer` it labels sampled transitions with the
  current models (the recommended use, rewards never go stale); in a
  :class:`~torchrl.envs.TransformedEnv` it labels each step as it is collected.
* :func:`relabel_rewards_from_features`, for relabelling a whole buffer from per-frame
  features encoded once (a feature is 32 floats; each frame feeds ``L`` sequences).
"""
from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
import contextlib
from contextlib import contextmanager

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import Composite, TensorSpec, Unbounded
from torchrl.envs.transforms import Transform

from ..modules.networks import concat_sequence_features, DIFFILModels, Encoder, LabelNet
from ..modules.reward import REWARD_FORMS, diffil_reward, reward_form_range
from ..objectives.common import RewardSource

__all__ = ["SequenceReward", "StackedSequenceReward", "DIFFILReward", "relabel_rewards_from_features"]

_FRAME_INDEX = ("next", "current")


@contextmanager
def _inference(*modules: nn.Module | None) -> Iterator[None]:
    """``eval()`` mode (BatchNorm running statistics) and ``no_grad``; restores modes after."""
    modules = [m for m in modules if m is not None]
    modes = [m.training for m in modules]
    try:
        for m in modules:
            m.eval()
        with torch.no_grad():
            yield
    finally:
        for m, mode in zip(modules, modes):
            m.train(mode)


def _labels_to_reward(
    label_seq: LabelNet,
    label_frame: LabelNet | None,
    seq_features: torch.Tensor,
    frame_features: torch.Tensor | None,
    eps: float,
    form: str = "positive",
) -> torch.Tensor:
    """Eq. (A.6) from features: the single path shared by the transform and the relabelling."""
    with _inference(label_seq, label_frame):
        seq_logit = label_seq(seq_features)
        frame_logit = label_frame(frame_features) if label_frame is not None else None
        return diffil_reward(seq_logit, frame_logit, eps=eps, form=form)


def relabel_rewards_from_features(
    frame_features: torch.Tensor,
    seq_index: torch.Tensor,
    label_seq: LabelNet,
    label_frame: LabelNet | None = None,
    *,
    frame_index: torch.Tensor | None = None,
    eps: float = 1e-12,
    form: str = "positive",
) -> torch.Tensor:
    """DIFF-IL rewards (Eq. A.6) of ``N`` transitions from per-frame features stored once.

    Args:
        frame_features (torch.Tensor): ``[M, D]`` features of the ``M`` stored frames (e.g.
            ``DIFFILReward.encode_frames(storage["pixels"])``).
        seq_index (torch.Tensor): ``[N, L]`` integer indices into ``frame_features`` of the
            frames of ``o_seq,t+1`` of each transition, oldest first, so ``seq_index[:, -1]``
            is the frame ``o_t+1``. The caller builds them with its own storage layout;
            near an episode start the missing frames are the episode's first frame repeated
            (the ``pixels_seq`` convention).
        label_seq (LabelNet): ``F_s``.
        label_frame (LabelNet, optional): ``F_f``; ``None`` drops the frame label
            ('W/O F_label,f').
        frame_index (torch.Tensor, optional): ``[N]`` index of the frame fed to ``F_f``.
            Defaults to ``seq_index[:, -1]`` (``z_t+1``); pass the index of ``o_t`` for the
            appendix's ``F_f(z_t)``.
        eps (float, optional): ``1e-12``.
        form (str, optional): the reward form of the label product
            (:func:`~torchrl_diffil.modules.reward.diffil_reward`); ``"positive"`` is Eq. A.6.

    Returns:
        rewards ``[N, 1]``, computed under ``no_grad`` with the label nets in eval mode.
    """
    if seq_index.ndim != 2:
        raise ValueError(f"seq_index must be [N, L], got shape {list(seq_index.shape)}.")
    seq_features = concat_sequence_features(frame_features[seq_index])
    frame_features_used = None
    if label_frame is not None:
        frame_features_used = frame_features[seq_index[:, -1] if frame_index is None else frame_index]
    return _labels_to_reward(label_seq, label_frame, seq_features, frame_features_used, eps, form)


class SequenceReward(Transform):
    """Writes a learned reward computed from a frame sequence: a per-frame ``encoder`` and a
    ``head`` on the sequence's concatenated features.

    The reward transform of the comparison methods that score encoded frame sequences with a
    discriminator (``tpil``, ``degail``, ``d3il``: :meth:`from_loss` builds it from the method's
    loss module), and the base of :class:`DIFFILReward`. Computed under
    ``no_grad`` with ``encoder`` and ``modules`` in ``eval()`` mode (modes restored
    afterwards); the networks are held by reference, so the transform always uses the models
    as they are now.

    Keys: as an env transform (``_step``) it reads ``in_key`` from the step's ``next``
    tensordict and writes ``out_key`` there; on stored transitions (``forward``, e.g. as a
    :class:`~torchrl.data.ReplayBuffer` transform) it reads ``("next", in_key)`` and writes
    ``("next", out_key)``. Bulk relabelling of a whole frame buffer goes through
    :meth:`encode_frames` and :meth:`rewards_from_features` (each stored frame encoded once,
    :func:`~torchrl_diffil.data.relabel_frame_buffer`): the same numbers as the transform.

    Args:
        encoder (nn.Module): uint8 frames ``[..., 3, H, W]`` -> features ``[..., D]`` (with a
            ``feature_dim`` attribute, as :class:`~torchrl_diffil.modules.networks.Encoder`).
        head (callable): sequence features ``[N, L*D]`` (frames oldest first, concatenated) ->
            rewards ``[N, 1]``.

    Keyword Args:
        modules (sequence of nn.Module): the networks ``head`` uses, put in ``eval()`` mode too.
        in_keys, out_keys: ``["pixels_seq"]`` and ``["reward"]`` by default.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torch import nn
        >>> from torchrl.data import LazyTensorStorage, ReplayBuffer
        >>> from torchrl_diffil.modules.networks import Encoder
        >>> encoder, disc = Encoder(32), nn.Linear(4 * 32, 1)
        >>> from torchrl_diffil.transforms import SequenceReward
        >>> reward = SequenceReward(encoder, lambda z: -nn.functional.logsigmoid(-disc(z)), modules=[disc])
        >>> rb = ReplayBuffer(storage=LazyTensorStorage(16), transform=reward, batch_size=4)
        >>> _ = rb.extend(TensorDict({("next", "pixels_seq"): torch.randint(
        ...     0, 256, (16, 4, 3, 32, 32), dtype=torch.uint8)}, batch_size=[16]))
        >>> rb.sample()["next", "reward"].shape
        torch.Size([4, 1])
    """

    def __init__(
        self,
        encoder: nn.Module,
        head: Callable[[torch.Tensor], torch.Tensor] | None,
        *,
        modules: Sequence[nn.Module] = (),
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
    ) -> None:
        in_keys = ["pixels_seq"] if in_keys is None else list(in_keys)
        out_keys = ["reward"] if out_keys is None else list(out_keys)
        if len(in_keys) != 1 or len(out_keys) != 1:
            raise ValueError(f"{type(self).__name__} takes one in_key (pixels_seq) and one out_key (reward).")
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        self.encoder = encoder
        self.head = head
        self._head_modules = list(modules)

    @classmethod
    def from_loss(cls, loss: RewardSource, **kwargs) -> SequenceReward:
        """The reward of a comparison method's loss module (a
        :class:`~torchrl_diffil.objectives.RewardSource`): its ``reward_encoder`` (per-frame
        encoder), ``reward_head`` (sequence features -> reward) and ``reward_modules`` (the
        networks the head uses). The networks are shared, not copied."""
        if not isinstance(loss, RewardSource):
            missing = [k for k in ("reward_encoder", "reward_modules", "reward_head", "reward_range")
                       if not hasattr(loss, k)]
            raise TypeError(f"{type(loss).__name__} is not a RewardSource: it lacks {', '.join(missing)}")
        return cls(loss.reward_encoder, loss.reward_head, modules=loss.reward_modules, **kwargs)

    # --- the computation -------------------------------------------------------------------
    def encode_frames(self, pixels: torch.Tensor, batch_size: int = 2048) -> torch.Tensor:
        """Encodes uint8 frames ``[M, 3, H, W]`` in chunks under ``no_grad``: ``[M, D]``.

        The features feed :meth:`rewards_from_features` for bulk relabelling.
        """
        with _inference(self.encoder):
            if pixels.shape[0] == 0:
                return pixels.new_zeros((0, self.encoder.feature_dim), dtype=torch.float32)
            return torch.cat([self.encoder(chunk) for chunk in pixels.split(batch_size)])

    def rewards_from_features(
        self,
        frame_features: torch.Tensor,
        seq_index: torch.Tensor,
        current_index: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Rewards ``[N, 1]`` from per-frame features ``[M, D]`` stored once and the ``[N, L]``
        indices of each transition's sequence ``o_seq,t+1`` (oldest first); ``current_index``
        is unused here (:class:`DIFFILReward` reads it)."""
        if seq_index.ndim != 2:
            raise ValueError(f"seq_index must be [N, L], got shape {list(seq_index.shape)}.")
        with _inference(*self._head_modules):
            return self.head(concat_sequence_features(frame_features[seq_index]))

    def relabel(self, frames: torch.Tensor, seq_index: torch.Tensor, current_index: torch.Tensor | None = None,
                autocast=None) -> torch.Tensor:
        """Rewards ``[N, 1]`` of the ``N`` sequences ``frames[seq_index]`` of a stored buffer
        (uint8 frames ``[M, 3, H, W]``, ``seq_index`` ``[N, L]``, oldest first): every frame
        encoded once (under ``autocast``), then :meth:`rewards_from_features`."""
        with autocast if autocast is not None else contextlib.nullcontext():
            feats = self.encode_frames(frames).float()
        return self.rewards_from_features(feats, seq_index.to(feats.device), current_index=current_index)

    def compute_reward(self, pixels_seq: torch.Tensor, pixels: torch.Tensor | None = None) -> torch.Tensor:
        """Rewards ``[..., 1]`` from ``o_seq,t+1`` (uint8 ``[..., L, 3, H, W]``)."""
        with _inference(self.encoder, *self._head_modules):
            return self.head(concat_sequence_features(self.encoder(pixels_seq)))

    def _current_frame(self, tensordict: TensorDictBase) -> torch.Tensor | None:
        return None

    # --- Transform API ---------------------------------------------------------------------
    def _apply_transform(self, pixels_seq: torch.Tensor) -> torch.Tensor:
        return self.compute_reward(pixels_seq)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        reward = self.compute_reward(next_tensordict.get(self.in_keys[0]), self._current_frame(tensordict))
        next_tensordict.set(self.out_keys[0], reward)
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Labels stored transitions: reads ``("next", in_key)``, writes ``("next", out_key)``."""
        next_td = tensordict.get("next")
        reward = self.compute_reward(next_td.get(self.in_keys[0]), self._current_frame(tensordict))
        next_td.set(self.out_keys[0], reward)
        return tensordict

    def transform_reward_spec(self, reward_spec: TensorSpec) -> TensorSpec:
        """The reward entry becomes an unbounded float32 spec of shape ``[..., 1]``."""
        if not isinstance(reward_spec, Composite):
            return Unbounded(shape=reward_spec.shape, dtype=torch.float32, device=reward_spec.device)
        key = self.out_keys[0]
        shape = (
            reward_spec[key].shape
            if key in reward_spec.keys(True, True)
            else (*reward_spec.shape, 1)
        )
        reward_spec[key] = Unbounded(shape=shape, dtype=torch.float32, device=reward_spec.device)
        return reward_spec

    def __repr__(self) -> str:
        return f"{type(self).__name__}(in_keys={self.in_keys}, out_keys={self.out_keys})"


class StackedSequenceReward(SequenceReward):
    """A :class:`SequenceReward` whose ``encoder`` reads a whole frame sequence at once
    (``[N, L, 3, H, W]`` uint8 -> ``[N, D]``, e.g. the original D3IL behaviour encoder, which
    stacks the frames on channels), so no per-frame feature exists to store: relabelling
    gathers each row's sequence and encodes it, ``chunk`` sequences at a time.

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from torchrl_diffil.modules.d3il import StackedBehaviourEncoder
        >>> enc, disc = StackedBehaviourEncoder(16), nn.Linear(1024, 1)
        >>> reward = StackedSequenceReward(enc, disc, modules=[disc])
        >>> reward.compute_reward(torch.zeros(5, 4, 3, 16, 16, dtype=torch.uint8)).shape
        torch.Size([5, 1])
    """

    def __init__(self, *args, chunk: int = 512, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.chunk = chunk

    def encode_frames(self, pixels: torch.Tensor, batch_size: int = 2048) -> torch.Tensor:
        raise TypeError(f"{type(self).__name__} encodes whole sequences: use relabel() or compute_reward()")

    def rewards_from_features(self, frame_features, seq_index, current_index=None):
        raise TypeError(f"{type(self).__name__} has no per-frame features: use relabel() or compute_reward()")

    def relabel(self, frames, seq_index, current_index=None, autocast=None) -> torch.Tensor:
        if seq_index.ndim != 2:
            raise ValueError(f"seq_index must be [N, L], got shape {list(seq_index.shape)}.")
        seq_index = seq_index.to(frames.device)
        out = []
        with _inference(self.encoder, *self._head_modules):
            for idx in seq_index.split(self.chunk):
                with autocast if autocast is not None else contextlib.nullcontext():
                    z = self.encoder(frames[idx])
                out.append(self.head(z.float()))
        return torch.cat(out) if out else frames.new_zeros((0, 1), dtype=torch.float32)

    def compute_reward(self, pixels_seq: torch.Tensor, pixels: torch.Tensor | None = None) -> torch.Tensor:
        lead = pixels_seq.shape[:-4]
        with _inference(self.encoder, *self._head_modules):
            z = self.encoder(pixels_seq.reshape(-1, *pixels_seq.shape[-4:]))
            return self.head(z.float()).reshape(*lead, 1)


class DIFFILReward(SequenceReward):
    """Writes the DIFF-IL reward ``R_t`` (Eq. A.6) computed from pixels with the current models.

    ``R_t = -log(1 - sigmoid(F_s(z_seq,t+1)) * sigmoid(F_f(z_t+1)) + eps)``, computed under
    ``no_grad`` with the networks in ``eval()`` mode (BatchNorm running statistics; the modes
    are restored afterwards), for any batch shape. The networks are held by reference, so the
    transform always uses the models as they are now.

    Keys follow TorchRL's transform convention: ``in_keys``/``out_keys`` name entries of a
    step's output. As an env transform (``_step``) it reads ``pixels_seq`` from the step's
    ``next`` tensordict and writes ``reward`` there; on stored transitions (``forward``, e.g.
    as a :class:`~torchrl.data.ReplayBuffer` transform) it reads ``("next", "pixels_seq")``
    and writes ``("next", "reward")``.

    As an env transform the reward is fixed at collection time and goes stale as the models
    train (docs/design.md#data-flow), and batched envs with worker processes (``ParallelEnv``) hold copies of
    the networks: label stored transitions when they are sampled, or relabel the buffer with
    :func:`relabel_rewards_from_features`.

    Args:
        encoder (Encoder or DIFFILModels): the encoder ``p``, or a model container from which
            ``encoder``, ``label_seq`` and ``label_frame`` are taken.
        label_seq (LabelNet, optional): ``F_s`` (required unless ``encoder`` is a container).
        label_frame (LabelNet, optional): ``F_f``.

    Keyword Args:
        in_keys (list of NestedKey, optional): ``[pixels_seq]``, the uint8 frame sequence
            ``[..., L, 3, H, W]`` ending at ``o_t+1``. Defaults to ``["pixels_seq"]``.
        out_keys (list of NestedKey, optional): ``[reward]``. Defaults to ``["reward"]``.
        frame_index (str, optional): which frame ``F_f`` sees. ``"next"`` (default): ``o_t+1``,
            the last frame of the ``t+1`` sequence (so it is not encoded twice and no
            ``("next", "pixels")`` entry is needed). ``"current"``: ``o_t``, read from the root
            entry ``frame_key`` (the appendix's ``F_f(z_t)``).
        frame_key (NestedKey, optional): root key of ``o_t`` for ``frame_index="current"``.
            Defaults to ``"pixels"``.
        use_frame_label (bool, optional): ``False`` uses the sequence label only
            ('W/O F_label,f', 'Seq. Mapping Only'). Defaults to ``True``.
        eps (float, optional): Defaults to ``1e-12``.
        form (str, optional): the reward form of the label product, one of
            :data:`~torchrl_diffil.modules.reward.REWARD_FORMS`; ``"positive"`` (default) is
            Eq. A.6, ``"negative"`` is ``log(F_s·F_f + eps)`` (``diffil.reward_form``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, ReplayBuffer
        >>> from torchrl_diffil.modules import make_diffil_models
        >>> from torchrl_diffil.transforms.reward import DIFFILReward
        >>> models = make_diffil_models(32)
        >>> rb = ReplayBuffer(storage=LazyTensorStorage(16), transform=DIFFILReward(models), batch_size=4)
        >>> _ = rb.extend(TensorDict({("next", "pixels_seq"): torch.randint(
        ...     0, 256, (16, 4, 3, 32, 32), dtype=torch.uint8)}, batch_size=[16]))
        >>> rb.sample()["next", "reward"].shape
        torch.Size([4, 1])
    """

    def __init__(
        self,
        encoder: Encoder | DIFFILModels,
        label_seq: LabelNet | None = None,
        label_frame: LabelNet | None = None,
        *,
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
        frame_index: str = "next",
        frame_key: NestedKey = "pixels",
        use_frame_label: bool = True,
        eps: float = 1e-12,
        form: str = "positive",
    ) -> None:
        if form not in REWARD_FORMS:
            raise ValueError(f"form must be one of {REWARD_FORMS}, got {form!r}.")
        if isinstance(encoder, DIFFILModels):
            if label_seq is not None or label_frame is not None:
                raise ValueError("Pass either a DIFFILModels or the encoder and label nets, not both.")
            encoder, label_seq, label_frame = encoder.encoder, encoder.label_seq, encoder.label_frame
        if label_seq is None:
            raise ValueError("DIFFILReward needs the sequence label net label_seq.")
        if use_frame_label and label_frame is None:
            raise ValueError("use_frame_label=True needs label_frame.")
        if frame_index not in _FRAME_INDEX:
            raise ValueError(f"frame_index must be one of {_FRAME_INDEX}, got {frame_index!r}.")
        super().__init__(encoder, None, in_keys=in_keys, out_keys=out_keys)
        self.label_seq = label_seq
        self.label_frame = label_frame if use_frame_label else None
        self.frame_index = frame_index
        self.frame_key = frame_key
        self.use_frame_label = use_frame_label
        self.eps = eps
        self.form = form

    @property
    def reward_range(self) -> tuple[float, float]:
        """The reward's bounds (:func:`~torchrl_diffil.modules.reward.reward_form_range`)."""
        return reward_form_range(self.form, self.eps)

    @classmethod
    def from_loss(cls, loss, **kwargs) -> DIFFILReward:
        """The reward matching a :class:`~torchrl_diffil.objectives.DIFFILLoss` (same models, same
        ``use_frame_label``)."""
        kwargs.setdefault("use_frame_label", loss.use_frame_label)
        return cls(loss.models, **kwargs)

    # --- the computation -------------------------------------------------------------------
    def rewards_from_features(
        self,
        frame_features: torch.Tensor,
        seq_index: torch.Tensor,
        current_index: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """:func:`relabel_rewards_from_features` with this transform's networks and options:
        the one place that decides which frame ``F_f`` sees.

        Args:
            frame_features (torch.Tensor): ``[M, D]`` features of stored frames.
            seq_index (torch.Tensor): ``[N, L]`` indices of the frames of ``o_seq,t+1``.
            current_index (torch.Tensor, optional): ``[N]`` index of ``o_t``; needed only when
                ``frame_index="current"`` (with ``"next"``, ``F_f`` sees ``seq_index[:, -1]``).
        """
        frame_index = None
        if self.label_frame is not None and self.frame_index == "current":
            if current_index is None:
                raise ValueError("frame_index='current' needs current_index, the index of o_t of each row.")
            frame_index = current_index
        return relabel_rewards_from_features(
            frame_features,
            seq_index,
            self.label_seq,
            self.label_frame,
            frame_index=frame_index,
            eps=self.eps,
            form=self.form,
        )

    def compute_reward(self, pixels_seq: torch.Tensor, pixels: torch.Tensor | None = None) -> torch.Tensor:
        """Rewards ``[..., 1]`` from ``o_seq,t+1`` (uint8 ``[..., L, 3, H, W]``).

        ``pixels`` (``o_t``, ``[..., 3, H, W]``) is required for ``frame_index="current"`` and
        ignored otherwise.
        """
        with _inference(self.encoder):
            per_frame = self.encoder(pixels_seq)  # [..., L, D]
            frame_features = None
            if self.label_frame is not None:
                if self.frame_index == "next":
                    frame_features = per_frame[..., -1, :]
                elif pixels is None:
                    raise KeyError(f"frame_index='current' needs the current frame {self.frame_key!r}.")
                else:
                    frame_features = self.encoder(pixels)
        return _labels_to_reward(
            self.label_seq, self.label_frame, concat_sequence_features(per_frame), frame_features, self.eps, self.form
        )

    def _current_frame(self, tensordict: TensorDictBase) -> torch.Tensor | None:
        if self.label_frame is None or self.frame_index == "next":
            return None
        return tensordict.get(self.frame_key)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(in_keys={self.in_keys}, out_keys={self.out_keys}, "
            f"frame_index={self.frame_index!r}, use_frame_label={self.use_frame_label})"
        )
