"""Scenarios as data: a user's pair of envs (with visual shifts) from a YAML file outside the
package, the hyperparameters it inherits from its target's family, and what is refused."""
import inspect
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

from _tiny import SMOKE_BUDGET
from torchrl_diffil.envs.scenarios import scenario_envs
from torchrl_diffil.trainers.config import (FAMILY_DEFAULTS, SCENARIO_HYPERPARAMETERS, ConfigError, config_from_dict,
                                            validate)

ROOT = Path(__file__).resolve().parents[1]
SHIFTED = {"id": "pend-to-pend_brg", "source": "pend", "target": "pend", "target_shifts": [{"colour": "brg"}]}


@pytest.mark.parametrize("family, reference", [("pendulum", "cs-to-pend"), ("mujoco", "cheetah-to-walker")])
def test_family_defaults_are_the_reference_scenarios_values(family, reference):
    paper = yaml.safe_load((ROOT / "recipes" / "config" / "scenario" / f"{reference}.yaml").read_text())
    assert {k: paper[k] for k in SCENARIO_HYPERPARAMETERS} == FAMILY_DEFAULTS[family]


def _defaults(fn) -> dict:
    return {k: v.default for k, v in inspect.signature(fn).parameters.items() if v.default is not inspect.Parameter.empty}


def test_library_defaults_are_the_recipes():
    """One home per default: a loss, model or SAC built with the library's defaults is the one
    the recipe runs (the per-task weights: the pendulum reference task's), and the recipe's YAML
    sets nothing the schema already defaults to."""
    from dataclasses import asdict, fields

    from torchrl_diffil.modules import make_diffil_models
    from torchrl_diffil.modules.sac import make_sac_loss
    from torchrl_diffil.objectives import DIFFILLoss
    from torchrl_diffil.transforms import DIFFILReward
    from torchrl_diffil.trainers.config import DIFFILRunConfig, SACConfig

    loss, recipe = _defaults(DIFFILLoss.__init__), asdict(DIFFILRunConfig().diffil)  # resolved for cs-to-pend
    shared = {k for k in loss if k in SCENARIO_HYPERPARAMETERS}
    assert shared >= {"lambda_disc", "lambda_gen", "lambda_gp", "alpha", "gp_scaled_by_disc"}
    assert {k: loss[k] for k in shared} == {k: FAMILY_DEFAULTS["pendulum"][k] for k in shared}
    in_loss = {k for k in recipe if k in loss}
    assert in_loss == {"reconstruction_scale", "critic_rows", "lambda_label_seq_target_random", "frame_label_target"}
    assert {k: loss[k] for k in in_loss} == {k: recipe[k] for k in in_loss}
    models = _defaults(make_diffil_models)
    assert (models["batchnorm_eps"], models["batchnorm_momentum"]) == (recipe["batchnorm_eps"], recipe["batchnorm_momentum"])
    assert _defaults(DIFFILReward.__init__)["frame_index"] == recipe["reward_frame_index"]
    sac = _defaults(make_sac_loss)
    assert {k: sac[k] for k in ("gamma", "tau", "alpha_init")} == \
        {k: getattr(SACConfig(), k) for k in ("gamma", "tau", "alpha_init")}
    schema = DIFFILRunConfig()
    recipe_yaml = yaml.safe_load((ROOT / "recipes" / "config" / "diffil.yaml").read_text())
    own = {k: v for k, v in recipe_yaml.items() if k not in ("defaults", "hydra")}
    assert own and all(k in {f.name for f in fields(schema)} for k in own)
    assert [k for k, v in own.items() if v == getattr(schema, k)] == []


def test_a_run_config_stored_before_the_method_sections_reads_as_today():
    from torchrl_diffil.trainers.config import variant_options

    old = {"scenario": {"id": "pend-to-cs", "source": "pend", "target": "cs"}, "sac_lr": 3e-4, "rl_batch_size": 256,
           "critic_rows": "random", "reward_batchnorm": "recalibrated", "health_grad_every": 2}
    cfg = config_from_dict(old)
    assert (cfg.sac.lr, cfg.sac.batch_size, cfg.diffil.critic_rows, cfg.diffil.health_grad_every) == \
        (3e-4, 256, "random", 2)
    assert variant_options(old) == {"sac.lr": 3e-4, "diffil.critic_rows": "random"}
    with pytest.raises(ConfigError, match=r"unknown config key\(s\) sac_learning_rate"):
        config_from_dict({**old, "sac_learning_rate": 1.0})


def test_a_stored_run_from_before_the_freeze_default_reads_as_trained_to_the_end():
    """diffil.freeze_after_epochs became 50 after runs had stored whole diffil sections without it:
    those ran unfrozen and are reported as such; a section written by hand gets today's default."""
    from torchrl_diffil.trainers.config import DIFFILConfig, variant_options

    steps = DIFFILConfig().critic_steps_per_generator_step  # a key every stored diffil section has
    stored = {"method": "diffil", "diffil": {"critic_steps_per_generator_step": steps, "critic_rows": "domains"}}
    assert config_from_dict(stored).diffil.freeze_after_epochs is None
    assert variant_options(stored) == {"diffil.freeze_after_epochs": None}
    by_hand = {"method": "diffil", "diffil": {"critic_rows": "domains"}}
    assert config_from_dict(by_hand).diffil.freeze_after_epochs == 50 and variant_options(by_hand) == {}


def test_the_btr_label_weight_is_the_scenarios_setting_unless_given():
    """``diffil.lambda_label_seq_target_random`` left at "scenario" runs 10 on pend-to-cs (its
    setting, docs/stability.md) and Eq. A.4 (None) elsewhere, composed as the recipe composes; a
    value on the command line wins; a run stored before the option existed ran Eq. A.4 and is
    reported apart from today's pend-to-cs runs, one stored with 10 is not."""
    from hydra import compose, initialize_config_dir
    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf

    from torchrl_diffil.trainers.config import DIFFILConfig, DIFFILRunConfig, ScenarioConfig, variant_options
    from torchrl_diffil.trainers.run import run_config

    ConfigStore.instance().store(name="diffil_schema", node=DIFFILRunConfig)

    def composed(*overrides):
        with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base="1.3"):
            values = OmegaConf.to_container(compose("diffil", overrides=list(overrides)), resolve=True)
        return run_config(values).diffil.lambda_label_seq_target_random

    assert composed("scenario=pend-to-cs") == 10.0
    assert composed("scenario=cs-to-pend") is None and composed("scenario=re2-to-re3") is None
    assert composed("scenario=pend-to-cs", "diffil.lambda_label_seq_target_random=null") is None
    given = composed("scenario=cs-to-pend", "diffil.lambda_label_seq_target_random=10")
    assert given == 10.0 and isinstance(given, float)  # one spelling of the value: stored runs group as one
    shared = DIFFILConfig()  # resolved into a copy: the section given stays as it was
    assert DIFFILRunConfig(scenario=ScenarioConfig(id="pend-to-cs", source="pend", target="cs"),
                           diffil=shared).diffil.lambda_label_seq_target_random == 10.0
    assert shared.lambda_label_seq_target_random == "scenario"
    assert DIFFILRunConfig(diffil=shared).diffil.lambda_label_seq_target_random is None  # cs-to-pend
    unresolved = DIFFILRunConfig()
    unresolved.diffil.lambda_label_seq_target_random = "scenario"
    with pytest.raises(ConfigError, match="not resolved for the scenario"):
        validate(unresolved)
    steps = DIFFILConfig().critic_steps_per_generator_step
    old = {"method": "diffil", "scenario": {"id": "pend-to-cs"}, "diffil": {"critic_steps_per_generator_step": steps}}
    assert config_from_dict(old).diffil.lambda_label_seq_target_random is None
    assert variant_options(old) == {"diffil.lambda_label_seq_target_random": None, "diffil.freeze_after_epochs": None}
    today = {**old, "diffil": {**old["diffil"], "lambda_label_seq_target_random": 10.0, "freeze_after_epochs": 50}}
    assert variant_options(today) == {}
    assert variant_options({**today, "scenario": {"id": "cs-to-pend"}}) == {"diffil.lambda_label_seq_target_random": 10.0}
    with pytest.raises(ConfigError, match="lambda_label_seq_target_random' = 'scenarios': must be >= 0, null"):
        validate(DIFFILRunConfig(diffil=DIFFILConfig(lambda_label_seq_target_random="scenarios")))


def test_a_user_scenario_inherits_its_target_family_and_says_so():
    cfg = validate(config_from_dict({"scenario": {"id": "cheetah-to-cheetah_far", "source": "cheetah",
                                                  "target": "cheetah", "lambda_disc": 0.5}}))
    s = cfg.scenario
    assert s.lambda_disc == 0.5  # given
    assert s.model_batch_size == FAMILY_DEFAULTS["mujoco"]["model_batch_size"]  # inherited
    assert s.inherited.startswith("mujoco family defaults") and "lambda_gen" in s.inherited
    assert "lambda_disc" not in s.inherited
    paper = validate(config_from_dict({"scenario": yaml.safe_load(
        (ROOT / "recipes" / "config" / "scenario" / "pend-to-cs.yaml").read_text())}))
    assert paper.scenario.inherited == ""  # the paper's scenarios give every value


def test_scenario_ids_name_their_envs():
    assert scenario_envs("cs-to-pend") == ("cs", "pend")
    assert scenario_envs("pend-to-pend_brg") == ("pend", "pend")
    with pytest.raises(KeyError, match="<source>-to-<target>_<name>"):
        scenario_envs("my-pair")


@pytest.mark.parametrize("scenario, message", [
    ({"id": "cs-to-pend", "source": "cs", "target": "pend", "target_shifts": [{"colour": "brg"}]},
     "cs-to-pend is a paper scenario, without shifts"),
    ({"id": "pend-to-cs_x", "source": "pend", "target": "pend"}, "scenario pend-to-cs_x is ('pend', 'cs')"),
    ({"id": "mypair", "source": "pend", "target": "pend"}, "<source>-to-<target>_<name>"),
    ({"id": "pend-to-nope_x", "source": "pend", "target": "nope"}, "scenario.target"),
    ({**SHIFTED, "target_shifts": [{"sepia": 1}]}, "scenario.target_shifts"),
])
def test_bad_scenarios_are_refused_naming_the_key(scenario, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        validate(config_from_dict({"scenario": scenario}))


def test_a_scenario_file_outside_the_package_runs_end_to_end(tmp_path, data_dir):
    """``--config-dir`` adds a user's scenario; the run builds shifted target datasets (their
    manifests record the shift), writes the resolved config, and trains one smoke epoch."""
    conf = tmp_path / "myconf" / "scenario"
    conf.mkdir(parents=True)
    (conf / "pend-to-pend_brg.yaml").write_text(yaml.safe_dump(SHIFTED))
    out = tmp_path / "run"
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    env.update({"MUJOCO_GL": "egl", "WANDB_MODE": "offline", "PYTHONWARNINGS": "ignore"})
    res = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "diffil.py"), "--config-dir", str(tmp_path / "myconf"),
         "scenario=pend-to-pend_brg", "budget=smoke", "scenario.model_train_num=5", "scenario.model_batch_size=8",
         "scenario.rl_train_num=5", "sac.batch_size=32", "progress=false", "threads_model=1",
         f"out_dir={out}", f"data_dir={data_dir}"],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    resolved = yaml.safe_load((out / "config.yaml").read_text())["scenario"]
    assert resolved["target_shifts"] == [{"colour": "brg"}] and resolved["source_shifts"] == []
    assert resolved["inherited"].startswith("pendulum family defaults")
    assert json.loads((out / "metrics.json").read_text())["epochs_done"] == 1
    manifests = {p.parent.name: json.loads(p.read_text()) for p in Path(data_dir).glob("pend_*_300_s0_32px*/manifest.json")}
    shifted = [m for m in manifests.values() if m.get("shifts")]
    # B^TR and the target expert the health check scores are rendered shifted; B^SE, B^SR are plain
    assert sorted(m["policy"] for m in shifted) == ["expert", "random"]
    assert all(m["shifts"] == [{"colour": "brg"}] for m in shifted)


def test_the_learner_env_and_its_initial_buffer_see_the_target_shift(tmp_path, data_dir):
    from torchrl_diffil.envs import find_transform
    from torchrl_diffil.trainers.config import BudgetConfig, DIFFILRunConfig, ScenarioConfig
    from _recipe import build
    from torchrl_diffil.transforms import ColourPermute

    cfg = DIFFILRunConfig(scenario=ScenarioConfig(**SHIFTED), method="oracle_sac", data_dir=str(data_dir),
                          budget=BudgetConfig(**{**SMOKE_BUDGET, "tl_init_size": 50}), out_dir=str(tmp_path / "run"),
                          progress=False)
    trainer = build(validate(cfg))
    assert find_transform(trainer.env, ColourPermute).order == "brg"
    stored = trainer.buffers["target_learner"].data
    # B^TL's frames are the shifted renders: replaying the same seed through a plain env and
    # permuting its frames gives them back
    from torchrl_diffil.data.datasets import collect_transitions

    plain = collect_transitions("pend", None, 50, episode="learner", seed=cfg.seed + 1, progress=False)
    assert torch.equal(stored["pixels"], plain["pixels"][:, [2, 0, 1]])


BENCH_SCENARIOS = ROOT / "benchmarks" / "scenarios"


def _benchmark_scenarios():
    """Each committed benchmark scenario with the envs file that registers its envs (or None)."""
    defines = {}
    for path in sorted(BENCH_SCENARIOS.glob("*_envs.yaml")):
        for entry in yaml.safe_load(path.read_text())["envs"]:
            defines[entry["id"]] = path
    for path in sorted((BENCH_SCENARIOS / "scenario").glob("*.yaml")):
        scen = yaml.safe_load(path.read_text())
        files = {defines[e] for e in (scen.get("source"), scen.get("target")) if e in defines}
        assert len(files) <= 1, (path, files)
        yield pytest.param(path.stem, next(iter(files), None), id=path.stem)


@pytest.mark.parametrize("scenario, envs_file", list(_benchmark_scenarios()))
def test_the_benchmark_scenarios_compose_and_validate(scenario, envs_file):
    """The screens of the stability study (docs/notes/2026-12-18-stability-study.md) stay runnable: hydra composes each committed scenario
    through ``--config-dir benchmarks/scenarios`` with its envs file, and the recipe's checks pass."""
    from hydra import compose, initialize_config_dir
    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf

    from torchrl_diffil.envs import ENV_SPECS, registered_env_ids, unregister_env
    from torchrl_diffil.trainers.config import DIFFILRunConfig
    from torchrl_diffil.trainers.run import run_config

    ConfigStore.instance().store(name="diffil_schema", node=DIFFILRunConfig)
    before = set(registered_env_ids())
    overrides = [f"scenario={scenario}", f"hydra.searchpath=[file://{BENCH_SCENARIOS}]"]
    if envs_file is not None:
        overrides.append(f"envs={envs_file}")
    try:
        with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base="1.3"):
            values = OmegaConf.to_container(compose("diffil", overrides=overrides), resolve=True)
        cfg = run_config(values)
        assert cfg.scenario.id == scenario
        assert {cfg.scenario.source, cfg.scenario.target} <= {*ENV_SPECS, *registered_env_ids()}
    finally:
        for env_id in set(registered_env_ids()) - before:
            unregister_env(env_id)
