"""How much of a MuJoCo body each candidate view shows: the first measure of the MuJoCo issue's
view screen (the learned reward's correlation and the returns need DIFF-IL runs per view).

For each locomotion env, one 200-step episode of its shipped expert and one of a uniform random
policy are rolled out once; every state is then rendered at the paper's 64 px from each view with
MuJoCo's segmentation rendering (limbs thickened as the env renders them), and the agent's share
of the frame's pixels is counted (every geom of a body other than the world). Views:

* ``fixed``: today's fixed distant side camera (``envs/paper.py``);
* ``fixed_episode``: a fixed side camera just wide enough for the expert's whole episode
  (torso x range plus a body length), centred on it: closer than ``fixed`` only where the
  expert covers less ground than ``fixed`` spans;
* ``model``: the model's own side camera (dm_control's ``side`` in cheetah and walker, ``cam0``
  in hopper: mode ``trackcom``, a fixed offset from the centre of mass);
* ``track_<span>``: our side camera following the torso's x at a fixed height, ``span`` m wide.

    .venv/bin/python benchmarks/view_screen.py            # writes benchmarks/results/view_screen.json

Per env and view: the agent's mean / 5th-percentile share of the frame (expert and random), the
share of frames where it covers fewer than 20 pixels (half out of frame, or a speck), and the
mean height of its bounding box in pixels.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

ENVS = {"cheetah": ("side", 0.6), "walker": ("side", 0.9), "hopper": ("cam0", 0.7)}  # model camera, view height
TRACK_SPANS = (3.0, 4.5)
IMAGE = 64
MIN_PIXELS = 20


def rollout(backend, policy, steps: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(qpos, qvel)`` of every state of one episode (``policy(obs) -> action``)."""
    obs = backend.reset(seed)
    states = [(backend.data.qpos.copy(), backend.data.qvel.copy())]
    for _ in range(steps):
        obs, _, _ = backend.step(policy(obs))
        states.append((backend.data.qpos.copy(), backend.data.qvel.copy()))
    return states


def agent_pixels(backend, camera, states, radii) -> list[tuple[int, int]]:
    """Per state ``(pixels of the agent, its bounding-box height)`` in a 64 px segmentation render."""
    import mujoco

    from torchrl_diffil.transforms.pixels import tracked_body

    model, data = backend.model, backend.data
    renderer = mujoco.Renderer(model, IMAGE, IMAGE)
    renderer.enable_segmentation_rendering()
    cam = camera.make(model)
    body = tracked_body(camera, model)
    out = []
    for qpos, qvel in states:
        data.qpos[:], data.qvel[:] = qpos, qvel
        mujoco.mj_forward(model, data)
        if body is not None:
            cam.lookat[0] = camera.lookat[0] + float(data.xpos[body, 0])
        renderer.update_scene(data, camera=cam)
        for i in range(renderer.scene.ngeom):  # the env's rendering-only thickening
            g = renderer.scene.geoms[i]
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and g.objid in radii:
                g.size[0] = g.size[1] = radii[g.objid]
        seg = renderer.render()
        ids, types = seg[..., 0], seg[..., 1]
        geom = (types == mujoco.mjtObj.mjOBJ_GEOM) & (ids >= 0)
        agent = np.zeros_like(geom)
        agent[geom] = model.geom_bodyid[ids[geom]] != 0
        rows = np.flatnonzero(agent.any(1))
        out.append((int(agent.sum()), int(rows[-1] - rows[0] + 1) if rows.size else 0))
    renderer.close()
    return out


def summary(counts: list[tuple[int, int]]) -> dict:
    pix = np.array([c[0] for c in counts], dtype=float)
    height = np.array([c[1] for c in counts], dtype=float)
    return {"share_mean": float(pix.mean() / IMAGE**2), "share_p5": float(np.percentile(pix, 5) / IMAGE**2),
            "frames_under_min_pixels": float((pix < MIN_PIXELS).mean()), "bbox_height_px_mean": float(height.mean())}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", nargs="+", default=list(ENVS), choices=list(ENVS))
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "view_screen.json")
    a = p.parse_args()
    from torchrl_diffil.runtime import machine_info, use_recipe_defaults

    use_recipe_defaults()
    import torch
    from tensordict import TensorDict

    from torchrl_diffil.data.experts import load_expert
    from torchrl_diffil.envs.backends import Camera
    from torchrl_diffil.envs.paper import make_backend

    torch.set_num_threads(1)
    res = {"image_size": IMAGE, "steps": a.steps, "min_pixels": MIN_PIXELS, "machine": machine_info(), "envs": {}}
    for env_id in a.envs:
        backend = make_backend(env_id)
        expert = load_expert(env_id)
        rng = np.random.default_rng(0)

        def expert_policy(obs):
            with torch.no_grad():
                td = expert(TensorDict({"observation": torch.as_tensor(obs, dtype=torch.float32)}, []))
            return td["action"].numpy()

        def random_policy(obs):
            return rng.uniform(backend.action_low, backend.action_high)

        episodes = {"expert": rollout(backend, expert_policy, a.steps, seed=0),
                    "random": rollout(backend, random_policy, a.steps, seed=1)}
        torso = backend.model.body("torso").id
        xs = []
        for qpos, qvel in episodes["expert"]:
            backend.data.qpos[:], backend.data.qvel[:] = qpos, qvel
            import mujoco

            mujoco.mj_forward(backend.model, backend.data)
            xs.append(float(backend.data.xpos[torso, 0]))
        model_cam, z = ENVS[env_id]
        span = (max(xs) - min(xs)) + 1.5  # the torso's range plus a body length
        fixed = backend.camera
        views = {"fixed": fixed,
                 "fixed_episode": Camera(lookat=((max(xs) + min(xs)) / 2, 0.0, z), distance=span / 0.8284,
                                         azimuth=90.0, elevation=fixed.elevation),
                 "model": Camera(name=model_cam),
                 **{f"track_{s:g}m": Camera(lookat=(0.0, 0.0, z), distance=s / 0.8284, azimuth=90.0,
                                            elevation=fixed.elevation, track_body="torso") for s in TRACK_SPANS}}
        radii_spec = backend.visual_radii(backend.model) if callable(backend.visual_radii) else backend.visual_radii
        radii = {backend.model.geom(name).id: r for name, r in radii_spec.items()}
        row = {"expert_torso_x_range_m": [min(xs), max(xs)], "fixed_span_m": fixed.distance * 0.8284,
               "fixed_episode_span_m": span, "views": {}}
        for name, cam in views.items():
            row["views"][name] = {kind: summary(agent_pixels(backend, cam, states, radii))
                                  for kind, states in episodes.items()}
            print(env_id, name, json.dumps(row["views"][name]), flush=True)
        res["envs"][env_id] = row
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(res, indent=2))
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
