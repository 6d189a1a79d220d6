"""Opt-in process settings for the recipes and benchmarks: nothing here runs on import.

``import torchrl_diffil`` changes neither the process environment nor the behaviour of its
dependencies, so the library can be dropped into any TorchRL project. The recipes and
benchmarks of this repository opt in to the settings they were developed with by calling, at
their very top::

    from torchrl_diffil.runtime import use_recipe_defaults

    use_recipe_defaults()  # before anything imports mujoco or dm_control

:func:`use_recipe_defaults` does two things:

1. It sets the rendering variables of :data:`RECIPE_ENVIRON` where the user has not set them:

   * ``MUJOCO_GL=egl``: headless rendering. MuJoCo and dm_control read ``MUJOCO_GL`` once,
     when they are first imported, so the call only takes effect for it when made **before**
     anything imports ``mujoco`` or ``dm_control`` (``torchrl_diffil.envs`` and
     ``torchrl_diffil.transforms`` do). Called later, it warns.
   * ``LP_NUM_THREADS=0``: Mesa's software rasteriser (llvmpipe, what EGL gives on a
     CPU-only machine) hands every frame to worker threads by default; for the paper's
     32-64 px frames the hand-off costs more than the rasterisation, so rendering in the
     calling thread is faster, gives the same pixels (tested) and leaves the other cores to
     the learner (docs/measurements.md). GPU drivers ignore it.

2. It installs the ``from_any`` fast path (:func:`install_fastpath`) unless
   ``TORCHRL_DIFFIL_FASTPATH=0``. :func:`uninstall_fastpath` undoes it.

The fast path: tensordict's ``TensorDictModule`` wraps every output tensor with
``TensorDictBase.from_any(tensor)``. For a ``torch.Tensor`` that call returns the tensor
unchanged, but only after ``importlib.util.find_spec("pandas")``, which scans ``sys.path`` on
every call when pandas is not installed: a visible share of a small-MLP torchrl SAC update
(docs/measurements.md). The patched ``from_any`` returns a plain tensor at once and hands
everything else to the ``from_any`` it replaced, so results are identical (tested); it is a
process-wide change to tensordict, which is why it is opt-in.
"""
from __future__ import annotations

import os
import platform
import sys
import warnings
from dataclasses import dataclass, field

import torch
from tensordict import TensorDictBase

__all__ = ["use_recipe_defaults", "RecipeDefaults", "RECIPE_ENVIRON", "FASTPATH_VARIABLE",
           "install_fastpath", "uninstall_fastpath", "fastpath_installed", "machine_info"]

#: Variables :func:`use_recipe_defaults` sets where they are unset (see the module docstring).
RECIPE_ENVIRON: dict[str, str] = {"MUJOCO_GL": "egl", "LP_NUM_THREADS": "0"}

#: Set to ``"0"`` to keep :func:`use_recipe_defaults` from installing the fast path.
FASTPATH_VARIABLE = "TORCHRL_DIFFIL_FASTPATH"


@dataclass(frozen=True)
class RecipeDefaults:
    """What :func:`use_recipe_defaults` did."""

    #: the variables it set (those the user had already set are left alone and not listed)
    environ_set: dict[str, str] = field(default_factory=dict)
    #: whether the ``from_any`` fast path is active after the call
    fastpath: bool = False


def use_recipe_defaults() -> RecipeDefaults:
    """Apply the recipes' process settings: :data:`RECIPE_ENVIRON` where unset, and the
    ``from_any`` fast path unless ``TORCHRL_DIFFIL_FASTPATH=0``.

    Call it first thing, before ``mujoco`` or ``dm_control`` is imported (by
    ``torchrl_diffil.envs`` / ``torchrl_diffil.transforms`` or anything else): ``MUJOCO_GL``
    is read once, at their import. Safe to call more than once.
    """
    environ_set = {}
    for name, value in RECIPE_ENVIRON.items():
        if name not in os.environ:
            os.environ[name] = value
            environ_set[name] = value
    late = [m for m in ("mujoco", "dm_control") if m in sys.modules]
    if "MUJOCO_GL" in environ_set and late:
        warnings.warn(
            f"use_recipe_defaults() set MUJOCO_GL=egl after {' and '.join(late)} was imported: it has no effect "
            "on rendering in this process. Call it before importing torchrl_diffil.envs / transforms, mujoco or "
            "dm_control, or set MUJOCO_GL yourself.", RuntimeWarning, stacklevel=2)
    if os.environ.get(FASTPATH_VARIABLE, "1") != "0":
        install_fastpath()
    return RecipeDefaults(environ_set=environ_set, fastpath=fastpath_installed())


def machine_info() -> dict[str, str | int | None]:
    """What a timing was measured on, for result files: OS, CPU model, core count and the CPU
    kernels torch dispatches to (``AVX2``, ``AVX512``: bf16 autocast is fast only with the
    latter's bf16 kernels, so costs differ several-fold between such CPUs; docs/measurements.md)."""
    cpu = None
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next((line.split(":", 1)[1].strip() for line in fh if line.startswith("model name")), None)
    except OSError:  # not Linux
        pass
    return {"platform": platform.platform(), "processor": platform.machine(),
            "cpu": cpu or platform.processor() or None, "cpus": os.cpu_count(),
            "torch_cpu_capability": torch.backends.cpu.get_cpu_capability()}


# --------------------------------------------------------------------------- from_any fast path
_replaced = None  # the ``from_any`` classmethod object install_fastpath() replaced


def _fast_from_any(cls, obj, *args, **kwargs):
    """``TensorDictBase.from_any`` with plain tensors returned at once (torchrl_diffil fast path)."""
    if isinstance(obj, torch.Tensor) and not args and not kwargs and type(obj).__module__.startswith("torch"):
        return obj
    return _replaced.__func__(cls, obj, *args, **kwargs)


def fastpath_installed() -> bool:
    """Whether ``TensorDictBase.from_any`` is currently the fast path."""
    current = TensorDictBase.__dict__.get("from_any")
    return isinstance(current, classmethod) and current.__func__ is _fast_from_any


def install_fastpath() -> None:
    """Replace ``TensorDictBase.from_any`` by the fast path (process-wide; idempotent).

    Unlike :func:`use_recipe_defaults` this ignores ``TORCHRL_DIFFIL_FASTPATH``: calling it is
    the explicit choice."""
    global _replaced
    if not fastpath_installed():
        _replaced = TensorDictBase.__dict__["from_any"]
        TensorDictBase.from_any = classmethod(_fast_from_any)


def uninstall_fastpath() -> None:
    """Put back the ``from_any`` that :func:`install_fastpath` replaced (no-op when not installed)."""
    if fastpath_installed():
        TensorDictBase.from_any = _replaced
