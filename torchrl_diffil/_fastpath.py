"""A pure fast path for ``TensorDict.from_any`` on plain tensors (opt out: ``TORCHRL_DIFFIL_FASTPATH=0``).

tensordict 0.14's ``TensorDictModule`` wraps every output tensor with
``TensorDict.from_any(tensor)``. For a ``torch.Tensor`` that call returns the tensor unchanged,
but only after ``importlib.util.find_spec("pandas")``, which scans ``sys.path`` on every call
when pandas is not installed: ~0.4 ms per module output, ~2 ms of each ~17 ms torchrl SAC
update measured here (docs/measurements.md). The patch returns a tensor immediately and
defers everything else to the original, so results are identical.
"""
from __future__ import annotations

import os

import torch
from tensordict import TensorDictBase

_ORIGINAL = TensorDictBase.from_any.__func__


def _from_any(cls, obj, *args, **kwargs):
    if isinstance(obj, torch.Tensor) and not args and not kwargs and type(obj).__module__.startswith("torch"):
        return obj
    return _ORIGINAL(cls, obj, *args, **kwargs)


def install() -> bool:
    """Install the fast path unless ``TORCHRL_DIFFIL_FASTPATH=0``; returns whether it is active."""
    if os.environ.get("TORCHRL_DIFFIL_FASTPATH", "1") == "0":
        return False
    TensorDictBase.from_any = classmethod(_from_any)
    return True


def uninstall() -> None:
    TensorDictBase.from_any = classmethod(_ORIGINAL)
