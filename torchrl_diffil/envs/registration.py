"""Your own environments (:func:`register_env`, or its YAML form :func:`register_envs`): an id,
an :class:`~torchrl_diffil.envs.EnvSpec` and a back-end factory (any dm_control suite task or
gymnasium MuJoCo env, with your camera; or your own :class:`~torchrl_diffil.envs.backends.Backend`).
A registered env is in ``ENV_SPECS`` like the paper's, so ``make_env``, the datasets and their
cache manifests, experts (``recipes/train_expert.py env=<id>``) and resume take it unchanged.
Registration is explicit and per process: importing the package registers nothing, and a
process (a recipe) registers its envs at start-up. A YAML entry::

    envs:
      - id: pend_far                       # new env id: lowercase letters, digits, _
        dm_control: {domain: pendulum, task: swingup}   # or: gymnasium: {id: InvertedPendulum-v4}
        state_dim: 3
        action_dim: 1
        image_size: 32
        expert_episode_length: 1000
        random_episode_length: 200
        family: pendulum                   # pendulum | mujoco
        camera: {lookat: [0.0, 0.0, 0.6], distance: 2.5, azimuth: 90.0, elevation: 0.0}  # optional;
                                           # track_body: <body> makes its lookat x follow that body
        visual_radii: {pole: 0.045}        # optional, rendering-only thickening
        expert: runs/expert/pend_far/actor.pt   # optional, its SAC expert (see data.experts)
"""
from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

from .backends import DEFAULT_CAMERA_REVISION, PHYSICS_REWARDS, Backend, Camera, DMControlTask, GymnasiumTask
from .paper import _BUILDERS
from .specs import ENV_SPECS, FAMILIES, PAPER_ENV_IDS, EnvSpec, check_env_id

__all__ = ["register_env", "register_envs", "unregister_env", "registered_env_ids", "registered_expert",
           "registered_description", "backend_from_description", "load_envs_file", "EnvRegistrationError",
           "ENV_ID_PATTERN", "ENV_ENTRY_KEYS", "changed_registrations"]


class EnvRegistrationError(ValueError):
    """An env cannot be registered: the message names the env (the entry) and the problem."""


#: a registrable env id: lowercase (``check_env_id`` lowercases what it looks up), no ``-``
#: (scenario ids are ``<source>-to-<target>``)
ENV_ID_PATTERN = re.compile(r"^[a-z][a-z0-9_]*$")


@dataclass(frozen=True)
class _Registered:
    spec: EnvSpec
    backend: Callable[[], Backend]
    expert: Path | None


#: env id -> what :func:`register_env` stored (the paper's envs are never in it)
_REGISTERED: dict[str, _Registered] = {}


def _check_new_id(env_id, label: str) -> None:
    """``env_id`` can name a new env: an :data:`ENV_ID_PATTERN` id that is not a paper env's
    (``label`` introduces it in the error: ``env id``, or ``key 'id' =`` for a YAML entry)."""
    if not isinstance(env_id, str) or not ENV_ID_PATTERN.match(env_id):
        raise EnvRegistrationError(f"{label} {env_id!r}: must be lowercase letters, digits and _, starting with a "
                                   f"letter ({ENV_ID_PATTERN.pattern})")
    if env_id in PAPER_ENV_IDS:
        raise EnvRegistrationError(f"{label} {env_id!r} is one of the paper's envs ({', '.join(PAPER_ENV_IDS)}), "
                                   f"which cannot be replaced: choose another id")


def register_env(env_id: str, spec: EnvSpec, backend: Callable[[], Backend], *,
                 expert: str | Path | None = None, replace: bool = False) -> None:
    """Add an environment: afterwards ``env_id`` is in ``ENV_SPECS`` and :func:`make_env`,
    the datasets, experts and recipes take it like one of the paper's.

    Args:
        env_id: the new id, lowercase letters, digits and ``_`` (:data:`ENV_ID_PATTERN`), not
            one of the paper's ten (those are never replaced).
        spec: its sizes and episode lengths (``spec.name`` is its label in tables).
        backend: a zero-argument callable returning a fresh
            :class:`~torchrl_diffil.envs.backends.Backend`, called once per :func:`make_env`:
            :class:`~torchrl_diffil.envs.backends.DMControlTask`,
            :class:`~torchrl_diffil.envs.backends.GymnasiumTask` (see
            :func:`backend_from_description`), or your own. It is built once here to check
            that its state and action sizes are the spec's, its camera and ``visual_radii``
            geoms exist.
        expert: the SAC expert's weights (an ``actor.pt`` written by
            ``recipes/train_expert.py``, or the directory holding it), for
            :func:`~torchrl_diffil.data.load_expert`; need not exist yet (you may register
            to train it). ``None``: looked up in ``$TORCHRL_DIFFIL_EXPERTS`` (see
            :mod:`torchrl_diffil.data.experts`).
        replace: replace an env registered before under ``env_id`` (otherwise an error).

    Raises :class:`EnvRegistrationError` (a ``ValueError``) naming the problem; nothing is
    registered then. Registration is per process; :func:`unregister_env` undoes it.

    Examples:
        >>> from torchrl_diffil.envs import ENV_SPECS, make_env, unregister_env
        >>> from torchrl_diffil.envs.backends import Camera, DMControlTask
        >>> register_env("pend_wide", EnvSpec("Pend-wide", 3, 1, 24, 1000, 200, "pendulum"),
        ...              DMControlTask("pendulum", "swingup", Camera(lookat=(0, 0, 0.6), distance=3.0)))
        >>> ENV_SPECS["pend_wide"].image_size, make_env("pend_wide", seed=0).reset()["pixels"].shape
        (24, torch.Size([3, 24, 24]))
        >>> register_env("pend_wide", EnvSpec("Pend-wide", 4, 1, 24, 1000, 200, "pendulum"),
        ...              DMControlTask("pendulum", "swingup"), replace=True)
        Traceback (most recent call last):
        ...
        torchrl_diffil.envs.registration.EnvRegistrationError: env 'pend_wide': its backend's state has 3 dims, the spec's state_dim is 4
        >>> unregister_env("pend_wide")
    """
    _check_new_id(env_id, "env id")
    if env_id in _REGISTERED and not replace:
        raise EnvRegistrationError(f"env id {env_id!r} is already registered; pass replace=True to replace it")
    if not isinstance(spec, EnvSpec):
        raise EnvRegistrationError(f"env {env_id!r}: spec must be an EnvSpec, got {type(spec).__name__}")
    if not callable(backend):
        raise EnvRegistrationError(f"env {env_id!r}: backend must be a zero-argument callable returning a Backend, "
                                   f"got {type(backend).__name__}")
    _check_backend(env_id, spec, backend)
    _REGISTERED[env_id] = _Registered(spec, backend, None if expert is None else Path(expert).expanduser().absolute())
    ENV_SPECS[env_id] = spec
    _BUILDERS[env_id] = backend


def _check_backend(env_id: str, spec: EnvSpec, factory) -> None:
    """Build the back-end once and compare it with the spec (sizes, camera, rendering geoms)."""
    import mujoco
    import numpy as np

    try:
        b = factory()
    except Exception as err:  # unknown task, gymnasium's NameNotFound, a failing user factory
        raise EnvRegistrationError(f"env {env_id!r}: building its backend failed: {err}") from err
    missing = [a for a in ("model", "data", "camera", "action_low", "action_high", "obs_dim", "reset", "step")
               if not hasattr(b, a)]
    if missing:
        raise EnvRegistrationError(f"env {env_id!r}: the backend factory returned a {type(b).__name__} without "
                                   f"{', '.join(missing)} (see torchrl_diffil.envs.backends.Backend)")
    obs = np.asarray(b.reset(0))
    if b.obs_dim != spec.state_dim or obs.shape != (spec.state_dim,):
        raise EnvRegistrationError(f"env {env_id!r}: its backend's state has {b.obs_dim} dims, the spec's "
                                   f"state_dim is {spec.state_dim}")
    if len(b.action_low) != spec.action_dim:
        raise EnvRegistrationError(f"env {env_id!r}: its backend's action has {len(b.action_low)} dims, the "
                                   f"spec's action_dim is {spec.action_dim}")
    if not isinstance(b.camera, Camera):
        raise EnvRegistrationError(f"env {env_id!r}: backend.camera must be a Camera, got {type(b.camera).__name__}")
    if b.camera.name is not None and mujoco.mj_name2id(b.model, mujoco.mjtObj.mjOBJ_CAMERA, b.camera.name) < 0:
        raise EnvRegistrationError(f"env {env_id!r}: camera {b.camera.name!r} is not a camera of its model; its "
                                   f"cameras: {[b.model.camera(i).name for i in range(b.model.ncam)]}")
    radii = b.visual_radii(b.model) if callable(b.visual_radii) else b.visual_radii
    geoms = [b.model.geom(i).name for i in range(b.model.ngeom)]
    for name, r in radii.items():
        if name not in geoms:
            raise EnvRegistrationError(f"env {env_id!r}: visual_radii names geom {name!r}, which its model does not "
                                       f"have; its geoms: {', '.join(g for g in geoms if g)}")
        if not isinstance(r, (int, float)) or isinstance(r, bool) or r <= 0:
            raise EnvRegistrationError(f"env {env_id!r}: visual_radii[{name!r}] = {r!r}: must be a positive number")


def unregister_env(env_id: str) -> None:
    """Remove an env added by :func:`register_env` (``KeyError`` for the paper's or an unknown id)."""
    if env_id not in _REGISTERED:
        raise KeyError(f"env {env_id!r} is not a registered env; registered: {list(_REGISTERED) or 'none'}")
    del _REGISTERED[env_id], ENV_SPECS[env_id], _BUILDERS[env_id]


def registered_env_ids() -> tuple[str, ...]:
    """The ids added by :func:`register_env` in this process, in registration order."""
    return tuple(_REGISTERED)


def registered_description(env_id: str) -> str | None:
    """What a registered env renders and simulates, as text (its spec and back-end description),
    for dataset manifests: another camera, task or size under the same id is another dataset.
    ``None`` for the paper's envs. A back-end given as a plain callable is described by its
    qualified name only (describe it with a dataclass, as :class:`DMControlTask` is, to have its
    settings checked)."""
    reg = _REGISTERED.get(check_env_id(env_id))
    if reg is None:
        return None
    backend = reg.backend
    text = repr(backend) if dataclasses.is_dataclass(backend) else getattr(backend, "__qualname__", type(backend).__name__)
    if dataclasses.is_dataclass(backend) and getattr(backend, "camera", False) is None:
        text += f"; default camera revision {DEFAULT_CAMERA_REVISION}"  # what camera=None renders changed
    return f"{reg.spec!r}; {text}"


def registered_expert(env_id: str) -> Path | None:
    """The ``expert`` path ``env_id`` was registered with (``None``: none given, or a paper env)."""
    reg = _REGISTERED.get(check_env_id(env_id))
    return None if reg is None else reg.expert


# --------------------------------------------------------------------------- YAML form
_BACKEND_KEYS = ("dm_control", "gymnasium")
_SPEC_KEYS = ("state_dim", "action_dim", "image_size", "expert_episode_length", "random_episode_length", "family")
_CAMERA_KEYS = ("name", "lookat", "distance", "azimuth", "elevation", "track_body")
#: every key of an ``envs:`` entry (``id``, one backend key, the spec; then the optional ones)
ENV_ENTRY_KEYS = ("id", *_BACKEND_KEYS, *_SPEC_KEYS, "name", "camera", "visual_radii", "expert")


def _number(where: str, value, positive: bool = False) -> float:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or (positive and value <= 0):
        raise EnvRegistrationError(f"{where} = {value!r}: must be a {'positive ' if positive else ''}number")
    return float(value)


def _mapping(where: str, value, keys: tuple[str, ...], required: tuple[str, ...] = ()) -> Mapping:
    """``value`` if it is a mapping with only ``keys`` and all of ``required`` (``where``: its
    key in the entry, ``""`` for the entry itself)."""
    if not isinstance(value, Mapping):
        raise EnvRegistrationError(f"{where or 'an entry'} = {value!r}: must be a mapping with keys {', '.join(keys)}")
    at = f"{where}: " if where else ""
    unknown = [k for k in value if k not in keys]
    if unknown:
        raise EnvRegistrationError(f"{at}unknown key {unknown[0]!r}; valid keys are: {', '.join(keys)}")
    for k in required:
        if k not in value:
            raise EnvRegistrationError(f"{at}missing key {k!r}")
    return value


def _camera(where: str, value) -> Camera | None:
    if value is None:
        return None
    value = _mapping(where, value, _CAMERA_KEYS)
    if "name" in value:
        if len(value) > 1 or not isinstance(value["name"], str):
            raise EnvRegistrationError(f"{where}: a named model camera takes only 'name' (a string), got {dict(value)}")
        return Camera(name=value["name"])
    kw = {}
    if "lookat" in value:
        la = value["lookat"]
        if not isinstance(la, (list, tuple)) or len(la) != 3:
            raise EnvRegistrationError(f"{where}.lookat = {la!r}: must be a list of 3 numbers [x, y, z]")
        kw["lookat"] = tuple(_number(f"{where}.lookat", x) for x in la)
    if "distance" in value:
        kw["distance"] = _number(f"{where}.distance", value["distance"], positive=True)
    for k in ("azimuth", "elevation"):
        if k in value:
            kw[k] = _number(f"{where}.{k}", value[k])
    if "track_body" in value:
        if not isinstance(value["track_body"], str) or not value["track_body"]:
            raise EnvRegistrationError(f"{where}.track_body = {value['track_body']!r}: must be a body name (a string)")
        kw["track_body"] = value["track_body"]
    return Camera(**kw)


def backend_from_description(description: Mapping) -> DMControlTask | GymnasiumTask:
    """The back-end factory described by the backend keys of an ``envs:`` entry:
    ``dm_control: {domain, task}`` or ``gymnasium: {id, kwargs}`` (exactly one), with the
    optional ``camera`` (``{lookat, distance, azimuth, elevation}`` of a fixed free camera, plus
    ``track_body`` for one whose lookat x follows a body, or ``{name}`` of a model camera;
    default: :func:`~torchrl_diffil.envs.default_camera`, framing the model's bodies) and
    ``visual_radii`` (geom name -> rendering radius). Other keys of ``description`` are
    ignored. Raises :class:`EnvRegistrationError` naming the key.

    Examples:
        >>> backend_from_description({"dm_control": {"domain": "cartpole", "task": "swingup"},
        ...                           "camera": {"lookat": [0, 0, 1], "distance": 4.6}})
        DMControlTask(domain='cartpole', task='swingup', camera=Camera(name=None, lookat=(0.0, 0.0, 1.0), distance=4.6, azimuth=90.0, elevation=0.0, track_body=None), visual_radii=None, reward=None)
        >>> backend_from_description({"gymnasium": {"id": "Hopper-v4"}, "visual_radii": {"torso_geom": 0.1}}).env_id
        'Hopper-v4'
    """
    kinds = [k for k in _BACKEND_KEYS if k in description]
    if len(kinds) != 1:
        raise EnvRegistrationError(f"needs exactly one backend key of {', '.join(_BACKEND_KEYS)}, got "
                                   f"{', '.join(kinds) or 'none'}")
    camera = _camera("camera", description.get("camera"))
    radii = description.get("visual_radii")
    if radii is not None:
        if not isinstance(radii, Mapping):
            raise EnvRegistrationError(f"visual_radii = {radii!r}: must be a mapping geom name -> radius (m)")
        radii = {str(k): _number(f"visual_radii.{k}", r, positive=True) for k, r in radii.items()}
    if kinds[0] == "dm_control":
        d = _mapping("dm_control", description["dm_control"], ("domain", "task", "reward"), ("domain", "task"))
        for k in ("domain", "task"):
            if not isinstance(d[k], str):
                raise EnvRegistrationError(f"dm_control.{k} = {d[k]!r}: must be a string")
        reward = d.get("reward")
        if reward is not None and reward not in PHYSICS_REWARDS:
            raise EnvRegistrationError(f"dm_control.reward = {reward!r}: valid: {', '.join(PHYSICS_REWARDS)} "
                                       "(or leave it out for the task's own reward)")
        return DMControlTask(d["domain"], d["task"], camera=camera, visual_radii=radii, reward=reward)
    g = _mapping("gymnasium", description["gymnasium"], ("id", "kwargs"), ("id",))
    if not isinstance(g["id"], str):
        raise EnvRegistrationError(f"gymnasium.id = {g['id']!r}: must be a string (e.g. 'InvertedPendulum-v4')")
    kwargs = g.get("kwargs")
    if kwargs is not None and not isinstance(kwargs, Mapping):
        raise EnvRegistrationError(f"gymnasium.kwargs = {kwargs!r}: must be a mapping of gymnasium.make arguments")
    return GymnasiumTask(g["id"], camera=camera, visual_radii=radii, make_kwargs=dict(kwargs) if kwargs else None)


def _parse_entry(entry) -> tuple[str, EnvSpec, DMControlTask | GymnasiumTask, Path | None]:
    entry = _mapping("", entry, ENV_ENTRY_KEYS, ("id",))
    env_id = entry["id"]
    _check_new_id(env_id, "key 'id' =")
    _mapping("", entry, ENV_ENTRY_KEYS, _SPEC_KEYS)
    for k in _SPEC_KEYS[:-1]:
        v = entry[k]
        if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
            raise EnvRegistrationError(f"key {k!r} = {v!r}: must be a positive int")
    if entry["family"] not in FAMILIES:
        raise EnvRegistrationError(f"key 'family' = {entry['family']!r}: must be one of {', '.join(FAMILIES)}")
    name = entry.get("name", env_id)
    if not isinstance(name, str) or not name:
        raise EnvRegistrationError(f"key 'name' = {name!r}: must be a non-empty string (the env's label)")
    spec = EnvSpec(name, *(entry[k] for k in _SPEC_KEYS))
    backend = backend_from_description(entry)
    expert = entry.get("expert")
    if expert is not None and not isinstance(expert, (str, Path)):
        raise EnvRegistrationError(f"key 'expert' = {expert!r}: must be a path (to an actor.pt)")
    return env_id, spec, backend, None if expert is None else Path(expert).expanduser().absolute()


def register_envs(entries) -> list[str]:
    """Register the envs of an ``envs:`` list (the YAML form, see the module docstring);
    returns their ids.

    Every entry is checked before any is registered, and a failing registration undoes the
    ones before it, so an error leaves the registry as it was. An entry identical to one
    already registered (e.g. a recipe resumed in the same process) is a no-op; a different
    one under a registered id is an error. Raises :class:`EnvRegistrationError` naming the
    entry (``envs[i]``, its id) and the key.

    Examples:
        >>> ids = register_envs([{"id": "cs_far", "dm_control": {"domain": "cartpole", "task": "swingup"},
        ...     "state_dim": 5, "action_dim": 1, "image_size": 32, "expert_episode_length": 1000,
        ...     "random_episode_length": 200, "family": "pendulum", "camera": {"distance": 6.0}}])
        >>> ids
        ['cs_far']
        >>> register_envs([{"id": "cs_far", "gymnasium": {"id": "InvertedPendulum-v4"}}])
        Traceback (most recent call last):
        ...
        torchrl_diffil.envs.registration.EnvRegistrationError: envs[0] (id 'cs_far'): missing key 'state_dim'
        >>> unregister_env("cs_far")
    """
    if entries is None:
        return []
    if isinstance(entries, (str, bytes, Mapping)) or not isinstance(entries, (list, tuple)):
        raise EnvRegistrationError(f"envs must be a list of env entries, got {type(entries).__name__}"
                                   + (" (a path? read it with load_envs_file)" if isinstance(entries, str) else ""))
    parsed, seen = [], {}
    for i, entry in enumerate(entries):
        label = f"envs[{i}]"
        if not isinstance(entry, Mapping):
            raise EnvRegistrationError(f"{label} = {entry!r}: must be a mapping (an env entry with keys "
                                       f"{', '.join(ENV_ENTRY_KEYS)})")
        if "id" in entry:
            label += f" (id {entry['id']!r})"
        try:
            env_id, spec, backend, expert = _parse_entry(entry)
            if env_id in seen:
                raise EnvRegistrationError(f"key 'id' = {env_id!r}: already used by envs[{seen[env_id]}]")
            seen[env_id] = i
            old = _REGISTERED.get(env_id)
            if old is not None:
                new = _Registered(spec, backend, expert)
                diff = [f for f in ("spec", "backend", "expert") if getattr(old, f) != getattr(new, f)]
                if diff:
                    raise EnvRegistrationError(
                        f"conflicts with the env {env_id!r} already registered (its {' and '.join(diff)} differ); "
                        f"use another id, or unregister_env({env_id!r}) first")
        except EnvRegistrationError as err:
            raise EnvRegistrationError(f"{label}: {err}") from None  # the message carries the cause
        parsed.append((label, env_id, spec, backend, expert, old is not None))
    added = []
    try:
        for label, env_id, spec, backend, expert, already in parsed:
            if already:
                continue
            try:
                register_env(env_id, spec, backend, expert=expert)
            except EnvRegistrationError as err:
                raise EnvRegistrationError(f"{label}: {err}") from err.__cause__
            added.append(env_id)
    except EnvRegistrationError:
        for env_id in added:
            unregister_env(env_id)
        raise
    return [p[1] for p in parsed]


def load_envs_file(path: str | Path) -> list:
    """The ``envs:`` list of a YAML file (a mapping with an ``envs`` key, or a bare list),
    for :func:`register_envs`. ``FileNotFoundError`` / :class:`EnvRegistrationError` name the file."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"envs file {str(path)!r} does not exist")
    data = yaml.safe_load(path.read_text())
    envs = data.get("envs") if isinstance(data, Mapping) else data
    if not isinstance(envs, list):
        raise EnvRegistrationError(f"{path}: expected a list of env entries under the key 'envs', got "
                                   f"{type(envs).__name__}")
    return envs


def changed_registrations(seen: Mapping[str, str], env_ids) -> dict[str, tuple[str, str | None]]:
    """Of ``env_ids``, the registered envs described otherwise today than ``seen`` records (a run's
    ``env_descriptions``; an env it lacks is not checked), each as ``(then, now)``."""
    return {e: (seen[e], registered_description(e)) for e in dict.fromkeys(env_ids)
            if e in seen and registered_description(e) != seen[e]}
