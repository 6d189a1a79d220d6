"""Analysis and reports: t-SNE, the multi-seed table and curves, the checkpoint figures."""
import importlib.util
import itertools
import json
import math
import statistics
import struct
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_diffil.analysis import report as R
from torchrl_diffil.analysis.tsne import conditional_probabilities, squared_distances, tsne
from torchrl_diffil.data import FrameBuffer

ROOT = Path(__file__).resolve().parents[1]
TINY = ["budget=smoke", "scenario=pend-to-cs", "scenario.model_train_num=5", "scenario.model_batch_size=8",
        "scenario.rl_train_num=10", "rl_batch_size=32", "progress=false", "threads_model=1", "logger=none"]


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    return struct.unpack(">II", head[16:24])


def _recipe(name):
    spec = importlib.util.spec_from_file_location(f"recipe_{name}", ROOT / "recipes" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _compose(overrides):
    from hydra import compose, initialize_config_dir
    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf

    from torchrl_diffil.trainers.config import DIFFILRunConfig

    ConfigStore.instance().store(name="diffil_schema", node=DIFFILRunConfig)
    with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base="1.3"):
        return OmegaConf.to_object(compose("diffil", overrides=overrides))


# ------------------------------------------------------------------------------------ t-SNE
def test_tsne_perplexity_calibration():
    x = torch.randn(60, 5, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    p, beta = conditional_probabilities(squared_distances(x), perplexity=10.0)
    entropy = -(p * torch.log(p.clamp_min(1e-300))).sum(1)
    assert torch.allclose(entropy, torch.full_like(entropy, math.log(10.0)), atol=1e-4)
    assert torch.allclose(p.sum(1), torch.ones(60, dtype=torch.float64))
    assert p.diagonal().abs().max() == 0 and (beta > 0).all()


def test_tsne_separates_clusters_and_is_seeded():
    g = torch.Generator().manual_seed(0)
    x = torch.cat([torch.randn(60, 10, generator=g), torch.randn(60, 10, generator=g) + 6.0])
    labels = torch.tensor([0] * 60 + [1] * 60)
    res = tsne(x, perplexity=15, n_iter=500, exaggeration_iter=150)
    d = squared_distances(res.embedding)
    d.fill_diagonal_(float("inf"))
    assert (labels[d.argmin(1)] == labels).all()  # every point's 2-D neighbour is in its cluster
    assert res.embedding.shape == (120, 2) and math.isfinite(res.kl_divergence)
    assert torch.equal(tsne(x, perplexity=15, n_iter=500, exaggeration_iter=150).embedding, res.embedding)
    a = tsne(x, n_iter=50, init="random", seed=1).embedding
    assert torch.equal(a, tsne(x, n_iter=50, init="random", seed=1).embedding)
    assert not torch.equal(a, tsne(x, n_iter=50, init="random", seed=2).embedding)


# ------------------------------------------------------------------------------------ report
def _write_metrics(path: Path, scenario, method, seed, returns, epochs_planned=None, per_epoch=2):
    """A metrics.json like recipes/diffil.py's: ``per_epoch`` eval episodes per epoch."""
    epochs = len(returns) // per_epoch
    history = [{"epoch": e + 1, "env_steps": 1000 * (e + 1),
                "eval/return": float(np.mean(returns[e * per_epoch:(e + 1) * per_epoch]))} for e in range(epochs)]
    m = {"scenario": scenario, "method": method, "seed": seed, "epochs_done": epochs,
         "epochs_planned": epochs_planned or epochs, "env_steps": 1000 * epochs, "wall_time_s": 1.0,
         "final_return_last10_mean": float(np.mean(returns[-10:])), "eval_returns": list(map(float, returns)),
         "history": history, "config": {"budget": {"name": "quick"}}}
    path.mkdir(parents=True, exist_ok=True)
    (path / "metrics.json").write_text(json.dumps(m))
    return m


def test_report_table_matches_hand_computation(tmp_path):
    rng = np.random.default_rng(0)
    runs = tmp_path / "runs"
    cs = {k: rng.uniform(0, 900, 12).round(3) for k in range(3)}  # 6 epochs x 2 eval episodes
    for k, r in cs.items():
        _write_metrics(runs / "cs-to-pend" / "diffil" / f"seed{k}", "cs-to-pend", "diffil", k, r)
    abl = rng.uniform(0, 100, 8).round(3)
    _write_metrics(runs / "cs-to-pend" / "nfl" / "seed0", "cs-to-pend", "no_frame_label", 0, abl, epochs_planned=6)
    wc = {k: rng.uniform(0, 900, 14).round(3) for k in range(2)}
    for k, r in wc.items():
        _write_metrics(runs / "walker-to-cheetah" / "diffil" / f"seed{k}", "walker-to-cheetah", "diffil", k, r)
    # a copy of seed 0 with fewer epochs elsewhere (counted once), and a file that is no run
    _write_metrics(tmp_path / "copy" / "seed0", "cs-to-pend", "diffil", 0, cs[0][:4])
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "metrics.json").write_text(json.dumps({"steps": 3}))

    out = tmp_path / "report"
    with pytest.warns(UserWarning) as caught:
        summary = R.write_report([runs, tmp_path / "copy", tmp_path / "other"], out)
    messages = " ".join(str(w.message) for w in caught)
    assert "found twice" in messages and "not a recipes/diffil.py metrics.json" in messages

    def hand(returns_by_seed, scale=1.0):
        vals = [statistics.fmean(r[-10:]) * scale for r in returns_by_seed.values()]
        return statistics.fmean(vals), statistics.pstdev(vals)

    m_cs, s_cs = hand(cs)
    m_wc, s_wc = hand(wc, 1 / 200)  # MuJoCo target: per step, H = 200
    table = (out / "table.md").read_text()
    rows = {line.split("|")[1].strip(): line for line in table.splitlines()[2:]}
    assert set(rows) == {"CS-to-Pend", "Walker-to-Cheetah †"}
    assert f"**{m_cs:.2f} ± {s_cs:.2f}** (n=3)" in rows["CS-to-Pend"]
    assert "803.50 ± 46.00" in rows["CS-to-Pend"] and "646.81 ± 127.35" in rows["CS-to-Pend"]  # paper
    assert f"**{statistics.fmean(abl[-10:]):.2f} ± 0.00** (n=1*)" in rows["CS-to-Pend"]  # incomplete run
    assert f"**{m_wc:.2f} ± {s_wc:.2f}** (n=2)" in rows["Walker-to-Cheetah †"]
    header = table.splitlines()[0]
    assert header.index("DIFF-IL (ours)") < header.index("DIFF-IL (paper)") < header.index("W/O F_label,f (ours)")
    cells = {(c["scenario"], c["method"]): c for c in summary["cells"]}
    assert cells["cs-to-pend", "diffil"]["mean"] == pytest.approx(m_cs, rel=1e-12)
    assert cells["cs-to-pend", "diffil"]["std"] == pytest.approx(s_cs, rel=1e-12)
    assert sorted(cells["cs-to-pend", "diffil"]["seeds"]) == [0, 1, 2]
    assert cells["walker-to-cheetah", "diffil"]["mean"] == pytest.approx(m_wc, rel=1e-12)
    assert json.loads((out / "summary.json").read_text())["cells"] == summary["cells"]
    for s in ("cs-to-pend", "walker-to-cheetah"):
        assert _png_size(out / "curves" / f"{s}.png") == R.CURVE_SIZE
        assert f"curves/{s}.png" in (out / "report.md").read_text()


def test_seed_band_over_seeds_of_different_lengths():
    a = {"scenario": "cs-to-pend", "history": [{"env_steps": s, "eval/return": v} for s, v in
                                              [(1000, 1.0), (2000, 3.0), (3000, 5.0)]]}
    b = {"scenario": "cs-to-pend", "history": [{"env_steps": s, "eval/return": v} for s, v in
                                              [(1000, 3.0), (2000, 7.0)]]}
    x, mean, std, n = R.seed_band([a, b])
    assert x.tolist() == [1000, 2000, 3000] and n.tolist() == [2, 2, 1]
    assert mean.tolist() == [2.0, 5.0, 5.0] and std.tolist() == [1.0, 2.0, 0.0]


def test_multirun_sweep_lands_in_distinct_out_dirs():
    """`-m seed=0,1 scenario=cs-to-pend,pend-to-cs`: each job's out_dir is interpolated from its
    own scenario/method/seed (the sweep dir's subdir only names hydra's empty job dirs)."""
    dirs = [_compose([f"seed={k}", f"scenario={s}"]).out_dir
            for k, s in itertools.product((0, 1), ("cs-to-pend", "pend-to-cs"))]
    assert dirs == [f"runs/diffil/{s}/diffil/seed{k}" for k, s in itertools.product((0, 1), ("cs-to-pend", "pend-to-cs"))]


# ------------------------------------------------------------------------------------ figures
def _rows(steps, done):
    n = len(steps)
    return TensorDict({
        "pixels": torch.zeros(n, 3, 8, 8, dtype=torch.uint8), "next_pixels": torch.zeros(n, 3, 8, 8, dtype=torch.uint8),
        "observation": torch.zeros(n, 2), "next_observation": torch.zeros(n, 2), "action": torch.zeros(n, 1),
        "reward": torch.zeros(n, 1), "terminated": torch.zeros(n, 1, dtype=torch.bool),
        "truncated": torch.tensor(done).reshape(n, 1), "done": torch.tensor(done).reshape(n, 1),
        "step_count": torch.tensor(steps).reshape(n, 1), "episode_length": torch.full((n, 1), 3),
    }, batch_size=[n])


def test_buffer_episodes_in_a_wrapped_fifo():
    from torchrl_diffil.analysis.figures import buffer_episodes, select_episode

    buf = FrameBuffer(capacity=8)
    steps = [0, 1, 2, 0, 1, 2, 0, 1, 2, 0, 1]
    done = [s == 2 for s in steps]
    buf.extend(_rows(steps[:6], done[:6]))
    buf.extend(_rows(steps[6:], done[6:]))  # 11 rows into 8: the oldest 3 are overwritten
    eps = buffer_episodes(buf)
    assert [e.rows.tolist() for e in eps] == [[3, 4, 5], [6, 7, 0], [1, 2]]  # time order across the wrap
    assert [e.complete for e in eps] == [True, True, False]
    assert select_episode(buf, "newest").rows.tolist() == [6, 7, 0]
    assert select_episode(buf, "newest", complete_only=False).rows.tolist() == [1, 2]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory, data_dir):
    """A real one-epoch run (the recipe's code path, in-process: ~15 s)."""
    from torchrl_diffil.trainers.run import run_diffil

    out = tmp_path_factory.mktemp("analysis") / "run"
    torch.set_num_threads(1)
    run_diffil(_compose([*TINY, f"out_dir={out}", f"data_dir={data_dir}"]))
    return out


def test_episode_labels_and_rewards_match_the_trainer(tiny_run):
    from torchrl_diffil.analysis import figures as F
    from torchrl_diffil.transforms import DIFFILReward

    run = F.load_run(tiny_run)
    assert run.models.training is False and run.scenario == "pend-to-cs" and run.epoch == 1
    buf = run.buffers["target_learner"]
    with pytest.warns(UserWarning, match="no complete learner episode"):
        ep = F.learner_episode(run, "buffer")
    assert len(ep) == 50  # the learner's 50 steps (smoke budget), not the random initial fill
    a = F.episode_analysis(run, ep)
    # the rewards SAC was trained on: the trainer's bulk relabelling of the whole B^TL
    reward = DIFFILReward(run.models)
    seq_idx, extra = buf.next_sequence_index()
    frames = torch.cat([buf.data["pixels"], buf.data["next_pixels"][extra]])
    expected = reward.rewards_from_features(reward.encode_frames(frames), seq_idx)[ep.rows].reshape(-1)
    np.testing.assert_allclose(a["reward"], expected.numpy(), rtol=1e-5, atol=1e-6)
    fl, sl = a["frame_label"], a["seq_label"]
    np.testing.assert_allclose(a["reward"], -np.log(1 - fl[1:] * sl[1:] + 1e-12), rtol=1e-4, atol=1e-6)
    assert len(fl) == len(sl) == len(ep) + 1 and ((fl >= 0) & (fl <= 1) & (sl >= 0) & (sl <= 1)).all()


def test_analyze_writes_the_three_figures(tiny_run, tmp_path):
    from torchrl_diffil.analysis import figures as F

    out = tmp_path / "analysis"
    result = _recipe("analyze").main([str(tiny_run), "--out", str(out), "--n-per-buffer", "30", "--tsne-iters",
                                      "250", "--frames", "6", "--tl-episode", "rollout", "--rollout-steps", "20"])
    assert _png_size(out / "tsne.png") == F.TSNE_SIZE
    assert _png_size(out / "image_mapping.png") == F.image_mapping_size(6, with_random=True)
    assert _png_size(out / "reward_analysis.png") == F.REWARD_SIZE
    for name in ("tsne.png", "image_mapping.png", "reward_analysis.png"):
        assert (out / name).stat().st_size > 10_000
    saved = json.loads((out / "analysis.json").read_text())
    assert saved["tsne"]["n_points"] == {k: 30 for k in F.BUFFER_LABELS}
    assert len(saved["mapping"]["se_rows"]) == 6 and saved["reward"]["TL"]["steps"] == 20
    assert result["mapping"]["tl_steps"][-1] == 20


def test_report_on_a_real_run(tiny_run, tmp_path):
    summary = _recipe("report").main([str(tiny_run), "--out", str(tmp_path / "rep")])
    m = json.loads((tiny_run / "metrics.json").read_text())
    (cell,) = summary["cells"]
    assert (cell["scenario"], cell["method"], cell["n"]) == ("pend-to-cs", "diffil", 1)
    assert cell["mean"] == pytest.approx(m["final_return_last10_mean"]) and cell["std"] == 0
    assert _png_size(tmp_path / "rep" / "curves" / "pend-to-cs.png") == R.CURVE_SIZE
