"""Opt-in process settings for the recipes and benchmarks, and what a run records of its code and
machine: nothing here runs on import.

``import torchrl_diffil`` changes neither the process environment nor the behaviour of its
dependencies, so the library can be dropped into any TorchRL project. The recipes and
benchmarks of this repository opt in to the settings they were developed with by calling, at
their very top::

    from torchrl_diffil.runtime import use_recipe_defaults

    use_recipe_defaults()  # before anything imports mujoco or dm_control

:func:`use_recipe_defaults` sets the rendering variables of :data:`RECIPE_ENVIRON` where the
user has not set them:

* ``MUJOCO_GL=egl``: headless rendering. MuJoCo and dm_control read ``MUJOCO_GL`` once, when
  they are first imported, so the call only takes effect for it when made **before** anything
  imports ``mujoco`` or ``dm_control`` (``torchrl_diffil.envs`` and ``torchrl_diffil.transforms``
  do). Called later, it warns.
* ``LP_NUM_THREADS=0``: Mesa's software rasteriser (llvmpipe, what EGL gives on a CPU-only
  machine) hands every frame to worker threads by default; for the paper's 32-64 px frames the
  hand-off costs more than the rasterisation, so rendering in the calling thread is faster,
  gives the same pixels (tested) and leaves the other cores to the learner
  (docs/measurements.md). GPU drivers ignore it.

Nothing is patched into the dependencies, the recipes' processes included: tensordict's
``from_any`` lookup costs a small-MLP SAC update 4-6 % (about 1 % of an epoch,
docs/measurements.md), not worth a process-wide patch of tensordict.
"""
from __future__ import annotations

import os
import platform
import subprocess
import sys
import warnings
from dataclasses import dataclass, field

import torch

__all__ = ["use_recipe_defaults", "RecipeDefaults", "RECIPE_ENVIRON", "machine_info", "code_version"]

#: Variables :func:`use_recipe_defaults` sets where they are unset (see the module docstring).
RECIPE_ENVIRON: dict[str, str] = {"MUJOCO_GL": "egl", "LP_NUM_THREADS": "0"}


@dataclass(frozen=True)
class RecipeDefaults:
    """What :func:`use_recipe_defaults` did."""

    #: the variables it set (those the user had already set are left alone and not listed)
    environ_set: dict[str, str] = field(default_factory=dict)


def use_recipe_defaults() -> RecipeDefaults:
    """Apply the recipes' process settings: :data:`RECIPE_ENVIRON` where unset.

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
    return RecipeDefaults(environ_set=environ_set)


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


def code_version(package: str | None = None) -> dict[str, str | bool | None]:
    """What code a run was made with, for result files: the package's version and, when the
    package (its folder: ``package``, by default this one's) sits in a git clone's own tree, the
    clone's commit and whether tracked files differed from it (``dirty``). ``commit`` is ``None``
    otherwise (an installed copy, even one in a venv inside some repository; no git)."""
    from . import __version__

    package = package or os.path.dirname(os.path.abspath(__file__))
    # git's own variables would point it elsewhere; optional locks off: sweep jobs call it at once
    env = {k: v for k, v in os.environ.items() if k not in ("GIT_DIR", "GIT_WORK_TREE", "GIT_INDEX_FILE")}
    env["GIT_OPTIONAL_LOCKS"] = "0"

    def git(*args: str) -> str | None:
        try:
            out = subprocess.run(["git", *args], cwd=package, env=env, capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            return None
        return out.stdout.strip() if out.returncode == 0 else None

    top = git("rev-parse", "--show-toplevel")
    # a copy installed in a venv inside some repository is not that repository's code
    ours = top is not None and os.path.realpath(top) == os.path.realpath(os.path.dirname(package))
    commit = git("rev-parse", "HEAD") if ours else None
    status = git("status", "--porcelain", "--untracked-files=no") if commit else None
    return {"package_version": __version__, "commit": commit, "dirty": None if status is None else bool(status)}
