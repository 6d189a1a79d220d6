"""Pixel transforms: fast headless MuJoCo rendering and 4-frame sequences.

Why a transform of our own: with software rendering (Mesa llvmpipe through EGL) dm_control's
default ``physics.render`` spends most of a frame on the shadow map it redraws every frame;
a persistent ``mujoco.Renderer`` with shadows, reflections and skybox off is far cheaper per
frame (docs/measurements.md, ``benchmarks/render_benchmark.py``; the rendering choices are
in docs/design.md, environments).

Headless rendering needs ``MUJOCO_GL`` (e.g. ``egl``) set before ``mujoco`` is first
imported; this module does not set it (see :mod:`torchrl_diffil.runtime`).
"""
from __future__ import annotations

import os

import mujoco
import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite
from torchrl.envs import CatFrames, Compose, Transform, UnsqueezeTransform

from ..modules.networks import SEQ_LEN  # noqa: F401  (re-exported: the frame-sequence length)

__all__ = ["MujocoRender", "frame_sequence", "frame_sequence_transforms", "SEQ_LEN"]



class MujocoRender(Transform):
    """Render the parent env's MuJoCo state into ``"pixels"`` (uint8 ``[3, H, W]``).

    The parent env must expose a ``backend`` with ``model``, ``data`` and ``camera``
    (:class:`~torchrl_diffil.envs.MujocoTaskEnv` does). One ``mujoco.Renderer`` is kept for
    the life of the transform (created lazily, so the env can be pickled into a worker
    process), with shadows, reflections and skybox off; multisample anti-aliasing stays on
    (``antialias=True``) because thin poles break up at 32 px without it.

    Args:
        image_size: side of the square frame (the paper's table: 32, 48 or 64).
        out_key: where to write the frame.
        shadows, reflections, skybox: MuJoCo render flags (all off by default: they cost
            most of the frame time and carry no task information).
        antialias: keep MuJoCo's multisampling (``model.vis.quality.offsamples``).
    """

    def __init__(self, image_size: int, out_key="pixels", *, shadows=False, reflections=False,
                 skybox=False, antialias=True):
        if image_size <= 0:
            raise ValueError(f"image_size must be positive, got {image_size}")
        super().__init__(in_keys=[], out_keys=[out_key])
        self.image_size = int(image_size)
        self.flags = {
            mujoco.mjtRndFlag.mjRND_SHADOW: shadows,
            mujoco.mjtRndFlag.mjRND_REFLECTION: reflections,
            mujoco.mjtRndFlag.mjRND_SKYBOX: skybox,
        }
        self.antialias = antialias
        self._renderer = None
        self._camera = None
        self._visual_radii = {}

    # -- rendering -------------------------------------------------------------------------
    def _backend(self):
        parent = self.parent
        base = getattr(parent, "base_env", parent)
        if base is None or not hasattr(base, "backend"):
            raise RuntimeError(
                "MujocoRender must be appended to a TransformedEnv whose base env exposes a "
                "physics `backend` (e.g. torchrl_diffil.envs.MujocoTaskEnv)"
            )
        if base.batch_size != torch.Size([]):
            raise RuntimeError(f"MujocoRender renders one env; got batch_size {tuple(base.batch_size)}")
        return base.backend

    def _make_renderer(self, backend):
        model = backend.model
        if not self.antialias:
            model.vis.quality.offsamples = 0
        radii = backend.visual_radii(model) if callable(backend.visual_radii) else backend.visual_radii
        self._visual_radii = {model.geom(name).id: r for name, r in radii.items()}
        # Without shadows the gymnasium models (headlight ambient 0.1) render nearly black:
        # raise the headlight to at least dm_control's level. Visual-only settings.
        hl = model.vis.headlight
        hl.ambient[:] = np.maximum(hl.ambient, 0.4)
        hl.diffuse[:] = np.maximum(hl.diffuse, 0.8)
        size = self.image_size
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, size)
        model.vis.global_.offheight = max(model.vis.global_.offheight, size)
        try:
            renderer = mujoco.Renderer(model, height=size, width=size)
        except Exception as err:  # no GL context: mostly a headless machine without MUJOCO_GL
            if "MUJOCO_GL" in os.environ:
                raise
            raise RuntimeError(
                f"MujocoRender could not create an OpenGL context ({err}). On a headless machine set "
                "MUJOCO_GL=egl (or osmesa) before mujoco is imported, or call "
                "torchrl_diffil.runtime.use_recipe_defaults() first thing in your script."
            ) from err
        for flag, on in self.flags.items():
            renderer.scene.flags[flag] = on
        self._camera = backend.camera.make(model)
        return renderer

    def render(self) -> torch.Tensor:
        """Render the current state of the parent env; returns uint8 ``[3, H, W]``."""
        backend = self._backend()
        if self._renderer is None:
            self._renderer = self._make_renderer(backend)
        self._renderer.update_scene(backend.data, camera=self._camera)
        if self._visual_radii:
            self._thicken(self._renderer.scene)
        frame = self._renderer.render()
        return torch.from_numpy(np.ascontiguousarray(frame.transpose(2, 0, 1)))

    def _thicken(self, scene):
        # Rendering-only thickening of thin parts: edit the radius of the scene's copy of the
        # geom (mjvGeom.size[:2] for a capsule/cylinder), never the physics model.
        for i in range(scene.ngeom):
            g = scene.geoms[i]
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and g.objid in self._visual_radii:
                r = self._visual_radii[g.objid]
                g.size[0] = r
                g.size[1] = r

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self):
        state = super().__getstate__() if hasattr(super(), "__getstate__") else self.__dict__.copy()
        state = dict(state)
        state["_renderer"] = None
        state["_camera"] = None
        return state

    # -- Transform API ---------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        tensordict_reset.set(self.out_keys[0], self.render().to(tensordict_reset.device))
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set(self.out_keys[0], self.render().to(next_tensordict.device))
        return next_tensordict

    def _call(self, next_tensordict):  # pragma: no cover - rendering needs the live physics
        raise RuntimeError("MujocoRender renders a live simulation; it cannot transform stored data")

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        s = self.image_size
        observation_spec[self.out_keys[0]] = Bounded(
            0, 255, shape=(3, s, s), dtype=torch.uint8, device=observation_spec.device
        )
        return observation_spec


def frame_sequence_transforms(in_key="pixels", out_key="pixels_seq", n: int = SEQ_LEN) -> list:
    """The transforms of :func:`frame_sequence` as a list, to append to an existing ``Compose``
    (one level of nesting less saves TorchRL bookkeeping on every rendered step,
    docs/measurements.md)."""
    return [
        UnsqueezeTransform(-4, in_keys=[in_key], out_keys=[out_key]),
        CatFrames(N=n, dim=-4, in_keys=[out_key], out_keys=[out_key], padding="same"),
    ]


def frame_sequence(in_key="pixels", out_key="pixels_seq", n: int = SEQ_LEN) -> Compose:
    """TorchRL transforms producing ``out_key``: the last ``n`` frames, ``[n, 3, H, W]``.

    Built from TorchRL's ``UnsqueezeTransform`` + ``CatFrames`` (``padding="same"``): at an
    episode start the sequence is the first frame repeated, and ``CatFrames`` resets its
    buffer on every (partial) reset, so no frame crosses an episode boundary. The frame at
    ``in_key`` is kept unchanged; ``out_key[-1]`` equals it.
    """
    return Compose(*frame_sequence_transforms(in_key, out_key, n))
