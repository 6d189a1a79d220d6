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
from torchrl_diffil.analysis.tsne import tsne
from torchrl_diffil.data import FrameBuffer, relabel_frame_buffer

ROOT = Path(__file__).resolve().parents[1]
TINY = ["budget=smoke", "scenario=pend-to-cs", "scenario.model_train_num=5", "scenario.model_batch_size=8",
        "scenario.rl_train_num=10", "sac.batch_size=32", "progress=false", "threads_model=1", "logger=none"]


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
def test_tsne_separates_clusters_and_is_seeded():
    g = torch.Generator().manual_seed(0)
    x = torch.cat([torch.randn(60, 10, generator=g), torch.randn(60, 10, generator=g) + 6.0])
    labels = torch.tensor([0] * 60 + [1] * 60)
    res = tsne(x, perplexity=15, n_iter=500)
    d = torch.cdist(res.embedding, res.embedding)
    d.fill_diagonal_(float("inf"))
    assert (labels[d.argmin(1)] == labels).all()  # every point's 2-D neighbour is in its cluster
    assert res.embedding.shape == (120, 2) and res.embedding.dtype == torch.float32
    assert math.isfinite(res.kl_divergence) and res.perplexity == 15
    a = tsne(x, n_iter=250, init="random", seed=1).embedding
    assert torch.allclose(a, tsne(x, n_iter=250, init="random", seed=1).embedding)
    assert not torch.allclose(a, tsne(x, n_iter=250, init="random", seed=2).embedding)


def test_tsne_lowers_a_perplexity_too_large_for_the_points():
    x = torch.randn(10, 4, generator=torch.Generator().manual_seed(0))
    res = tsne(x, perplexity=30, n_iter=250)
    assert res.perplexity == 3.0  # (N - 1) / 3
    assert math.isnan(res.kl_divergence)  # 250 steps are all early exaggeration: no divergence reported
    with pytest.raises(ValueError, match="N >= 3"):
        tsne(x[:2])
    with pytest.raises(ValueError, match="at least 250"):
        tsne(x, n_iter=100)


def test_tsne_without_scikit_learn_names_the_extra(monkeypatch):
    import builtins

    from torchrl_diffil.analysis import tsne as T

    real_import = builtins.__import__

    def no_sklearn(name, *args, **kwargs):
        if name.startswith("sklearn"):
            raise ImportError("No module named 'sklearn'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_sklearn)
    with pytest.raises(ImportError, match=r'pip install "torchrl_diffil\[analysis\]"'):
        T.tsne(torch.randn(10, 3))
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+

    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert all(any(d.startswith("scikit-learn") for d in extras[e]) for e in ("analysis", "test"))


def test_cross_domain_nn_rate_by_hand():
    from torchrl_diffil.analysis.features import cross_domain_nn_rate

    # 1-D points: TR at 0.1 is nearest to SE at 0; TL at 5 is nearest to TR at 4.9; SR at 10
    feats = torch.tensor([[0.0], [10.0], [0.1], [4.9], [5.0]])
    groups = np.array(["source_expert", "source_random", "target_random", "target_random", "target_learner"])
    assert cross_domain_nn_rate(feats, groups) == pytest.approx(1 / 3)
    assert math.isnan(cross_domain_nn_rate(feats[:2], groups[:2]))  # no target point



def test_nearest_buffer_shares_by_hand():
    from torchrl_diffil.analysis.features import SOURCE_BUFFERS, nearest_buffer_shares

    # 1-D: SE 0, SR 10, TR 0.1 and 4.9, TL 5.5
    feats = torch.tensor([[0.0], [10.0], [0.1], [4.9], [5.5]])
    groups = np.array(["source_expert", "source_random", "target_random", "target_random", "target_learner"])
    shares = nearest_buffer_shares(feats, groups)
    assert shares["target_random"] == {"source_expert": 0.5, "source_random": 0.0, "target_random": 0.0,
                                       "target_learner": 0.5}
    assert shares["source_random"]["target_learner"] == 1.0 and shares["target_learner"]["target_random"] == 1.0
    # among the source's points only: both TR points are nearer SE, the TL point nearer SR
    among = nearest_buffer_shares(feats, groups, SOURCE_BUFFERS)
    assert among == {"target_random": {"source_expert": 1.0, "source_random": 0.0},
                     "target_learner": {"source_expert": 0.0, "source_random": 1.0}}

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
    # a copy of seed 0 with fewer epochs elsewhere (same budget: counted once), and a file that is no run
    _write_metrics(tmp_path / "copy" / "seed0", "cs-to-pend", "diffil", 0, cs[0][:4], epochs_planned=6)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "metrics.json").write_text(json.dumps({"steps": 3}))

    out = tmp_path / "report"
    with pytest.warns(UserWarning) as caught:
        summary = R.write_report([runs, tmp_path / "copy", tmp_path / "other"], out)
    messages = " ".join(str(w.message) for w in caught)
    assert "found twice" in messages and "neither a recipes/diffil.py metrics.json" in messages
    # the duplicate warning names both copies, the one kept and why
    kept = str(runs / "cs-to-pend" / "diffil" / "seed0")
    assert f"counting {kept} only, because it has more epochs done (6 vs 2)" in messages
    assert str(tmp_path / "copy" / "seed0") in messages

    def hand(returns_by_seed, scale=1.0):
        vals = [statistics.fmean(r[-10:]) * scale for r in returns_by_seed.values()]
        return statistics.fmean(vals), statistics.pstdev(vals)

    m_cs, s_cs = hand(cs)
    m_wc, s_wc = hand(wc, 1 / 200)  # MuJoCo target: per step, H = 200
    table = (out / "table.md").read_text()
    rows = {line.split("|")[1].strip(): line for line in table.splitlines()[2:]}
    assert set(rows) == {"CS-to-Pend", "Walker-to-Cheetah †"}
    assert f"**{m_cs:.2f} ± {s_cs:.2f}** (n=3, 0 min/run); IQM " in rows["CS-to-Pend"]  # 3 runs: the IQM too
    from torchrl_diffil.analysis.tables import iqm_with_ci

    q, lo, hi = iqm_with_ci([statistics.fmean(r[-10:]) for r in cs.values()])
    assert f"IQM {q:.2f} [{lo:.2f}, {hi:.2f}]" in rows["CS-to-Pend"] and lo <= q <= hi
    assert "IQM" not in rows["Walker-to-Cheetah †"]
    assert "803.50 ± 46.00" in rows["CS-to-Pend"] and "646.81 ± 127.35" in rows["CS-to-Pend"]  # paper
    assert f"**{statistics.fmean(abl[-10:]):.2f} ± 0.00** (n=1*, 0 min/run)" in rows["CS-to-Pend"]  # incomplete run
    assert f"**{m_wc:.2f} ± {s_wc:.2f}** (n=2, 0 min/run)" in rows["Walker-to-Cheetah †"]
    header = table.splitlines()[0]
    assert header.index("DIFF-IL (ours)") < header.index("DIFF-IL (paper)") < header.index("W/O F_label,f (ours)")
    cells = {(c["scenario"], c["method"]): c for c in summary["cells"]}
    assert cells["cs-to-pend", "diffil"]["budget"] == "quick, 6 epochs"
    assert sorted(cells["cs-to-pend", "diffil"]["run_dirs"]) == [str(runs / "cs-to-pend" / "diffil" / f"seed{k}")
                                                                 for k in range(3)]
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
    from torchrl_diffil.analysis.episodes import buffer_episodes, select_episode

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
    """A real one-epoch run of a tiny config (the recipe's code path, in-process), shared by the
    figure tests because training it is their slowest part."""
    from _recipe import run_diffil

    out = tmp_path_factory.mktemp("analysis") / "run"
    torch.set_num_threads(1)
    run_diffil(_compose([*TINY, f"out_dir={out}", f"data_dir={data_dir}"]))
    return out


def test_episode_labels_and_rewards_match_the_trainer(tiny_run):
    from torchrl_diffil.analysis.episodes import learner_episode
    from torchrl_diffil.analysis.features import episode_analysis
    from torchrl_diffil.analysis.runs import load_run
    from torchrl_diffil.transforms import DIFFILReward

    run = load_run(tiny_run)
    assert run.models.training is False and run.scenario == "pend-to-cs" and run.epoch == 1
    assert run.reward.frame_index == run.cfg.diffil.reward_frame_index == "next" and run.use_frame_label
    buf = run.buffers["target_learner"]
    with pytest.warns(UserWarning, match="no complete learner episode"):
        ep = learner_episode(run, "buffer")
    assert len(ep) == 50  # the learner's 50 steps (smoke budget), not the random initial fill
    a = episode_analysis(run, ep)
    # the rewards SAC was trained on: the trainer's bulk relabelling of the whole B^TL
    reward = DIFFILReward(run.models)
    expected = relabel_frame_buffer(buf, reward)[ep.rows].reshape(-1)
    np.testing.assert_allclose(a["reward"], expected.numpy(), rtol=1e-5, atol=1e-6)
    fl, sl = a["frame_label"], a["seq_label"]
    np.testing.assert_allclose(a["reward"], -np.log(1 - fl[1:] * sl[1:] + 1e-12), rtol=1e-4, atol=1e-6)
    assert len(fl) == len(sl) == len(ep) + 1 and ((fl >= 0) & (fl <= 1) & (sl >= 0) & (sl <= 1)).all()
    # frames and true rewards are the episode's own rows
    np.testing.assert_array_equal(a["frames"][:-1], buf.data["pixels"][ep.rows].numpy())
    np.testing.assert_array_equal(a["frames"][-1], buf.data["next_pixels"][ep.rows[-1]].numpy())
    np.testing.assert_array_equal(a["true_reward"], buf.data["reward"][ep.rows].reshape(-1).numpy())

    # a run whose F_f sees the current frame o_t (the appendix's reading): the figure's rewards
    # are the trainer's relabelling with current_index, and F_f is taken at t, F_s at t + 1
    run.reward = DIFFILReward(run.models, frame_index="current")
    current = episode_analysis(run, ep)
    expected = relabel_frame_buffer(buf, run.reward)[ep.rows].reshape(-1)
    np.testing.assert_allclose(current["reward"], expected.numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(current["reward"], -np.log(1 - fl[:-1] * sl[1:] + 1e-12), rtol=1e-4, atol=1e-6)
    # a method without the frame label: F_s only
    run.reward = DIFFILReward(run.models, use_frame_label=False)
    np.testing.assert_allclose(episode_analysis(run, ep)["reward"], -np.log(1 - sl[1:] + 1e-12), rtol=1e-4,
                               atol=1e-6)


def test_analyze_writes_the_three_figures(tiny_run, tmp_path):
    from torchrl_diffil.analysis import figures as F
    from torchrl_diffil.analysis.common import BUFFER_LABELS

    from torchrl_diffil.analysis.learning import summarize_run

    out, res = tmp_path / "analysis", tmp_path / "result.json"
    summarize_run(tiny_run, res)
    other = json.loads(res.read_text())
    other["seed"] += 1
    (tmp_path / "other.json").write_text(json.dumps(other))
    result = _recipe("analyze").main([str(tiny_run), "--out", str(out), "--n-per-buffer", "30", "--tsne-iters",
                                      "250", "--frames", "6", "--tl-episode", "rollout", "--rollout-steps", "20",
                                      "--result", str(res)])
    assert _png_size(out / "tsne.png") == F.TSNE_SIZE
    assert _png_size(out / "image_mapping.png") == F.image_mapping_size(6, with_random=True)
    assert _png_size(out / "reward_analysis.png") == F.REWARD_SIZE
    for name in ("tsne.png", "image_mapping.png", "reward_analysis.png"):
        assert (out / name).stat().st_size > 10_000
    saved = json.loads((out / "analysis.json").read_text())
    assert saved["tsne"]["n_points"] == {k: 30 for k in BUFFER_LABELS}
    for kind in ("sequence", "frame"):
        assert 0 <= saved["tsne"][kind]["cross_domain_nn_rate"] <= 1
        assert saved["tsne"][kind]["kl_divergence"] is None  # --tsne-iters 250: NaN, saved as null
    assert len(saved["mapping"]["se_rows"]) == 6 and saved["reward"]["TL"]["steps"] == 20
    assert result["mapping"]["tl_steps"][-1] == 20
    shares = saved["tsne"]["frame"]["nearest_buffer_shares"]
    assert set(shares) == set(BUFFER_LABELS) and all(sum(r.values()) == pytest.approx(1) for r in shares.values())
    assert set(saved["tsne"]["frame"]["nearest_source_buffer_shares"]) == {"target_random", "target_learner"}
    # the numbers are in the run's result JSON, and a later summary of the run keeps them
    assert json.loads(res.read_text())["analysis"]["tsne"] == saved["tsne"]
    assert summarize_run(tiny_run, res)["analysis"]["figures"] == str(out)
    from torchrl_diffil.analysis.learning import alignment_table

    rows = alignment_table([("r", json.loads(res.read_text()))]).splitlines()[2:]
    assert [r.split(" | ")[2] for r in rows] == ["frame", "sequence"]
    assert f"{100 * saved['tsne']['frame']['cross_domain_nn_rate']:.0f} %" == rows[0].split(" | ")[3]
    with pytest.raises(ValueError, match="no analysis"):
        alignment_table([("o", other)])
    # another run's result is refused and left as it was
    before = (tmp_path / "other.json").read_text()
    with pytest.raises(SystemExit):
        _recipe("analyze").main([str(tiny_run), "--out", str(tmp_path / "a2"), "--figures", "reward",
                                 "--tl-episode", "rollout", "--rollout-steps", "5",
                                 "--result", str(tmp_path / "other.json")])
    assert (tmp_path / "other.json").read_text() == before


def test_report_on_a_real_run(tiny_run, tmp_path):
    summary = _recipe("report").main([str(tiny_run), "--out", str(tmp_path / "rep")])
    m = json.loads((tiny_run / "metrics.json").read_text())
    (cell,) = summary["cells"]
    assert (cell["scenario"], cell["method"], cell["n"]) == ("pend-to-cs", "diffil", 1)
    assert cell["mean"] == pytest.approx(m["final_return_last10_mean"]) and cell["std"] == 0
    assert _png_size(tmp_path / "rep" / "curves" / "pend-to-cs.png") == R.CURVE_SIZE


def test_tsne_summary_rate_is_the_feature_space_rate(tiny_run, tmp_path):
    """The t-SNE figure's cross-domain nearest-neighbour rate is computed on the features of
    the rows it draws, whatever embeds them: recomputed here from the same rows."""
    from torchrl_diffil.analysis.common import BUFFER_LABELS
    from torchrl_diffil.analysis.features import cross_domain_nn_rate, encode_sequences
    from torchrl_diffil.analysis.figures import TSNE_SIZE, plot_tsne
    from torchrl_diffil.analysis.runs import learner_rows, load_run

    run = load_run(tiny_run)
    summary = plot_tsne(run, tmp_path / "tsne.png", n_per_buffer=12, n_iter=250, seed=3)
    assert _png_size(tmp_path / "tsne.png") == TSNE_SIZE
    gen = torch.Generator().manual_seed(3)
    frames, seqs, groups = [], [], []
    for name in BUFFER_LABELS:
        buf = run.buffers[name]
        pool = learner_rows(run) if name == "target_learner" else torch.arange(len(buf))
        idx = pool[torch.randperm(pool.numel(), generator=gen)[:12]]
        td = buf.gather(idx, keys=["pixels", "pixels_seq"])
        frames.append(run.reward.encode_frames(td["pixels"]).float())
        seqs.append(encode_sequences(run.models, td["pixels_seq"]))
        groups += [name] * idx.numel()
    groups = np.array(groups)
    assert summary["frame"]["cross_domain_nn_rate"] == cross_domain_nn_rate(torch.cat(frames), groups)
    assert summary["sequence"]["cross_domain_nn_rate"] == cross_domain_nn_rate(torch.cat(seqs), groups)


# ------------------------------------------------------------------------------------ report: budgets
def _with_budget(path: Path, name: str):
    m = json.loads((path / "metrics.json").read_text())
    m["config"]["budget"]["name"] = name
    (path / "metrics.json").write_text(json.dumps(m))


def test_report_keeps_budgets_apart_and_says_what_it_grouped(tmp_path, capsys):
    """A 6-epoch quick run and a 1-epoch smoke run of the same scenario, method and seed are
    two cells (two rows), not one average; the recipe prints the run directories of each cell."""
    quick = [10.0, 20.0] * 6
    _write_metrics(tmp_path / "quick" / "seed0", "cs-to-pend", "diffil", 0, quick)
    _write_metrics(tmp_path / "quick" / "seed1", "cs-to-pend", "diffil", 1, [30.0, 50.0] * 6)
    _write_metrics(tmp_path / "smoke" / "seed0", "cs-to-pend", "diffil", 0, [500.0, 700.0])
    _with_budget(tmp_path / "smoke" / "seed0", "smoke")
    summary = _recipe("report").main([str(tmp_path / "quick"), str(tmp_path / "smoke"), "--out", str(tmp_path / "rep")])
    printed = capsys.readouterr()
    assert "warning" not in printed.err  # not duplicates: nothing to warn about
    cells = {c["budget"]: c for c in summary["cells"]}
    assert set(cells) == {"quick, 6 epochs", "smoke, 1 epoch"}
    assert cells["quick, 6 epochs"]["mean"] == pytest.approx(statistics.fmean([15.0, 40.0]))
    assert cells["quick, 6 epochs"]["run_dirs"] == [str(tmp_path / "quick" / "seed0"), str(tmp_path / "quick" / "seed1")]
    assert cells["smoke, 1 epoch"]["mean"] == 600.0 and cells["smoke, 1 epoch"]["n"] == 1
    table = (tmp_path / "rep" / "table.md").read_text().splitlines()
    assert table[0].startswith("| scenario | budget | DIFF-IL (ours) |")
    rows = [line for line in table[2:] if line.startswith("| CS-to-Pend |")]
    assert len(rows) == 2 and "quick, 6 epochs" in rows[0] and "smoke, 1 epoch" in rows[1]
    out = printed.out
    assert f"CS-to-Pend / DIFF-IL / quick, 6 epochs: 2 runs (seeds 0, 1): {tmp_path / 'quick' / 'seed0'}, " \
           f"{tmp_path / 'quick' / 'seed1'}" in out
    assert f"CS-to-Pend / DIFF-IL / smoke, 1 epoch: 1 run (seeds 0): {tmp_path / 'smoke' / 'seed0'}" in out
    assert "## Cells" in (tmp_path / "rep" / "report.md").read_text()


def test_report_duplicate_of_equal_progress_keeps_the_first_and_says_so(tmp_path, capsys):
    a, b = tmp_path / "a" / "seed0", tmp_path / "b" / "seed0"
    _write_metrics(a, "pend-to-cs", "diffil", 0, [1.0, 2.0] * 3)
    _write_metrics(b, "pend-to-cs", "diffil", 0, [5.0, 6.0] * 3)
    summary = _recipe("report").main([str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "rep")])
    err = capsys.readouterr().err
    assert "warning: pend-to-cs / diffil / seed 0 (quick, 3 epochs) found twice" in err
    assert f"counting {a} only, because both have 3 epochs done: the first found is kept" in err
    (cell,) = summary["cells"]
    assert cell["run_dirs"] == [str(a)] and cell["mean"] == 1.5


# ------------------------------------------------------------------------------------ one source per fact
def test_labels_come_from_the_registries():
    from torchrl_diffil.analysis.common import BUFFER_COLORS, BUFFER_LABELS, method_label, scenario_title
    from torchrl_diffil.analysis.results import OUR_METHODS, PAPER_BASELINES
    from torchrl_diffil.objectives import BUFFER_NAMES, METHOD_NAMES, METHODS

    assert tuple(BUFFER_LABELS) == tuple(BUFFER_COLORS) == BUFFER_NAMES
    assert OUR_METHODS == METHOD_NAMES
    assert all(method_label(m) == METHODS[m].label for m in METHOD_NAMES)
    assert [method_label(m) for m in PAPER_BASELINES] == ["D3IL", "DeGAIL", "GWIL", "TPIL"]
    assert method_label("unknown_method") == "unknown_method"
    assert scenario_title("cs-to-pend") == "CS-to-Pend"


def test_json_safe():
    from torchrl_diffil.analysis.common import json_safe

    assert json_safe({"a": [float("nan"), np.float32(1.5), np.int64(3), (float("inf"), 2)]}) == \
        {"a": [None, 1.5, 3, [None, 2]]}


def test_recipes_report_a_wrong_path_in_one_line(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit) as ex:
        _recipe("report").main([str(tmp_path / "empty"), "--out", str(tmp_path / "rep")])
    err = capsys.readouterr().err
    assert ex.value.code == 2 and err.startswith("error: no recipes/diffil.py metrics.json found under")
    assert len(err.strip().splitlines()) == 1
    with pytest.raises(SystemExit) as ex:
        _recipe("analyze").main([str(tmp_path / "empty"), "--figures", "reward"])
    err = capsys.readouterr().err
    assert ex.value.code == 2 and err.strip() == f"error: {tmp_path / 'empty'}: no config.yaml or metrics.json: " \
                                                 "not a recipes/diffil.py run directory"


def test_report_puts_comparison_methods_beside_their_paper_numbers_and_diffil_at_equal_steps(tmp_path):
    runs = tmp_path / "runs"
    d = _write_metrics(runs / "diffil", "cs-to-pend", "diffil", 0, [100.0 * e for e in range(1, 7)], per_epoch=1)
    for e, row in enumerate(d["history"], 1):  # the running last-10 mean the trainer logs
        row["eval/last10_mean"] = float(np.mean(d["eval_returns"][:e]))
    d["history"][-1]["memory/peak_rss_mib"] = 1234.0
    d["config"].update(bf16=True, device="cpu", threads_model=1, threads_rl=1)
    d["machine"] = {"cpu": "Some CPU", "torch_cpu_capability": "AVX512"}  # as a result JSON records it
    (runs / "diffil" / "metrics.json").write_text(json.dumps(d))
    # the same budget, stopped early (marked *)
    _write_metrics(runs / "tpil", "cs-to-pend", "tpil", 0, [5.0, 7.0, 9.0], epochs_planned=6, per_epoch=1)
    _write_metrics(runs / "oracle", "cs-to-pend", "oracle_sac", 0, [800.0, 900.0], epochs_planned=6, per_epoch=1)
    out = tmp_path / "report"
    R.write_report([runs], out)
    header, _, row = (out / "table.md").read_text().splitlines()[:3]
    cols = [c.strip() for c in header.split("|")[1:-1]]
    cells = dict(zip(cols, (c.strip() for c in row.split("|")[1:-1])))
    assert cells["TPIL (ours)"] == "**7.00 ± 0.00** (n=1*, 0 min/run)" and cells["TPIL (paper)"] == "85.82 ± 165.01"
    assert cols.count("TPIL (paper)") == 1  # a method we ran is not repeated among the paper-only columns
    assert cells["SAC (true reward) (ours)"] == "**850.00 ± 0.00** (n=1*, 0 min/run)" and "D3IL (paper)" in cols
    md = (out / "report.md").read_text()
    # TPIL ran 3 epochs (3,000 env steps): DIFF-IL's last-10 mean there is the mean of its first 3 episodes
    assert "| CS-to-Pend | TPIL | 0 | 3,000 | 7.00 | 200.00 | quick, 6 epochs |" in md
    cost = (out / "cost.md").read_text()
    lines = {line.split(" | ")[1]: line for line in cost.splitlines() if line.startswith("| CS-to-Pend |")}
    # the precision and CPU beside the cost: bf16 runs several times faster on CPUs with bf16 kernels
    assert lines["DIFF-IL"].startswith("| CS-to-Pend | DIFF-IL | quick, 6 epochs | 1 | 0.2 | 1234 | cpu, bf16, 1/1 | ")
    assert lines["DIFF-IL"].endswith(" | Some CPU (AVX512) | — |") and lines["TPIL"].endswith(" | — | — |")


def test_cost_table_shows_a_shared_pretraining_apart_from_the_epochs(tmp_path):
    from torchrl_diffil.analysis.tables import cost_table, markdown_table, summarize

    d = _write_metrics(tmp_path / "d3il", "pend-to-cs", "d3il", 0, [1.0, 2.0], per_epoch=1)
    for row in d["history"]:
        row["d3il/pretrain_wall_s"] = 7200.0
    line = cost_table([d]).splitlines()[-1]
    assert line.startswith("| Pend-to-CS | D3IL |") and line.endswith(" | 2.0 |")
    d["wall_time_s"], d["run_dir"] = 5400.0, "d3il"  # the Table-1 cell names both: the runs' own time and the one-off pre-training
    assert "(n=1, 1.5 h/run + 2.0 h pre-training)" in markdown_table(summarize([d]))


def test_analysis_of_a_comparison_method_run_says_what_covers_it(tmp_path):
    from torchrl_diffil.analysis.runs import load_run
    from torchrl_diffil.trainers.config import ConfigError

    import yaml

    (tmp_path / "config.yaml").write_text(yaml.safe_dump({"method": "tpil"}))
    with pytest.raises(ConfigError, match=r"is a TPIL run: .* \(recipes/report.py\) covers every method"):
        load_run(tmp_path)


def test_report_keeps_runs_of_an_earlier_rendering_apart(tmp_path):
    """A cs-to-pend run made before cs's rendering revision 2 (no ``render_revisions`` recorded) is
    its own cell, labelled, never averaged with a run on today's rendering."""
    from torchrl_diffil.analysis.results import earlier_renderings, run_budget

    old = _write_metrics(tmp_path / "old" / "seed0", "cs-to-pend", "diffil", 0, [100.0, 200.0] * 6)
    new = _write_metrics(tmp_path / "new" / "seed0", "cs-to-pend", "diffil", 0, [700.0, 800.0] * 6)
    for path, m, revisions in ((tmp_path / "old" / "seed0", old, None), (tmp_path / "new" / "seed0", new, {"cs": 2, "pend": 1})):
        m["config"]["scenario"] = {"id": "cs-to-pend", "source": "cs", "target": "pend"}
        if revisions:
            m["render_revisions"] = revisions
        (path / "metrics.json").write_text(json.dumps(m))
    assert earlier_renderings(old) == {"cs": 1} and earlier_renderings(new) == {}
    assert run_budget(old) == "quick, 6 epochs; cs rendering 1" and run_budget(new) == "quick, 6 epochs"
    summary = _recipe("report").main([str(tmp_path / "old"), str(tmp_path / "new"), "--out", str(tmp_path / "rep")])
    cells = {c["budget"]: c["mean"] for c in summary["cells"]}
    assert cells == {"quick, 6 epochs; cs rendering 1": 150.0, "quick, 6 epochs": 750.0}
    # a state-based method's run does not depend on the rendering: one cell with today's runs
    for method in ("gwil", "oracle_sac"):
        assert earlier_renderings({**old, "method": method}) == {}
        assert run_budget({**old, "method": method}) == "quick, 6 epochs"


def test_report_keeps_a_variant_of_the_method_options_apart(tmp_path):
    """Two seeds of the defaults and one of a study variant (another B^TR label weight) in one
    tree: the variant is its own cell, named, never averaged into the defaults' cell. The
    configs are in the shape runs stored before the method sections (flat keys): they read
    as today's."""
    from torchrl_diffil.analysis.results import find_runs, run_budget

    for name, seed, returns, extra in (("a", 0, [700.0] * 12, {}), ("b", 1, [800.0] * 12, {}),
                                       ("v", 1, [100.0] * 12, {"lambda_label_seq_target_random": 10.0})):
        path = tmp_path / name / f"seed{seed}"
        m = _write_metrics(path, "pend-to-pend", "diffil", seed, returns)
        m["config"].update({"sac_lr": 1e-3, **extra})
        (path / "metrics.json").write_text(json.dumps(m))
    runs = find_runs([tmp_path])
    assert sorted(run_budget(r) for r in runs) == ["quick, 6 epochs", "quick, 6 epochs",
                                                    "quick, 6 epochs; diffil.lambda_label_seq_target_random=10.0"]
    summary = _recipe("report").main([str(tmp_path), "--out", str(tmp_path / "rep")])
    cells = {c["budget"]: (c["mean"], c["n"]) for c in summary["cells"]}
    assert cells == {"quick, 6 epochs": (750.0, 2),
                     "quick, 6 epochs; diffil.lambda_label_seq_target_random=10.0": (100.0, 1)}


def test_equal_steps_pairs_a_run_with_the_reference_run_of_its_rendering_and_reach(tmp_path):
    """A baseline on today's cs beside three DIFF-IL runs of its scenario and seed: one on cs's
    earlier rendering, one too short to reach the baseline's env steps, one that fits: only the
    last is its equal-steps reference (the table once took whichever DIFF-IL run came last)."""
    from torchrl_diffil.analysis.tables import equal_steps_table, reference_run

    def run(method, returns, revisions, name):
        m = _write_metrics(tmp_path / name, "pend-to-cs", method, 0, returns, per_epoch=1)
        for e, row in enumerate(m["history"], 1):
            row["eval/last10_mean"] = float(np.mean(m["eval_returns"][max(0, e - 10):e]))
        m["config"]["scenario"] = {"source": "pend", "target": "cs"}
        m["render_revisions"] = revisions
        return m

    today = {"pend": 1, "cs": 2}
    baseline = run("d3il", [1.0] * 5, today, "d3il")
    old_view = run("diffil", [900.0] * 10, {"pend": 1, "cs": 1}, "old")
    short = run("diffil", [700.0] * 3, today, "short")
    fits = run("diffil", [500.0] * 8, today, "fits")
    assert reference_run([old_view, short, fits], baseline) is fits
    assert reference_run([old_view, short], baseline) is None
    table = equal_steps_table([old_view, fits, short, baseline])
    assert "| Pend-to-CS | D3IL | 0 | 5,000 | 1.00 | 500.00 | quick, 8 epochs |" in table
    gwil = run("gwil", [0.0] * 5, {}, "gwil")  # state-based: compared with a run on today's renderings
    assert reference_run([old_view, fits], gwil) is fits


def test_the_fixed_budget_protocol_counts_whole_budgets_and_failures_only(tmp_path):
    """Four pend-to-cs runs of one budget: three ran it whole, one stopped on success (left out),
    one stopped for a failure (counted at its stop). Mean, learned seeds, IQM and the last third
    against a hand computation."""
    from torchrl_diffil.analysis.results import find_runs
    from torchrl_diffil.analysis.tables import iqm_with_ci, protocol_table, run_protocol

    final = {0: [700.0] * 9, 1: [800.0] * 9, 2: [20.0] * 9}  # 10-episode means at epochs 1..9
    for seed, means in final.items():
        m = _write_metrics(tmp_path / f"s{seed}", "pend-to-cs", "diffil", seed, [means[0]] * 18, per_epoch=2)
        for row, v in zip(m["history"], means):
            row["eval/final_mean"] = v
        m["references"] = {"target random policy": 25.8}
        (tmp_path / f"s{seed}" / "metrics.json").write_text(json.dumps(m))
    stopped = _write_metrics(tmp_path / "s3", "pend-to-cs", "diffil", 3, [900.0] * 8, epochs_planned=9)
    failed = _write_metrics(tmp_path / "s4", "pend-to-cs", "diffil", 4, [1.0] * 8, epochs_planned=9)
    failed["stopped_for_failure"], failed["references"] = True, {"target random policy": 25.8}
    (tmp_path / "s4" / "metrics.json").write_text(json.dumps(failed))
    runs = find_runs([tmp_path])
    p = {int(m["seed"]): run_protocol(m) for m in runs}
    assert [p[k]["counts"] for k in range(5)] == [True, True, True, False, True]
    assert not stopped.get("stopped_for_failure")
    # the last third of 9 planned epochs: epochs 7-9
    assert p[1]["last_third_mean"] == 800.0 and p[1]["last_third_evaluations"] == 3 and p[1]["holds"]
    assert p[4]["last_third_mean"] is None and p[4]["value"] == 1.0
    values = [700.0, 800.0, 20.0, 1.0]
    iqm, low, high = iqm_with_ci(values)
    assert iqm == pytest.approx((20.0 + 700.0) / 2)  # the middle half of four runs
    assert low <= iqm <= high
    row = protocol_table(runs).splitlines()[-1]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[3] == "4 (1)"  # counted (left out)
    assert cells[4] == f"{np.mean(values):.2f} ± {np.std(values):.2f}"
    # learned: above midway between random (25.8) and the target (739.51 - 48.54)
    assert cells[5] == "2 of 4" and cells[6] == f"{iqm:.2f} [{low:.2f}, {high:.2f}]"


def test_a_run_learned_only_above_midway_to_the_scenarios_target_whatever_its_method(tmp_path):
    """DeGAIL's own CS-to-Pend number (6.0 ± 17.5) sits at random level: measured against it, a run
    at 0 would count as learned. The bar is the scenario's DIFF-IL target for every method, and
    IDP-to-IP / IP-to-IDP use the issue's targets, not the paper's σ ≈ 0."""
    from torchrl_diffil.analysis.paper import scenario_target
    from torchrl_diffil.analysis.results import find_runs
    from torchrl_diffil.analysis.tables import protocol_table

    for seed, value in ((0, 0.0), (1, 500.0)):
        m = _write_metrics(tmp_path / f"s{seed}", "cs-to-pend", "degail", seed, [value] * 4)
        m["references"] = {"target random policy": 0.0}
        (tmp_path / f"s{seed}" / "metrics.json").write_text(json.dumps(m))
    cells = [c.strip() for c in protocol_table(find_runs([tmp_path])).splitlines()[-1].strip("|").split("|")]
    assert cells[5] == "1 of 2"  # 500 > (0 + 757.5) / 2 > 0
    assert scenario_target("cs-to-pend") == pytest.approx(803.50 - 46.00)
    assert scenario_target("cs-to-pend", "d3il") == pytest.approx(646.81 - 127.35)
    assert (scenario_target("idp-to-ip"), scenario_target("ip-to-idp")) == (950.0, 9000.0)
    assert scenario_target("pend-to-pend") is None


def test_the_paper_line_of_a_mujoco_curve_is_on_the_episode_return_scale():
    from torchrl_diffil.analysis.curves import paper_reference, run_references
    from torchrl_diffil.analysis.paper import PAPER_RESULTS

    per_step = PAPER_RESULTS["walker-to-cheetah"]["diffil"][0]  # Table 1's MuJoCo numbers are per step
    assert paper_reference("walker-to-cheetah")["paper DIFF-IL"] == pytest.approx(per_step * 200)
    assert run_references("cs-to-pend")["paper DIFF-IL"] == PAPER_RESULTS["cs-to-pend"]["diffil"][0]
    assert paper_reference("pend-to-pend") == {}  # not in Table 1
