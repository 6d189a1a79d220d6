"""Cost of the model phase of each image-based method at a scenario's per-epoch settings.

    .venv/bin/python benchmarks/model_step_cost.py                       # cs-to-pend, all CNN methods
    .venv/bin/python benchmarks/model_step_cost.py --methods d3il --steps 5 --threads 1

Builds each method's learner from the recipe's config (``recipes/config``, ``budget=paper``,
``bf16=false`` unless ``--bf16``) and times ``--steps`` of its model steps on synthetic uint8
batches of the scenario's ``model_batch_size`` rows per buffer (the sizes a run samples; no
dataset or env is needed), after ``--warmup`` steps. The steps cycle through the method's own
schedule (DIFF-IL's generator every 5th step, D3IL's feature-model step on every step until it
freezes), so their mean times ``model_train_num`` give the epoch's model phase. Writes one JSON
(``--out``) and prints a table; the CPU and thread count are recorded with the numbers.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: the methods whose model phase is CNN work (GWIL and oracle_sac take no model steps)
CNN_METHODS = ("diffil", "tpil", "degail", "d3il")


def compose(scenario: str, method: str, bf16: bool, threads: int):
    """The recipe's validated run config for ``scenario`` / ``method`` at the paper budget."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf

    from torchrl_diffil.trainers.config import DIFFILRunConfig
    from torchrl_diffil.trainers.run import run_config

    ConfigStore.instance().store(name="diffil_schema", node=DIFFILRunConfig)
    with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base="1.3"):
        cfg = hydra_compose("diffil", overrides=[f"scenario={scenario}", f"method={method}", "budget=paper",
                                                 f"bf16={str(bf16).lower()}", f"threads_model={threads}"])
    return run_config(OmegaConf.to_container(cfg, resolve=True))


def synthetic_batch(n: int, image_size: int):
    """``n`` rows of each buffer with the keys every model step reads (uniform uint8 frames)."""
    import torch
    from tensordict import TensorDict

    from torchrl_diffil.objectives import BUFFER_NAMES
    from torchrl_diffil.transforms.pixels import SEQ_LEN

    def rows():
        return TensorDict(pixels_seq=torch.randint(0, 256, (n, SEQ_LEN, 3, image_size, image_size), dtype=torch.uint8),
                          step_count=torch.randint(0, 1000, (n, 1)), episode_length=torch.full((n, 1), 1000),
                          batch_size=[n])
    return TensorDict({name: rows() for name in BUFFER_NAMES}, batch_size=[])


def time_method(scenario: str, method: str, steps: int, warmup: int, bf16: bool, threads: int) -> dict:
    import torch

    from torchrl_diffil.trainers.imitation import run_image_size
    from torchrl_diffil.trainers.learners import learner_class

    torch.manual_seed(0)
    cfg = compose(scenario, method, bf16, threads)
    image_size = run_image_size(cfg)
    autocast = lambda: torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16)  # noqa: E731
    learner = learner_class(method)(cfg, image_size, torch.device("cpu"), autocast=autocast)
    learner.train()
    n = cfg.scenario.model_batch_size
    batches = [synthetic_batch(n, image_size) for _ in range(2)]
    durations = []
    for k in range(1, warmup + steps + 1):
        t = time.perf_counter()
        learner.model_step(batches[k % 2], k, lambda losses, where: True)
        if k > warmup:
            durations.append(time.perf_counter() - t)
    mean = sum(durations) / len(durations)
    return {"method": method, "scenario": scenario, "model_batch_size": n, "image_size": image_size,
            "steps_timed": steps, "step_s_mean": mean, "step_s_min": min(durations), "step_s_max": max(durations),
            "model_train_num": cfg.scenario.model_train_num,
            "model_phase_s_per_epoch": mean * cfg.scenario.model_train_num}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="cs-to-pend")
    p.add_argument("--methods", nargs="+", default=list(CNN_METHODS), choices=CNN_METHODS)
    p.add_argument("--steps", type=int, default=10, help="timed model steps per method (a multiple of 5 "
                                                          "covers DIFF-IL's critic/generator cycle)")
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--bf16", action="store_true", help="bf16 autocast (fast only on CPUs with bf16 kernels)")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "model_step_cost.json")
    a = p.parse_args()
    if a.steps < 1 or a.warmup < 0 or a.threads < 1:
        p.error("--steps and --threads must be >= 1, --warmup >= 0")

    from torchrl_diffil.runtime import machine_info, use_recipe_defaults

    use_recipe_defaults()
    import torch

    torch.set_num_threads(a.threads)
    load_before = os.getloadavg()[0]  # other work on the machine inflates every time measured
    rows = []
    for method in a.methods:
        rows.append(time_method(a.scenario, method, a.steps, a.warmup, a.bf16, a.threads))
        r = rows[-1]
        print(f"{method:8s} {r['step_s_mean']:.3f} s/step (min {r['step_s_min']:.3f}, max {r['step_s_max']:.3f}) "
              f"-> model phase {r['model_phase_s_per_epoch']:.0f} s/epoch", flush=True)
    out = {"rows": rows, "threads": a.threads, "bf16": a.bf16, "torch": torch.__version__,
           "machine": machine_info(),
           "load_average_1min": {"before": load_before, "after": os.getloadavg()[0]},
           "note": "synthetic batches; the load average says what else ran beside (docs/measurements.md)"}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=2))
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
