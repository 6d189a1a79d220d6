"""The DIFF-IL recipe: smoke run, kill-and-resume, config validation, the paper's tables."""
import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch
import yaml

from _tiny import RECIPE, ROOT, TINY_OVERRIDES as TINY


def _run(args, timeout=600, env_extra=None, **kw):
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    env.update({"MUJOCO_GL": "egl", "WANDB_MODE": "offline", "PYTHONWARNINGS": "ignore", **(env_extra or {})})
    return subprocess.run([sys.executable, str(RECIPE), *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout, **kw)


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory, data_dir):
    out = tmp_path_factory.mktemp("run") / "smoke"
    res = _run([*TINY, f"out_dir={out}", f"data_dir={data_dir}"])
    assert res.returncode == 0, res.stderr[-3000:]
    return out, res


def test_smoke_run_outputs(smoke_run):
    out, res = smoke_run
    m = json.loads((out / "metrics.json").read_text())
    assert m["epochs_done"] == 1 and m["env_steps"] == 50
    assert len(m["eval_returns"]) == 1
    row = m["history"][0]
    for key in ("model/loss_critic", "model/wasserstein_frame", "model/acc_seq_source_expert",
                "sac/loss_qvalue", "reward/mean", "eval/return", "time/wall_s", "eval/final_mean",
                "reward/frac_near_zero", "labels/max_mode_gap", "labels/product_target_learner_eval",
                "grad_encoder/reconstruction", "health/failed"):
        assert key in row and row[key] == row[key], key  # present and not NaN
    # every epoch says whether the run is healthy, in the metrics and on the console
    assert isinstance(row["health/flags"], list) and row["health/verdict"] in res.stdout
    assert m["health"]["epochs"] == 1 and isinstance(m["health"]["healthy_last"], bool)
    assert m["final_eval"]["epoch"] == 1 and len(m["final_eval"]["returns"]) == 1
    assert (out / "checkpoint.pt").stat().st_size > 0
    assert (out / "learning_curve.png").stat().st_size > 1000
    assert (out / "logs" / "scalars" / "eval" / "return.csv").exists() or \
        any("return" in p.name for p in (out / "logs").rglob("*.csv"))
    assert "mean of the last 10 evaluation episodes" in res.stdout
    ck = torch.load(out / "checkpoint.pt", weights_only=True)  # safe format
    assert int(ck["epoch"]) == 1


def test_refuses_to_overwrite_a_run(smoke_run, data_dir):
    out, _ = smoke_run
    before = (out / "checkpoint.pt").read_bytes()
    res = _run([*TINY, f"out_dir={out}", f"data_dir={data_dir}"])
    assert res.returncode != 0 and "resume=true" in res.stderr
    assert (out / "checkpoint.pt").read_bytes() == before


def test_kill_and_resume(tmp_path, data_dir):
    out = tmp_path / "killed"
    args = [*TINY, "budget.epochs=3", f"out_dir={out}", f"data_dir={data_dir}"]
    env = {**os.environ, "MUJOCO_GL": "egl", "PYTHONWARNINGS": "ignore"}
    proc = subprocess.Popen([sys.executable, str(RECIPE), *args], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ckpt = out / "checkpoint.pt"
    deadline = time.time() + 400
    while time.time() < deadline and proc.poll() is None:
        if ckpt.exists() and int(torch.load(ckpt, weights_only=True)["epoch"]) >= 1:
            break
        time.sleep(0.5)
    assert proc.poll() is None, "run ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    ck = torch.load(ckpt, weights_only=True)  # never corrupt: written atomically
    epoch_at_kill = int(ck["epoch"])
    tl_at_kill = ck["target_learner"]["data"]["pixels"][: int(ck["target_learner"]["size"])].clone()
    assert 1 <= epoch_at_kill < 3
    res = _run([*args, "resume=true"])
    assert res.returncode == 0, res.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    assert m["epochs_done"] == 3
    assert [r["epoch"] for r in m["history"]] == [1, 2, 3]
    assert m["render_revisions"] == {"pend": 1, "cs": 2}  # what a later resume checks
    # each process that trained the run is recorded with its code and machine
    assert [seg["from_epoch"] for seg in m["segments"]] == [0, epoch_at_kill]
    for seg in m["segments"]:
        assert seg["commit"] is None or len(seg["commit"]) == 40
        assert seg["machine"]["cpus"] == os.cpu_count() and "package_version" in seg
    # the resumed run continued from the stored B^TL: its oldest frames are still there
    ck2 = torch.load(ckpt, weights_only=True)
    assert torch.equal(ck2["target_learner"]["data"]["pixels"][: tl_at_kill.shape[0]], tl_at_kill)
    # logs were appended, not overwritten: epoch.csv has a row for every epoch
    rows = (out / "logs" / "scalars" / "epoch.csv").read_text().split()
    assert len(rows) >= 3


BAD_CONFIGS = [
    (["scenario=pend-to-walker"], "pend-to-walker"),
    (["scenario=nope"], "Could not find 'scenario/nope'; valid: cheetah-to-hopper, "),
    (["budget=huge"], "Could not find 'budget/huge'; valid: paper, quick, smoke"),
    (["method=gail"], "valid: diffil, no_seq_wgan"),
    (["scenario.alpha=1.5"], "scenario.alpha"),
    (["scenario.model_batch_size=-4"], "scenario.model_batch_size"),
    (["budget.epochs=-3"], "config key 'budget.epochs' = -3: must be positive"),
    (["scenario.lamda_disc=3"], "Key 'lamda_disc' not in 'ScenarioConfig'"),
    (["+lamda_disc=3"], "unknown config key(s) lamda_disc"),
    (["budget.epochs=many"], "Value 'many' of type 'str' could not be converted to Integer"),
    (["seed=["], "cannot parse the override 'seed=['"),
    (["logger=tensorboardx"], "valid: csv, wandb, none"),
    (["diffil.reward_batchnorm=batch"], "config key 'diffil.reward_batchnorm' = 'batch': valid: running, recalibrated"),
    (["diffil.critic_rows=expert"], "valid: domains, random"),
    (["diffil.reward_form=log"], "config key 'diffil.reward_form' = 'log': valid: positive, negative, mixed"),
    (["budget.health_expert_steps=-1"], "budget.health_expert_steps"),
    (["sac.alpha_init=0"], "config key 'sac.alpha_init' = 0.0: must be > 0"),
    (["budget.eval_episode_steps=-1"], "budget.eval_episode_steps"),
    (["diffil.batchnorm_eps=0"], "diffil.batchnorm_eps"),
    (["diffil.batchnorm_momentum=1.5"], "diffil.batchnorm_momentum"),
    (["sac_lr=3e-4"], "Could not override 'sac_lr': Key 'sac_lr' not in 'DIFFILRunConfig'; it is now 'sac.lr'"),
]


def _composed_error(overrides) -> str | None:
    """The message the recipe gives for ``overrides``, in this process: hydra composes the
    recipe's config and :func:`run_config` checks it, as ``recipes/diffil.py`` does before any
    work (``None``: the config is valid)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf

    from torchrl_diffil.trainers.config import DIFFILRunConfig
    from torchrl_diffil.trainers.run import run_config, user_error_message

    ConfigStore.instance().store(name="diffil_schema", node=DIFFILRunConfig)
    try:
        with initialize_config_dir(config_dir=str(RECIPE.parent / "config"), version_base="1.3"):
            values = OmegaConf.to_container(compose("diffil", overrides=list(overrides)), resolve=True)
        run_config(values)
    except Exception as err:  # noqa: BLE001 - every mistake must map to a message
        return user_error_message(err) or f"not a user error: {err!r}"
    return None


def test_bad_configs_each_get_their_message():
    assert _composed_error(TINY) is None
    for override, message in BAD_CONFIGS:
        got = _composed_error([*TINY, *override])
        assert got is not None and message in got, (override, got)


# the command line, once per path a mistake takes to the user (each message is checked in process
# above): hydra's composition, our value checks, hydra's override parser
@pytest.mark.parametrize("override, message", [BAD_CONFIGS[i] for i in (1, 6, 10)])
def test_bad_config_fails_before_work(tmp_path, override, message):
    """A user's mistake: one clear line on stderr, exit code 2, no traceback, nothing built."""
    out = tmp_path / "bad"
    res = _run([*TINY, f"out_dir={out}", f"data_dir={tmp_path / 'd'}", *override], timeout=120)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    assert message in lines[0] and "Traceback" not in res.stderr + res.stdout
    assert not (tmp_path / "d").exists()  # no dataset was built
    assert not out.exists()  # nothing written


def test_bad_config_full_traceback_on_request(tmp_path):
    res = _run([*TINY, f"out_dir={tmp_path / 'bad'}", "budget.epochs=-3"], timeout=120,
               env_extra={"HYDRA_FULL_ERROR": "1"})
    assert res.returncode == 1 and "Traceback" in res.stderr and "ConfigError" in res.stderr


def test_user_error_messages_in_process():
    """How each kind of mistake becomes one line (without a subprocess)."""
    from hydra.errors import ConfigCompositionException, MissingConfigException, OverrideParseException
    from omegaconf.errors import ValidationError

    from torchrl_diffil.trainers.config import ConfigError
    from torchrl_diffil.trainers.run import user_error_message

    assert user_error_message(ConfigError("config key 'seed' = -1: bad")) == "config key 'seed' = -1: bad"
    missing = MissingConfigException("In 'diffil': Could not find 'budget/x'\n\nAvailable options in 'budget':\n\tpaper",
                                     missing_cfg_file="budget/x", options=["paper", "quick"])
    assert user_error_message(missing) == "In 'diffil': Could not find 'budget/x'; valid: paper, quick"
    try:
        try:
            raise ValidationError("Value 'x' could not be converted to Integer\n    full_key: seed")
        except ValidationError as cause:
            raise ConfigCompositionException("Error merging override seed=x") from cause
    except ConfigCompositionException as err:
        assert user_error_message(err) == "Error merging override seed=x: Value 'x' could not be converted to Integer"
    assert user_error_message(OverrideParseException("a=[", "no viable alternative")) == \
        "cannot parse the override 'a=[': no viable alternative"
    assert user_error_message(RuntimeError("a real fault")) is None
    assert user_error_message(ValueError("not ours")) is None


def test_run_hydra_main_keeps_the_traceback_of_a_real_fault(capsys, monkeypatch):
    from torchrl_diffil.trainers.config import ConfigError
    from torchrl_diffil.trainers.run import run_hydra_main

    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)

    def fault():
        raise RuntimeError("disk on fire")

    with pytest.raises(SystemExit) as ex:
        run_hydra_main(fault, task_function=fault)
    err = capsys.readouterr().err
    assert ex.value.code == 1 and "Traceback" in err and "RuntimeError: disk on fire" in err
    assert "HYDRA_FULL_ERROR" not in os.environ  # restored

    def mistake():
        raise ConfigError("config key 'seed' = -1: must be >= 0")

    with pytest.raises(SystemExit) as ex:
        run_hydra_main(mistake)
    assert ex.value.code == 2 and capsys.readouterr().err == "error: config key 'seed' = -1: must be >= 0\n"
    monkeypatch.setenv("HYDRA_FULL_ERROR", "1")
    with pytest.raises(ConfigError):
        run_hydra_main(mistake)
    assert os.environ["HYDRA_FULL_ERROR"] == "1"


def test_unwritable_out_dir_reported(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    if os.access(ro, os.W_OK):  # running as root: permissions are not enforced
        blocker = tmp_path / "file"
        blocker.write_text("x")
        target = blocker / "sub"
    else:
        target = ro / "sub"
    res = _run([*TINY, f"out_dir={target}", f"data_dir={tmp_path / 'd'}"], timeout=120)
    assert res.returncode == 2 and "not writable" in res.stderr and str(target) in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


PAPER_PENDULUM = {  # Appendix B.3, "Hyperparameter setup for Pendulum tasks"
    "ip-to-idp": (1, 0.05, 128, 200, 2000), "idp-to-ip": (1, 0.05, 128, 200, 2000),
    "re2-to-re3": (1, 1, 64, 100, 2000), "re3-to-re2": (50, 1, 64, 100, 2000),
    "pend-to-cs": (50, 0.5, 128, 100, 1000), "pend-to-acrobot": (1, 10, 128, 100, 1000),
    "cs-to-pend": (50, 0.5, 128, 100, 1000), "cs-to-acrobot": (50, 10, 128, 100, 1000),
}
PAPER_MUJOCO = {  # Appendix B.3, "Hyperparameter setup for MuJoCo tasks"
    "walker-to-cheetah": (0.5, 1, 64, 100, 1000), "cheetah-to-walker": (0.02, 0.05, 64, 100, 1000),
    "hopper-to-cheetah": (0.1, 0.1, 64, 100, 1000), "cheetah-to-hopper": (0.05, 0.01, 64, 100, 1000),
    "walker-to-hopper": (1, 0.01, 64, 50, 1000), "hopper-to-walker": (0.02, 0.05, 64, 50, 1000),
}


def test_scenario_yamls_pin_the_paper_tables():
    from torchrl_diffil.envs import ALL_SCENARIOS, SANITY_SCENARIOS, SCENARIOS

    files = {p.stem: yaml.safe_load(p.read_text()) for p in (ROOT / "recipes/config/scenario").glob("*.yaml")}
    assert set(files) == set(ALL_SCENARIOS)
    # the same-domain sanity run reuses cs-to-pend's hyperparameters
    sanity = {k: v for k, v in files["pend-to-pend"].items() if k not in ("id", "source")}
    assert sanity == {k: v for k, v in files["cs-to-pend"].items() if k not in ("id", "source")}
    assert SANITY_SCENARIOS["pend-to-pend"] == (files["pend-to-pend"]["source"], files["pend-to-pend"]["target"])
    for sid, (d, g, bs, nm, nrl) in {**PAPER_PENDULUM, **PAPER_MUJOCO}.items():
        c = files[sid]
        assert (c["lambda_disc"], c["lambda_gen"], c["model_batch_size"], c["model_train_num"],
                c["rl_train_num"]) == (d, g, bs, nm, nrl), sid
        assert (c["source"], c["target"]) == SCENARIOS[sid]
        # shared table, with its exceptions
        mujoco = sid in PAPER_MUJOCO
        assert c["lambda_recon"] == ((0.5 if sid == "hopper-to-walker" else 1.0) if mujoco else 0.5)
        assert c["lambda_fcon"] == (0.1 if sid in ("ip-to-idp", "idp-to-ip") else 1.0)
        assert (c["lambda_gp"], c["alpha"], c["lambda_label_seq_source"], c["lambda_label_seq_target"],
                c["lambda_label_frame"], c["model_lr"]) == (10, 0.5, 10, 1e-3, 10, 1e-3)
        assert c["gp_scaled_by_disc"] is True  # chosen between the paper's two placements: the other diverged (docs/measurements.md)


def test_a_two_job_local_sweep_through_the_joblib_launcher(tmp_path, data_dir):
    """``-m hydra/launcher=joblib hydra.launcher.n_jobs=2 seed=0,1``: two tiny runs in parallel
    processes, one run directory each (``out_dir`` is swept with the seed), datasets shared."""
    base = tmp_path / "sweep"
    res = _run(["-m", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", "seed=0,1", *TINY,
                f"out_dir={base}/seed${{seed}}", f"data_dir={data_dir}", f"hydra.sweep.dir={tmp_path / 'multirun'}"])
    assert res.returncode == 0, res.stderr[-3000:]
    seeds = {}
    for k in (0, 1):
        m = json.loads((base / f"seed{k}" / "metrics.json").read_text())
        assert m["epochs_done"] == 1
        seeds[k] = m["seed"]
    assert seeds == {0: 0, 1: 1}
