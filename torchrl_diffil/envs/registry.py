"""``make_env``: the paper's ten pixel environments (:mod:`~torchrl_diffil.envs.paper`) and any
registered ones (:mod:`~torchrl_diffil.envs.registration`) as composed TorchRL envs, and checks
that two envs render alike."""
from __future__ import annotations

import dataclasses
import math

import torch
from torchrl.envs import Compose, StepCounter, Transform, TransformedEnv

from ..transforms.pixels import SEQ_LEN, MujocoRender, frame_sequence_transforms
from ..transforms.shifts import shift_transforms
from .core import MujocoTaskEnv
from .paper import make_backend
from .specs import ENV_SPECS, check_env_id

__all__ = ["make_env", "find_transform", "same_rendering", "max_abs_difference"]


def make_env(env_id: str, *, from_pixels: bool = True, seed: int | None = None,
             episode: str | int = "expert", image_size: int | None = None,
             frame_stack: int = SEQ_LEN, device=None, shifts=None, **render_kwargs) -> TransformedEnv:
    """Build one of the paper's environments as a TorchRL ``TransformedEnv``.

    The pipeline is ``MujocoTaskEnv`` -> ``StepCounter(max_steps)`` -> (if ``from_pixels``)
    ``MujocoRender`` -> the visual shifts' pixel transforms -> ``UnsqueezeTransform`` ->
    ``CatFrames`` (``pixels_seq``), one flat ``Compose``.

    Args:
        env_id: one of ``ENV_SPECS`` (``ip, idp, re2, re3, pend, cs, acrobot, cheetah,
            walker, hopper``, and any added by :func:`register_env`); an unknown id raises
            ``KeyError`` listing the valid ids.
        from_pixels: add ``pixels`` (uint8 ``[3, H, W]``) and ``pixels_seq``
            (``[frame_stack, 3, H, W]``).
        seed: seed of the env's initial-state generator (``None``: leave it unseeded).
        episode: ``"expert"`` / ``"learner"`` / ``"random"`` picks the table's episode
            length; an int sets it directly.
        image_size: override the table's image size.
        frame_stack: sequence length ``L`` (4 in the paper).
        device: device of the env's tensordicts; ``None`` (default) leaves them device-less,
            which skips a device check per entry and step on CPU (docs/measurements.md).
        shifts: visual shifts of the rendered domain (:mod:`torchrl_diffil.transforms.shifts`,
            e.g. ``[{"colour": "brg"}]``); render-level ones (camera, floor) configure the
            renderer, the others transform ``pixels`` before the frame sequence is built. Image
            noise is drawn from ``seed``; distractor patches stay where their own ``seed`` key
            puts them (one layout per domain, whatever the env seed). A floor shift on ``ip``
            (no floor) fails at the first reset.
        render_kwargs: forwarded to :class:`~torchrl_diffil.transforms.MujocoRender`.

    Keys: ``observation``, ``action``, ``step_count``, ``done``/``terminated``/``truncated``,
    ``("next", "reward")`` = the true task reward (for evaluation only), ``pixels``,
    ``pixels_seq``.

    Headless rendering needs ``MUJOCO_GL`` set (e.g. ``egl``) before ``mujoco`` is first
    imported: set it yourself or call :func:`torchrl_diffil.runtime.use_recipe_defaults`.
    Get at a transform of the pipeline by type with :func:`find_transform` (e.g. the
    ``MujocoRender`` to render the current state).
    """
    env_id = check_env_id(env_id)
    spec = ENV_SPECS[env_id]
    base = MujocoTaskEnv(make_backend(env_id), env_id=env_id, device=device)
    transforms = [StepCounter(max_steps=spec.episode_length(episode))]
    if from_pixels:
        shift_render, shift_pixels = shift_transforms(shifts, seed=0 if seed is None else seed)
        transforms.append(MujocoRender(image_size or spec.image_size, **shift_render, **render_kwargs))
        transforms.extend(shift_pixels)
        transforms.extend(frame_sequence_transforms(n=frame_stack))
    env = TransformedEnv(base, Compose(*transforms))
    if seed is not None:
        env.set_seed(seed)
    return env


def max_abs_difference(a: torch.Tensor, b: torch.Tensor) -> float:
    """The largest ``|a - b|`` (booleans as 0/1), a NaN on either side counting as infinite: an
    identity check must never read a NaN as "no difference"."""
    return float((a.double() - b.double()).abs().nan_to_num(nan=math.inf).max())


def same_rendering(env_a: str, env_b: str, *, steps: int = 200, seed: int = 0) -> dict:
    """Whether two env ids are one task seen one way: their specs (but the name) are equal and,
    driven through one seeded episode by the same random actions, their observations, true
    rewards and rendered frames are identical (e.g. a registered view against the paper env it
    copies, so that runs on either belong together in a report).

    Returns ``{"steps", "spec_differences", "max_pixel_diff", "max_observation_diff",
    "max_reward_diff", "done_differs", "same"}``: ``spec_differences`` maps each differing spec
    field to the two values; ``max_pixel_diff`` is the largest absolute difference of any pixel
    (uint8 levels); a NaN on either side is an infinite difference; ``done_differs``: one env
    ended the episode at a step where the other did not.
    Renders ``steps`` frames of each env (set ``MUJOCO_GL`` first).

    Examples:
        >>> same_rendering("pend", "pend", steps=3)["same"]
        True
    """
    a, b = ENV_SPECS[check_env_id(env_a)], ENV_SPECS[check_env_id(env_b)]
    spec_diff = {f.name: (getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a)
                 if f.name != "name" and getattr(a, f.name) != getattr(b, f.name)}
    out = {"steps": 0, "spec_differences": spec_diff, "max_pixel_diff": None, "max_observation_diff": None,
           "max_reward_diff": None, "done_differs": None, "same": False}
    if spec_diff:  # different sizes or lengths: nothing to step side by side
        return out
    envs = [make_env(e, seed=seed, episode=steps) for e in (env_a, env_b)]
    gen = torch.Generator().manual_seed(seed)
    spec = envs[0].action_spec
    low, high = spec.space.low, spec.space.high
    diffs = {"pixels": 0.0, "observation": 0.0, "reward": 0.0, "done": 0.0}

    def compare(tds, keys=("pixels", "observation")):
        for key in keys:
            diffs[key] = max(diffs[key], max_abs_difference(tds[0][key], tds[1][key]))

    try:
        tds = [env.reset() for env in envs]
        compare(tds)
        for _ in range(steps):
            action = low + (high - low) * torch.rand(low.shape, generator=gen, dtype=low.dtype)
            nxt = [env.step(td.set("action", action.clone()))["next"] for env, td in zip(envs, tds)]
            compare(nxt, ("pixels", "observation", "reward", "done"))
            out["steps"] += 1
            if any(bool(n["done"].any()) for n in nxt):
                break
            tds = nxt
    finally:
        for env in envs:
            env.close()
    out.update(max_pixel_diff=diffs["pixels"], max_observation_diff=diffs["observation"],
               max_reward_diff=diffs["reward"], done_differs=bool(diffs["done"]), same=not any(diffs.values()))
    return out


def find_transform(env: TransformedEnv, transform_type: type[Transform]) -> Transform:
    """The first transform of ``env`` (searched through nested ``Compose``) that is a
    ``transform_type``, e.g. ``find_transform(make_env("cs"), MujocoRender).render()``.

    Raises ``LookupError`` naming the transforms present when there is none."""
    def walk(t):
        if isinstance(t, Compose):
            for child in t.transforms:
                yield from walk(child)
        else:
            yield t

    found = list(walk(env.transform))
    for t in found:
        if isinstance(t, transform_type):
            return t
    raise LookupError(f"no {transform_type.__name__} in this env's transforms: "
                      f"{[type(t).__name__ for t in found]}")
