"""Convolution + LeakyReLU in one oneDNN call on CPU (same numbers, fewer memory passes).

The encoder's LeakyReLUs are memory-bound passes over the largest activations of the model
(``[2048, 16, 32, 32]`` per model step): in the profile of a DIFF-IL model step they cost
about as much as the convolutions themselves (docs/measurements.md). oneDNN can apply the
activation as a *post-op* of the convolution, on the accumulator before it is written, so
the separate forward pass disappears. That is the op PyTorch's own inductor backend emits
for CPU (``torch.ops.mkldnn._convolution_pointwise``); here it is called directly, in
eager mode, with an autograd rule:

* forward: the fused op; only the *output* ``y`` is kept for backward (LeakyReLU with a
  positive slope has ``sign(y) = sign(x)``, so ``y`` gives the derivative);
* backward: ``leaky_relu_backward(grad, y, self_is_result=True)`` then
  ``convolution_backward``: the same kernels autograd runs for the unfused pair.

The result equals ``leaky_relu(conv2d(x))`` up to float rounding (in bf16 the activation is
applied before the output is rounded rather than after; tested). The fused path is taken
only where it exists: CPU tensors, float32, or bfloat16 where the CPU has oneDNN's bf16
kernels (AVX-512 BW/VL/DQ or AVX-NE-CONVERT: an AVX2-only CPU refuses the op), a
oneDNN-enabled build. Anything else (CUDA, float64, bf16 on such a CPU, a build without
oneDNN, ``TORCHRL_DIFFIL_FUSED_CONV=0``) runs the plain modules.
"""
from __future__ import annotations

import os
from contextlib import contextmanager

import torch
from torch import nn
from torch.autograd.function import once_differentiable

__all__ = ["conv_leaky_relu", "cpu_bf16_supported", "fused_conv_available", "unfused_convolutions"]


def _op_exists() -> bool:
    try:
        return torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_convolution_pointwise")
    except (AttributeError, RuntimeError):
        return False


def cpu_bf16_supported() -> bool:
    """Whether this CPU has oneDNN's native bf16 kernels; without them CPU bf16 autocast is
    emulated, several times slower than float32 (docs/measurements.md)."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


_AVAILABLE = _op_exists()
#: the dtypes the fused op runs in on this CPU
_DTYPES = (torch.float32, torch.bfloat16) if _AVAILABLE and cpu_bf16_supported() else (torch.float32,)


_SUSPENDED = [False]


def fused_conv_available() -> bool:
    """Whether :func:`conv_leaky_relu` takes the fused oneDNN path on CPU in this process."""
    return _AVAILABLE and not _SUSPENDED[0] and os.environ.get("TORCHRL_DIFFIL_FUSED_CONV", "1") != "0"


@contextmanager
def unfused_convolutions():
    """Within the block :func:`conv_leaky_relu` runs the plain modules: the same arithmetic in
    ops torch's ``FlopCounterMode`` counts (it does not know the fused oneDNN op)."""
    before, _SUSPENDED[0] = _SUSPENDED[0], True
    try:
        yield
    finally:
        _SUSPENDED[0] = before


def _fused_forward(x, weight, bias, conv: nn.Conv2d, slope: float) -> torch.Tensor:
    return torch.ops.mkldnn._convolution_pointwise(
        x, weight, bias, list(conv.padding), list(conv.stride), list(conv.dilation), conv.groups,
        "leaky_relu", [slope], "",
    )


class _ConvLeakyReLU(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, weight, bias, conv, slope):
        y = _fused_forward(x, weight, bias, conv, slope)
        ctx.save_for_backward(x, weight, y)
        ctx.conv, ctx.slope = conv, slope
        return y

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        x, weight, y = ctx.saved_tensors
        conv = ctx.conv
        grad = torch.ops.aten.leaky_relu_backward(grad, y, ctx.slope, True)
        gx, gw, gb = torch.ops.aten.convolution_backward(
            grad, x, weight, [weight.shape[0]], list(conv.stride), list(conv.padding), list(conv.dilation),
            False, [0, 0], conv.groups, list(ctx.needs_input_grad[:3]),
        )
        return gx, gw, gb, None, None


def conv_leaky_relu(x: torch.Tensor, conv: nn.Conv2d, act: nn.LeakyReLU) -> torch.Tensor:
    """``act(conv(x))``, fused into one oneDNN call where possible (see the module docstring).

    Honours CPU autocast (inputs and weights cast to the autocast dtype, as ``nn.Conv2d``
    does under autocast) and autograd (gradients reach ``x``, ``conv.weight`` and
    ``conv.bias`` exactly as through the unfused pair, to float rounding).
    """
    fusable = (
        fused_conv_available() and x.device.type == "cpu" and conv.padding_mode == "zeros"
        and isinstance(conv.padding, tuple) and act.negative_slope > 0 and conv.bias is not None
    )
    if fusable:
        dtype = torch.get_autocast_dtype("cpu") if torch.is_autocast_enabled("cpu") else x.dtype
        if dtype in _DTYPES:
            weight, bias = conv.weight.to(dtype), conv.bias.to(dtype)
            x = x.to(dtype)
            if torch.is_grad_enabled() and (x.requires_grad or weight.requires_grad):
                return _ConvLeakyReLU.apply(x, weight, bias, conv, float(act.negative_slope))
            return _fused_forward(x, weight, bias, conv, float(act.negative_slope))
    return act(conv(x))
