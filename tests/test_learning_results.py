"""Learning evidence (``recipes/results.py``, :mod:`torchrl_diffil.analysis.learning`): a run's
result JSON and where it goes, a stop reason that survives re-summarising, the tables and
figures drawn from result JSONs, and the generated blocks of the docs."""
import importlib.util
import json
import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture()
def results(tmp_path):
    """``recipes/results.py`` as a module, its results directory in ``tmp_path``; ``results.cli``
    runs one command (the summarize command sets the recipe's process defaults: restored after)."""
    environ = dict(os.environ)
    spec = importlib.util.spec_from_file_location("results_recipe", ROOT / "recipes" / "results.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    mod.cli = lambda *args: mod.run(["--results", str(tmp_path / "results"), *map(str, args)])
    yield mod
    os.environ.clear()
    os.environ.update(environ)


def _metrics(epochs: int, planned: int = 300) -> dict:
    history = [{"epoch": e, "env_steps": 1000 * e, "eval/return": float(10 * e), "eval/last10_mean": float(5 * e),
                "health/verdict": "healthy", "health/flags": []} for e in range(1, epochs + 1)]
    history[-1]["eval/final_mean"] = 42.0
    return {"scenario": "pend-to-pend", "method": "diffil", "seed": 0, "epochs_done": epochs, "epochs_planned": planned,
            "env_steps": 1000 * epochs, "wall_time_s": 60.0 * epochs, "final_return_last10_mean": 5.0 * epochs,
            "final_eval": {"mean": 42.0, "epoch": epochs}, "history": history, "eval_returns": [10.0 * e for e in
                                                                                                  range(1, epochs + 1)],
            "config": {"scenario": {"id": "pend-to-pend"}, "method": "diffil"}}


def _write_run(tmp_path, m: dict) -> Path:
    run = tmp_path / "run" / "seed0"
    run.mkdir(parents=True, exist_ok=True)
    (run / "metrics.json").write_text(json.dumps(m))
    return run


def _summarize(results, tmp_path, epochs, *flags, planned=300, kind="runs"):
    run = _write_run(tmp_path, _metrics(epochs, planned))
    stopped = [a for f in flags for a in ("--stopped", f)]
    assert "wrote" in results.cli("summarize", run, "--tag", "t", "--kind", kind, *stopped)
    return json.loads((tmp_path / "results" / kind / "learning_pend-to-pend_t.json").read_text())


def test_summary_records_the_cpu_its_costs_were_measured_on(results, tmp_path):
    import torch

    machine = _summarize(results, tmp_path, 3)["machine"]
    # the report's cost table prints it: the same run costs several times more on a CPU without bf16 kernels
    assert machine["torch_cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert machine["cpus"] == os.cpu_count() and "cpu" in machine
    assert (tmp_path / "results" / "runs" / "learning_pend-to-pend_t.png").stat().st_size > 1000


def test_a_result_names_the_commits_and_cpus_of_the_processes_that_trained_it(results, tmp_path):
    """A run resumed on another machine and commit: its JSON keeps both segments, its CPU is the
    run's (not the summarizing machine's) and the cost table names both CPUs."""
    from torchrl_diffil.analysis.tables import _run_cpu

    m = _metrics(4)
    cpu = {"cpus": 2, "torch_cpu_capability": "AVX512"}
    m["segments"] = [{"from_epoch": 0, "commit": "a" * 40, "dirty": False, "machine": {**cpu, "cpu": "CPU one"}},
                     {"from_epoch": 2, "commit": "b" * 40, "dirty": False, "machine": {**cpu, "cpu": "CPU two"}}]
    results.cli("summarize", _write_run(tmp_path, m), "--tag", "t")
    r = json.loads((tmp_path / "results" / "runs" / "learning_pend-to-pend_t.json").read_text())
    assert [seg["commit"][0] for seg in r["segments"]] == ["a", "b"]
    assert r["machine"]["cpu"] == "CPU two"
    assert _run_cpu(r) == "CPU one (AVX512) + CPU two (AVX512)"
    # a run begun under older code and resumed: its first epochs went unrecorded
    assert _run_cpu({"segments": [{"from_epoch": 0, "machine": None, "unrecorded": True}, m["segments"][1]]}) == \
        "? + CPU two (AVX512)"
    assert _run_cpu({"machine": {}}) == "—"


def test_a_result_has_one_home(results, tmp_path):
    """A name summarised among the runs is refused among the study's (and found by name)."""
    from torchrl_diffil.analysis.learning import find_result

    _summarize(results, tmp_path, 3)
    with pytest.raises(SystemExit, match="already a result in .*runs"):
        _summarize(results, tmp_path, 3, kind="study")
    assert find_result("pend-to-pend_t", tmp_path / "results").parent.name == "runs"
    with pytest.raises(FileNotFoundError, match="result 'nope': none of"):
        find_result("nope", tmp_path / "results")


def test_a_run_off_its_scenario_file_is_refused_among_the_runs(results, tmp_path):
    """The tables group runs by method options: a run with another scenario hyperparameter than
    its paper scenario's file would be averaged with the defaults' runs, so it goes to the study."""
    m = _metrics(3)
    m["config"]["scenario"].update(lambda_recon=5.0, lambda_disc=50.0)  # pend-to-pend's file: 0.5 and 50
    run = _write_run(tmp_path, m)
    with pytest.raises(SystemExit, match=r"differ from recipes/config/scenario/pend-to-pend.yaml.*'lambda_recon': \(5.0, 0.5\)"):
        results.cli("summarize", run, "--tag", "recon5")
    assert not (tmp_path / "results" / "runs").exists() or not list((tmp_path / "results" / "runs").iterdir())
    assert "wrote" in results.cli("summarize", run, "--tag", "recon5", "--kind", "study")


def test_the_runs_table_can_list_every_result_among_the_runs(results, tmp_path):
    """``table --all-runs`` (docs/learning/runs.md) has a row for every result in runs/ and none
    from the study, so a new run cannot be left out of the list."""
    _summarize(results, tmp_path, 3)
    results.cli("summarize", _write_run(tmp_path, _metrics(4)), "--tag", "u", "--kind", "study")
    table = results.cli("table", "--all-runs")
    assert "| pend-to-pend_t |" in table and table.count("\n| ") == 2  # header rule + one run
    with pytest.raises(SystemExit, match="or --all-runs"):
        results.cli("table")


def test_stop_reason_is_kept_and_shown(results, tmp_path):
    assert _summarize(results, tmp_path, 3)["stop_reason"] is None
    assert _summarize(results, tmp_path, 4, "target met")["stop_reason"] == "target met"
    # a later summary without --stopped keeps the reason; an empty one clears it
    assert _summarize(results, tmp_path, 4)["stop_reason"] == "target met"
    row = results.cli("table", "pend-to-pend_t").strip().splitlines()[-1]
    assert row.startswith("| pend-to-pend_t |") and row.endswith("| stopped: target met |")
    assert _summarize(results, tmp_path, 5, "")["stop_reason"] == ""
    assert results.cli("table", "pend-to-pend_t").strip().endswith("| 5 of 300 epochs so far |")
    # a reason given at a stop is dropped once a resumption completes the run
    assert _summarize(results, tmp_path, 6, "machine time")["stop_reason"] == "machine time"
    assert _summarize(results, tmp_path, 8, planned=8)["stop_reason"] is None
    # a stop for a failure is kept as such (the fixed-budget protocol counts the run at its stop)
    run = _write_run(tmp_path, _metrics(9))
    results.cli("summarize", run, "--tag", "t", "--stopped", "reward exploited", "--failure")
    results.cli("summarize", run, "--tag", "t")
    kept = json.loads((tmp_path / "results" / "runs" / "learning_pend-to-pend_t.json").read_text())
    assert kept["stopped_for_failure"] and kept["stop_reason"] == "reward exploited"
    with pytest.raises(SystemExit, match="--failure needs --stopped"):
        results.cli("summarize", run, "--tag", "t", "--failure")


def test_a_result_says_whether_it_counts_and_its_curve_held(results, tmp_path):
    """The fixed-budget protocol's numbers are stored in the JSON, and every committed result's
    agree with a recomputation from its own epochs."""
    from torchrl_diffil.analysis.learning import all_results, protocol_record

    running = _summarize(results, tmp_path, 3, planned=4)["protocol"]
    assert not running["counts"] and running["value"] == 20.0  # the last 10 evaluation episodes: 10, 20, 30
    done = _summarize(results, tmp_path, 4, planned=4)["protocol"]  # last third: the epoch-4 evaluation, 42.0
    assert done["counts"] and done["complete"] and done["last_third_mean"] == 42.0 and done["holds"] is None
    for kind in ("runs", "study"):
        for name, result in all_results(ROOT / "benchmarks" / "results", kind):
            assert result.get("protocol") == protocol_record(result), name


def test_another_runs_result_is_never_overwritten(results, tmp_path):
    """A result JSON under the same name that is not an earlier summary of this run (fewer
    epochs stored, or other returns) is refused and left as it was."""
    _summarize(results, tmp_path, 6)
    path = tmp_path / "results" / "runs" / "learning_pend-to-pend_t.json"
    before = path.read_text()
    with pytest.raises(SystemExit, match="holds another run's result \\(6 epochs stored, this run has 4\\)"):
        _summarize(results, tmp_path, 4)
    other = _metrics(8)
    other["eval_returns"] = [1.0] * 8
    with pytest.raises(SystemExit, match="its evaluation returns are not this run's"):
        results.cli("summarize", _write_run(tmp_path, other), "--tag", "t")
    assert path.read_text() == before
    assert _summarize(results, tmp_path, 7)["epochs_done"] == 7  # the same run, further on


def test_curves_figure(results, tmp_path):
    _summarize(results, tmp_path, 6)
    results.cli("curves", "--scenario", "pend-to-pend", "pend-to-pend_t")
    assert (tmp_path / "results" / "runs" / "curves_pend-to-pend.png").stat().st_size > 1000


def test_study_counts_exploited_epochs_and_marks_runs_before_the_check(results, tmp_path):
    _summarize(results, tmp_path, 3, kind="study")
    assert results.cli("study", "pend-to-pend_t").strip().splitlines()[-1].endswith("| 0 of 3 | – |")  # no check yet
    m = _metrics(3)
    for row in m["history"]:
        row["reward/expert_per_step"] = 0.2
    m["history"][1]["health/verdict"] = "reward exploited (learner 1.3/step vs target expert 0.2, at 10% ...)"
    results.cli("summarize", _write_run(tmp_path, m), "--tag", "t", "--kind", "study")
    assert results.cli("study", "pend-to-pend_t").strip().splitlines()[-1].endswith("| 1 of 3 | 1 |")
    # as it stood at epoch 1: one epoch, its running mean, no exploited epoch yet
    last = results.cli("study", "--upto", "1", "pend-to-pend_t").strip().splitlines()[-1]
    assert last.startswith("| pend-to-pend_t | 0 | 1 | 5.0 | – |")
    results.cli("study-plot", "--scenario", "pend-to-pend", "pend-to-pend_t")
    assert (tmp_path / "results" / "study" / "study_pend-to-pend.png").stat().st_size > 1000


def test_report_reads_result_jsons_once_the_run_directory_is_gone(results, tmp_path):
    """recipes/report.py on committed result JSONs: the same cell and cost as on the run itself."""
    from torchrl_diffil.analysis import report as R

    m = _metrics(12)  # planned 300: an incomplete run
    m["history"][-1]["memory/peak_rss_mib"] = 2048.0
    m["config"] = {**m["config"], "budget": {"name": "paper"}, "device": "cpu", "bf16": False, "threads_model": 1,
                   "threads_rl": 1}
    run = _write_run(tmp_path, m)
    results.cli("summarize", run, "--tag", "t")
    result = tmp_path / "results" / "runs" / "learning_pend-to-pend_t.json"
    from_run = R.write_report([run], tmp_path / "a")
    import shutil

    shutil.rmtree(tmp_path / "run")
    from_result = R.write_report([result], tmp_path / "b")
    (cell,) = from_result["cells"]
    assert cell["values"] == [pytest.approx(sum(10.0 * e for e in range(3, 13)) / 10)] == from_run["cells"][0]["values"]
    assert cell["run_dirs"] == [str(result)] and cell["incomplete"] == 1
    # the result JSON adds the CPU it was summarized on
    cost_row = "| Pend-to-Pend | DIFF-IL | paper, 300 epochs | 1 | 60.0 | 2048 | cpu, fp32, 1/1 |"
    assert f"{cost_row} — |" in (tmp_path / "a" / "cost.md").read_text()
    assert cost_row in (tmp_path / "b" / "cost.md").read_text()


def test_a_view_copy_is_reported_as_the_paper_scenario_only_when_it_renders_identically(tmp_path, monkeypatch):
    """``check_same_as``: a run whose target is a registered copy of a paper env's view is
    grouped with that scenario's runs (at today's rendering), after a frame-by-frame check; a
    different view or other hyperparameters are refused, naming the difference."""
    import yaml

    from torchrl_diffil.analysis.learning import check_same_as, summarize_run
    from torchrl_diffil.envs import registered_env_ids, unregister_env

    camera = {"lookat": [0.0, 0.0, 0.6], "distance": 1.35 / 0.8284, "azimuth": 90.0, "elevation": 0.0}
    entry = {"dm_control": {"domain": "pendulum", "task": "swingup"}, "state_dim": 3, "action_dim": 1,
             "image_size": 32, "expert_episode_length": 1000, "random_episode_length": 200, "family": "pendulum",
             "visual_radii": {"pole": 0.045}}
    envs = tmp_path / "envs.yaml"
    envs.write_text(yaml.safe_dump({"envs": [{**entry, "id": "pend_copy", "camera": camera},
                                             {**entry, "id": "pend_wide", "camera": {**camera, "distance": 3.0}}]}))
    scenarios = ROOT / "recipes" / "config" / "scenario"
    ref = yaml.safe_load((scenarios / "pend-to-pend.yaml").read_text())

    def summarize(target, descriptions=None, **changes):
        m = _metrics(3)
        m["config"] = {"scenario": {**ref, "id": f"pend-to-{target}", "target": target, **changes}, "envs": str(envs)}
        m["render_revisions"] = {"pend": 1, target: 1}
        if descriptions is not None:
            m["env_descriptions"] = descriptions
        same = check_same_as(m, "pend-to-pend", scenarios, ROOT, steps=20)
        return summarize_run(_write_run(tmp_path, m), tmp_path / "r.json", tag="v", same_as=same)

    try:
        r = summarize("pend_copy")
        assert r["scenario"] == "pend-to-pend" and r["config"]["scenario"]["id"] == "pend-to-pend_copy"
        assert r["same_as"]["envs"]["pend_copy"]["as"] == "pend" and r["same_as"]["envs"]["pend_copy"]["same"]
        assert r["render_revisions"]["pend"] == 1
        assert not r["same_as"]["envs"]["pend_copy"]["description_recorded_by_run"]
        from torchrl_diffil.envs import RENDER_REVISIONS, registered_description

        r = summarize("pend_copy", descriptions={"pend_copy": registered_description("pend_copy")})
        assert r["same_as"]["envs"]["pend_copy"]["description_recorded_by_run"]
        with pytest.raises(ValueError, match="pend_copy is registered differently today"):
            summarize("pend_copy", descriptions={"pend_copy": "another camera"})
        monkeypatch.setitem(RENDER_REVISIONS, "pend", 2)  # pend re-rendered after the run
        r = summarize("pend_copy")
        assert r["render_revisions"]["pend"] == 1  # the source the run used itself: the rendering it saw
        with pytest.raises(ValueError, match="env pend_wide is not pend"):
            summarize("pend_wide")
        with pytest.raises(ValueError, match="hyperparameters differ.*lambda_disc"):
            summarize("pend_copy", lambda_disc=1.0)
        with pytest.raises(ValueError, match="hyperparameters differ.*target_shifts"):
            summarize("pend_copy", target_shifts=[{"colour": "brg"}])
    finally:
        for env_id in registered_env_ids():
            unregister_env(env_id)


def test_generated_blocks_are_replaced_by_their_commands_table_only(results, tmp_path):
    from torchrl_diffil.analysis.learning import regenerate

    text = ("intro\n<!-- generated by: make table -->\nold | row\n<!-- end of generated table -->\nkept\n"
            "<!-- generated by: other -->\n<!-- end of generated table -->\n")
    outputs = {"make table": "| a |\n| 1 |\n\nruns in each cell: ...\n", "other": "| b |\n"}
    new = regenerate(text, outputs.__getitem__)
    assert new == ("intro\n<!-- generated by: make table -->\n| a |\n| 1 |\n<!-- end of generated table -->\nkept\n"
                   "<!-- generated by: other -->\n| b |\n<!-- end of generated table -->\n")
    assert regenerate(new, outputs.__getitem__) == new
    # a block's command runs in-process, and only as one of recipes/results.py's own
    with pytest.raises(ValueError, match="must be one of"):
        results.render("rm -rf /")
    with pytest.raises(ValueError, match="must be one of"):
        results.render(f"{results.COMMAND} tables")


def test_every_generated_block_of_the_docs_is_up_to_date(results, tmp_path, monkeypatch):
    """``recipes/results.py tables`` on the committed results changes no file: no table in the
    README or the docs was typed by hand or left behind its results."""
    from torchrl_diffil.analysis.learning import regenerate

    monkeypatch.setattr(results, "REPORT_DIR", tmp_path / "report")  # the report's files: not the checkout's
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]:
        text = path.read_text()
        assert regenerate(text, results.render) == text, path


def test_reward_check_splits_steps_by_the_poles_true_state():
    """What the learned reward pays for: steps binned by pole height and motion after the step."""
    import numpy as np

    spec = importlib.util.spec_from_file_location("reward_check_bench", ROOT / "benchmarks" / "reward_check.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    cos_i, vel_i = mod.pole_state_indices("cs")
    assert mod.pole_state_indices("pend") == mod.POLE_STATE["pendulum"] and mod.pole_state_indices("re2") is None
    obs = np.zeros((4, 5), dtype=np.float32)
    obs[:, cos_i] = [1.0, 1.0, 0.0, -1.0]  # up, up, between, down
    obs[:, vel_i] = [0.1, 3.0, 3.0, -0.2]  # still, moving, moving, still
    bins = mod.pole_state_bins(obs, {"learned_per_step": np.array([1.0, 2.0, 3.0, 4.0])}, cos_i, vel_i)
    assert bins["up_still"] == {"share": 0.25, "learned_per_step": 1.0}
    assert bins["between_moving"]["learned_per_step"] == 3.0 and bins["down_still"]["learned_per_step"] == 4.0
    assert bins["between_still"] == {"share": 0.0, "learned_per_step": None}
    assert sum(b["share"] for b in bins.values()) == pytest.approx(1.0)
    # the upright steps split by the cart's distance from the centre (cartpole targets only)
    assert mod.CART_POSITION.get(mod._domain("cs")) == 0 and mod.CART_POSITION.get(mod._domain("pend")) is None
    obs[:, 0] = [0.1, -1.5, 0.0, 0.0]
    cart = mod.cart_position_bins(obs, {"learned_per_step": np.array([1.0, 2.0, 3.0, 4.0])}, cos_i, 0)
    assert cart["|x|<0.5"] == {"share_of_upright": 0.5, "learned_per_step": 1.0}
    assert cart["|x|>=1.2"] == {"share_of_upright": 0.5, "learned_per_step": 2.0}
    assert cart["0.5<=|x|<1.2"]["learned_per_step"] is None


def test_model_step_cost_times_each_methods_own_schedule(tmp_path, monkeypatch):
    """The cost script builds the method from the recipe config and writes one timed row per method."""
    spec = importlib.util.spec_from_file_location("model_step_cost_bench", ROOT / "benchmarks" / "model_step_cost.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "cost.json"
    import torch

    monkeypatch.setattr("torchrl_diffil.runtime.use_recipe_defaults", lambda: None)  # keep this process as it is
    monkeypatch.setattr(torch, "set_num_threads", lambda n: None)
    monkeypatch.setattr("sys.argv", ["model_step_cost.py", "--scenario", "pend-to-pend", "--methods", "tpil",
                                     "--steps", "1", "--warmup", "0", "--out", str(out)])
    assert mod.main() == 0
    (row,) = json.loads(out.read_text())["rows"]
    assert row["method"] == "tpil" and row["steps_timed"] == 1 and row["step_s_mean"] > 0
    assert row["model_phase_s_per_epoch"] == pytest.approx(row["step_s_mean"] * row["model_train_num"])
    monkeypatch.setattr("sys.argv", ["model_step_cost.py", "--steps", "0"])
    with pytest.raises(SystemExit):
        mod.main()


def test_the_status_counts_whole_budget_runs_on_todays_defaults_only():
    """Per paper scenario: a whole-budget run on today's defaults counts (met or missed against
    paper - 1 sigma); a success stop, or a run with another setting, shows apart."""
    from torchrl_diffil.analysis.learning import status_table

    def result(values, planned, **config):
        m = _metrics(len(values), planned)
        m["scenario"], m["eval_returns"] = "pend-to-cs", values
        m["config"] = {"scenario": {"id": "pend-to-cs", "source": "pend", "target": "cs"}, "budget": {"name": "paper"},
                       **config}
        # today's cs rendering (a run that does not say which it saw ran on revision 1)
        return {**{k: v for k, v in m.items() if k != "history"}, "per_epoch": m["history"],
                "render_revisions": {"pend": 1, "cs": 2}}

    whole = result([700.0] * 12, 12)  # 700 >= 739.51 - 48.54
    stopped = result([900.0] * 12, 150)  # read at a stop
    other = result([950.0] * 12, 12, diffil={"critic_rows": "random"})
    row = next(line for line in status_table([("a", whole), ("b", stopped), ("c", other)]).splitlines()
               if line.startswith("| Pend-to-CS |"))
    assert row == "| Pend-to-CS | 690.97 | 1 | 700.00 | met (1 of 3 seeds) | 950.00 (2) |"
    low = result([600.0] * 12, 12)
    row = next(line for line in status_table([("a", low)]).splitlines() if line.startswith("| Pend-to-CS |"))
    assert "| 1 | 600.00 | missed (1 of 3 seeds) | — |" in row
    assert "| CS-to-Pend | 757.50 | 0 | — | no run counts yet | — |" in status_table([("a", low)])
    assert "| IDP-to-IP | 950.00 | 0 |" in status_table([("a", low)])  # the target, not 1000 - 0


def test_feature_probe_reads_what_the_features_encode_in_each_domain():
    """benchmarks/feature_probe.py: the reacher's goal and fingertip from its observation, and a
    probe that tells a quantity encoded the same way in both domains from one encoded differently."""
    import numpy as np

    spec = importlib.util.spec_from_file_location("feature_probe_bench", ROOT / "benchmarks" / "feature_probe.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    obs = np.zeros((1, 11), dtype=np.float32)  # 2 joints: cos, sin, goal xy, joint velocities, tip - goal xyz
    obs[0, 4:6], obs[0, 8:11] = [0.1, 0.2], [0.3, -0.4, 0.0]
    q = mod.reacher_quantities(obs)
    assert np.allclose(q["fingertip_xy"], [[0.4, -0.2]]) and np.allclose(q["tip_distance"], [[0.5]])
    with pytest.raises(ValueError, match="not a reacher observation: 12 dims"):
        mod.reacher_quantities(np.zeros((1, 12)))
    rng = np.random.default_rng(0)
    x = {b: rng.normal(size=(200, 1)) for b in ("source_expert", "source_random", "target_random", "target_learner")}
    noise = {b: rng.normal(size=(200, 3)) * 0.01 for b in x}
    same = {b: np.hstack([x[b], -x[b], np.ones_like(x[b])]) + noise[b] for b in x}
    flipped = {b: same[b] * (-1 if b.startswith("target") else 1) for b in x}  # the target reads it mirrored
    quantities = {b: {"x": x[b]} for b in x}
    for kind in ("ridge", "knn"):
        kept = mod.probe_scores(same, quantities, kind)
        assert kept["within"]["target_learner"]["x"] > 0.95 and kept["source_to_target"]["x"] > 0.95
        lost = mod.probe_scores(flipped, quantities, kind)
        assert lost["within"]["target_learner"]["x"] > 0.95 and lost["source_to_target"]["x"] < 0
    # a quantity only the target has (the cart of pend-to-cs): probed within, never across
    cart = {b: {**quantities[b], **({"cart": x[b]} if b.startswith("target") else {})} for b in x}
    both = mod.probe_scores(same, cart, "ridge")
    assert "cart" in both["within"]["target_random"] and "cart" not in both["within"]["source_expert"]
    assert set(both["source_to_target"]) == {"x"}
    cs = mod.state_quantities("cs", np.arange(10, dtype=np.float32).reshape(2, 5))  # x, cos, sin, xdot, thetadot
    assert sorted(cs) == ["cart_position", "pole_cos", "pole_velocity"] and cs["cart_position"].ravel().tolist() == [0, 5]
    assert "cart_position" not in mod.state_quantities("pend", np.zeros((2, 3), dtype=np.float32))
