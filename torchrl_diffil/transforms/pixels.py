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

import dataclasses
import math
import numbers
import os
from collections.abc import Mapping, Sequence

import mujoco
import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite
from torchrl.envs import CatFrames, Compose, Transform, UnsqueezeTransform

from ..modules.networks import SEQ_LEN  # noqa: F401  (re-exported: the frame-sequence length)

__all__ = ["MujocoRender", "frame_sequence", "frame_sequence_transforms", "SEQ_LEN", "floor_geom_ids",
           "shifted_camera"]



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
        camera_shift: render-level visual shift (``None``: the env's own view). A mapping with
            any of ``azimuth`` / ``elevation`` (degrees, replacing the camera's),
            ``distance_scale`` (multiplying its distance) and ``lookat_shift`` (``[dx, dy, dz]``
            m added to its look-at point), applied to the parent env's ``backend.camera``. A
            named model camera (the Reachers' ``"top"``) is first turned into the equal free
            camera (look-at point: the point of its view axis nearest the model's centre); only
            cameras fixed in the world can be shifted.
        floor_rgb: render-level visual shift (``None``: unchanged): ``(r, g, b)`` in 0..1, the
            flat colour of the scene's floor geoms (plane geoms, or geoms named like
            ``floor`` / ``ground``), their material and texture dropped. Edited in the
            renderer's scene each frame, never in the physics model. A scene without a floor
            geom raises ``ValueError`` at the first render (of the paper's ten envs only
            ``ip`` has none).

    Both shifts are usually built by :func:`~torchrl_diffil.transforms.shifts.shift_transforms`
    (``make_env(shifts=[{"camera": {...}}, {"floor": [...]}])``).

    Examples:
        >>> from torchrl_diffil.envs import make_env, find_transform
        >>> env = make_env("pend", seed=0, floor_rgb=(0.2, 0.6, 0.2), camera_shift={"azimuth": 60.0})
        >>> render = find_transform(env, MujocoRender)
        >>> (render.floor_rgb, render.camera_shift["azimuth"])
        ((0.2, 0.6, 0.2), 60.0)
        >>> env.reset()["pixels"].shape
        torch.Size([3, 32, 32])
    """

    #: keys of ``camera_shift``
    CAMERA_SHIFT_KEYS = ("azimuth", "elevation", "distance_scale", "lookat_shift")

    def __init__(self, image_size: int, out_key="pixels", *, shadows=False, reflections=False,
                 skybox=False, antialias=True, camera_shift=None, floor_rgb=None):
        if image_size <= 0:
            raise ValueError(f"image_size must be positive, got {image_size}")
        super().__init__(in_keys=[], out_keys=[out_key])
        self.camera_shift = _check_camera_shift(camera_shift)
        self.floor_rgb = _check_floor_rgb(floor_rgb)
        self._floor_ids = frozenset()
        self.image_size = int(image_size)
        self.flags = {
            mujoco.mjtRndFlag.mjRND_SHADOW: shadows,
            mujoco.mjtRndFlag.mjRND_REFLECTION: reflections,
            mujoco.mjtRndFlag.mjRND_SKYBOX: skybox,
        }
        self.antialias = antialias
        self._renderer = None
        self._camera = None
        self._track = None  # (body id, lookat x offset) of a camera that follows a body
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
        camera = backend.camera
        if self.camera_shift is not None:
            camera = shifted_camera(camera, self.camera_shift, model)
        if self.floor_rgb is not None:
            self._floor_ids = floor_geom_ids(model)
        self._camera = camera.make(model)
        body = tracked_body(camera, model)
        if body is not None:
            self._track = (body, float(camera.lookat[0]))
        return renderer

    def render(self) -> torch.Tensor:
        """Render the current state of the parent env; returns uint8 ``[3, H, W]``."""
        backend = self._backend()
        if self._renderer is None:
            self._renderer = self._make_renderer(backend)
        if self._track is not None:
            body, offset = self._track
            self._camera.lookat[0] = offset + float(backend.data.xpos[body, 0])
        self._renderer.update_scene(backend.data, camera=self._camera)
        if self._visual_radii:
            self._thicken(self._renderer.scene)
        if self.floor_rgb is not None:
            self._recolour_floor(self._renderer.scene)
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

    def _recolour_floor(self, scene):
        # Rendering-only, like _thicken: the scene's copy of each floor geom gets a flat colour
        # (material and texture dropped, or a textured grid would tint the colour unpredictably).
        rgba = (*self.floor_rgb, 1.0)
        for i in range(scene.ngeom):
            g = scene.geoms[i]
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and g.objid in self._floor_ids:
                g.rgba[:] = rgba
                g.matid = -1
                g.texid = -1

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


# -- render-level shifts (camera, floor) -------------------------------------------------------
def _finite(value, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ValueError(f"{what} must be a finite number, got {value!r}")
    return float(value)


def _check_camera_shift(shift, what: str = "camera_shift"):
    """``shift`` as a plain dict of the :attr:`MujocoRender.CAMERA_SHIFT_KEYS` it gives, with
    ``distance_scale`` and ``lookat_shift`` filled in (``None``: ``None``)."""
    if shift is None:
        return None
    if not isinstance(shift, Mapping):
        raise ValueError(f"{what} must be a mapping, got {shift!r}")
    keys = MujocoRender.CAMERA_SHIFT_KEYS
    unknown = [k for k in shift if k not in keys]
    if unknown:
        raise ValueError(f"{what}: unknown key(s) {unknown}; valid keys are: {', '.join(keys)}")
    out = {}
    for key in ("azimuth", "elevation"):
        if shift.get(key) is not None:
            out[key] = _finite(shift[key], f"{what} {key!r}")
    if "elevation" in out and not -90.0 <= out["elevation"] <= 90.0:
        raise ValueError(f"{what} 'elevation' must be in [-90, 90] degrees, got {out['elevation']}")
    scale = _finite(shift.get("distance_scale", 1.0), f"{what} 'distance_scale'")
    if scale <= 0:
        raise ValueError(f"{what} 'distance_scale' must be positive, got {scale}")
    out["distance_scale"] = scale
    d = shift.get("lookat_shift", (0.0, 0.0, 0.0))
    if isinstance(d, (str, bytes)) or not isinstance(d, Sequence) or len(d) != 3:
        raise ValueError(f"{what} 'lookat_shift' must be [dx, dy, dz], got {d!r}")
    out["lookat_shift"] = tuple(_finite(x, f"{what} 'lookat_shift'") for x in d)
    return out


def _check_floor_rgb(rgb):
    if rgb is None:
        return None
    if isinstance(rgb, (str, bytes)) or not isinstance(rgb, Sequence) or len(rgb) != 3:
        raise ValueError(f"floor_rgb must be (r, g, b) in 0..1, got {rgb!r}")
    rgb = tuple(_finite(x, "floor_rgb") for x in rgb)
    if not all(0.0 <= x <= 1.0 for x in rgb):
        raise ValueError(f"floor_rgb values must be in 0..1, got {rgb}")
    return rgb


def floor_geom_ids(model: mujoco.MjModel) -> frozenset:
    """Ids of the floor geoms of ``model``: plane geoms and geoms named like floor/ground.

    Raises ``ValueError`` naming the scene's geoms when there is none."""
    ids = frozenset(
        i for i in range(model.ngeom)
        if model.geom_type[i] == mujoco.mjtGeom.mjGEOM_PLANE
        or any(word in model.geom(i).name.lower() for word in ("floor", "ground"))
    )
    if not ids:
        names = [model.geom(i).name or f"#{i}" for i in range(model.ngeom)]
        raise ValueError(
            "floor shift: this scene has no floor geom (no plane geom, none named like 'floor' "
            f"or 'ground'; its geoms: {', '.join(names)}). Of the paper's ten envs only 'ip' has "
            "none: use another env or drop the floor shift"
        )
    return ids


def tracked_body(camera, model: mujoco.MjModel) -> int | None:
    """The id of the body a free ``camera`` (an :class:`~torchrl_diffil.envs.backends.Camera`)
    follows (``None``: a fixed camera); ``ValueError`` naming the model's bodies when
    ``track_body`` is not one of them."""
    if camera.name is not None or camera.track_body is None:
        return None
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, camera.track_body)
    if body < 0:
        names = [model.body(i).name for i in range(model.nbody)]
        raise ValueError(f"camera track_body {camera.track_body!r} is not a body of the model; its bodies: {names}")
    return body


def shifted_camera(camera, shift: dict, model: mujoco.MjModel):
    """``camera`` (a :class:`~torchrl_diffil.envs.backends.Camera`) moved by ``shift`` (see
    :class:`MujocoRender`'s ``camera_shift``), as a free camera of the same dataclass."""
    shift = _check_camera_shift(shift)
    if camera.name is not None:
        camera = _free_camera_like(camera, model)
    lookat = tuple(a + d for a, d in zip(camera.lookat, shift["lookat_shift"]))
    return dataclasses.replace(
        camera, lookat=lookat, distance=camera.distance * shift["distance_scale"],
        azimuth=shift.get("azimuth", camera.azimuth), elevation=shift.get("elevation", camera.elevation),
    )


def _free_camera_like(camera, model):
    # The free camera seeing what the named model camera sees: same position, view axis and
    # (free cameras keep z up) up direction; MuJoCo's free camera looks along
    # (cos e cos a, cos e sin a, sin e) from lookat - distance * forward.
    cam = model.camera(camera.name)
    if cam.bodyid[0] != 0 or cam.mode[0] != mujoco.mjtCamLight.mjCAMLIGHT_FIXED:
        raise ValueError(f"camera shift: the model camera {camera.name!r} moves with a body; only "
                         "free cameras and cameras fixed in the world can be shifted")
    if not math.isclose(float(cam.fovy[0]), float(model.vis.global_.fovy)):
        raise ValueError(f"camera shift: the model camera {camera.name!r} has fovy {cam.fovy[0]}, the free "
                         f"camera {model.vis.global_.fovy}; a shifted view would change its zoom")
    # a camera fixed in the world body: its model pose is its world pose (no physics data read)
    pos = np.array(cam.pos, dtype=np.float64)
    xmat = np.zeros(9)
    mujoco.mju_quat2Mat(xmat, np.array(cam.quat, dtype=np.float64))
    xmat = xmat.reshape(3, 3)
    forward, up = -xmat[:, 2], xmat[:, 1]
    elevation = math.degrees(math.asin(float(np.clip(forward[2], -1.0, 1.0))))
    # azimuth from the horizontal part of forward, or (looking straight down/up) of the up vector
    horiz = forward[:2] if np.hypot(*forward[:2]) > 1e-6 else -np.sign(forward[2]) * up[:2]
    azimuth = math.degrees(math.atan2(horiz[1], horiz[0]))
    distance = max(float(np.dot(np.array(model.stat.center) - pos, forward)), 1e-3)
    return dataclasses.replace(camera, name=None, lookat=tuple(float(x) for x in pos + distance * forward),
                               distance=distance, azimuth=azimuth, elevation=elevation)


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
