"""Measure an expert against a random policy and install it under torchrl_diffil/experts/.

    python recipes/install_expert.py --env cs --from runs/expert/cs      # a trained SAC expert
    python recipes/install_expert.py --env pend --scripted               # the scripted swing-up
    python recipes/install_expert.py --env acrobot --random-only         # a target without an expert: its random return
    python recipes/install_expert.py --table                             # README table of shipped experts

Writes ``torchrl_diffil/experts/<env>.json`` (kind, training record, mean/std return of 10
deterministic episodes next to a uniform random policy's, on the expert episode length) and,
for SAC, copies the actor weights to ``<env>.pt``. An installed expert that scored higher is
kept unless ``--replace`` (datasets and runs built on it would otherwise change under a user).
``--random-only`` measures the random policy alone, for a target env that ships no expert, into
``torchrl_diffil/experts/random/<env>.json`` (a result's "learned" bar and its curve's line).
"""
from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from torchrl_diffil.runtime import use_recipe_defaults

use_recipe_defaults()  # MUJOCO_GL=egl, LP_NUM_THREADS=0, before mujoco is imported

import torch  # noqa: E402

from torchrl_diffil.data.experts import (EXPERTS_DIR, RANDOM_REFERENCES, PendulumSwingUp, expert_info,  # noqa: E402
                                         load_expert_actor)
from torchrl_diffil.envs import ENV_SPECS, check_env_id, make_env  # noqa: E402
from torchrl_diffil.trainers.common import evaluate_policy  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--from", dest="run_dir", help="output dir of recipes/train_expert.py")
    src.add_argument("--scripted", action="store_true")
    src.add_argument("--random-only", action="store_true",
                     help="measure only a random policy, for a target env that ships no expert")
    src.add_argument("--table", action="store_true", help="print the markdown table of the shipped experts")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=12345)
    p.add_argument("--replace", action="store_true", help="install even over an installed expert that scored higher")
    a = p.parse_args(argv)
    if a.table:
        from torchrl_diffil.analysis.paper import expert_table

        print(expert_table())
        return
    if a.env is None:
        p.error("--env is required to install an expert")
    env_id = check_env_id(a.env)
    H = ENV_SPECS[env_id].expert_episode_length
    EXPERTS_DIR.mkdir(parents=True, exist_ok=True)
    if a.random_only:
        install_random_reference(env_id, a.episodes, a.seed)
        return
    if a.scripted:
        from tensordict.nn import TensorDictModule

        if env_id != "pend":
            raise SystemExit(f"no scripted controller for {env_id!r} (only 'pend')")
        ctrl = PendulumSwingUp()
        policy = TensorDictModule(ctrl, in_keys=["observation"], out_keys=["action"])
        record = {"kind": "scripted", "controller": "PendulumSwingUp", "controller_env": env_id,
                  "params": {"kp": ctrl.kp, "kd": ctrl.kd, "threshold": ctrl.threshold, "g": ctrl.g},
                  "why": "torchrl SAC on DMC pendulum swingup returned 0 at every check up to 80K env steps "
                         "on this CPU (sparse reward); the scripted controller clearly solves the task."}
    else:
        run = Path(a.run_dir)
        policy = load_expert_actor(env_id, run / "actor.pt")
        training = json.loads((run / "training.json").read_text())
        record = {"kind": "sac", "training": {k: training[k] for k in ("steps", "updates", "wall_time_s", "history")},
                  "config": training["config"]}
    env = make_env(env_id, from_pixels=False, seed=a.seed, episode="expert")
    torch.manual_seed(a.seed)
    expert = torch.tensor(evaluate_policy(env, policy, a.episodes, H))
    rand = torch.tensor(evaluate_policy(env, None, a.episodes, H))
    record.update({
        "env_id": env_id, "eval_episodes": a.episodes, "episode_length": H, "eval_seed": a.seed,
        "expert_return_mean": expert.mean().item(), "expert_return_std": expert.std().item(),
        "random_return_mean": rand.mean().item(), "random_return_std": rand.std().item(),
    })
    installed = EXPERTS_DIR / f"{env_id}.json"
    if installed.exists() and not a.replace:
        before = json.loads(installed.read_text()).get("expert_return_mean")
        if before is not None and before > expert.mean().item():
            raise SystemExit(f"{env_id}: the installed expert scored {before:.1f}, this one {expert.mean():.1f} "
                             f"(on {a.episodes} episodes); {installed} is left as it is (--replace installs it anyway)")
    if not a.scripted:
        shutil.copyfile(run / "actor.pt", EXPERTS_DIR / f"{env_id}.pt")
    (EXPERTS_DIR / f"{env_id}.json").write_text(json.dumps(record, indent=2))
    print(f"{env_id}: expert {expert.mean():.1f} ± {expert.std():.1f}, random {rand.mean():.1f} ± {rand.std():.1f} "
          f"-> {EXPERTS_DIR / (env_id + '.json')}")


def install_random_reference(env_id: str, episodes: int, seed: int) -> dict:
    """Measure a uniform random policy on ``env_id`` (``episodes`` episodes of the expert
    episode length, as an expert's record does) and store it as
    ``RANDOM_REFERENCES/<env_id>.json``; refused when an expert is found, whose record holds its random return."""
    try:
        expert_info(env_id)
    except FileNotFoundError:
        pass
    else:
        raise SystemExit(f"{env_id}: an expert is found for it, and its record holds the random policy's return "
                         f"(reinstall the expert to measure it again)")
    H = ENV_SPECS[env_id].expert_episode_length
    env = make_env(env_id, from_pixels=False, seed=seed, episode="expert")
    torch.manual_seed(seed)
    rand = torch.tensor(evaluate_policy(env, None, episodes, H))
    entry = {"env_id": env_id, "eval_episodes": episodes, "episode_length": H, "eval_seed": seed,
             "random_return_mean": rand.mean().item(), "random_return_std": rand.std().item()}
    RANDOM_REFERENCES.mkdir(parents=True, exist_ok=True)
    (RANDOM_REFERENCES / f"{env_id}.json").write_text(json.dumps(entry, indent=2) + "\n")
    print(f"{env_id}: random {rand.mean():.1f} ± {rand.std():.1f} over {episodes} episodes of {H} steps "
          f"-> {RANDOM_REFERENCES / (env_id + '.json')}")
    return entry


if __name__ == "__main__":
    main()
