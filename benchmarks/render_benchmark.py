"""Rendered env steps/s for every env: our TorchRL pipeline vs a raw loop vs the default path.

Three numbers per env, measured in the same run, one process, random uniform actions (the
first two in alternating blocks of 100 steps, so that both see the same machine drift):

* ``torchrl_env``: ``make_env(env_id)`` stepped through TorchRL (``env.rollout`` with a
  uniform random policy, auto-resets included, as the dataset collection runs it): physics + ``MujocoRender`` + ``CatFrames`` + StepCounter + TensorDict work.
* ``raw_loop``: the same back-end physics step + a persistent ``mujoco.Renderer`` with the
  same flags (shadows/reflections/skybox off), numpy only: the ceiling of what we can reach.
* ``default_render``: the same physics with the stock render path: dm_control's
  ``physics.render`` for the DMC envs, a ``mujoco.Renderer`` with the model's default flags
  (shadows, reflections, skybox on) for the gymnasium / Reacher envs.

Usage: ``python benchmarks/render_benchmark.py [--steps 300] [--out benchmarks/results/render.json]``
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from torchrl_diffil.runtime import machine_info, use_recipe_defaults

use_recipe_defaults()  # MUJOCO_GL=egl, LP_NUM_THREADS=0, before mujoco is imported

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from torchrl_diffil.envs import ENV_SPECS, make_backend, make_env  # noqa: E402
from torchrl_diffil.envs.backends import DMCBackend  # noqa: E402
from torchrl_diffil.modules.sac import make_random_policy  # noqa: E402


def _raw_stepper(env_id: str, flags_off: bool):
    """A function running ``n`` raw steps (physics + persistent renderer, numpy only)."""
    backend = make_backend(env_id)
    size = ENV_SPECS[env_id].image_size
    rng = np.random.default_rng(0)
    backend.reset(0)
    if not flags_off and isinstance(backend, DMCBackend):
        physics = backend.physics
        render = lambda: physics.render(size, size, camera_id=0)  # noqa: E731
    else:
        renderer = mujoco.Renderer(backend.model, size, size)
        if flags_off:
            for f in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX):
                renderer.scene.flags[f] = False
        cam = backend.camera.make(backend.model)

        def render():
            renderer.update_scene(backend.data, camera=cam)
            return renderer.render()

    render()
    count = [0]

    def run(n: int) -> None:
        for _ in range(n):
            a = rng.uniform(backend.action_low, backend.action_high)
            try:
                _, _, term = backend.step(a)
            except Exception:
                term = True
            count[0] += 1
            if term or count[0] % ENV_SPECS[env_id].random_episode_length == 0:
                backend.reset(count[0])
            render()

    return run


def _torchrl_stepper(env_id: str):
    """A function running ``n`` steps of ``make_env(env_id)`` through TorchRL (auto-resets)."""
    env = make_env(env_id, seed=0, episode="random")
    policy = make_random_policy(env.action_spec)
    env.rollout(3, policy)

    def run(n: int) -> None:
        env.rollout(n, policy, break_when_any_done=False)  # auto-resets, as collectors do

    run.close = env.close
    return run


def _rate(run, steps: int) -> float:
    t0 = time.perf_counter()
    run(steps)
    return steps / (time.perf_counter() - t0)


def _raw_loop(env_id: str, steps: int, flags_off: bool) -> float:
    return _rate(_raw_stepper(env_id, flags_off), steps)


def interleaved_rates(env_id: str, steps: int, block: int = 100) -> tuple[float, float]:
    """(TorchRL, raw) steps/s measured in alternating blocks of ``block`` steps (software
    rendering on a shared VM drifts over seconds; alternating exposes both to the same drift,
    docs/measurements.md)."""
    from _timing import interleaved_rates as _interleaved

    trl, raw = _torchrl_stepper(env_id), _raw_stepper(env_id, flags_off=True)
    rates = _interleaved({"torchrl": trl, "raw": raw}, steps, block)
    trl.close()
    return rates["torchrl"], rates["raw"]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--default-steps", type=int, default=100)
    p.add_argument("--out", default="benchmarks/results/render.json")
    p.add_argument("--envs", nargs="*", default=list(ENV_SPECS))
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    rows = {}
    print(f"{'env':8s} {'px':>3s} {'torchrl env':>12s} {'raw loop':>9s} {'ratio':>6s} {'default':>8s}  (steps/s)")
    for env_id in a.envs:
        r = {
            "image_size": ENV_SPECS[env_id].image_size,
            **dict(zip(("torchrl_env", "raw_loop"), interleaved_rates(env_id, a.steps))),
            "default_render": _raw_loop(env_id, a.default_steps, flags_off=False),
        }
        r["ratio_to_raw"] = r["torchrl_env"] / r["raw_loop"]
        rows[env_id] = r
        print(f"{env_id:8s} {r['image_size']:3d} {r['torchrl_env']:12.0f} {r['raw_loop']:9.0f} "
              f"{r['ratio_to_raw']:6.2f} {r['default_render']:8.0f}", flush=True)
    out = {
        "machine": {**machine_info(), "threads": torch.get_num_threads(), "torch": torch.__version__,
                    "mujoco": mujoco.__version__},
        "steps": a.steps, "target_ratio": 0.8, "envs": rows,
        "min_ratio": min(r["ratio_to_raw"] for r in rows.values()),
    }
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=2))
    print(f"written {a.out}")


if __name__ == "__main__":
    main()
