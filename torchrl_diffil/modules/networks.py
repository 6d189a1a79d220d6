"""The DIFF-IL networks (paper Appendix A.4, Table "Architectural specifications").

Seven networks take part in DIFF-IL:

========================  =====================  ==========================================
paper symbol              class                  attribute of :class:`DIFFILModels`
========================  =====================  ==========================================
encoder ``p_phi``         :class:`Encoder`       ``encoder``
decoders ``q^S, q^T``     :class:`Decoder`       ``decoder_source``, ``decoder_target``
WGAN critics ``D_f, D_s`` :class:`WGANCritic`    ``critic_frame``, ``critic_seq``
label nets ``F_f, F_s``   :class:`LabelNet`      ``label_frame``, ``label_seq``
========================  =====================  ==========================================

Conventions (shared with the losses and the reward transform):

* Images enter the models as ``uint8`` tensors ``[..., 3, H, W]`` and are scaled to float
  **inside** the encoder by :meth:`Encoder.preprocess` to ``[-0.5, 0.5]``
  (``x / 255 - 0.5``). The decoders output images in that same scale (linear output), so the
  reconstruction target is ``encoder.preprocess(pixels)``.
* A frame feature ``z_t`` has ``feature_dim`` (32) entries. A sequence feature
  ``z_seq,t`` is the ``L`` (4) per-frame features of ``o_t-L+1 .. o_t`` concatenated in time
  order (:func:`concat_sequence_features`), so it has ``L * feature_dim`` entries and its last
  ``feature_dim`` entries are ``z_t``.
* Critics and label nets return one value per input, shape ``[..., 1]``. Label nets return
  **logits**; ``sigmoid`` is applied by their users (BCE is computed with logits).
"""
from __future__ import annotations

import itertools
from collections.abc import Iterator, Sequence

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from tensordict.utils import NestedKey
from torch import nn

from .fused import conv_leaky_relu

__all__ = [
    "SEQ_LEN",
    "Encoder",
    "MLPHead",
    "Decoder",
    "WGANCritic",
    "LabelNet",
    "SequenceEncoder",
    "DIFFILModels",
    "make_diffil_models",
    "concat_sequence_features",
]

#: Channels of the six encoder convolutions (strides 1, 2, 1, 2, 1, 2); the decoder mirrors them.
_CONV_CHANNELS = (16, 16, 32, 32, 64, 64)
_CONV_STRIDES = (1, 2, 1, 2, 1, 2)
_DOWNSAMPLING = 8  # three stride-2 convolutions
#: Frames per sequence, ``L = 4`` in the paper (section 3.3): the one home of this number
SEQ_LEN = 4


def _check_image_size(image_size: int) -> int:
    if image_size <= 0 or image_size % _DOWNSAMPLING:
        raise ValueError(
            f"image_size must be a positive multiple of {_DOWNSAMPLING} (the encoder halves the "
            f"resolution three times), got {image_size}."
        )
    return image_size


def _to_memory_format(x: torch.Tensor, channels_last: bool) -> torch.Tensor:
    return x.contiguous(memory_format=torch.channels_last) if channels_last else x


#: pixels per frame chunk a CPU CNN call works on (128 frames at 32 px, 32 at 64 px): a chunk's
#: activations stay in the CPU's cache between layers and between a layer's forward and
#: backward, 1.4-1.7x faster than one call on the whole batch (docs/measurements.md)
CPU_CHUNK_PIXELS = 2**17


def map_frame_chunks(fn, x: torch.Tensor, image_size: int, chunk_pixels: int | None) -> torch.Tensor:
    """``fn(x)`` computed on chunks of ``x``'s rows of ``chunk_pixels // image_size**2`` frames
    and concatenated: the same values (each row is computed alone; a weight gradient sums the
    chunks' parts, float rounding aside). One call on CUDA or with ``chunk_pixels`` falsy."""
    n = max(1, chunk_pixels // (image_size * image_size)) if chunk_pixels else x.shape[0]
    if x.shape[0] <= n or x.device.type != "cpu":
        return fn(x)
    return torch.cat([fn(c) for c in x.split(n)])


def _init_conv_weights(module: nn.Module) -> None:
    """Xavier (Glorot) uniform weights and zero biases on every (transposed) conv and linear layer.

    This is Keras' default (``glorot_uniform``, zero bias), the framework of the authors' code.
    PyTorch's default initialisation shrinks the signal about threefold per layer: through the
    encoder's seven layers the random-init features were nearly constant across images, which
    the critics' input BatchNorm then amplifies; Xavier keeps random-init features informative
    (docs/measurements.md).
    """
    for m in module.modules():
        if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d, nn.Linear)):
            nn.init.xavier_uniform_(m.weight)
            nn.init.zeros_(m.bias)


def concat_sequence_features(frame_features: torch.Tensor) -> torch.Tensor:
    """Concatenates per-frame features ``[..., L, D]`` into a sequence feature ``[..., L * D]``.

    This is the single definition of ``z_seq,t`` used by the losses, the reward transform and
    the bulk relabelling: the features of ``o_t-L+1, ..., o_t`` side by side, oldest first.
    """
    return frame_features.flatten(-2)


class Encoder(nn.Module):
    """Shared per-frame encoder ``p_phi`` (paper Table A.1, left column).

    Six 3x3 convolutions (16 s1, 16 s2, 32 s1, 32 s2, 64 s1, 64 s2, padding 1), each followed
    by a LeakyReLU, then flatten and a linear layer to ``feature_dim`` units (no activation).
    Weights use Xavier (Glorot) uniform initialisation, biases zero (:func:`_init_conv_weights`).

    Args:
        image_size (int): height and width ``H = W`` of the frames (a multiple of 8, e.g. 32,
            48 or 64).
        feature_dim (int, optional): size of a frame feature ``z_t``. Defaults to ``32``.
        channels_last (bool, optional): run the convolutions in ``channels_last`` memory format
            (faster on CPU, docs/measurements.md). Defaults to ``False``.
        negative_slope (float, optional): LeakyReLU slope. The paper does not give it; defaults
            to PyTorch's ``0.01``.
        chunk_pixels (int, optional): on CPU, frames are encoded in chunks of this many pixels
            (:func:`map_frame_chunks`; same values, faster). ``None`` or ``0``: one call.
            Defaults to :data:`CPU_CHUNK_PIXELS`.

    Inputs are ``uint8`` images ``[..., 3, H, W]`` with any number of leading batch dimensions
    (e.g. ``[B, 4, 3, H, W]`` for frame sequences gives ``[B, 4, feature_dim]``). They are
    scaled by :meth:`preprocess`; already-scaled float images (e.g. decoder outputs) go through
    :meth:`forward_preprocessed`.

    Examples:
        >>> enc = Encoder(32)
        >>> enc(torch.zeros(2, 4, 3, 32, 32, dtype=torch.uint8)).shape
        torch.Size([2, 4, 32])
    """

    def __init__(
        self,
        image_size: int,
        feature_dim: int = 32,
        *,
        channels_last: bool = False,
        negative_slope: float = 0.01,
        chunk_pixels: int | None = CPU_CHUNK_PIXELS,
    ) -> None:
        super().__init__()
        self.image_size = _check_image_size(image_size)
        self.feature_dim = feature_dim
        self.channels_last = channels_last
        self.chunk_pixels = chunk_pixels
        layers: list[nn.Module] = []
        in_ch = 3
        for out_ch, stride in zip(_CONV_CHANNELS, _CONV_STRIDES):
            layers += [
                nn.Conv2d(in_ch, out_ch, 3, stride=stride, padding=1),
                nn.LeakyReLU(negative_slope),
            ]
            in_ch = out_ch
        self.convs = nn.Sequential(*layers)
        side = image_size // _DOWNSAMPLING
        self.fc = nn.Linear(in_ch * side * side, feature_dim)
        _init_conv_weights(self)
        if channels_last:
            self.convs.to(memory_format=torch.channels_last)

    @property
    def image_shape(self) -> tuple[int, int, int]:
        """The expected trailing shape of a frame, ``(3, H, W)``."""
        return (3, self.image_size, self.image_size)

    def _check_shape(self, x: torch.Tensor) -> None:
        if x.ndim < 3 or tuple(x.shape[-3:]) != self.image_shape:
            raise ValueError(
                f"{type(self).__name__} expects images of shape [..., {', '.join(map(str, self.image_shape))}],"
                f" got {list(x.shape)}."
            )

    def preprocess(self, pixels: torch.Tensor) -> torch.Tensor:
        """Scales ``uint8`` images ``[..., 3, H, W]`` to float32 in ``[-0.5, 0.5]``.

        This is the scale the encoder works in and the decoders reconstruct, so
        ``encoder.preprocess(pixels)`` is the reconstruction target of Eq. (A.3).
        """
        if pixels.dtype != torch.uint8:
            raise TypeError(
                f"{type(self).__name__} expects uint8 pixels, got {pixels.dtype}. Float images "
                "already in the encoder's [-0.5, 0.5] scale (e.g. decoder outputs) go through "
                "`forward_preprocessed`."
            )
        self._check_shape(pixels)
        return pixels.to(torch.float32).div_(255.0).sub_(0.5)

    def forward_preprocessed(self, images: torch.Tensor) -> torch.Tensor:
        """Encodes float images already in the ``[-0.5, 0.5]`` scale, ``[..., 3, H, W]`` -> ``[..., D]``."""
        if not images.is_floating_point():
            raise TypeError(
                f"forward_preprocessed expects float images in [-0.5, 0.5], got {images.dtype}; "
                "use `forward` for uint8 pixels."
            )
        self._check_shape(images)
        batch_shape = images.shape[:-3]

        def encode(h):
            return self._encode(_to_memory_format(h, self.channels_last))
        features = map_frame_chunks(encode, images.reshape(-1, *self.image_shape), self.image_size, self.chunk_pixels)
        return features.reshape(*batch_shape, self.feature_dim)

    def _encode(self, h: torch.Tensor) -> torch.Tensor:
        """Float frames ``[N, 3, H, W]`` -> features ``[N, D]``."""
        for conv, act in zip(self.convs[0::2], self.convs[1::2]):
            h = conv_leaky_relu(h, conv, act)  # = act(conv(h)), one fused oneDNN call on CPU
        return self.fc(h.flatten(1))

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        """Encodes ``uint8`` images ``[..., 3, H, W]`` into features ``[..., feature_dim]``."""
        self._check_shape(pixels)
        batch_shape = pixels.shape[:-3]
        # the memory-layout change on the uint8 frames (4x fewer bytes than on floats), then the
        # scaling: the same values as preprocess -> channels_last (bit for bit), faster
        # (docs/measurements.md)
        def encode(frames):
            return self._encode(self.preprocess(_to_memory_format(frames, self.channels_last)))
        features = map_frame_chunks(encode, pixels.reshape(-1, *self.image_shape), self.image_size, self.chunk_pixels)
        return features.reshape(*batch_shape, self.feature_dim)


class Decoder(nn.Module):
    """Domain-specific decoder ``q^d_psi`` (paper Table A.1, right column).

    A linear layer (followed by LeakyReLU) maps ``z_t`` to a ``64 x H/8 x W/8`` map, then 3x3
    transposed convolutions 64 s1, 64 s2, 32 s1, 32 s2, 16 s1, 16 s2 (LeakyReLU) and a final
    ``ConvTranspose(3, s1)`` with a linear output. The output is a float image in the
    encoder's ``[-0.5, 0.5]`` scale (:meth:`Encoder.preprocess`). The activation after the
    linear layer is our choice (the table starts at the first transposed convolution).

    Args:
        image_size (int): ``H = W`` of the reconstructed frames (multiple of 8).
        feature_dim (int, optional): size of the input feature. Defaults to ``32``.
        channels_last (bool, optional): ``channels_last`` memory format. Defaults to ``False``.
        negative_slope (float, optional): LeakyReLU slope. Defaults to ``0.01``.
        chunk_pixels (int, optional): as :class:`Encoder`'s (CPU chunks of the output frames).

    Examples:
        >>> dec = Decoder(48)
        >>> dec(torch.zeros(5, 32)).shape
        torch.Size([5, 3, 48, 48])
    """

    def __init__(
        self,
        image_size: int,
        feature_dim: int = 32,
        *,
        channels_last: bool = False,
        negative_slope: float = 0.01,
        chunk_pixels: int | None = CPU_CHUNK_PIXELS,
    ) -> None:
        super().__init__()
        self.image_size = _check_image_size(image_size)
        self.feature_dim = feature_dim
        self.channels_last = channels_last
        self.chunk_pixels = chunk_pixels
        side = image_size // _DOWNSAMPLING
        in_ch = _CONV_CHANNELS[-1]
        self._map_shape = (in_ch, side, side)
        self.fc = nn.Sequential(nn.Linear(feature_dim, in_ch * side * side), nn.LeakyReLU(negative_slope))
        layers: list[nn.Module] = []
        for out_ch, stride in zip(reversed(_CONV_CHANNELS), _CONV_STRIDES):
            layers += [
                nn.ConvTranspose2d(
                    in_ch, out_ch, 3, stride=stride, padding=1, output_padding=stride - 1
                ),
                nn.LeakyReLU(negative_slope),
            ]
            in_ch = out_ch
        layers.append(nn.ConvTranspose2d(in_ch, 3, 3, stride=1, padding=1))
        self.deconvs = nn.Sequential(*layers)
        _init_conv_weights(self)
        if channels_last:
            self.deconvs.to(memory_format=torch.channels_last)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """Decodes ``[..., feature_dim]`` features into float images ``[..., 3, H, W]``."""
        if features.shape[-1] != self.feature_dim:
            raise ValueError(
                f"Decoder expects features of size {self.feature_dim} in the last dimension, "
                f"got shape {list(features.shape)}."
            )
        batch_shape = features.shape[:-1]

        def decode(z):
            return self.deconvs(_to_memory_format(self.fc(z).reshape(-1, *self._map_shape), self.channels_last))
        out = map_frame_chunks(decode, features.reshape(-1, self.feature_dim), self.image_size, self.chunk_pixels)
        return out.reshape(*batch_shape, 3, self.image_size, self.image_size)


class _BatchNormMLP(nn.Module):
    """BatchNorm -> Dense(400) -> LeakyReLU -> Dense(300) -> LeakyReLU -> Dense(1).

    The trunk shared by the WGAN critics and the label nets. Inputs ``[..., in_dim]`` with any
    leading dimensions are flattened to ``[N, in_dim]`` for the BatchNorm and restored on
    output, ``[..., 1]``. In training mode BatchNorm normalises with the statistics of the
    whole call, so callers pass everything that should share statistics (e.g. source and
    target features) in **one** call.

    ``batchnorm_eps`` / ``batchnorm_momentum``: torch's defaults (1e-5, 0.1); the authors' Keras
    layers use eps 1e-3 and momentum 0.99, which is torch's 0.01 (docs/stability.md).
    """

    def __init__(self, in_dim: int, *, negative_slope: float = 0.01, batchnorm_eps: float = 1e-5,
                 batchnorm_momentum: float = 0.1) -> None:
        super().__init__()
        self.in_dim = in_dim
        self.net = nn.Sequential(
            nn.BatchNorm1d(in_dim, eps=batchnorm_eps, momentum=batchnorm_momentum),
            nn.Linear(in_dim, 400),
            nn.LeakyReLU(negative_slope),
            nn.Linear(400, 300),
            nn.LeakyReLU(negative_slope),
            nn.Linear(300, 1),
        )

    @torch.no_grad()
    def set_batchnorm_statistics(self, x: torch.Tensor) -> None:
        """Sets the BatchNorm running statistics to the mean and variance of ``x`` exactly.

        Eval mode then normalises like training mode does on a batch drawn as ``x`` was,
        instead of with an average of statistics of features the encoder has since moved
        away from. Parameters and the train/eval mode are unchanged.
        """
        bn = self.net[0]
        x = x.reshape(-1, self.in_dim).to(bn.running_mean.dtype)
        bn.running_mean.copy_(x.mean(0))
        bn.running_var.copy_(x.var(0, unbiased=True))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-1] != self.in_dim:
            raise ValueError(
                f"{type(self).__name__} expects inputs of size {self.in_dim} in the last "
                f"dimension, got shape {list(x.shape)}."
            )
        batch_shape = x.shape[:-1]
        return self.net(x.reshape(-1, self.in_dim)).reshape(*batch_shape, 1)


class WGANCritic(_BatchNormMLP):
    """WGAN critic ``D_f`` (frames) or ``D_s`` (sequences): an unbounded score, ``[..., 1]``.

    Trained to score source features high and target features low (Eq. A.1).

    Args:
        in_dim (int): ``feature_dim`` for ``D_f``, ``seq_len * feature_dim`` for ``D_s``.
        negative_slope (float, optional): LeakyReLU slope. Defaults to ``0.01``.
        batchnorm_eps, batchnorm_momentum (float, optional): the input BatchNorm's; torch's
            defaults (``1e-5``, ``0.1``).
    """


class LabelNet(_BatchNormMLP):
    """Label discriminator ``F_f`` (frame time label) or ``F_s`` (sequence expertise label).

    Returns the **logit** ``[..., 1]``; the paper's sigmoid output is ``torch.sigmoid(logit)``.
    Logits are high for expert-like inputs (``logits_expert_is_high``).

    Args:
        in_dim (int): ``feature_dim`` for ``F_f``, ``seq_len * feature_dim`` for ``F_s``.
        negative_slope (float, optional): LeakyReLU slope. Defaults to ``0.01``.
        batchnorm_eps, batchnorm_momentum (float, optional): the input BatchNorm's; torch's
            defaults (``1e-5``, ``0.1``).
    """


class MLPHead(nn.Module):
    """An MLP score head: ``Linear -> ReLU`` per hidden layer, then ``Linear(1)`` (a logit or a
    critic score), for the comparison methods' discriminators and critics (TPIL's ``D_R`` and
    ``D_D``, D3IL's feature critics and reward discriminator).

    No normalisation layer: training and eval mode compute the same function, and a WGAN-GP
    critic must not couple the samples of a batch. Weights Xavier-uniform, biases zero (Keras'
    default), as the :class:`Encoder`'s. Inputs ``[..., in_dim]`` give ``[..., 1]``.

    Args:
        in_dim (int): input size.
        hidden (sequence of int): hidden layer sizes.

    Examples:
        >>> head = MLPHead(128, (128, 128))
        >>> head(torch.zeros(5, 128)).shape
        torch.Size([5, 1])
        >>> head(torch.zeros(2, 4, 128)).shape
        torch.Size([2, 4, 1])
    """

    def __init__(self, in_dim: int, hidden: Sequence[int]) -> None:
        super().__init__()
        self.in_dim = in_dim
        layers: list[nn.Module] = []
        width = in_dim
        for h in hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers.append(nn.Linear(width, 1))
        self.net = nn.Sequential(*layers)
        for m in self.net:
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-1] != self.in_dim:
            raise ValueError(f"{type(self).__name__} expects inputs of size {self.in_dim} in the last dimension, "
                             f"got shape {list(x.shape)}.")
        return self.net(x)


class SequenceEncoder(nn.Module):
    """Encodes frame sequences ``[..., L, 3, H, W]`` (uint8) into ``z_seq`` ``[..., L * D]``.

    Shares its :class:`Encoder` (no parameters of its own).
    """

    def __init__(self, encoder: Encoder) -> None:
        super().__init__()
        self.encoder = encoder

    def forward(self, pixels_seq: torch.Tensor) -> torch.Tensor:
        return concat_sequence_features(self.encoder(pixels_seq))


class DIFFILModels(nn.Module):
    """Container of the seven DIFF-IL networks, with parameter groups and TensorDict wrappers.

    Parameter groups follow who each loss trains (docs/design.md#paper-readings):

    * :meth:`critic_parameters` — ``critic_frame``, ``critic_seq`` (``L_disc``, Eq. A.1);
    * :meth:`generator_parameters` — ``encoder``, ``decoder_source``, ``decoder_target``,
      ``label_seq`` (``L_gen``, ``L_enc-dec``, ``L_label,s``; Eqs. A.2-A.4);
    * :meth:`frame_label_parameters` — ``label_frame`` (``L_label,f``, Eq. A.5).

    Build it with :func:`make_diffil_models`.
    """

    def __init__(
        self,
        encoder: Encoder,
        decoder_source: Decoder,
        decoder_target: Decoder,
        critic_frame: WGANCritic,
        critic_seq: WGANCritic,
        label_frame: LabelNet,
        label_seq: LabelNet,
        *,
        seq_len: int = SEQ_LEN,
    ) -> None:
        super().__init__()
        self.encoder = encoder
        self.decoder_source = decoder_source
        self.decoder_target = decoder_target
        self.critic_frame = critic_frame
        self.critic_seq = critic_seq
        self.label_frame = label_frame
        self.label_seq = label_seq
        self.seq_len = seq_len
        seq_dim = seq_len * encoder.feature_dim
        for name, net, dim in (
            ("critic_frame", critic_frame, encoder.feature_dim),
            ("label_frame", label_frame, encoder.feature_dim),
            ("critic_seq", critic_seq, seq_dim),
            ("label_seq", label_seq, seq_dim),
        ):
            if net.in_dim != dim:
                raise ValueError(f"{name} expects inputs of size {net.in_dim}, but the features have {dim}.")

    @property
    def feature_dim(self) -> int:
        return self.encoder.feature_dim

    @property
    def image_size(self) -> int:
        return self.encoder.image_size

    @staticmethod
    def _chain(*modules: nn.Module) -> Iterator[nn.Parameter]:
        return itertools.chain.from_iterable(m.parameters() for m in modules)

    def critic_parameters(self) -> Iterator[nn.Parameter]:
        """Parameters of ``D_f`` and ``D_s`` (trained by the critic loss, Eq. A.1)."""
        return self._chain(self.critic_frame, self.critic_seq)

    def generator_parameters(self) -> Iterator[nn.Parameter]:
        """Parameters of ``p``, ``q^S``, ``q^T`` and ``F_s`` (Eqs. A.2-A.4)."""
        return self._chain(self.encoder, self.decoder_source, self.decoder_target, self.label_seq)

    def frame_label_parameters(self) -> Iterator[nn.Parameter]:
        """Parameters of ``F_f`` (trained only by the frame time-label loss, Eq. A.5)."""
        return self.label_frame.parameters()

    # TensorDict wrappers -------------------------------------------------------------------
    def feature_module(
        self, in_key: NestedKey = "pixels", out_key: NestedKey = "feature"
    ) -> TensorDictModule:
        """``TensorDictModule``: uint8 ``in_key`` ``[..., 3, H, W]`` -> ``out_key`` ``[..., D]``."""
        return TensorDictModule(self.encoder, in_keys=[in_key], out_keys=[out_key])

    def sequence_feature_module(
        self, in_key: NestedKey = "pixels_seq", out_key: NestedKey = "feature_seq"
    ) -> TensorDictModule:
        """``TensorDictModule``: uint8 ``in_key`` ``[..., L, 3, H, W]`` -> ``out_key`` ``[..., L*D]``."""
        return TensorDictModule(SequenceEncoder(self.encoder), in_keys=[in_key], out_keys=[out_key])

    def label_logits_module(
        self,
        in_keys: Sequence[NestedKey] = ("feature", "feature_seq"),
        out_keys: Sequence[NestedKey] = ("frame_logit", "seq_logit"),
    ) -> TensorDictSequential:
        """``TensorDictSequential`` writing the logits of ``F_f`` and ``F_s``, each ``[..., 1]``.

        ``in_keys``/``out_keys`` are ``(frame, sequence)`` pairs. Put the label nets in
        ``eval()`` mode for inference (BatchNorm running statistics).
        """
        frame_in, seq_in = in_keys
        frame_out, seq_out = out_keys
        return TensorDictSequential(
            TensorDictModule(self.label_frame, in_keys=[frame_in], out_keys=[frame_out]),
            TensorDictModule(self.label_seq, in_keys=[seq_in], out_keys=[seq_out]),
        )


def make_diffil_models(
    image_size: int,
    feature_dim: int = 32,
    seq_len: int = SEQ_LEN,
    *,
    channels_last: bool = False,
    negative_slope: float = 0.01,
    batchnorm_eps: float = 1e-5,
    batchnorm_momentum: float = 0.1,
) -> DIFFILModels:
    """Builds the seven DIFF-IL networks of paper Table A.1.

    Args:
        image_size (int): ``H = W`` of the frames (32, 48 or 64 in the paper).
        feature_dim (int, optional): frame feature size. Defaults to ``32``.
        seq_len (int, optional): frames per sequence ``L``. Defaults to ``4``.
        channels_last (bool, optional): ``channels_last`` convolutions (faster on CPU).
        negative_slope (float, optional): LeakyReLU slope of every network. Defaults to ``0.01``.
        batchnorm_eps, batchnorm_momentum (float, optional): the input BatchNorm of the critics
            and label nets. Defaults to torch's ``1e-5`` and ``0.1``; the authors' Keras layers
            use ``1e-3`` and ``0.01`` (Keras' 0.99).

    Examples:
        >>> models = make_diffil_models(32)
        >>> models.label_seq.in_dim
        128
    """
    conv_kwargs = dict(channels_last=channels_last, negative_slope=negative_slope)
    head_kwargs = dict(negative_slope=negative_slope, batchnorm_eps=batchnorm_eps, batchnorm_momentum=batchnorm_momentum)
    seq_dim = seq_len * feature_dim
    return DIFFILModels(
        encoder=Encoder(image_size, feature_dim, **conv_kwargs),
        decoder_source=Decoder(image_size, feature_dim, **conv_kwargs),
        decoder_target=Decoder(image_size, feature_dim, **conv_kwargs),
        critic_frame=WGANCritic(feature_dim, **head_kwargs),
        critic_seq=WGANCritic(seq_dim, **head_kwargs),
        label_frame=LabelNet(feature_dim, **head_kwargs),
        label_seq=LabelNet(seq_dim, **head_kwargs),
        seq_len=seq_len,
    )
