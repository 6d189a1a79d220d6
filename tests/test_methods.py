"""Every comparison method and the oracle SAC line in the shared harness: one recipe line each,
health in every epoch, resume after an interruption equal to an unbroken run, config checks."""
import json
import os
import subprocess
import sys

import pytest
import torch

from _tiny import RECIPE, ROOT, SMOKE_BUDGET, TINY_OVERRIDES, tiny_config
from torchrl_diffil.objectives import BASELINE_NAMES, METHODS
from torchrl_diffil.trainers.config import DIFFILRunConfig, config_from_dict
from _recipe import build, evaluate, health, relabel, train
from torchrl_diffil.trainers.learners import LEARNERS, learner_class



#: per-method settings that keep the tiny run tiny (D3IL's feature step is the costliest)
#: (D3IL's feature model freezes within epoch 1, so the resumed epoch continues it frozen)
FAST = {"d3il": {"feature_batch_size": 2, "feature_steps": 3}}


def _cfg(method, out_dir, data_dir, epochs=1, **kw):
    from torchrl_diffil.trainers.learners import D3ILConfig

    if method == "d3il":
        kw["d3il"] = D3ILConfig(**FAST["d3il"])
    return tiny_config(out_dir, data_dir, method, budget={"epochs": epochs}, **kw)


def test_every_registered_method_has_a_learner():
    assert set(BASELINE_NAMES) == {"d3il", "degail", "gwil", "tpil", "oracle_sac", "constant_reward"}
    for name, spec in METHODS.items():
        assert spec.learner in LEARNERS, name
        assert learner_class(name) is LEARNERS[spec.learner]


def test_oracle_rewards_are_the_true_rewards(tmp_path, data_dir):
    trainer = build(_cfg("oracle_sac", tmp_path / "run", data_dir))
    assert trainer.buffers.keys() == {"target_learner"}  # no static dataset is loaded or built
    rewards = relabel(trainer)
    assert torch.equal(rewards, trainer.buffers["target_learner"].data["reward"].float().reshape(-1, 1))
    row = health(trainer, rewards)
    assert row["reward/corr_true"] == pytest.approx(1.0)
    assert "reward/frac_near_zero" not in row  # no saturation flag for a reward without a learned range


def test_the_constant_reward_control_pays_one_on_every_row_and_flags_nothing(tmp_path, data_dir):
    """The survival-bias control: a reward of 1 whatever the target does, no static dataset; its
    correlation with the true reward is undefined (a constant), so no health check fires on it."""
    from torchrl_diffil.trainers.health import health_flags
    from torchrl_diffil.trainers.learners.oracle import CONSTANT_REWARD

    trainer = build(_cfg("constant_reward", tmp_path / "run", data_dir))
    assert trainer.buffers.keys() == {"target_learner"}
    rewards = relabel(trainer)
    true = trainer.buffers["target_learner"].data["reward"].float().reshape(-1, 1)
    assert rewards.shape == true.shape and CONSTANT_REWARD > 0
    assert torch.equal(rewards, torch.full_like(true, CONSTANT_REWARD)) and true.std() > 0
    row = health(trainer, rewards)
    assert row["reward/corr_true"] is None and "reward/frac_near_zero" not in row
    assert health_flags(row, []) == []


def test_evaluation_episodes_have_the_budgeted_length(tmp_path, data_dir, monkeypatch):
    """``budget.eval_episode_steps`` cuts evaluation episodes (the smoke budget's 200 steps);
    0 is the target's whole episode, as the paper evaluates."""
    import torchrl_diffil.trainers.imitation as imitation

    lengths = []
    monkeypatch.setattr(imitation, "evaluate_policy",
                        lambda env, policy, episodes, max_steps: lengths.append(max_steps) or [0.0] * episodes)
    for steps in (7, 0):
        trainer = build(tiny_config(tmp_path / str(steps), data_dir, "oracle_sac",
                                    budget={"eval_episode_steps": steps}))
        trainer.epoch = 1
        assert evaluate(trainer)["eval/return_per_step"] == 0.0
    assert SMOKE_BUDGET["eval_episode_steps"] == 100
    assert lengths == [7, 7, 1000, 1000]  # the running-mean episode and the final-mean episode


def _state(trainer):
    return {**trainer.learner.state_dict(), "sac": trainer.sac.loss.state_dict()}


def _assert_same(a, b, where=""):
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _assert_same(a[k], b[k], f"{where}/{k}")
    elif isinstance(a, torch.Tensor):
        assert torch.equal(a, b), where
    else:
        assert a == b, where


@pytest.mark.parametrize("method", BASELINE_NAMES)
def test_recipe_run_then_resume_equals_an_unbroken_run(method, tmp_path, data_dir):
    """``recipes/diffil.py method=<m> budget=smoke`` runs one epoch; resuming it for a second
    epoch gives the same models, SAC and evaluation returns as two epochs without a break."""
    out = tmp_path / "recipe"
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    env.update({"MUJOCO_GL": "egl", "WANDB_MODE": "offline", "PYTHONWARNINGS": "ignore"})
    fast = [f"{method}.{k}={v}" for k, v in FAST.get(method, {}).items()]
    res = subprocess.run([sys.executable, str(RECIPE), f"method={method}", *TINY_OVERRIDES, *fast, f"out_dir={out}",
                          f"data_dir={data_dir}"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    assert m["method"] == method and m["epochs_done"] == 1
    row = m["history"][0]
    assert row["health/verdict"] in res.stdout and isinstance(row["health/flags"], list)
    for key in ("reward/mean", "reward/corr_true", "sac/loss_qvalue", "eval/return", "memory/peak_rss_mib"):
        assert key in row, key
    assert all(v == v for k, v in row.items() if k.startswith(("model/", "sac/")))  # no NaN
    if learner_class(method).batch_keys:
        assert any(k.startswith("model/loss_") for k in row)  # the method's own losses are logged

    cfg = config_from_dict(m["config"])
    cfg.budget.epochs, cfg.resume = 2, True
    resumed = build(cfg)
    train(resumed)
    unbroken = build(_cfg(method, tmp_path / "unbroken", data_dir, epochs=2))
    train(unbroken)
    assert resumed.eval_returns == unbroken.eval_returns
    _assert_same(_state(resumed), _state(unbroken))


@pytest.mark.parametrize("method, key, value", [
    ("tpil", "reward", "bogus"), ("tpil", "grl_lambda", -1.0), ("tpil", "reward_eps", 0.0),
    ("degail", "latent_dim", 0), ("degail", "label_smoothing", 1.0), ("degail", "unbiased_mi_decay", 1.0),
    ("degail", "max_mi", 0.1), ("d3il", "reward_form", "bogus"), ("gwil", "sinkhorn_reg", 0.0),
    ("diffil", "critic_rows", "expert"), ("diffil", "batchnorm_momentum", 1.5), ("diffil", "health_grad_every", -1),
    ("diffil", "start_rows_per_buffer", -1), ("diffil", "start_rows_per_buffer", 128),
    ("diffil", "frame_label_target", "late")])
def test_a_bad_method_value_fails_validation_naming_the_key(method, key, value):
    from torchrl_diffil.trainers.config import ConfigError, validate

    cfg = DIFFILRunConfig(method=method)
    validate(cfg)  # the defaults are valid
    setattr(getattr(cfg, method), key, value)
    with pytest.raises(ConfigError, match=rf"config key '{method}\.{key}' = "):
        validate(cfg)


@pytest.mark.parametrize("method", [m for m in BASELINE_NAMES if m not in ("oracle_sac", "constant_reward")])
def test_a_method_section_rejects_an_unknown_key(method):
    from torchrl_diffil.trainers.config import ConfigError

    with pytest.raises(ConfigError, match=rf"{method}\.no_such_key"):
        config_from_dict({"method": method, method: {"no_such_key": 1}})


def test_the_recipe_loop_reproduces_the_pinned_fixed_seed_run(tmp_path, data_dir):
    """The tiny DIFF-IL run (2 epochs, seed 0) through ``recipes/diffil.py``'s loop logs the same
    losses, diagnostics, rewards and evaluation returns as the trainer class it replaced (pinned
    in ``tests/data/tiny_run_metrics.json``, with the commit and CPU that made them), to float
    rounding: moving the loop changed no draw of any random stream and no computation."""
    pinned = json.loads((ROOT / "tests" / "data" / "tiny_run_metrics.json").read_text())
    # the pin predates pend-to-cs's own B^TR label weight: it ran Eq. A.4
    metrics = train(build(tiny_config(tmp_path / "run", data_dir, budget={"epochs": 2},
                                      diffil={"lambda_label_seq_target_random": None})))
    assert metrics["eval_returns"] == pytest.approx(pinned["eval_returns"], rel=1e-3, abs=1e-3)
    for got, ref in zip(metrics["history"], pinned["history"], strict=True):
        for key, value in ref.items():
            assert got[key] == pytest.approx(value, rel=1e-3, abs=1e-4), key


def test_the_comparison_losses_declare_the_reward_protocol():
    """TPIL, DeGAIL and D3IL expose their reward as ``RewardSource``; ``SequenceReward.from_loss``
    refuses anything else by naming what it lacks."""
    from torchrl_diffil.objectives import RewardSource
    from torchrl_diffil.objectives.d3il import D3ILLoss
    from torchrl_diffil.objectives.degail import DeGAILLoss
    from torchrl_diffil.objectives.tpil import TPILLoss
    from torchrl_diffil.transforms import SequenceReward

    for cls in (TPILLoss, DeGAILLoss, D3ILLoss):
        for member in ("reward_encoder", "reward_modules", "reward_head", "reward_range"):
            assert hasattr(cls, member), (cls.__name__, member)

    class NotALoss:
        reward_head = staticmethod(lambda z: z)

    assert not isinstance(NotALoss(), RewardSource)
    with pytest.raises(TypeError, match="NotALoss is not a RewardSource: it lacks reward_encoder, reward_modules, "
                                        "reward_range"):
        SequenceReward.from_loss(NotALoss())


def test_the_sac_section_reaches_the_learners_loss_and_optimizer(tmp_path):
    """``sac.alpha_init`` / ``lr`` / ``gamma`` / ``tau`` given in a run config are the ones SAC trains with
    (the α screen of docs/stability.md set ``sac.alpha_init=0.1``)."""
    from types import SimpleNamespace

    from torchrl.data import Bounded
    from torchrl_diffil.trainers.imitation import make_sac

    torch.manual_seed(0)
    env = SimpleNamespace(action_spec=Bounded(-1.0, 1.0, shape=(1,)))  # make_sac reads only the action spec
    cfg = tiny_config(tmp_path, tmp_path, sac={"alpha_init": 0.1, "lr": 3e-4, "gamma": 0.95, "tau": 0.01})
    sac = make_sac(cfg, env, torch.device("cpu"))
    assert float(sac.loss.log_alpha.detach().exp()) == pytest.approx(0.1)
    assert {g["lr"] for g in sac.optimizer.param_groups} == {3e-4}
    assert float(sac.loss.value_estimator.gamma) == pytest.approx(0.95)
    assert sac.target_updater.eps == pytest.approx(1 - 0.01)  # torchrl's SoftUpdate keeps 1 - tau
    default = make_sac(tiny_config(tmp_path, tmp_path), env, torch.device("cpu"))
    assert float(default.loss.log_alpha.detach().exp()) == pytest.approx(1.0)
