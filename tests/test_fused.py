"""The fused conv + LeakyReLU path gives the numbers of the plain modules (values and gradients)."""
import pytest
import torch
from torch import nn

import torchrl_diffil.modules.fused as fused
from _batches import diffil_batch
from torchrl_diffil.modules import make_diffil_models
from torchrl_diffil.objectives import DIFFILLoss

needs_fused = pytest.mark.skipif(not fused.fused_conv_available(), reason="no oneDNN fused convolution in this build")


def _run(conv, x, bf16, use_fused, monkeypatch):
    monkeypatch.setenv("TORCHRL_DIFFIL_FUSED_CONV", "1" if use_fused else "0")
    x = x.clone().requires_grad_(True)
    conv.zero_grad()
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        y = fused.conv_leaky_relu(x, conv, nn.LeakyReLU(0.01))
    weights = torch.linspace(-1, 1, y.numel()).reshape(y.shape)
    (y.float() * weights).sum().backward()
    return y, x.grad, conv.weight.grad.clone(), conv.bias.grad.clone()


@needs_fused
@pytest.mark.parametrize("channels_last", [False, True])
@pytest.mark.parametrize("stride", [1, 2])
@pytest.mark.parametrize("bf16", [False, True])
def test_fused_matches_conv_then_leaky_relu(channels_last, stride, bf16, monkeypatch):
    torch.manual_seed(0)
    conv = nn.Conv2d(3, 8, 3, stride=stride, padding=1)
    x = torch.randn(4, 3, 16, 16)
    if channels_last:
        conv.to(memory_format=torch.channels_last)
        x = x.contiguous(memory_format=torch.channels_last)
    got = _run(conv, x, bf16, True, monkeypatch)
    want = _run(conv, x, bf16, False, monkeypatch)
    assert got[0].dtype == want[0].dtype == (torch.bfloat16 if bf16 else torch.float32)
    assert got[0].shape == want[0].shape
    # fp32: the same kernels, bit for bit; bf16: the activation is applied before rounding
    tol = dict(rtol=2e-2, atol=2e-2) if bf16 else dict(rtol=1e-6, atol=1e-6)
    for g, w in zip(got, want):
        torch.testing.assert_close(g.float(), w.float(), **tol)


@needs_fused
def test_encoder_takes_the_fused_path_unless_disabled(monkeypatch):
    calls = []
    original = fused._fused_forward

    def counting(*args):
        calls.append(1)
        return original(*args)

    monkeypatch.setattr(fused, "_fused_forward", counting)
    enc = make_diffil_models(32, channels_last=True).encoder
    x = torch.randint(0, 256, (2, 3, 32, 32), dtype=torch.uint8)
    enc(x)
    assert len(calls) == 6  # one per convolution
    monkeypatch.setenv("TORCHRL_DIFFIL_FUSED_CONV", "0")
    calls.clear()
    enc(x)
    assert calls == []


def _losses(models, td, use_fused, monkeypatch):
    monkeypatch.setenv("TORCHRL_DIFFIL_FUSED_CONV", "1" if use_fused else "0")
    torch.manual_seed(1)  # the gradient-penalty interpolation factors
    loss = DIFFILLoss(models, lambda_disc=50, lambda_gen=0.5)
    models.zero_grad()
    out = loss(td)
    sum(v for k, v in out.items() if k.startswith("loss_")).backward()
    grads = {n: p.grad.clone() for n, p in models.named_parameters() if p.grad is not None}
    return out, grads


@needs_fused
def test_diffil_losses_and_gradients_unchanged_by_fusion(monkeypatch):
    """Same losses on a fixed batch, and the same gradients for every parameter (fp32)."""
    torch.manual_seed(0)
    models = make_diffil_models(32, channels_last=True)
    td = diffil_batch(6)
    out_f, g_f = _losses(models, td, True, monkeypatch)
    out_p, g_p = _losses(models, td, False, monkeypatch)
    for k in out_p.keys():
        torch.testing.assert_close(out_f[k], out_p[k], rtol=1e-5, atol=1e-6, msg=k)
    assert g_f.keys() == g_p.keys() and any(n.startswith("encoder.convs") for n in g_f)
    for n in g_p:
        torch.testing.assert_close(g_f[n], g_p[n], rtol=1e-4, atol=1e-6, msg=n)


def test_fallback_for_other_dtypes(monkeypatch):
    """float64 (and any non-CPU device) runs the plain modules."""
    conv = nn.Conv2d(3, 4, 3, padding=1).double()
    x = torch.randn(2, 3, 8, 8, dtype=torch.float64)
    y = fused.conv_leaky_relu(x, conv, nn.LeakyReLU(0.01))
    torch.testing.assert_close(y, nn.functional.leaky_relu(conv(x), 0.01))


def test_bf16_without_the_cpus_bf16_kernels_runs_the_plain_modules(monkeypatch):
    """An AVX2-only CPU has no oneDNN bf16 convolution: bf16 autocast must not reach the fused op."""
    monkeypatch.setattr(fused, "_DTYPES", (torch.float32,))

    def refuse(*args, **kwargs):
        raise RuntimeError("mkldnn_convolution: bf16 path needs the cpu support avx512bw")

    monkeypatch.setattr(fused, "_fused_forward", refuse)
    torch.manual_seed(0)
    conv = nn.Conv2d(3, 8, 3, padding=1)
    got = _run(conv, torch.randn(2, 3, 8, 8), True, True, monkeypatch)
    assert got[0].dtype == torch.bfloat16 and all(torch.isfinite(g.float()).all() for g in got)
    with pytest.raises(RuntimeError, match="avx512bw"):  # float32 still takes the fused op
        _run(conv, torch.randn(2, 3, 8, 8), False, True, monkeypatch)
