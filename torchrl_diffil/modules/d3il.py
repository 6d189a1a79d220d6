"""D3IL's networks (Choi et al., "Domain Adaptive Imitation Learning with Visual Observation",
NeurIPS 2023; code ``sunghochoi122/D3IL``, ``algorithms/run_imitation/run_d3il.py``) built on
the DIFF-IL per-frame CNNs.

Thirteen networks, one :class:`D3ILModels` container (the classes of ``networks="shared"``; the
original networks, the default, are listed below the table):

==================================  ==============================  ====================================
D3IL (code name)                    class                           attribute of :class:`D3ILModels`
==================================  ==============================  ====================================
domain encoders (``encoder_d``)     :class:`~.networks.Encoder`     ``domain_encoder_{source,target}``
behaviour encoders (``encoder_e``)  :class:`~.networks.Encoder`     ``behaviour_encoder_{source,target}``
generators (``generator``)          :class:`SequenceGenerator`      ``generator_{source,target}``
image critics (``trans_disc``)      :class:`SequenceImageCritic`    ``image_critic_{source,target}``
feature critics (``dom/cls_disc``)  :class:`~.networks.MLPHead`    ``critic_behaviour_domain``,
                                                                    ``critic_domain_behaviour``,
                                                                    ``critic_behaviour_expertise``,
                                                                    ``critic_domain_domain``
reward discriminator                :class:`~.networks.MLPHead`    ``reward_discriminator``
(``expert_disc``)
==================================  ==============================  ====================================

With ``networks="shared"`` (the first comparison runs' networks) they differ from the D3IL code
as follows, to follow the DIFF-IL paper's shared setting (the same CNNs for every image method):

* Every CNN is the DIFF-IL per-frame :class:`~.networks.Encoder` (LeakyReLU, Xavier init). The
  code's behaviour encoder convolves the 4 frames stacked on the channel axis into a
  ``(H/4, W/4, 64)`` map; ours encodes each frame into ``frame_dim`` features and concatenates
  them (:func:`~.networks.concat_sequence_features`), ``L * frame_dim`` in all. The domain
  encoder sees the current frame ``o_t`` only, as in the code (its channels ``0:3``: the code
  stores frames newest first; ours are oldest first, so ``o_t`` is the last).
* The generator is the DIFF-IL :class:`~.networks.Decoder`, applied per frame to the domain
  feature concatenated with that frame's behaviour feature. The code's generator instead tiles
  the domain feature over the map and concatenates it before every transposed convolution.
* The image critic is the per-frame :class:`~.networks.Encoder` with one linear score on the
  concatenated frame features (the code: a stacked-frame CNN and one dense score).
* Feature critics and the reward discriminator are the code's MLPs (ReLU, hidden
  ``(32, 32)`` and ``(100, 100)``); their inputs are our feature sizes.

That is ``networks="shared"``. ``networks="original"`` (the default) builds the code's own CNNs
(run_d3il.py ``make_encoder_e``, ``make_encoder_d``, ``make_generator``, ``make_trans_disc``;
d3il.py ``Generator``): :class:`StackedBehaviourEncoder`, :class:`PooledDomainEncoder`,
:class:`TiledGenerator`, :class:`StackedImageCritic`. Where they still depart from the code:
the frames are stacked on channels oldest first (the code: newest first; a convolution over the
stack learns either order), a stride-2 layer pads both sides by one pixel (TF's ``same`` pads
right and bottom only: the same output size, the taps shifted by one pixel), and there are no
frame masks (the code masks the zero frames it pads episode starts with; our sequences repeat an
episode's first frame instead, so no frame is empty).
"""
from __future__ import annotations

import itertools
import math
from collections.abc import Iterator

import torch
from torch import nn

from .networks import SEQ_LEN, concat_sequence_features, Decoder, Encoder, MLPHead

__all__ = [
    "DOMAIN_FEATURE_DIM",
    "FEATURE_CRITIC_HIDDEN",
    "REWARD_DISCRIMINATOR_HIDDEN",
    "DOMAINS",
    "NETWORKS",
    "ORIGINAL_CONVS",
    "ORIGINAL_DECONVS",
    "SequenceGenerator",
    "SequenceImageCritic",
    "StackedBehaviourEncoder",
    "PooledDomainEncoder",
    "TiledGenerator",
    "StackedImageCritic",
    "D3ILModels",
    "make_d3il_models",
]

#: size of a domain feature (run_d3il.py, make_encoder_d: ``Dense(8)``)
DOMAIN_FEATURE_DIM = 8
#: hidden units of the four feature critics (run_d3il.py: dom_disc_hidden_units, cls_disc_hidden_units)
FEATURE_CRITIC_HIDDEN = (32, 32)
#: hidden units of the reward discriminator (run_d3il.py: expert_disc_hidden_units)
REWARD_DISCRIMINATOR_HIDDEN = (100, 100)
#: the two domains; buffers ``source_*`` belong to the first, ``target_*`` to the second
DOMAINS = ("source", "target")
#: ``networks``: the D3IL code's own CNNs, or the DIFF-IL per-frame CNNs every image method shares
NETWORKS = ("original", "shared")
#: (filters, stride) of the 3x3 ReLU convolutions of every original D3IL CNN (run_d3il.py
#: ``make_encoder_e`` / ``make_encoder_d`` / ``make_trans_disc``)
ORIGINAL_CONVS = ((16, 1), (16, 1), (32, 2), (32, 1), (64, 2), (64, 1))
#: (filters, stride) of the original generator's 3x3 ReLU transposed convolutions (run_d3il.py
#: ``make_generator``: stride 2 where ``i > 2 and i % 2 == 1``), then a linear 1x1 one to ``3L`` channels
ORIGINAL_DECONVS = ((64, 1), (64, 1), (32, 2), (32, 1), (16, 2), (16, 1))


class SequenceGenerator(nn.Module):
    """D3IL's generator of one domain: a frame sequence from a domain feature and per-frame
    behaviour features.

    Frame ``k`` is :class:`~.networks.Decoder` of ``cat(z_d, z_b,k)``, so the one domain
    feature styles every frame and each frame's behaviour feature says what it shows. Output
    images are floats in the encoder's ``[-0.5, 0.5]`` scale.

    Args:
        image_size (int): ``H = W`` of the frames.
        domain_dim (int): size of ``z_d``.
        frame_dim (int): size of a per-frame behaviour feature ``z_b,k``.
        channels_last (bool): ``channels_last`` memory format for the transposed convolutions.

    Examples:
        >>> gen = SequenceGenerator(16, 8, 32)
        >>> gen(torch.zeros(2, 8), torch.zeros(2, 4, 32)).shape
        torch.Size([2, 4, 3, 16, 16])
    """

    def __init__(self, image_size: int, domain_dim: int, frame_dim: int, *, channels_last: bool = False) -> None:
        super().__init__()
        self.domain_dim, self.frame_dim = domain_dim, frame_dim
        self.decoder = Decoder(image_size, domain_dim + frame_dim, channels_last=channels_last)

    def forward(self, domain: torch.Tensor, behaviour: torch.Tensor) -> torch.Tensor:
        """``domain`` ``[N, domain_dim]`` and ``behaviour`` ``[N, L, frame_dim]`` -> images ``[N, L, 3, H, W]``."""
        if domain.ndim != 2 or behaviour.ndim != 3 or domain.shape[0] != behaviour.shape[0]:
            raise ValueError(f"SequenceGenerator takes domain [N, {self.domain_dim}] and behaviour "
                             f"[N, L, {self.frame_dim}], got {list(domain.shape)} and {list(behaviour.shape)}.")
        styled = domain.unsqueeze(1).expand(-1, behaviour.shape[1], -1)
        return self.decoder(torch.cat([styled, behaviour], dim=-1))


class SequenceImageCritic(nn.Module):
    """D3IL's image critic of one domain: a WGAN score of a float frame sequence.

    The per-frame :class:`~.networks.Encoder` CNN on each frame (already in the ``[-0.5, 0.5]``
    scale: real frames through :meth:`Encoder.preprocess`, generated ones as they come), the
    frame features concatenated, one linear score. Its convolutions run unfused (plain
    ``act(conv(h))``): the WGAN-GP penalty needs their second derivative.

    Examples:
        >>> SequenceImageCritic(16)(torch.zeros(3, 4, 3, 16, 16)).shape
        torch.Size([3, 1])
    """

    def __init__(self, image_size: int, frame_dim: int = 32, seq_len: int = SEQ_LEN, *,
                 channels_last: bool = False) -> None:
        super().__init__()
        self.encoder = Encoder(image_size, frame_dim, channels_last=channels_last)
        self.head = nn.Linear(seq_len * frame_dim, 1)
        nn.init.xavier_uniform_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """Float images ``[N, L, 3, H, W]`` -> scores ``[N, 1]``."""
        enc = self.encoder
        if not images.is_floating_point() or images.ndim != 5 or tuple(images.shape[-3:]) != enc.image_shape:
            shape = ", ".join(map(str, enc.image_shape))
            raise ValueError(f"{type(self).__name__} expects float images [N, L, {shape}], "
                             f"got {images.dtype} {list(images.shape)}.")
        n, length = images.shape[:2]
        h = images.reshape(-1, *enc.image_shape)
        if enc.channels_last:
            h = h.contiguous(memory_format=torch.channels_last)
        # the unfused conv -> LeakyReLU pairs: the gradient penalty differentiates the critic's
        # input gradient, and the fused kernel has no double backward
        for conv, act in zip(enc.convs[0::2], enc.convs[1::2]):
            h = act(conv(h))
        frames = enc.fc(h.flatten(1)).reshape(n, length, enc.feature_dim)
        return self.head(concat_sequence_features(frames))


def _keras_init(module: nn.Module) -> nn.Module:
    """Glorot-uniform weights and zero biases on every conv / linear layer (Keras' defaults, as
    the D3IL code builds its layers)."""
    for layer in module.modules():
        if isinstance(layer, (nn.Conv2d, nn.ConvTranspose2d, nn.Linear)):
            nn.init.xavier_uniform_(layer.weight)
            nn.init.zeros_(layer.bias)
    return module


def _original_convs(in_channels: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for filters, stride in ORIGINAL_CONVS:
        layers += [nn.Conv2d(in_channels, filters, 3, stride=stride, padding=1), nn.ReLU()]
        in_channels = filters
    return nn.Sequential(*layers)


class _OriginalCNN(nn.Module):
    """What the original D3IL CNNs share: the code's pixel scale ``(x + 0.5) / 256`` (buffers.py:
    uint8 to ``(0, 1)``) and the optional ``channels_last`` layout; subclasses take float frames
    in :meth:`forward_preprocessed`."""

    def __init__(self, image_size: int, seq_len: int, channels_last: bool) -> None:
        super().__init__()
        if image_size % 4:
            raise ValueError(f"the original D3IL CNNs halve the image twice: image_size must be a multiple of 4, "
                             f"got {image_size}")
        self.image_size, self.seq_len, self.channels_last = image_size, seq_len, channels_last

    @property
    def image_shape(self) -> tuple[int, int, int]:
        return (3, self.image_size, self.image_size)

    @staticmethod
    def preprocess(pixels: torch.Tensor) -> torch.Tensor:
        """uint8 frames -> floats ``(x + 0.5) / 256`` in ``(0, 1)``, any leading shape."""
        if pixels.dtype != torch.uint8:
            raise ValueError(f"expected uint8 frames, got {pixels.dtype}")
        return (pixels.float() + 0.5) / 256.0

    def _layout(self, h: torch.Tensor) -> torch.Tensor:
        return h.contiguous(memory_format=torch.channels_last) if self.channels_last else h

    def _stacked(self, frames: torch.Tensor) -> torch.Tensor:
        """Float sequences ``[N, L, 3, H, W]`` -> ``[N, 3L, H, W]``, frame ``k`` on channels ``3k:3k+3``."""
        if frames.ndim != 5 or tuple(frames.shape[1:]) != (self.seq_len, *self.image_shape):
            raise ValueError(f"{type(self).__name__} takes sequences [N, {self.seq_len}, "
                             f"{', '.join(map(str, self.image_shape))}], got {list(frames.shape)}")
        return self._layout(frames.reshape(frames.shape[0], -1, self.image_size, self.image_size))

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        """uint8 input -> features (:meth:`forward_preprocessed` of :meth:`preprocess`)."""
        return self.forward_preprocessed(self.preprocess(pixels))


class StackedBehaviourEncoder(_OriginalCNN):
    """The original D3IL behaviour encoder ``E_b`` (run_d3il.py ``make_encoder_e``): the ``L``
    frames of a sequence stacked on channels, six 3x3 ReLU convolutions (:data:`ORIGINAL_CONVS`),
    the ``(64, H/4, W/4)`` map flattened, no dense layer: ``[N, L, 3, H, W]`` -> ``[N, 64 H W / 16]``
    (4,096 at 32 px), non-negative.

    Examples:
        >>> enc = StackedBehaviourEncoder(16)
        >>> enc(torch.zeros(2, 4, 3, 16, 16, dtype=torch.uint8)).shape
        torch.Size([2, 1024])
    """

    def __init__(self, image_size: int, seq_len: int = SEQ_LEN, *, channels_last: bool = False) -> None:
        super().__init__(image_size, seq_len, channels_last)
        self.convs = _original_convs(3 * seq_len)
        self.map_shape = (ORIGINAL_CONVS[-1][0], image_size // 4, image_size // 4)
        self.feature_dim = self.map_shape[0] * self.map_shape[1] * self.map_shape[2]
        _keras_init(self)

    def forward_preprocessed(self, frames: torch.Tensor) -> torch.Tensor:
        return self.convs(self._stacked(frames)).flatten(1)


class PooledDomainEncoder(_OriginalCNN):
    """The original D3IL domain encoder ``E_d`` (run_d3il.py ``make_encoder_d``): the same six
    convolutions on the current frame ``o_t`` alone, average-pooled over the whole map, then a
    linear ``Dense(domain_dim)``: ``[N, 3, H, W]`` -> ``[N, domain_dim]``.

    Examples:
        >>> PooledDomainEncoder(16)(torch.zeros(2, 3, 16, 16, dtype=torch.uint8)).shape
        torch.Size([2, 8])
    """

    def __init__(self, image_size: int, domain_dim: int = DOMAIN_FEATURE_DIM, *, channels_last: bool = False) -> None:
        super().__init__(image_size, 1, channels_last)
        self.convs = _original_convs(3)
        self.fc = nn.Linear(ORIGINAL_CONVS[-1][0], domain_dim)
        self.feature_dim = domain_dim
        _keras_init(self)

    def forward_preprocessed(self, frame: torch.Tensor) -> torch.Tensor:
        if frame.ndim != 4 or tuple(frame.shape[1:]) != self.image_shape:
            raise ValueError(f"{type(self).__name__} takes frames [N, {', '.join(map(str, self.image_shape))}], "
                             f"got {list(frame.shape)}")
        return self.fc(self.convs(self._layout(frame)).mean(dim=(-2, -1)))


class TiledGenerator(_OriginalCNN):
    """The original D3IL generator of one domain (d3il.py ``Generator``): the behaviour feature
    reshaped to its ``(64, H/4, W/4)`` map; before every transposed convolution
    (:data:`ORIGINAL_DECONVS`, then a linear 1x1 one to ``3L`` channels) the domain feature is
    tiled over the map and concatenated to it. ``(z_d [N, D_d], z_b [N, 64 H W / 16])`` -> float sequences
    ``[N, L, 3, H, W]`` in the code's ``(0, 1)`` pixel scale (unbounded: the last layer is linear).

    Examples:
        >>> gen = TiledGenerator(16)
        >>> gen(torch.zeros(2, 8), torch.zeros(2, 1024)).shape
        torch.Size([2, 4, 3, 16, 16])
    """

    def __init__(self, image_size: int, domain_dim: int = DOMAIN_FEATURE_DIM, seq_len: int = SEQ_LEN, *,
                 channels_last: bool = False) -> None:
        super().__init__(image_size, seq_len, channels_last)
        self.domain_dim = domain_dim
        self.map_shape = (ORIGINAL_CONVS[-1][0], image_size // 4, image_size // 4)
        layers, in_ch = [], self.map_shape[0]
        for filters, stride in ORIGINAL_DECONVS:  # the two stride-2 layers undo the encoder's halvings
            layers.append(nn.ConvTranspose2d(in_ch + domain_dim, filters, 3, stride=stride, padding=1,
                                             output_padding=stride - 1))
            in_ch = filters
        layers.append(nn.ConvTranspose2d(in_ch + domain_dim, 3 * seq_len, 1))
        self.layers = nn.ModuleList(layers)
        _keras_init(self)

    def forward(self, domain: torch.Tensor, behaviour: torch.Tensor) -> torch.Tensor:
        """``domain`` ``[N, D_d]`` and ``behaviour`` ``[N, 64 H W / 16]`` -> ``[N, L, 3, H, W]``."""
        n = domain.shape[0]
        if domain.ndim != 2 or behaviour.shape != (n, math.prod(self.map_shape)):
            raise ValueError(f"TiledGenerator takes domain [N, {self.domain_dim}] and behaviour "
                             f"[N, {math.prod(self.map_shape)}], got {list(domain.shape)} and {list(behaviour.shape)}")
        h = behaviour.reshape(n, *self.map_shape)
        for i, layer in enumerate(self.layers):
            tiled = domain[:, :, None, None].expand(-1, -1, h.shape[-2], h.shape[-1])
            h = layer(self._layout(torch.cat([tiled.to(h.dtype), h], dim=1)))
            if i < len(self.layers) - 1:
                h = torch.relu(h)
        return h.reshape(n, self.seq_len, *self.image_shape)


class StackedImageCritic(_OriginalCNN):
    """The original D3IL image critic of one domain (run_d3il.py ``make_trans_disc``): the
    stacked-frame convolutions of :class:`StackedBehaviourEncoder`, flattened, one linear
    score. Float sequences ``[N, L, 3, H, W]`` (the ``(0, 1)`` scale) -> ``[N, 1]``.

    Examples:
        >>> StackedImageCritic(16)(torch.zeros(3, 4, 3, 16, 16)).shape
        torch.Size([3, 1])
    """

    def __init__(self, image_size: int, seq_len: int = SEQ_LEN, *, channels_last: bool = False) -> None:
        super().__init__(image_size, seq_len, channels_last)
        self.convs = _original_convs(3 * seq_len)
        self.head = nn.Linear(ORIGINAL_CONVS[-1][0] * (image_size // 4) ** 2, 1)
        _keras_init(self)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if not images.is_floating_point():
            raise ValueError(f"{type(self).__name__} expects float images, got {images.dtype}")
        return self.head(self.convs(self._stacked(images)).flatten(1))


class D3ILModels(nn.Module):
    """The thirteen D3IL networks, their parameter groups and per-domain look-ups.

    Parameter groups follow who each loss trains (:class:`~torchrl_diffil.objectives.D3ILLoss`):

    * :meth:`feature_model_parameters` — the four encoders and two generators;
    * :meth:`critic_parameters` — the two image critics and four feature critics;
    * :meth:`reward_parameters` — the reward discriminator.

    Build it with :func:`make_d3il_models`.
    """

    def __init__(self, image_size: int, *, domain_dim: int = DOMAIN_FEATURE_DIM, frame_dim: int = 32,
                 seq_len: int = SEQ_LEN, channels_last: bool = False, networks: str = "original") -> None:
        super().__init__()
        if networks not in NETWORKS:
            raise ValueError(f"networks must be one of {NETWORKS}, got {networks!r}")
        self.seq_len, self.networks = seq_len, networks
        self.domain_dim, self.frame_dim = domain_dim, frame_dim
        cl = dict(channels_last=channels_last)
        for d in DOMAINS:
            if networks == "original":
                setattr(self, f"domain_encoder_{d}", PooledDomainEncoder(image_size, domain_dim, **cl))
                setattr(self, f"behaviour_encoder_{d}", StackedBehaviourEncoder(image_size, seq_len, **cl))
                setattr(self, f"generator_{d}", TiledGenerator(image_size, domain_dim, seq_len, **cl))
            else:
                setattr(self, f"domain_encoder_{d}", Encoder(image_size, domain_dim, **cl))
                setattr(self, f"behaviour_encoder_{d}", Encoder(image_size, frame_dim, **cl))
                setattr(self, f"generator_{d}", SequenceGenerator(image_size, domain_dim, frame_dim, **cl))
        for d in DOMAINS:
            setattr(self, f"image_critic_{d}", StackedImageCritic(image_size, seq_len, **cl) if networks == "original"
                    else SequenceImageCritic(image_size, frame_dim, seq_len, **cl))
        behaviour_dim = self.behaviour_dim
        # "<features>_<what the critic tells apart>": behaviour features by domain, domain features
        # by behaviour (the two adversarial critics), then the two prediction critics
        self.critic_behaviour_domain = MLPHead(behaviour_dim, FEATURE_CRITIC_HIDDEN)
        self.critic_domain_behaviour = MLPHead(domain_dim, FEATURE_CRITIC_HIDDEN)
        self.critic_behaviour_expertise = MLPHead(behaviour_dim, FEATURE_CRITIC_HIDDEN)
        self.critic_domain_domain = MLPHead(domain_dim, FEATURE_CRITIC_HIDDEN)
        self.reward_discriminator = MLPHead(behaviour_dim, REWARD_DISCRIMINATOR_HIDDEN)

    @property
    def image_size(self) -> int:
        return self.domain_encoder_source.image_size

    @property
    def behaviour_dim(self) -> int:
        """Size of a flattened behaviour feature: ``L * frame_dim`` (shared CNNs), the stacked
        encoder's map ``64 H W / 16`` (original)."""
        if self.networks == "original":
            return self.behaviour_encoder_source.feature_dim
        return self.seq_len * self.frame_dim

    # per-domain look-ups ------------------------------------------------------------------
    def domain_encoder(self, domain: str) -> nn.Module:
        return getattr(self, f"domain_encoder_{_check_domain(domain)}")

    def behaviour_encoder(self, domain: str) -> nn.Module:
        return getattr(self, f"behaviour_encoder_{_check_domain(domain)}")

    def generator(self, domain: str) -> nn.Module:
        return getattr(self, f"generator_{_check_domain(domain)}")

    def image_critic(self, domain: str) -> nn.Module:
        return getattr(self, f"image_critic_{_check_domain(domain)}")

    # parameter groups ---------------------------------------------------------------------
    def feature_model_modules(self) -> list[nn.Module]:
        return [m for d in DOMAINS for m in (self.domain_encoder(d), self.behaviour_encoder(d), self.generator(d))]

    def critic_modules(self) -> list[nn.Module]:
        return [self.image_critic_source, self.image_critic_target, self.critic_behaviour_domain,
                self.critic_domain_behaviour, self.critic_behaviour_expertise, self.critic_domain_domain]

    def feature_model_parameters(self) -> Iterator[nn.Parameter]:
        """Encoders and generators (the feature model's encoder/generator loss)."""
        return itertools.chain.from_iterable(m.parameters() for m in self.feature_model_modules())

    def critic_parameters(self) -> Iterator[nn.Parameter]:
        """Image and feature critics (the feature model's critic loss)."""
        return itertools.chain.from_iterable(m.parameters() for m in self.critic_modules())

    def reward_parameters(self) -> Iterator[nn.Parameter]:
        """The reward discriminator (its BCE loss)."""
        return self.reward_discriminator.parameters()


def _check_domain(domain: str) -> str:
    if domain not in DOMAINS:
        raise ValueError(f"domain must be one of {DOMAINS}, got {domain!r}.")
    return domain


def make_d3il_models(image_size: int, *, domain_dim: int = DOMAIN_FEATURE_DIM, frame_dim: int = 32,
                     seq_len: int = SEQ_LEN, channels_last: bool = False, networks: str = "original") -> D3ILModels:
    """Builds the D3IL networks for ``image_size`` frames (module docstring); ``frame_dim`` is
    the shared per-frame CNNs' feature size (unused by the original networks).

    Examples:
        >>> models = make_d3il_models(16)
        >>> models.behaviour_encoder("target")(torch.zeros(2, 4, 3, 16, 16, dtype=torch.uint8)).shape
        torch.Size([2, 1024])
        >>> make_d3il_models(16, networks="shared").behaviour_encoder("target")(
        ...     torch.zeros(2, 4, 3, 16, 16, dtype=torch.uint8)).shape
        torch.Size([2, 4, 32])
    """
    return D3ILModels(image_size, domain_dim=domain_dim, frame_dim=frame_dim, seq_len=seq_len,
                      channels_last=channels_last, networks=networks)
