"""What does a D3IL run's reward discriminator tell apart: expert from non-expert behaviour, or
images translated from the source domain from real target images?

An evaluation-only check of a D3IL checkpoint (nothing trains). Its reward discriminator ``D``
(phase 2's, on the frozen pre-trained ``E_b^T``) scores the mean ``D`` (sigmoid of its logit) on
the same number of sequences from each of five groups:

* ``translated_source_expert``: ``E_b^T(G_T(E_d^T(B^TR), E_b^S(B^SE)))``, the rows it was trained
  to call expert;
* ``translated_source_random``: the same translation of the source *random* sequences
  ``B^SR``, never an expert row: a ``D`` near the translated expert's says ``D`` reads
  "translated", not "expert";
* ``target_expert``: the target task's own expert sequences (never trained on);
* ``target_random``: ``B^TR``;
* ``target_learner``: the newest rows of the checkpoint's ``B^TL``.

    .venv/bin/python benchmarks/d3il_reward_inputs.py runs/learning/pend-to-cs/d3il_pretrain/seed0 \
        --name pend-to-cs_d3il_pretrain_s0

Writes ``benchmarks/results/study/d3il_reward_inputs_<name>.json``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from torchrl_diffil.runtime import use_recipe_defaults  # noqa: E402

use_recipe_defaults()  # before the env modules import mujoco


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dir")
    p.add_argument("--name", required=True, help="result name: benchmarks/results/study/d3il_reward_inputs_<name>.json")
    p.add_argument("--rows", type=int, default=512, help="sequences scored per group (default 512)")
    p.add_argument("--expert-steps", type=int, default=None,
                   help="target expert dataset size (default: the run's budget.health_expert_steps, cached by its health checks)")
    p.add_argument("--seed", type=int, default=0, help="seed of the rows drawn")
    p.add_argument("--out", default=None, help="result path (default: the study result of --name)")
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args(argv)
    import torch
    from tensordict import TensorDict

    from torchrl_diffil.analysis.runs import read_run_config
    from torchrl_diffil.data import FrameBuffer, frame_replay_buffer
    from torchrl_diffil.objectives import METHODS
    from torchrl_diffil.trainers.imitation import load_static_datasets, run_image_size
    from torchrl_diffil.trainers.learners.d3il import build_d3il
    from torchrl_diffil.trainers.run import check_render_revisions

    torch.set_num_threads(a.threads)
    cfg = read_run_config(a.run_dir)
    if METHODS[cfg.method].learner != "d3il":
        raise SystemExit(f"{a.run_dir} is a {cfg.method} run; this check reads a D3IL reward discriminator")
    check_render_revisions(cfg, Path(a.run_dir), purpose="be checked")  # its B^TL beside re-rendered datasets
    ck = torch.load(Path(a.run_dir) / "checkpoint.pt", map_location="cpu", weights_only=True, mmap=True)
    models, loss = build_d3il(cfg, run_image_size(cfg))
    models.load_state_dict(ck["models"])
    models.eval()
    data = load_static_datasets(cfg, progress=False)
    size = cfg.budget.health_expert_steps if a.expert_steps is None else a.expert_steps
    data["target_expert"] = load_static_datasets(cfg, names=("target_expert",), size=size, progress=False)["target_expert"]
    tl = FrameBuffer(capacity=int(ck["target_learner"]["capacity"]))
    tl.load_state_dict(ck["target_learner"])
    g = torch.Generator().manual_seed(a.seed)
    views = {n: frame_replay_buffer(b, keys=("pixels_seq",), generator=g) for n, b in data.items()}

    def draw(name):
        return views[name].sample(a.rows)["pixels_seq"]

    enc, disc = models.behaviour_encoder("target"), models.reward_discriminator
    with torch.no_grad():
        def d_mean(z):
            return float(torch.sigmoid(disc(z.float())).mean())

        tr = draw("target_random")
        out = {}
        for group, src in (("translated_source_expert", "source_expert"), ("translated_source_random", "source_random")):
            batch = TensorDict({"source_expert": {"pixels_seq": draw(src)}, "target_random": {"pixels_seq": tr},
                                "target_learner": {"pixels_seq": tr}}, batch_size=[])
            out[group] = d_mean(loss.reward_features(batch, target_random_share=1.0)[0])
        out["target_expert"] = d_mean(enc(draw("target_expert")).flatten(1))
        out["target_random"] = d_mean(enc(tr).flatten(1))
        newest = tl.gather(tl.newest_rows(a.rows), keys=("pixels_seq",))["pixels_seq"]
        out["target_learner"] = d_mean(enc(newest).flatten(1))
    result = {"run_dir": a.run_dir, "scenario": cfg.scenario.id, "seed": cfg.seed, "epoch": int(ck["epoch"]),
              "rows_per_group": a.rows, "mean_D": out}
    path = Path(a.out) if a.out else ROOT / "benchmarks" / "results" / "study" / f"d3il_reward_inputs_{a.name}.json"
    path.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
