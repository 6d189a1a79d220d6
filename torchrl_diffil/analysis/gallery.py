"""Render a gallery PNG: a few frames of every environment at the paper's resolution.

Usage (the command line applies :func:`~torchrl_diffil.runtime.use_recipe_defaults`, so it
renders headless; from Python, set ``MUJOCO_GL`` before the env modules are imported)::

    python -m torchrl_diffil.analysis.gallery --out docs/gallery.png

Each row is one env: frames of a random-policy episode (uniform actions, seed 0) at evenly
spaced steps. For the locomotion bodies, whose random policy does not travel, the last two
columns place the agent at the start and at the far end of the stretch an expert covers in
200 steps, to show the fixed camera keeps it in view for a whole episode.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from .plotting import figure_factory, save_figure

# the env modules import mujoco, which reads MUJOCO_GL once: they are imported inside the
# functions so that main() can apply use_recipe_defaults() first

#: distance (m) placed on the root x joint for the "far end" frame of the locomotion bodies.
FAR_X = {"cheetah": 8.0, "walker": 10.0, "hopper": 5.0}


def episode_frames(env_id: str, n_frames: int = 6, seed: int = 0, steps: int = 200) -> list[np.ndarray]:
    from ..envs import find_transform, make_env
    from ..transforms import MujocoRender

    env = make_env(env_id, seed=seed, episode=steps)
    torch.manual_seed(seed)
    td = env.rollout(steps, break_when_any_done=True)
    pix = td["pixels"]
    idx = np.linspace(0, len(pix) - 1, n_frames).round().astype(int)
    frames = [pix[i].permute(1, 2, 0).numpy() for i in idx]
    if env_id in FAR_X:
        backend = env.base_env.backend
        render = find_transform(env, MujocoRender)
        import mujoco

        for x in (0.0, FAR_X[env_id]):
            env.reset()
            backend.data.qpos[backend.model.joint("rootx").qposadr[0]] = x
            mujoco.mj_forward(backend.model, backend.data)
            frames.append(render.render().permute(1, 2, 0).numpy())
    env.close()
    return frames


def make_gallery(out: str | Path, n_frames: int = 6, seed: int = 0) -> Path:
    from ..envs import ENV_SPECS

    plt = figure_factory()

    rows = {e: episode_frames(e, n_frames, seed) for e in ENV_SPECS}
    ncols = max(len(f) for f in rows.values())
    fig, axes = plt.subplots(len(rows), ncols, figsize=(1.3 * ncols, 1.35 * len(rows)))
    for r, (env_id, frames) in enumerate(rows.items()):
        for c in range(ncols):
            ax = axes[r, c]
            ax.set_xticks([]), ax.set_yticks([])
            if c < len(frames):
                ax.imshow(frames[c], interpolation="nearest")
            else:
                ax.axis("off")
        s = ENV_SPECS[env_id]
        axes[r, 0].set_ylabel(f"{s.name}\n{s.image_size}px", fontsize=8)
    axes[0, 0].set_title("random-policy episode, evenly spaced steps →", loc="left", fontsize=8)
    axes[7, n_frames].set_title("agent at x=0 | far end", fontsize=7, loc="left")
    fig.suptitle("torchrl_diffil environments at the paper's resolutions (nearest-neighbour upscaled)", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, out)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="docs/gallery.png")
    p.add_argument("--frames", type=int, default=6)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    from ..runtime import use_recipe_defaults

    use_recipe_defaults()
    print(f"gallery written to {make_gallery(a.out, a.frames, a.seed)}")


if __name__ == "__main__":
    main()
