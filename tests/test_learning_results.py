"""The learning-evidence script's summaries: a stop reason survives re-summarising, the README
table says each run's status, and the per-scenario figure is written."""
import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture()
def learning(tmp_path, monkeypatch):
    spec = importlib.util.spec_from_file_location("learning_bench", ROOT / "benchmarks" / "learning.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    monkeypatch.setattr(mod, "RESULTS", tmp_path / "results")
    monkeypatch.setattr(mod, "run_dir", lambda scenario, method, seed, tag="": tmp_path / "run" / f"seed{seed}")
    return mod


def _metrics(epochs: int, planned: int = 300) -> dict:
    history = [{"epoch": e, "env_steps": 1000 * e, "eval/return": float(10 * e), "eval/last10_mean": float(5 * e),
                "health/verdict": "healthy", "health/flags": []} for e in range(1, epochs + 1)]
    history[-1]["eval/final_mean"] = 42.0
    return {"scenario": "pend-to-pend", "method": "diffil", "seed": 0, "epochs_done": epochs, "epochs_planned": planned,
            "env_steps": 1000 * epochs, "wall_time_s": 60.0 * epochs, "final_return_last10_mean": 5.0 * epochs,
            "final_eval": {"mean": 42.0, "epoch": epochs}, "history": history, "eval_returns": [10.0 * e for e in
                                                                                                  range(1, epochs + 1)],
            "config": {}}


def _summarize(learning, tmp_path, epochs, *flags, planned=300):
    (tmp_path / "run" / "seed0").mkdir(parents=True, exist_ok=True)
    (tmp_path / "run" / "seed0" / "metrics.json").write_text(json.dumps(_metrics(epochs, planned)))
    a = learning.argparse.Namespace(scenario="pend-to-pend", method="diffil", seed=0, tag="t", stopped=None)
    for f in flags:
        a.stopped = f
    assert learning.cmd_summarize(a, []) == 0
    return json.loads((tmp_path / "results" / "learning_pend-to-pend_t.json").read_text())


def test_summary_records_the_cpu_its_costs_were_measured_on(learning, tmp_path):
    import os

    import torch

    machine = _summarize(learning, tmp_path, 3)["machine"]
    # the report's cost table prints it: the same run costs several times more on a CPU without bf16 kernels
    assert machine["torch_cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert machine["cpus"] == os.cpu_count() and "cpu" in machine


def test_stop_reason_is_kept_and_shown(learning, tmp_path, capsys):
    assert _summarize(learning, tmp_path, 3)["stop_reason"] is None
    assert _summarize(learning, tmp_path, 4, "target met")["stop_reason"] == "target met"
    # a later summary without --stopped keeps the reason; an empty one clears it
    assert _summarize(learning, tmp_path, 4)["stop_reason"] == "target met"
    capsys.readouterr()
    learning.cmd_table(None, ["pend-to-pend_t"])
    row = capsys.readouterr().out.strip().splitlines()[-1]
    assert row.startswith("| pend-to-pend_t |") and row.endswith("| stopped: target met |")
    assert _summarize(learning, tmp_path, 5, "")["stop_reason"] == ""
    learning.cmd_table(None, ["pend-to-pend_t"])
    assert capsys.readouterr().out.strip().endswith("| 5 of 300 epochs so far |")
    # a reason given at a stop is dropped once a resumption completes the run
    assert _summarize(learning, tmp_path, 6, "machine time")["stop_reason"] == "machine time"
    assert _summarize(learning, tmp_path, 8, planned=8)["stop_reason"] is None


def test_curves_figure(learning, tmp_path):
    _summarize(learning, tmp_path, 6)
    a = learning.argparse.Namespace(scenario="pend-to-pend")
    assert learning.cmd_curves(a, ["pend-to-pend_t"]) == 0
    assert (tmp_path / "results" / "curves_pend-to-pend.png").stat().st_size > 1000


def test_hydra_options_go_before_the_overrides(learning):
    options, overrides = learning._split_hydra_options(
        ["budget=paper", "--config-dir", "my/conf", "seed=1", "-cd=other", "bf16=true"])
    assert options == ["--config-dir", "my/conf", "-cd=other"]
    assert overrides == ["budget=paper", "seed=1", "bf16=true"]


def test_study_counts_exploited_epochs_and_marks_runs_before_the_check(learning, tmp_path, capsys):
    _summarize(learning, tmp_path, 3)
    capsys.readouterr()
    learning.cmd_study(None, ["pend-to-pend_t"])
    assert capsys.readouterr().out.strip().splitlines()[-1].endswith("| 0 of 3 | – |")  # no target-expert check yet
    m = _metrics(3)
    for row in m["history"]:
        row["reward/expert_per_step"] = 0.2
    m["history"][1]["health/verdict"] = "reward exploited (learner 1.3/step vs target expert 0.2, at 10% ...)"
    (tmp_path / "run" / "seed0" / "metrics.json").write_text(json.dumps(m))
    a = learning.argparse.Namespace(scenario="pend-to-pend", method="diffil", seed=0, tag="t", stopped=None)
    learning.cmd_summarize(a, [])
    capsys.readouterr()
    learning.cmd_study(None, ["pend-to-pend_t"])
    assert capsys.readouterr().out.strip().splitlines()[-1].endswith("| 1 of 3 | 1 |")
    # as it stood at epoch 1: one epoch, its running mean, no exploited epoch yet
    learning.cmd_study(learning.argparse.Namespace(upto=1), ["pend-to-pend_t"])
    assert capsys.readouterr().out.strip().splitlines()[-1].startswith("| pend-to-pend_t | 0 | 1 | 5.0 | – |")


def test_report_reads_result_jsons_once_the_run_directory_is_gone(learning, tmp_path):
    """recipes/report.py on committed result JSONs: the same cell and cost as on the run itself."""
    from torchrl_diffil.analysis import report as R

    m = _metrics(12)  # planned 300: an incomplete run
    m["history"][-1]["memory/peak_rss_mib"] = 2048.0
    m["config"] = {"budget": {"name": "paper"}, "device": "cpu", "bf16": False, "threads_model": 1, "threads_rl": 1}
    (tmp_path / "run" / "seed0").mkdir(parents=True)
    (tmp_path / "run" / "seed0" / "metrics.json").write_text(json.dumps(m))
    a = learning.argparse.Namespace(scenario="pend-to-pend", method="diffil", seed=0, tag="t", stopped=None)
    assert learning.cmd_summarize(a, []) == 0
    result = tmp_path / "results" / "learning_pend-to-pend_t.json"
    from_run = R.write_report([tmp_path / "run" / "seed0"], tmp_path / "a")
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


def test_a_view_copy_is_reported_as_the_paper_scenario_only_when_it_renders_identically(learning, tmp_path,
                                                                                       monkeypatch):
    """``summarize --same-as``: a run whose target is a registered copy of a paper env's view is
    grouped with that scenario's runs (at today's rendering), after a frame-by-frame check; a
    different view or other hyperparameters are refused, naming the difference."""
    import yaml

    from torchrl_diffil.envs import registered_env_ids, unregister_env

    learning.SAME_AS_STEPS = 20  # the module is loaded per test: no reset needed
    camera = {"lookat": [0.0, 0.0, 0.6], "distance": 1.35 / 0.8284, "azimuth": 90.0, "elevation": 0.0}
    entry = {"dm_control": {"domain": "pendulum", "task": "swingup"}, "state_dim": 3, "action_dim": 1,
             "image_size": 32, "expert_episode_length": 1000, "random_episode_length": 200, "family": "pendulum",
             "visual_radii": {"pole": 0.045}}
    envs = tmp_path / "envs.yaml"
    envs.write_text(yaml.safe_dump({"envs": [{**entry, "id": "pend_copy", "camera": camera},
                                             {**entry, "id": "pend_wide", "camera": {**camera, "distance": 3.0}}]}))
    ref = yaml.safe_load((ROOT / "recipes" / "config" / "scenario" / "pend-to-pend.yaml").read_text())

    def summarize(target, descriptions=None, **changes):
        m = _metrics(3)
        m["config"] = {"scenario": {**ref, "id": f"pend-to-{target}", "target": target, **changes}, "envs": str(envs)}
        m["render_revisions"] = {"pend": 1, target: 1}
        if descriptions is not None:
            m["env_descriptions"] = descriptions
        (tmp_path / "run" / "seed0").mkdir(parents=True, exist_ok=True)
        (tmp_path / "run" / "seed0" / "metrics.json").write_text(json.dumps(m))
        a = learning.argparse.Namespace(scenario=f"pend-to-{target}", method="diffil", seed=0, tag="v", stopped=None,
                                        same_as="pend-to-pend")
        learning.cmd_summarize(a, [])
        return json.loads((tmp_path / "results" / f"learning_pend-to-{target}_v.json").read_text())

    try:
        r = summarize("pend_copy")
        assert r["scenario"] == "pend-to-pend" and r["config"]["scenario"]["id"] == "pend-to-pend_copy"
        assert r["same_as"]["envs"]["pend_copy"]["as"] == "pend" and r["same_as"]["envs"]["pend_copy"]["same"]
        assert r["render_revisions"]["pend"] == 1
        assert not r["same_as"]["envs"]["pend_copy"]["description_recorded_by_run"]
        from torchrl_diffil.envs import RENDER_REVISIONS, registered_description

        r = summarize("pend_copy", descriptions={"pend_copy": registered_description("pend_copy")})
        assert r["same_as"]["envs"]["pend_copy"]["description_recorded_by_run"]
        with pytest.raises(SystemExit, match="pend_copy is registered differently today"):
            summarize("pend_copy", descriptions={"pend_copy": "another camera"})
        monkeypatch.setitem(RENDER_REVISIONS, "pend", 2)  # pend re-rendered after the run
        r = summarize("pend_copy")
        assert r["render_revisions"]["pend"] == 1  # the source the run used itself: the rendering it saw
        with pytest.raises(SystemExit, match="env pend_wide is not pend"):
            summarize("pend_wide")
        with pytest.raises(SystemExit, match="hyperparameters differ.*lambda_disc"):
            summarize("pend_copy", lambda_disc=1.0)
        with pytest.raises(SystemExit, match="hyperparameters differ.*target_shifts"):
            summarize("pend_copy", target_shifts=[{"colour": "brg"}])
    finally:
        for env_id in registered_env_ids():
            unregister_env(env_id)


def test_generated_blocks_are_replaced_by_their_commands_table_only(learning):
    text = ("intro\n<!-- generated by: make table -->\nold | row\n<!-- end of generated table -->\nkept\n"
            "<!-- generated by: other -->\n<!-- end of generated table -->\n")
    outputs = {"make table": "| a |\n| 1 |\n\nruns in each cell: ...\n", "other": "| b |\n"}
    new = learning.regenerate(text, run=outputs.__getitem__)
    assert new == ("intro\n<!-- generated by: make table -->\n| a |\n| 1 |\n<!-- end of generated table -->\nkept\n"
                   "<!-- generated by: other -->\n| b |\n<!-- end of generated table -->\n")
    assert learning.regenerate(new, run=outputs.__getitem__) == new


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
