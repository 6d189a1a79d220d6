"""Throughput of the pieces of the DIFF-IL loop on this machine: one run, one table, one JSON.

    .venv/bin/python benchmarks/throughput.py [--quick] [--out benchmarks/results/throughput.json]

The epoch a run pays, with every phase, is ``benchmarks/epoch_cost.py``'s. This script
measures, in the same process and run:

1. ``env``: rendered target-env steps/s through TorchRL vs a raw persistent-renderer loop.
2. ``relabel``: relabelling a 50K B^TL from per-frame features encoded once vs re-encoding
   each sampled SAC batch's sequences (1,000 batches of 256), and that both give the same
   rewards.
3. ``sac``: torchrl ``SACLoss`` update vs a minimal plain-PyTorch update of the same networks
   and batch.
4. ``rss``: peak resident memory of a process holding the four 50K pendulum-family buffers.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from torchrl_diffil.runtime import machine_info, use_recipe_defaults  # noqa: E402

use_recipe_defaults()  # MUJOCO_GL=egl, LP_NUM_THREADS=0, before mujoco is imported
import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402


def bench_env(steps: int) -> dict:
    from render_benchmark import interleaved_rates

    t, r = interleaved_rates("cs", steps)
    return {"env": "cs", "torchrl_env_steps_per_s": t, "raw_loop_steps_per_s": r, "ratio": t / r,
            "method": "alternating blocks of 100 steps, same process"}


def bench_relabel(n: int, rl_steps: int, batch: int) -> dict:
    from torchrl_diffil.data import FrameBuffer, relabel_frame_buffer
    from torchrl_diffil.modules import make_diffil_models
    from torchrl_diffil.transforms import DIFFILReward

    g = torch.Generator().manual_seed(0)
    H = 1000
    step = (torch.arange(n) % H).reshape(-1, 1)
    pix = torch.randint(0, 256, (n, 3, 32, 32), dtype=torch.uint8, generator=g)
    nxt = torch.roll(pix, -1, 0)
    f = lambda *s: torch.zeros(n, *s)  # noqa: E731
    rows = TensorDict({"pixels": pix, "next_pixels": nxt, "observation": f(5), "next_observation": f(5),
                       "action": f(1), "reward": f(1), "terminated": torch.zeros(n, 1, dtype=torch.bool),
                       "truncated": (step == H - 1), "done": (step == H - 1), "step_count": step,
                       "episode_length": torch.full((n, 1), H)}, [n])
    buf = FrameBuffer(data=rows)
    models = make_diffil_models(32, channels_last=True).eval()
    reward = DIFFILReward(models)
    t0 = time.perf_counter()
    bulk = relabel_frame_buffer(buf, reward)
    t_bulk = time.perf_counter() - t0
    # per-batch path: the reward transform on each sampled batch (sequences re-encoded)
    k = max(5, rl_steps // 50)
    t0 = time.perf_counter()
    err = 0.0
    for _ in range(k):
        idx = buf.sample_indices(batch, g)
        r = reward(buf.gather(idx))["next", "reward"]
        err = max(err, float((r - bulk[idx]).abs().max()))
    t_batch = (time.perf_counter() - t0) / k * rl_steps
    return {"buffer": n, "bulk_s": t_bulk, "per_batch_s_for_epoch": t_batch, "speedup": t_batch / t_bulk,
            "max_abs_reward_diff": err, "batches_timed": k, "rl_steps": rl_steps, "batch": batch}


def _plain_sac(obs_dim, act_dim, batch):
    """A minimal plain-PyTorch SAC update of the same 256x256 networks (the reference).

    Returns ``run(n)``, which performs ``n`` updates.
    """
    import torch.nn as nn

    from torchrl_diffil.trainers.common import adam
    import torch.nn.functional as F

    def mlp(i, o):
        return nn.Sequential(nn.Linear(i, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, o))

    actor, q1, q2 = mlp(obs_dim, 2 * act_dim), mlp(obs_dim + act_dim, 1), mlp(obs_dim + act_dim, 1)
    q1t, q2t = mlp(obs_dim + act_dim, 1), mlp(obs_dim + act_dim, 1)
    q1t.load_state_dict(q1.state_dict()), q2t.load_state_dict(q2.state_dict())
    log_alpha = torch.zeros((), requires_grad=True)
    # the same optimizer as the library's SAC (fused Adam), so only the loss machinery differs
    opt = adam([*actor.parameters(), *q1.parameters(), *q2.parameters(), log_alpha], 3e-4)
    target_entropy = -act_dim

    def sample(o):
        mu, s = actor(o).chunk(2, -1)
        std = F.softplus(s) + 1e-4
        u = mu + std * torch.randn_like(mu)
        a = torch.tanh(u)
        logp = (torch.distributions.Normal(mu, std).log_prob(u) - torch.log(1 - a.pow(2) + 1e-6)).sum(-1, keepdim=True)
        return a, logp

    o, a, r, o2 = torch.randn(batch, obs_dim), torch.rand(batch, act_dim) * 2 - 1, torch.randn(batch, 1), torch.randn(batch, obs_dim)
    d = torch.zeros(batch, 1)

    def run(steps: int) -> None:
        for _ in range(steps):
            alpha = log_alpha.exp()
            with torch.no_grad():
                a2, lp2 = sample(o2)
                x2 = torch.cat([o2, a2], -1)
                y = r + 0.99 * (1 - d) * (torch.min(q1t(x2), q2t(x2)) - alpha * lp2)
            x = torch.cat([o, a], -1)
            lq = 0.5 * ((q1(x) - y) ** 2).mean() + 0.5 * ((q2(x) - y) ** 2).mean()
            an, lp = sample(o)
            xn = torch.cat([o, an], -1)
            la = (alpha.detach() * lp - torch.min(q1(xn), q2(xn))).mean()
            lal = -(log_alpha * (lp.detach() + target_entropy)).mean()
            opt.zero_grad()
            (lq + la + lal).backward()
            opt.step()
            with torch.no_grad():
                for net, tgt in ((q1, q1t), (q2, q2t)):
                    for p, pt in zip(net.parameters(), tgt.parameters()):
                        pt.lerp_(p, 0.005)

    return run


def _torchrl_sac(obs_dim: int, act_dim: int, batch: int, vmap: bool):
    """The library's torchrl SAC update (``make_sac_loss``); returns ``run(n)``."""
    from torchrl.data import Bounded

    from torchrl_diffil.modules.sac import make_sac_actor, make_sac_critic, make_sac_loss
    from torchrl_diffil.trainers.common import adam

    spec = Bounded(-torch.ones(act_dim), torch.ones(act_dim), (act_dim,))
    actor = make_sac_actor(obs_dim, spec)
    loss, upd = make_sac_loss(actor, make_sac_critic(obs_dim, act_dim), vmap=vmap)
    opt = adam(loss.parameters(), 3e-4)
    td = TensorDict({"observation": torch.randn(batch, obs_dim), "action": torch.rand(batch, act_dim) * 2 - 1,
                     "next": {"observation": torch.randn(batch, obs_dim), "reward": torch.randn(batch, 1),
                              "done": torch.zeros(batch, 1, dtype=torch.bool),
                              "terminated": torch.zeros(batch, 1, dtype=torch.bool)}}, [batch])

    def run(steps: int) -> None:
        for _ in range(steps):
            out = loss(td)
            opt.zero_grad()
            (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
            opt.step()
            upd.step()

    return run


def bench_sac(steps: int, block: int = 50) -> dict:
    """torchrl SACLoss (the library's settings: the twin Q-nets in a loop) vs plain PyTorch,
    same networks, batch and fused Adam; the ``vmap``-over-Q-nets variant for reference.

    The three run in alternating blocks of ``block`` updates after a warm-up, so that the
    machine's drift (docs/measurements.md) hits all three alike.
    """
    obs_dim, act_dim, batch = 17, 6, 256
    from _timing import interleaved_rates

    runs = {"torchrl": _torchrl_sac(obs_dim, act_dim, batch, vmap=False),
            "plain": _plain_sac(obs_dim, act_dim, batch),
            "torchrl_vmap": _torchrl_sac(obs_dim, act_dim, batch, vmap=True)}
    for run in runs.values():
        run(10)
    rate = interleaved_rates(runs, steps, block)
    return {"torchrl_updates_per_s": rate["torchrl"], "plain_updates_per_s": rate["plain"],
            "ratio": rate["torchrl"] / rate["plain"], "torchrl_vmap_updates_per_s": rate["torchrl_vmap"],
            "method": f"alternating blocks of {block} updates, same process"}


_RSS_CODE = """
import resource, sys, torch
from torchrl_diffil.runtime import use_recipe_defaults
use_recipe_defaults()
from torchrl_diffil.data import load_or_build_dataset, FrameBuffer, frame_replay_buffer
bufs = [load_or_build_dataset(e, p, size=50000, seed=0, image_size=32, progress=False)
        for e, p in (("cs", "expert"), ("cs", "random"), ("pend", "random"))]
tl = FrameBuffer(capacity=50000)
tl.extend(bufs[1].data[:50000].to_tensordict())
for b in bufs:
    rb = frame_replay_buffer(b, keys=("pixels_seq", "step_count", "episode_length"))
    for _ in range(50): rb.sample(128)
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
"""


def bench_rss() -> dict:
    out = subprocess.run([sys.executable, "-c", _RSS_CODE], capture_output=True, text=True, cwd=ROOT, timeout=1800)
    if out.returncode != 0:
        return {"error": out.stderr[-500:]}
    return {"peak_rss_mb": float(out.stdout.split()[-1]), "buffers": "cs expert, cs random, pend random (memmap) + B^TL 50K in RAM, 32 px"}


def markdown(res: dict) -> str:
    """The README's performance table from a throughput JSON."""
    rows = ["| measure | target | measured | met |", "| --- | --- | --- | --- |"]
    t = res.get("targets", {})

    def row(name, target, value, key):
        met = t.get(key)
        rows.append(f"| {name} | {target} | {value} | {'yes' if met else 'no' if met is not None else '—'} |")

    if "env" in res:
        e = res["env"]
        row("rendered env steps/s, TorchRL / raw loop (cs, 32 px)", "≥ 0.8",
            f"{e['torchrl_env_steps_per_s']:.0f} / {e['raw_loop_steps_per_s']:.0f} = {e['ratio']:.2f}", "env_ratio_ge_0.8")
    if "relabel" in res:
        r = res["relabel"]
        row("relabel 50K B^TL: per-batch re-encoding / bulk", "≥ 10x",
            f"{r['per_batch_s_for_epoch']:.0f} s / {r['bulk_s']:.1f} s = {r['speedup']:.0f}x "
            f"(max reward diff {r['max_abs_reward_diff']:.1e})", "relabel_speedup_ge_10")
    if "sac" in res:
        r = res["sac"]
        row("SAC updates/s, torchrl SACLoss / plain PyTorch", "≥ 0.7",
            f"{r['torchrl_updates_per_s']:.0f} / {r['plain_updates_per_s']:.0f} = {r['ratio']:.2f}", "sac_ratio_ge_0.7")
    if "rss" in res and "peak_rss_mb" in res["rss"]:
        row("peak RSS, four 50K pendulum-family buffers", "≤ 4 GB", f"{res['rss']['peak_rss_mb'] / 1024:.2f} GB", "rss_le_4gb")
    return "\n".join(rows)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(ROOT / "benchmarks/results/throughput.json"))
    p.add_argument("--quick", action="store_true", help="fewer repetitions (a rough check)")
    p.add_argument("--data-dir", default=None)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--skip", nargs="*", default=[], choices=["env", "relabel", "sac", "rss"])
    p.add_argument("--table", action="store_true", help="print the markdown table of an existing --out JSON")
    a = p.parse_args()
    if a.table:
        print(markdown(json.loads(Path(a.out).read_text())))
        return
    res = {"machine": {**machine_info(), "cpus_usable": len(os.sched_getaffinity(0)), "torch": torch.__version__}}
    q = a.quick
    if "sac" not in a.skip:
        torch.set_num_threads(1)
        res["sac"] = bench_sac(100 if q else 500)
        print("sac", res["sac"], flush=True)
    if "relabel" not in a.skip:
        torch.set_num_threads(a.threads)
        res["relabel"] = bench_relabel(50_000, 1000, 256)
        print("relabel", res["relabel"], flush=True)
    if "env" not in a.skip:
        torch.set_num_threads(1)
        res["env"] = bench_env(300 if q else 1000)
        print("env", res["env"], flush=True)
    if "rss" not in a.skip:
        res["rss"] = bench_rss()
        print("rss", res["rss"], flush=True)
    res["targets"] = {
        "env_ratio_ge_0.8": res["env"]["ratio"] >= 0.8 if "env" in res else None,
        "relabel_speedup_ge_10": res["relabel"]["speedup"] >= 10 if "relabel" in res else None,
        "sac_ratio_ge_0.7": res["sac"]["ratio"] >= 0.7 if "sac" in res else None,
        "rss_le_4gb": res["rss"].get("peak_rss_mb", 1e9) <= 4096 if "rss" in res else None,
    }
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=2))
    print(markdown(res))


if __name__ == "__main__":
    main()
