"""Physics back-ends: one small class per simulator family, one uniform interface.

Every back-end owns a raw ``mujoco.MjModel`` / ``mujoco.MjData`` pair (so that the
:class:`~torchrl_diffil.transforms.MujocoRender` transform can draw it with a persistent
renderer), a flat float observation matching the paper's state table, and the task reward the
paper *evaluates* with (never used for imitation).

We do not go through ``torchrl.envs.DMControlWrapper`` / ``GymWrapper`` here because the
paper's environments are *modified* tasks (fixed Reacher targets, a 3-joint Reacher,
velocity-only locomotion rewards, v4-style observations, physics errors as truncation) and
because the per-step overhead of those wrappers is a sizeable share of a fast persistent-renderer
frame (docs/measurements.md).
The TorchRL env built on top (:class:`~torchrl_diffil.envs.MujocoTaskEnv`) is ~60 lines.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from ..transforms.pixels import tracked_body

__all__ = ["Camera", "Backend", "DMCBackend", "GymBackend", "ReacherBackend", "reacher_mjcf",
           "REACHER_TARGETS", "PhysicsInstability", "DMControlTask", "GymnasiumTask", "default_camera",
           "DEFAULT_CAMERA_REVISION"]


class PhysicsInstability(RuntimeError):
    """Raised by a back-end when the simulation diverged (NaN state, dm_control PhysicsError)."""


@dataclass(frozen=True)
class Camera:
    """A camera: either a named model camera, or a free camera fixed in the world.

    The free camera is a ``mujoco.MjvCamera`` looking at ``lookat`` from ``distance`` metres,
    at ``azimuth`` / ``elevation`` degrees. It never moves, unless ``track_body`` names a body:
    then its ``lookat`` x follows that body's world x every frame (``lookat[0]`` becomes an offset),
    e.g. ``track_body="cart"`` keeps the cartpole's pivot centred as the pendulum's is.
    """

    name: str | None = None
    lookat: tuple[float, float, float] = (0.0, 0.0, 0.0)
    distance: float = 1.0
    azimuth: float = 90.0
    elevation: float = 0.0
    track_body: str | None = None

    def make(self, model: mujoco.MjModel):
        """Return what ``mujoco.Renderer.update_scene(camera=...)`` accepts."""
        if self.name is not None:
            return self.name
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = self.lookat
        cam.distance = self.distance
        cam.azimuth = self.azimuth
        cam.elevation = self.elevation
        return cam


class Backend:
    """Interface of a physics back-end (see module docstring)."""

    model: mujoco.MjModel
    data: mujoco.MjData
    camera: Camera
    action_low: np.ndarray
    action_high: np.ndarray
    obs_dim: int
    #: geom name -> radius used when rendering only (thin parts thickened for small images),
    #: or a callable ``f(model) -> dict``.
    visual_radii: dict = {}

    def reset(self, seed: int) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool]:  # pragma: no cover
        """Advance one control step; return ``(observation, reward, terminated)``."""
        raise NotImplementedError

    def _check_finite(self, obs: np.ndarray) -> np.ndarray:
        if not np.all(np.isfinite(obs)):
            raise PhysicsInstability(f"{type(self).__name__}: non-finite state {obs}")
        return obs


def _flatten(obs: dict) -> np.ndarray:
    return np.concatenate([np.asarray(v, dtype=np.float64).reshape(-1) for v in obs.values()])


def forward_speed(physics) -> float:
    """Cheetah / hopper: the torso's forward velocity (``physics.speed()``)."""
    return physics.speed()


def horizontal_velocity(physics) -> float:
    """Walker: the torso's horizontal velocity (``physics.horizontal_velocity()``)."""
    return physics.horizontal_velocity()


#: rewards a dm_control task can take by name instead of its own (paper Appendix B.2: the
#: locomotion tasks use the forward velocity only); by name, so an env's description is stable
PHYSICS_REWARDS = {"forward_speed": forward_speed, "horizontal_velocity": horizontal_velocity}


class DMCBackend(Backend):
    """A dm_control suite task stepped directly (no time limit: TorchRL's StepCounter truncates).

    :attr:`physics` is the task's dm_control ``Physics`` (e.g. for ``physics.render`` or
    ``physics.speed()``); ``model`` / ``data`` are its raw ``mujoco`` structs; :attr:`domain` and
    :attr:`task_name` the suite names it was built from.

    Args:
        domain, task: dm_control suite names.
        reward: optional ``f(physics) -> float`` replacing the task reward (the locomotion
            tasks use forward velocity only, paper Appendix B.2).
        camera: the camera to render with.
        visual_radii: geom name -> radius used for rendering only (see ``MujocoRender``).
    """

    def __init__(self, domain: str, task: str, camera: Camera, reward=None, visual_radii=None):
        from dm_control import suite
        from dm_control.rl.control import PhysicsError

        self._physics_error = PhysicsError
        self.domain, self.task_name = domain, task
        env = suite.load(domain, task, task_kwargs={"random": 0})
        self._physics = env.physics
        self._task = env.task
        self._n_sub_steps = int(round(env.control_timestep() / env.physics.timestep()))
        self._reward = reward
        spec = env.action_spec()
        self.action_low = np.asarray(spec.minimum, dtype=np.float32)
        self.action_high = np.asarray(spec.maximum, dtype=np.float32)
        self.model = self._physics.model.ptr
        self.data = self._physics.data.ptr
        self.camera = camera
        self.visual_radii = visual_radii or {}
        self.obs_dim = _flatten(self._task.get_observation(self._physics)).size

    @property
    def physics(self):
        """The dm_control ``Physics`` this back-end steps (shared, not a copy)."""
        return self._physics

    def _obs(self) -> np.ndarray:
        return self._check_finite(_flatten(self._task.get_observation(self._physics)))

    def reset(self, seed: int) -> np.ndarray:
        # dm_control tasks draw their initial state from ``task.random`` (a numpy RandomState):
        # reseeding it in place puts it in the same state as a fresh ``RandomState(seed)``.
        self._task.random.seed(seed)
        with self._physics.reset_context():
            self._task.initialize_episode(self._physics)
        return self._obs()

    def step(self, action):
        try:
            self._task.before_step(action, self._physics)
            self._physics.step(self._n_sub_steps)
            self._task.after_step(self._physics)
        except self._physics_error as err:
            raise PhysicsInstability(str(err)) from err
        fn = self._reward or self._task.get_reward
        return self._obs(), float(fn(self._physics)), False


class GymBackend(Backend):
    """A gymnasium MuJoCo env (v4 observations, which match the paper's table).

    Args:
        env_id: a registered gymnasium id of a MuJoCo env (e.g. ``"InvertedPendulum-v4"``);
            another kind of env raises ``ValueError``.
        camera: the camera to render with.
        visual_radii: geom name -> radius used for rendering only (see ``MujocoRender``).
        make_kwargs: keyword arguments of ``gymnasium.make`` (e.g. a v5 env's ``xml_file``).
    """

    def __init__(self, env_id: str, camera: Camera, visual_radii=None, make_kwargs=None):
        import warnings

        import gymnasium as gym
        from gymnasium.envs.mujoco import MujocoEnv

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # v4 deprecation notice: v4 is what the table uses
            self._env = gym.make(env_id, **(make_kwargs or {})).unwrapped
        # the renderer draws model/data and the env's action bounds become the action spec
        if not isinstance(self._env, MujocoEnv) or not isinstance(self._env.action_space, gym.spaces.Box):
            raise ValueError(f"gymnasium env {env_id!r} ({type(self._env).__name__}) is not a MuJoCo env "
                             f"with a Box action space")
        self.model = self._env.model
        self.data = self._env.data
        self.camera = camera
        self.visual_radii = visual_radii or {}
        box = self._env.action_space
        self.action_low = box.low.astype(np.float32)
        self.action_high = box.high.astype(np.float32)
        self.obs_dim = int(np.prod(self._env.observation_space.shape))

    def reset(self, seed: int) -> np.ndarray:
        obs, _ = self._env.reset(seed=int(seed))
        return self._check_finite(obs)

    def step(self, action):
        obs, reward, terminated, _, _ = self._env.step(np.asarray(action, dtype=np.float64))
        return self._check_finite(obs), float(reward), bool(terminated)


# --------------------------------------------------------------------------- descriptions
#: raised when :func:`default_camera` changes what it frames: a registered env without a camera
#: of its own is described with it (``registered_description``), so its datasets are rebuilt
DEFAULT_CAMERA_REVISION = 2


def default_camera(model: mujoco.MjModel, margin: float = 1.4) -> Camera:
    """A fixed free camera that frames the model's bodies at their initial pose: it looks at the
    centre of the box around every geom but planes (a floor would set the scale: a gymnasium
    ``Swimmer-v5`` drew as a 1-2 px line on a checkerboard under MuJoCo's own default,
    ``mjv_defaultFreeCamera``, which frames ``stat.extent``), from the distance at which the
    box's largest side fills ``1 / margin`` of the vertical field of view, at the model's
    ``visual/global`` azimuth and elevation. A model of planes alone gets MuJoCo's default."""
    import math

    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    solid = [i for i in range(model.ngeom) if model.geom_type[i] != mujoco.mjtGeom.mjGEOM_PLANE]
    azimuth, elevation = float(model.vis.global_.azimuth), float(model.vis.global_.elevation)
    if not solid:
        return Camera(lookat=tuple(float(x) for x in model.stat.center), distance=1.5 * float(model.stat.extent),
                      azimuth=azimuth, elevation=elevation)
    pos, radius = data.geom_xpos[solid], model.geom_rbound[solid][:, None]
    low, high = (pos - radius).min(0), (pos + radius).max(0)
    span = float((high - low).max())
    fovy = math.radians(float(model.vis.global_.fovy))
    return Camera(lookat=tuple(float(x) for x in (low + high) / 2),
                  distance=margin * span / (2 * math.tan(fovy / 2)), azimuth=azimuth, elevation=elevation)


def _camera_of(camera: Camera | None, model: mujoco.MjModel) -> Camera:
    if camera is None:
        return default_camera(model)
    if camera.name is not None and mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera.name) < 0:
        names = [model.camera(i).name for i in range(model.ncam)]
        raise ValueError(f"camera {camera.name!r} is not a camera of the model; its cameras: {names}")
    tracked_body(camera, model)
    return camera


@dataclass(frozen=True)
class DMControlTask:
    """Description of a back-end on a dm_control suite task; calling it builds the
    :class:`DMCBackend` (what :func:`~torchrl_diffil.envs.register_env` takes as ``backend``).

    Args:
        domain, task: a dm_control suite task (``dm_control.suite.ALL_TASKS``); an unknown
            one raises ``ValueError`` listing the valid choices.
        camera: the render camera; ``None``: :func:`default_camera` of the model.
        visual_radii: geom name -> radius used for rendering only.
        reward: optional, replacing the task reward: a name of :data:`PHYSICS_REWARDS`
            (``"forward_speed"``, ``"horizontal_velocity"``) or an ``f(physics) -> float``.

    Two equal descriptions build equal back-ends (so registering the same one twice is a no-op).

    Examples:
        >>> backend = DMControlTask("pendulum", "swingup", visual_radii={"pole": 0.045})()
        >>> backend.obs_dim, backend.action_low.shape
        (3, (1,))
        >>> DMControlTask("pendulum", "spin")()
        Traceback (most recent call last):
        ...
        ValueError: unknown dm_control task 'pendulum/spin'; the tasks of domain 'pendulum' are: swingup
    """

    domain: str
    task: str
    camera: Camera | None = None
    visual_radii: dict | None = None
    reward: object = None

    def __call__(self) -> DMCBackend:
        from dm_control import suite

        if (self.domain, self.task) not in suite.ALL_TASKS:
            domains = sorted({d for d, _ in suite.ALL_TASKS})
            if self.domain not in domains:
                raise ValueError(f"unknown dm_control domain {self.domain!r}; valid domains are: {', '.join(domains)}")
            tasks = [t for d, t in suite.ALL_TASKS if d == self.domain]
            raise ValueError(f"unknown dm_control task '{self.domain}/{self.task}'; the tasks of domain "
                             f"{self.domain!r} are: {', '.join(tasks)}")
        if isinstance(self.reward, str) and self.reward not in PHYSICS_REWARDS:
            raise ValueError(f"unknown reward {self.reward!r}; valid: {', '.join(PHYSICS_REWARDS)}")
        reward = PHYSICS_REWARDS[self.reward] if isinstance(self.reward, str) else self.reward
        backend = DMCBackend(self.domain, self.task, Camera(), reward=reward,
                             visual_radii=dict(self.visual_radii or {}))
        backend.camera = _camera_of(self.camera, backend.model)
        return backend


@dataclass(frozen=True)
class GymnasiumTask:
    """Description of a back-end on a gymnasium MuJoCo env; calling it builds the
    :class:`GymBackend`.

    Args:
        env_id: a gymnasium id (``"InvertedPendulum-v4"``, ``"Hopper-v5"``, ...) of a MuJoCo env.
        camera: the render camera; ``None``: :func:`default_camera` of the model.
        visual_radii: geom name -> radius used for rendering only.
        make_kwargs: keyword arguments of ``gymnasium.make`` (e.g. ``{"xml_file": ...}``, for
            your own robot in a v5 env).

    Examples:
        >>> backend = GymnasiumTask("InvertedPendulum-v4")()
        >>> backend.obs_dim, backend.camera.distance > 0
        (4, True)
    """

    env_id: str
    camera: Camera | None = None
    visual_radii: dict | None = None
    make_kwargs: dict | None = None

    def __call__(self) -> GymBackend:
        backend = GymBackend(self.env_id, Camera(), visual_radii=dict(self.visual_radii or {}),
                             make_kwargs=self.make_kwargs)
        backend.camera = _camera_of(self.camera, backend.model)
        return backend


# --------------------------------------------------------------------------- Reacher
#: The 16 fixed targets (paper Appendix B.2): r in {0.15, 0.2}, angle k*pi/4.
REACHER_TARGETS = np.array(
    [[(0.15 + 0.05 * (k // 8)) * math.cos((k % 8) * math.pi / 4),
      (0.15 + 0.05 * (k // 8)) * math.sin((k % 8) * math.pi / 4)] for k in range(16)]
)

_ARM_LENGTH = 0.21  # total arm length (the classic 2-link reacher: 0.1 + 0.11)


def reacher_mjcf(n_links: int) -> str:
    """MJCF of an ``n_links``-joint planar reacher seen by a top-down camera.

    Our own asset. ``n_links=2`` uses the classic 0.1 + 0.11 links; ``n_links=3`` splits the
    same 0.21 m into three equal links (so both arms reach all 16 targets). Links are drawn
    thick (radius 0.018) and the target is a large red sphere so both read at 48 px.
    """
    lengths = [0.1, 0.11] if n_links == 2 else [_ARM_LENGTH / n_links] * n_links
    colours = ["0.0 0.4 0.9 1", "0.1 0.8 0.3 1", "0.95 0.75 0.1 1"]
    body, close = "", ""
    for i, length in enumerate(lengths):
        pos = "0 0 0.01" if i == 0 else f"{lengths[i - 1]:.4f} 0 0"
        limit = "" if i == 0 else ' limited="true" range="-3.0 3.0"'
        body += (
            f'<body name="link{i}" pos="{pos}">'
            f'<joint name="joint{i}" type="hinge" axis="0 0 1"{limit}/>'
            f'<geom name="link{i}" type="capsule" fromto="0 0 0 {length:.4f} 0 0" size="0.018" '
            f'rgba="{colours[i % 3]}"/>'
        )
        close += "</body>"
    tip = f'<body name="fingertip" pos="{lengths[-1]:.4f} 0 0"><geom name="fingertip" type="sphere" size="0.012" rgba="0.9 0.9 0.9 1" contype="0" conaffinity="0"/></body>'
    motors = "".join(
        f'<motor joint="joint{i}" ctrlrange="-1 1" ctrllimited="true" gear="200"/>' for i in range(n_links)
    )
    return f"""<mujoco model="reacher{n_links}">
  <compiler angle="radian" inertiafromgeom="true"/>
  <default><joint armature="1" damping="1" limited="false"/>
    <geom contype="0" conaffinity="0" friction="1 0.1 0.1" density="1000"/></default>
  <option timestep="0.01" integrator="RK4"/>
  <visual><headlight ambient="0.5 0.5 0.5" diffuse="0.5 0.5 0.5"/></visual>
  <worldbody>
    <camera name="top" pos="0 0 0.62" xyaxes="1 0 0 0 1 0" fovy="45"/>
    <geom name="ground" type="plane" pos="0 0 0" size="0.3 0.3 0.1" rgba="0.85 0.85 0.8 1"/>
    <geom name="root" type="cylinder" fromto="0 0 0 0 0 0.02" size="0.025" rgba="0.2 0.2 0.2 1"/>
    {body}{tip}{close}
    <body name="target" pos="0 0 0.01">
      <joint name="target_x" type="slide" axis="1 0 0" limited="true" range="-0.27 0.27" damping="0" armature="0" stiffness="0"/>
      <joint name="target_y" type="slide" axis="0 1 0" limited="true" range="-0.27 0.27" damping="0" armature="0" stiffness="0"/>
      <geom name="target" type="sphere" size="0.022" rgba="0.95 0.1 0.1 1"/>
    </body>
  </worldbody>
  <actuator>{motors}</actuator>
</mujoco>"""


class ReacherBackend(Backend):
    """RE2 / RE3: an n-joint reacher with one of the 16 fixed targets per episode.

    Observation (v4 layout, 11 dims for 2 joints, 14 for 3): ``cos(q), sin(q)`` of the arm
    joints, target ``xy``, arm joint velocities, fingertip minus target (3). Reward: minus the
    fingertip-to-target distance (paper Appendix B.2; no control cost). Two physics steps of
    10 ms per control step, as in gymnasium's Reacher.

    Args:
        n_links: 2 or 3.
        target_index: fix the target to ``REACHER_TARGETS[target_index]`` for every episode;
            ``None`` draws one of the 16 uniformly at each reset.
    """

    frame_skip = 2

    def __init__(self, n_links: int, target_index: int | None = None):
        if target_index is not None and not 0 <= target_index < len(REACHER_TARGETS):
            raise ValueError(f"target_index must be in [0, 16), got {target_index}")
        self.n_links = n_links
        self.target_index = target_index
        self.model = mujoco.MjModel.from_xml_string(reacher_mjcf(n_links))
        self.data = mujoco.MjData(self.model)
        self.camera = Camera(name="top")
        self.visual_radii = {}
        self.action_low = -np.ones(n_links, dtype=np.float32)
        self.action_high = np.ones(n_links, dtype=np.float32)
        self._tip = self.model.body("fingertip").id
        self._target = self.model.body("target").id
        self.obs_dim = 3 * n_links + 5

    def _obs(self) -> np.ndarray:
        n = self.n_links
        q = self.data.qpos[:n]
        diff = self.data.xpos[self._tip] - self.data.xpos[self._target]
        obs = np.concatenate([np.cos(q), np.sin(q), self.data.qpos[n:n + 2], self.data.qvel[:n], diff])
        return self._check_finite(obs)

    def reset(self, seed: int) -> np.ndarray:
        rng = np.random.default_rng(seed)
        n = self.n_links
        mujoco.mj_resetData(self.model, self.data)
        k = self.target_index if self.target_index is not None else int(rng.integers(16))
        self.data.qpos[:n] = rng.uniform(-0.1, 0.1, size=n)
        self.data.qpos[n:n + 2] = REACHER_TARGETS[k]
        self.data.qvel[:n] = rng.uniform(-0.005, 0.005, size=n)
        mujoco.mj_forward(self.model, self.data)
        return self._obs()

    def step(self, action):
        n = self.n_links
        self.data.ctrl[:] = np.clip(action, -1.0, 1.0)
        for _ in range(self.frame_skip):
            mujoco.mj_step(self.model, self.data)
        self.data.qvel[n:n + 2] = 0.0  # the target is not actuated: keep it still
        obs = self._obs()
        return obs, -float(np.linalg.norm(obs[-3:])), False
