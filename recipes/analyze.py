"""The paper's analysis figures for one trained run, from its checkpoint.

    python recipes/analyze.py runs/diffil/cs-to-pend/diffil/seed0                 # all three
    python recipes/analyze.py <run_dir> --figures tsne --n-per-buffer 500 --out docs/learning/analysis/<name>
    python recipes/analyze.py <run_dir> --tl-episode rollout                      # roll the actor out
    python recipes/analyze.py <run_dir> --result benchmarks/results/runs/<name>.json   # numbers into its result

Writes into ``--out`` (default ``<run_dir>/analysis``):

* ``tsne.png`` — paper Fig. 1: t-SNE of 4-frame sequence features and of per-frame features of
  SE, SR, TR and TL rows;
* ``image_mapping.png`` — paper Fig. 2 / 7: frames of a target-learner episode over time, the
  source-expert frame with the nearest feature above each, a target-random episode below;
* ``reward_analysis.png`` — paper Fig. 7 / Appendix D: frame label, sequence label and reward
  along a TL and a TR episode, with the true target reward for reference;
* ``analysis.json`` — the numbers behind them (with ``--result``, also stored in the run's
  result JSON, where ``recipes/results.py summarize`` keeps them).

See :mod:`torchrl_diffil.analysis.episodes` (which TL episode) and
:mod:`torchrl_diffil.analysis.features` (features, labels, rewards, indices) for the conventions.
The t-SNE needs scikit-learn: ``pip install "torchrl_diffil[analysis]"``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a clone without install

from torchrl_diffil.runtime import use_recipe_defaults  # noqa: E402

use_recipe_defaults()  # headless rendering (datasets rebuilt elsewhere, actor rollouts), before mujoco is imported

FIGURES = ("tsne", "mapping", "reward")


def main(argv=None) -> dict:
    from torchrl_diffil.analysis.episodes import TL_EPISODE_MODES

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument("run_dir", help="a run directory written by recipes/diffil.py")
    p.add_argument("--out", default=None, help="output directory (default: <run_dir>/analysis)")
    p.add_argument("--figures", nargs="*", default=list(FIGURES), choices=FIGURES)
    p.add_argument("--checkpoint", default=None, help="default: <run_dir>/checkpoint.pt")
    p.add_argument("--data-dir", default=None, help="dataset cache (default: the run's data_dir)")
    p.add_argument("--n-per-buffer", type=int, default=400, help="t-SNE rows per buffer (default 400)")
    p.add_argument("--perplexity", type=float, default=30.0)
    p.add_argument("--tsne-iters", type=int, default=1000)
    p.add_argument("--frames", type=int, default=8, help="frames of the image mapping (default 8)")
    p.add_argument("--tl-episode", default="auto", choices=TL_EPISODE_MODES,
                   help="auto: newest complete learner episode in B^TL, else a rollout of the actor")
    p.add_argument("--rollout-steps", type=int, default=None, help="rollout length (default: episode length)")
    p.add_argument("--seed", type=int, default=0, help="seed of the t-SNE rows and initialisation")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument("--result", type=Path, default=None, metavar="JSON",
                   help="also store the numbers under 'analysis' in this run's result JSON (recipes/results.py)")
    a = p.parse_args(argv)
    import torch

    torch.set_num_threads(a.threads)
    from torchrl_diffil.analysis import figures as F
    from torchrl_diffil.analysis.common import json_safe
    from torchrl_diffil.analysis.episodes import learner_episode
    from torchrl_diffil.analysis.learning import attach_analysis
    from torchrl_diffil.analysis.runs import load_run
    from torchrl_diffil.analysis.tsne import require_sklearn
    from torchrl_diffil.trainers.config import ConfigError

    if "tsne" in a.figures:
        try:
            require_sklearn()
        except ImportError as err:  # say so before minutes of loading
            p.error(str(err))
    out = Path(a.out) if a.out else Path(a.run_dir) / "analysis"
    t0 = time.time()
    try:
        run = load_run(a.run_dir, checkpoint=a.checkpoint, data_dir=a.data_dir, progress=True)
    except (FileNotFoundError, ConfigError) as err:  # not a run directory, no checkpoint yet, a bad config
        p.exit(2, f"error: {err}\n")
    print(f"loaded {run.title} in {time.time() - t0:.1f} s")
    result = {"run": run.title, "run_dir": str(run.run_dir), "epoch": run.epoch, "env_steps": run.env_steps}
    episode = None
    if {"mapping", "reward"} & set(a.figures):
        episode = learner_episode(run, a.tl_episode, a.rollout_steps)
        print(f"TL episode: {episode.description}, {len(episode)} transitions")
    jobs = {
        "tsne": lambda: F.plot_tsne(run, out / "tsne.png", n_per_buffer=a.n_per_buffer,
                                    perplexity=a.perplexity, n_iter=a.tsne_iters, seed=a.seed),
        "mapping": lambda: F.plot_image_mapping(run, out / "image_mapping.png", n_frames=a.frames, episode=episode),
        "reward": lambda: F.plot_reward_analysis(run, out / "reward_analysis.png", episode=episode),
    }
    names = {"tsne": "tsne.png", "mapping": "image_mapping.png", "reward": "reward_analysis.png"}
    for fig in a.figures:
        t = time.time()
        result[fig] = jobs[fig]()
        print(f"{out / names[fig]} ({time.time() - t:.1f} s)")
    out.mkdir(parents=True, exist_ok=True)
    (out / "analysis.json").write_text(json.dumps(json_safe(result), indent=2))
    print(f"numbers: {out / 'analysis.json'}")
    if a.result:
        try:
            attach_analysis(a.result, {**json_safe(result), "figures": str(out)}, scenario=run.scenario,
                            method=run.method, seed=run.cfg.seed, eval_returns=run.eval_returns)
        except (FileNotFoundError, ValueError) as err:
            p.exit(2, f"error: {err}\n")
        print(f"stored under 'analysis' in {a.result}")
    return result


if __name__ == "__main__":
    main()
