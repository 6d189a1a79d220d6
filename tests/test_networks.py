"""Behaviour of the DIFF-IL networks (torchrl_diffil.modules.networks)."""
import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_diffil.modules import (
    concat_sequence_features,
    Decoder,
    DIFFILModels,
    Encoder,
    LabelNet,
    make_diffil_models,
    WGANCritic,
)


def _pixels(*shape):
    return torch.randint(0, 256, shape, dtype=torch.uint8)


@pytest.mark.parametrize("size", [32, 48, 64])
@pytest.mark.parametrize("lead", [(), (2,), (2, 4)])
def test_encoder_decoder_shapes(size, lead):
    enc, dec = Encoder(size), Decoder(size)
    z = enc(_pixels(*lead, 3, size, size))
    assert z.shape == (*lead, 32) and z.dtype == torch.float32
    assert dec(z).shape == (*lead, 3, size, size)


def test_feature_dim_option():
    enc = Encoder(32, feature_dim=8)
    assert enc(_pixels(5, 3, 32, 32)).shape == (5, 8)
    assert Decoder(32, feature_dim=8)(torch.zeros(5, 8)).shape == (5, 3, 32, 32)


def test_preprocess_scale_and_decoder_target():
    enc = Encoder(32)
    x = torch.zeros(1, 3, 32, 32, dtype=torch.uint8)
    x[..., 0, 0] = 255
    scaled = enc.preprocess(x)
    assert scaled.dtype == torch.float32
    assert scaled.min() == -0.5 and scaled.max() == 0.5
    # forward is forward_preprocessed of the scaled image (decoder outputs re-enter there)
    torch.testing.assert_close(enc(x), enc.forward_preprocessed(scaled))


def test_sequence_encoding_is_per_frame():
    """Frames of a sequence are encoded independently: z_seq's last block is z_t."""
    enc = Encoder(32)
    seq = _pixels(3, 4, 3, 32, 32)
    z_seq = concat_sequence_features(enc(seq))
    assert z_seq.shape == (3, 128)
    torch.testing.assert_close(z_seq[:, -32:], enc(seq[:, -1]))
    torch.testing.assert_close(z_seq[:, :32], enc(seq[:, 0]))


def test_channels_last_matches_default():
    ref = make_diffil_models(32)
    fast = make_diffil_models(32, channels_last=True)
    fast.load_state_dict(ref.state_dict())
    x = _pixels(4, 3, 32, 32)
    torch.testing.assert_close(fast.encoder(x), ref.encoder(x), rtol=1e-4, atol=1e-5)
    z = ref.encoder(x)
    torch.testing.assert_close(fast.decoder_source(z), ref.decoder_source(z), rtol=1e-4, atol=1e-5)


def test_encoder_input_errors():
    enc = Encoder(32)
    with pytest.raises(TypeError, match="uint8"):
        enc(torch.rand(2, 3, 32, 32))
    with pytest.raises(TypeError, match="float"):
        enc.forward_preprocessed(_pixels(2, 3, 32, 32))
    with pytest.raises(ValueError, match=r"\[\.\.\., 3, 32, 32\].*\[2, 3, 48, 48\]"):
        enc(_pixels(2, 3, 48, 48))
    with pytest.raises(ValueError, match="3, 32, 32"):
        enc(_pixels(2, 4, 32, 32))  # RGBA
    with pytest.raises(ValueError, match="multiple of 8"):
        Encoder(30)


def test_decoder_and_mlp_input_errors():
    with pytest.raises(ValueError, match="size 32"):
        Decoder(32)(torch.zeros(2, 16))
    with pytest.raises(ValueError, match="size 128"):
        WGANCritic(128)(torch.zeros(2, 32))


@pytest.mark.parametrize("cls", [WGANCritic, LabelNet])
def test_mlp_heads_keep_leading_dims(cls):
    net = cls(32)
    x = torch.randn(3, 5, 32)
    out = net(x)
    assert out.shape == (3, 5, 1)
    # BatchNorm statistics are those of all 15 rows, as if flattened
    torch.testing.assert_close(out.reshape(15, 1), net(x.reshape(15, 32)))
    net.eval()
    assert net(torch.randn(32)).shape == (1,)  # unbatched works in eval mode


def test_label_net_returns_logits():
    net = LabelNet(4)
    with torch.no_grad():
        net.net[-1].bias.fill_(5.0)
        net.net[-1].weight.zero_()
    out = net(torch.randn(6, 4))
    torch.testing.assert_close(out, torch.full((6, 1), 5.0))  # unbounded, not a probability


def test_parameter_groups_partition_the_models():
    models = make_diffil_models(32)
    groups = [
        set(models.critic_parameters()),
        set(models.generator_parameters()),
        set(models.frame_label_parameters()),
    ]
    assert sum(len(g) for g in groups) == len(set().union(*groups))  # disjoint
    assert set().union(*groups) == set(models.parameters())  # complete
    assert set(models.critic_frame.parameters()) | set(models.critic_seq.parameters()) == groups[0]
    expected_gen = {
        p
        for m in (models.encoder, models.decoder_source, models.decoder_target, models.label_seq)
        for p in m.parameters()
    }
    assert groups[1] == expected_gen
    assert groups[2] == set(models.label_frame.parameters())


def test_models_check_dimensions():
    with pytest.raises(ValueError, match="critic_seq"):
        DIFFILModels(
            Encoder(32), Decoder(32), Decoder(32), WGANCritic(32), WGANCritic(32), LabelNet(32), LabelNet(128)
        )
    assert make_diffil_models(32, feature_dim=16, seq_len=3).label_seq.in_dim == 48


def test_tensordict_wrappers():
    models = make_diffil_models(32)
    td = TensorDict(pixels=_pixels(5, 3, 32, 32), pixels_seq=_pixels(5, 4, 3, 32, 32), batch_size=[5])
    models.feature_module()(td)
    models.sequence_feature_module()(td)
    models.label_logits_module()(td)
    torch.testing.assert_close(td["feature"], models.encoder(td["pixels"]))
    torch.testing.assert_close(td["feature_seq"], models.encoder(td["pixels_seq"]).flatten(-2))
    assert td["frame_logit"].shape == td["seq_logit"].shape == (5, 1)
    renamed = models.feature_module(in_key=("next", "pixels"), out_key=("next", "z"))
    out = renamed(TensorDict({("next", "pixels"): td["pixels"]}, batch_size=[5]))
    torch.testing.assert_close(out["next", "z"], td["feature"])


def test_initialisation_is_xavier_uniform_with_zero_bias():
    """Encoder and decoders start from Keras' default: Glorot/Xavier uniform weights, zero biases."""
    models = make_diffil_models(image_size=32)
    layers = [m for part in (models.encoder, models.decoder_source, models.decoder_target) for m in part.modules()
              if isinstance(m, (torch.nn.Conv2d, torch.nn.ConvTranspose2d, torch.nn.Linear))]
    assert len(layers) >= 14
    for m in layers:
        fan_in, fan_out = torch.nn.init._calculate_fan_in_and_fan_out(m.weight)
        bound = math.sqrt(6.0 / (fan_in + fan_out))
        w = m.weight.detach()
        assert torch.count_nonzero(m.bias) == 0
        assert float(w.abs().max()) <= bound
        if w.numel() >= 2000:  # uniform on [-bound, bound]: std bound / sqrt(3)
            assert float(w.std()) == pytest.approx(bound / math.sqrt(3), rel=0.1)


def test_the_critics_and_label_nets_batchnorm_settings_follow_the_config():
    """``diffil.batchnorm_eps`` / ``diffil.batchnorm_momentum`` reach the input BatchNorm of all four heads
    (the authors' Keras settings are selectable); torch's defaults otherwise."""
    from torchrl_diffil.trainers.config import DIFFILConfig, DIFFILRunConfig
    from torchrl_diffil.trainers.learners.diffil import build_models_and_losses

    heads = ("critic_frame", "critic_seq", "label_frame", "label_seq")
    for kw, (eps, momentum) in (({}, (1e-5, 0.1)), ({"batchnorm_eps": 1e-3, "batchnorm_momentum": 0.01}, (1e-3, 0.01))):
        models, _, _ = build_models_and_losses(DIFFILRunConfig(diffil=DIFFILConfig(**kw)), 32)
        bns = [m for h in heads for m in getattr(models, h).modules() if isinstance(m, torch.nn.BatchNorm1d)]
        assert len(bns) == 4 and all(bn.eps == eps and bn.momentum == momentum for bn in bns)
        assert not any(isinstance(m, torch.nn.BatchNorm1d) for m in models.encoder.modules())


@pytest.mark.parametrize("size", [32, 64])
def test_chunked_cpu_calls_match_one_call(size):
    """The cache-sized chunks of the encoder and decoders (modules.networks.CPU_CHUNK_PIXELS)
    give the values and gradients of one call on the whole batch, to float rounding."""
    torch.manual_seed(0)
    whole = make_diffil_models(size, channels_last=True)
    for m in (whole.encoder, whole.decoder_source):
        m.chunk_pixels = None
    chunked = make_diffil_models(size, channels_last=True)
    chunked.load_state_dict(whole.state_dict())
    assert chunked.encoder.chunk_pixels > 0
    chunked.encoder.chunk_pixels = 8 * size**2  # the 40 frames below in 5 chunks, the 10 decoded in 4
    chunked.decoder_source.chunk_pixels = 3 * size**2
    x = _pixels(10, 4, 3, size, size)
    grads = []
    for models in (whole, chunked):
        z = models.encoder(x)
        images = models.decoder_source(z[:, -1])
        (z.square().sum() + images.square().sum()).backward()
        grads.append([p.grad for p in (*models.encoder.parameters(), *models.decoder_source.parameters())])
        if models is whole:
            ref_z, ref_images = z.detach(), images.detach()
    torch.testing.assert_close(z, ref_z, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(images, ref_images, rtol=1e-5, atol=1e-6)
    for a, b in zip(*grads):
        torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-5)
