"""Run-health diagnostics: reward distribution, label modes, encoder gradients, verdicts."""
import math
from types import SimpleNamespace

import pytest
import torch

from _batches import BUFFERS, diffil_batch
from _recipe import build, health, train
from _tiny import tiny_config
from torchrl_diffil.modules import make_diffil_models
from torchrl_diffil.modules.networks import LabelNet
from torchrl_diffil.objectives import DIFFILLoss
from torchrl_diffil.trainers.health import (
    health_flags,
    health_summary,
    is_failure,
    reward_distribution,
    reward_exploitation,
)
from torchrl_diffil.trainers.learners.diffil import encoder_gradient_norms, feature_scale, label_means_by_mode

EPS = 1e-12


def test_reward_distribution_shares_and_correlation():
    cap = -math.log(EPS)
    r = torch.tensor([0.0, 0.0, 1.0, cap])
    stats = reward_distribution(r, 2 * r + 1, (0.0, cap))
    assert stats["reward/frac_near_zero"] == 0.5 and stats["reward/frac_near_max"] == 0.25
    assert stats["reward/corr_true"] == pytest.approx(1.0)
    assert "reward/frac_near_min" not in stats  # (0, -ln eps) has no negative end
    assert reward_distribution(r, -r, (0.0, cap))["reward/corr_true"] == pytest.approx(-1.0)
    # a constant reward has no correlation (undefined), not 0
    assert reward_distribution(torch.ones(5), torch.arange(5.0), (0.0, cap))["reward/corr_true"] is None
    with pytest.raises(ValueError, match="true rewards"):
        reward_distribution(r, torch.ones(3), (0.0, cap))
    # a reward without a bounded range (the true reward of oracle_sac) has no saturation shares
    unbounded = reward_distribution(r, r, None)
    assert not any(k.startswith("reward/frac_near") for k in unbounded)


def test_signed_reward_saturation_is_measured_at_both_logarithmic_ends():
    # a GAIL "mixed" reward log D - log(1 - D) in (ln eps, -ln eps): D ~ 0, 0.5, 0.5, ~1
    top = -math.log(1e-7)
    r = torch.tensor([-top, -0.5 * top, 0.0004, 0.9 * top])
    stats = reward_distribution(r, None, (-top, top))
    # the floor is where eps flattens the reward (D < 10 eps): half of it (D ~ eps**0.5) still ranks rows
    assert stats["reward/frac_near_min"] == 0.25 and stats["reward/frac_near_max"] == 0.25
    assert "reward/frac_near_zero" not in stats  # 0 is the middle of this range, not an end
    # GAIL's "negative" log(D + eps) in (ln eps, 0): its top end is linear, so "near" is within 1e-3
    neg = reward_distribution(torch.tensor([-top + 1.0, -0.0005, -0.5 * top]), None, (-top, 0.0))
    assert neg["reward/frac_near_min"] == pytest.approx(1 / 3) and neg["reward/frac_near_zero"] == pytest.approx(1 / 3)


def _healthy_row():
    return {"model/wasserstein_seq": 1.0, "model/gradient_penalty": 0.1, "reward/std": 0.5,
            "reward/frac_near_zero": 0.2, "reward/frac_near_max": 0.0, "labels/max_mode_gap": 0.05,
            "reward/corr_true": 0.6}


@pytest.mark.parametrize("change, flag", [
    ({"model/gradient_penalty": 12.0}, "critic unconstrained"),
    ({"reward/frac_near_zero": 0.95}, "reward saturated at 0"),
    ({"reward/frac_near_max": 0.95}, "reward saturated at -ln eps"),
    ({"reward/frac_near_min": 0.95}, "reward saturated at ln eps"),
    ({"reward/std": 0.0}, "reward constant"),
    ({"labels/max_mode_gap": 0.6}, "label modes disagree"),
    ({"reward/corr_true": -0.3}, "reward uncorrelated"),
])
def test_health_flags_name_each_problem(change, flag):
    assert health_flags(_healthy_row(), []) == []
    flags = health_flags({**_healthy_row(), **change}, [])
    assert len(flags) == 1 and flags[0].startswith(flag)


def test_label_modes_are_not_compared_once_the_models_are_frozen():
    """After ``diffil.freeze_after_epochs`` no loss trains in BatchNorm's training mode, so a gap
    between the modes (the learner's states drifting from the frozen statistics) is no failure."""
    assert health_flags({**_healthy_row(), "labels/max_mode_gap": 0.3, "diffil/frozen": 1.0}, []) == []
    assert health_flags({**_healthy_row(), "labels/max_mode_gap": 0.3, "diffil/frozen": 0.0}, [])[0].startswith(
        "label modes disagree")


def test_reward_exploitation_on_known_rewards():
    """The pend-to-cs failure shape (learner rewarded above the target expert, far below it in
    true reward) is a failure; a learner that matches the expert in both is healthy."""
    ones = torch.ones(4)
    out = reward_exploitation(1.3 * ones, 0.1 * ones, 0.2 * ones, 0.8 * ones, true_random=0.0)
    assert out["reward/learner_per_step"] == pytest.approx(1.3)
    assert out["reward/expert_per_step"] == pytest.approx(0.2)
    assert out["reward/true_progress"] == pytest.approx(0.125)
    flags = health_flags({**_healthy_row(), **out}, [])
    assert len(flags) == 1 and flags[0].startswith("reward exploited") and is_failure(flags[0])
    # rewarded like the expert and close to it in true reward (cs-to-pend at epoch 150)
    near = reward_exploitation(1.85 * ones, 0.83 * ones, 1.83 * ones, 0.85 * ones, true_random=0.0)
    assert health_flags({**_healthy_row(), **near}, []) == []
    # low true reward but rewarded below the expert: the reward is not exploited (yet)
    behind = reward_exploitation(0.09 * ones, 0.05 * ones, 0.2 * ones, 0.8 * ones, true_random=0.0)
    assert health_flags({**_healthy_row(), **behind}, []) == []
    # negative true rewards (the reachers): progress is measured from B^TR's level
    reach = reward_exploitation(ones, -0.2 * ones, 0.5 * ones, -0.04 * ones, true_random=-0.22)
    assert reach["reward/true_progress"] == pytest.approx(0.02 / 0.18)
    # both rewards about 0 (a saturated reward, flagged as such): not "exploited"
    tiny = reward_exploitation(2e-4 * ones, 0.0 * ones, 5e-5 * ones, 0.8 * ones, true_random=0.0)
    assert health_flags({**_healthy_row(), **tiny}, []) == []
    # a signed reward at its floor ln eps for both (DeGAIL cs-to-pend, epoch 49: -16.08 vs -16.12):
    # saturation, not exploitation
    floor = reward_exploitation(-16.08 * ones, 0.0 * ones, -16.12 * ones, 0.8 * ones, true_random=0.0)
    flags = health_flags({**_healthy_row(), **floor, "reward/frac_near_min": 0.97}, [])
    assert [f.split(" (")[0] for f in flags] == ["reward saturated at ln eps"]
    # the same gap off the floor is exploitation
    off = health_flags({**_healthy_row(), **floor, "reward/frac_near_min": 0.5}, [])
    assert [f.split(" (")[0] for f in off] == ["reward exploited"]
    # an expert no better than random gives no scale: no progress, no flag
    flat = reward_exploitation(ones, ones, 0.5 * ones, ones, true_random=1.0)
    assert flat["reward/true_progress"] is None and health_flags({**_healthy_row(), **flat}, []) == []


def test_learner_collapse_is_a_warning_that_names_the_fall():
    """pend-to-cs seed 0 (epochs 38-41): the policy fell from 83 % of the expert's true reward to
    ~0 while the learned reward stayed correlated (r 0.87): a warning, the core stays healthy."""
    history = [{"reward/true_progress": p} for p in (0.3, 0.83, 0.6)]
    flags = health_flags({**_healthy_row(), "reward/true_progress": -0.004, "reward/corr_true": 0.87}, history)
    assert len(flags) == 1 and flags[0].startswith("learner collapsed") and not is_failure(flags[0])
    assert "83% -> 0%" in flags[0] and "r=0.87" in flags[0]
    # never reached halfway: slow, not collapsed; still above the collapse level: no flag
    assert health_flags({**_healthy_row(), "reward/true_progress": 0.0}, [{"reward/true_progress": 0.45}]) == []
    assert health_flags({**_healthy_row(), "reward/true_progress": 0.2}, history) == []
    # a peak older than the window no longer counts
    old = [{"reward/true_progress": 0.9}] + [{"reward/true_progress": 0.05}] * 10
    assert health_flags({**_healthy_row(), "reward/true_progress": 0.0}, old) == []


def test_a_failed_exploration_episode_of_a_policy_that_still_solves_the_task_is_no_collapse():
    """cs-to-pend seed 1 on cs rendering 2, epochs 13-16: the collected (exploration) episodes went
    124 % -> -1 % of the way to the expert while the evaluations alternated 937 / 0 / 981 / 0 of
    1000 steps (pend: random ~0, expert ~0.8 per step). A collapse needs the evaluation near
    random on this epoch and the last."""
    scale = {"reward/true_random_per_step": 0.0, "reward/true_expert_per_step": 0.8}
    history = [{**scale, "reward/true_progress": 1.24, "eval/return_per_step": 0.937}]
    row = {**_healthy_row(), **scale, "reward/true_progress": -0.01, "eval/return_per_step": 0.0}
    assert health_flags(row, history) == []
    history.append(row)
    flags = health_flags({**row, "eval/return_per_step": 0.001}, history)  # two evaluations near 0
    assert len(flags) == 1 and flags[0].startswith("learner collapsed")
    from torchrl_diffil.trainers.health import eval_progress

    assert eval_progress({**scale, "eval/return_per_step": 0.4}) == pytest.approx(0.5)
    assert eval_progress(scale) is None and eval_progress({"eval/return_per_step": 0.4}) is None


def test_random_target_behaviour_paid_like_the_expert_is_a_warning():
    """The checkpoints scored offline (docs/stability.md): pend-to-cs seed 1 at epoch 21 paid B^TR
    1.021 per step against the expert's 1.055 (named); seed 0 at epoch 51, 0.005 against 1.474."""
    row = {**_healthy_row(), "reward/learner_per_step": 0.56, "reward/true_progress": 0.3}
    flags = health_flags({**row, "reward/expert_per_step": 1.055, "reward/random_per_step": 1.021}, [])
    assert len(flags) == 1 and flags[0].startswith("reward pays random behaviour") and not is_failure(flags[0])
    assert health_flags({**row, "reward/expert_per_step": 1.474, "reward/random_per_step": 0.005}, []) == []
    assert health_flags({**row, "reward/expert_per_step": 1.0, "reward/random_per_step": 0.49}, []) == []  # under half
    # a signed reward (D3IL's logit) with the expert below 0: random above the expert is flagged
    signed = {**row, "reward/expert_per_step": -0.5, "reward/learner_per_step": -2.0}
    assert health_flags({**signed, "reward/random_per_step": -1.0}, []) == []
    assert health_flags({**signed, "reward/random_per_step": -0.2}, [])[0].startswith("reward pays random")
    assert health_flags({**signed, "reward/random_per_step": 0.0}, [])[0].startswith("reward pays random")  # ~0 > -0.5
    # both about 0: saturation (its own flag), not this one
    tiny = {**row, "reward/expert_per_step": 1e-4, "reward/learner_per_step": 2e-4}
    assert health_flags({**tiny, "reward/random_per_step": 5e-4}, []) == []


def test_a_learner_paid_like_the_expert_without_progress_for_ten_epochs_is_a_warning():
    """cheetah-to-walker seed 0, epochs 101-200: the learner, crouched near its start, was paid 1.39
    per step against the walker expert's 1.89 at ~5 % of its true progress; a learner still
    moving up (walker-to-cheetah, 0.99 vs 1.12 at 47 %) or a stall shorter than the window is not."""
    from torchrl_diffil.trainers.health import CRITIC_WINDOW

    stalled = {**_healthy_row(), "reward/learner_per_step": 1.39, "reward/expert_per_step": 1.89,
               "reward/true_progress": 0.05}
    history = [stalled] * (CRITIC_WINDOW - 1)
    flags = health_flags(stalled, history)
    assert [f.split(" (")[0] for f in flags] == ["reward pays a stalled learner"] and not is_failure(flags[0])
    assert "1.39/step vs target expert 1.89" in flags[0] and "at most 5%" in flags[0]
    assert health_flags(stalled, history[1:]) == []  # nine epochs: not yet
    moving = {**stalled, "reward/true_progress": 0.47}
    assert health_flags(stalled, [moving] + history[1:]) == []  # progress within the window
    assert health_flags({**stalled, "reward/learner_per_step": 0.9}, history) == []  # under half the expert's
    # a learner paid above the expert is "reward exploited", which says it already
    over = {**stalled, "reward/learner_per_step": 2.0}
    assert [f.split(" (")[0] for f in health_flags(over, [over] * (CRITIC_WINDOW - 1))] == ["reward exploited"]


def test_an_undefined_correlation_is_no_flag():
    """A constant true reward (ip's alive bonus) has no correlation to report; a constant learned
    reward is its own failure."""
    assert health_flags({**_healthy_row(), "reward/corr_true": None}, []) == []
    flags = health_flags({**_healthy_row(), "reward/corr_true": None, "reward/std": 0.0}, [])
    assert flags == ["reward constant"]
    # a reward that is not learned (oracle_sac on ip, the constant_reward control) is constant by design
    assert health_flags({**_healthy_row(), "reward/corr_true": None, "reward/std": 0.0, "reward/fixed": 1.0}, []) == []


def test_critic_diverging_needs_size_and_growth():
    history = [{"model/wasserstein_seq": 10.0} for _ in range(10)]
    assert health_flags({**_healthy_row(), "model/wasserstein_seq": 40.0}, history) == []  # grew, but small
    flags = health_flags({**_healthy_row(), "model/wasserstein_seq": 400.0}, history)
    assert flags and flags[0].startswith("critic diverging")
    gp_history = [{"model/gradient_penalty": 20.0} for _ in range(10)]
    flags = health_flags({**_healthy_row(), "model/gradient_penalty": 500.0}, gp_history)
    assert [f.split(" (")[0] for f in flags] == ["critic diverging", "critic unconstrained"]
    assert is_failure(flags[0]) and not is_failure(flags[1])  # a steep critic alone is a warning
    steady = [{"model/wasserstein_seq": 300.0} for _ in range(10)]
    assert health_flags({**_healthy_row(), "model/wasserstein_seq": 400.0}, steady) == []  # large, not growing
    assert health_flags({**_healthy_row(), "model/wasserstein_seq": 400.0}, history[:5]) == []  # too few epochs


def test_health_summary_looks_at_the_last_epochs():
    bad = {"health/flags": ["reward saturated at 0 (99% of B^TL)"], "reward/corr_true": None}
    good = {"health/flags": ["reward uncorrelated with the true reward (r=0.01)"], "reward/corr_true": 0.01}
    s = health_summary([bad] * 5 + [good] * 20, last=20)
    assert s["healthy_last"] and s["flags_all"] == {"reward saturated at 0": 5, "reward uncorrelated with the true reward": 20}
    assert s["flags_last"] == {"reward uncorrelated with the true reward": 20}
    assert s["corr_true_last_mean"] == pytest.approx(0.01)
    assert not health_summary([good] * 20 + [bad], last=20)["healthy_last"]


def test_set_batchnorm_statistics_makes_eval_mode_read_as_train_mode():
    net = LabelNet(8)
    x = torch.randn(512, 8) * 3 + 2
    net.train()
    with torch.no_grad():
        train_out = net(x)
        net.eval()
        stale = net(x)  # running statistics still at their initial (0, 1)
        net.set_batchnorm_statistics(x)
        recalibrated = net(x)
    assert not net.training
    assert (stale - train_out).abs().max() > 0.1
    torch.testing.assert_close(recalibrated, train_out, atol=1e-2, rtol=0)


def _models_and_loss():
    models = make_diffil_models(image_size=32)
    return models, DIFFILLoss(models)


def test_label_means_by_mode_leave_the_models_as_they_were():
    models, loss = _models_and_loss()
    td = diffil_batch(b=8)
    loss.generator_loss(td)  # move the running statistics off their initial values
    models.train()
    before = {k: v.clone() for k, v in models.state_dict().items()}
    out = label_means_by_mode(loss, td)
    for net in ("seq", "frame"):
        for buffer in BUFFERS:
            for mode in ("eval", "train"):
                assert 0.0 <= out[f"labels/{net}_{buffer}_{mode}"] <= 1.0
    gaps = [abs(out[k] - out[k.replace("_eval", "_train")]) for k in out if k.endswith("_eval")]
    assert out["labels/max_mode_gap"] == pytest.approx(max(gaps))
    assert models.training and all(m.training for m in models.modules())
    for k, v in models.state_dict().items():
        assert torch.equal(v, before[k]), k


def test_label_means_by_mode_see_recalibrated_statistics():
    models, loss = _models_and_loss()
    td = diffil_batch(b=16)
    with torch.no_grad():
        feats = loss.encode(td)
    models.label_seq.set_batchnorm_statistics(feats.seq)
    models.label_frame.set_batchnorm_statistics(feats.frame)
    assert label_means_by_mode(loss, td)["labels/max_mode_gap"] < 0.02


def test_feature_scale_on_known_features(monkeypatch):
    models, loss = _models_and_loss()
    # one feature dimension, two rows per buffer (SE, SR, TR, TL): +1, 0, 0, -1
    z = torch.tensor([1.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0, -1.0]).unsqueeze(-1)
    monkeypatch.setattr(loss, "encode", lambda td: SimpleNamespace(frame=z, seq=2 * z, sizes=(2, 2, 2, 2)))
    out = feature_scale(loss, None)
    std = math.sqrt(4 / 7)  # unbiased
    assert out["features/frame_std"] == pytest.approx(std) and out["features/seq_std"] == pytest.approx(2 * std)
    assert out["features/frame_norm"] == pytest.approx(0.5)
    assert out["features/frame_var_min"] == pytest.approx(0.5) and out["features/seq_var_min"] == pytest.approx(2.0)
    # the SE-TL gap in units of the spread does not change with the features' scale
    assert out["features/frame_gap_se_tl"] == pytest.approx(math.sqrt(7))
    assert out["features/seq_gap_se_tl"] == pytest.approx(math.sqrt(7))


def test_feature_scale_leaves_the_models_as_they_were():
    models, loss = _models_and_loss()
    td = diffil_batch(b=4)
    models.train()
    before = {k: v.clone() for k, v in models.state_dict().items()}
    out = feature_scale(loss, td)
    assert all(math.isfinite(v) and v >= 0 for v in out.values())
    assert models.training
    for k, v in models.state_dict().items():
        assert torch.equal(v, before[k]), k


def test_encoder_gradient_norms_one_per_encoder_side_term():
    models, loss = _models_and_loss()
    td = diffil_batch(b=4)
    before = {k: v.clone() for k, v in models.state_dict().items()}
    out = encoder_gradient_norms(loss, td)
    # the frame label trains F_f on stop-gradient features: it sends nothing into the encoder
    assert set(out) == {f"grad_encoder/{t}" for t in ("generator", "reconstruction", "consistency", "label_seq")}
    assert all(v > 0 and math.isfinite(v) for v in out.values())
    assert all(p.grad is None for p in models.parameters())
    for k, v in models.state_dict().items():
        assert torch.equal(v, before[k]), k
    # the norm is the one of the term's own gradient
    terms = loss.generator_loss(td)
    grads = torch.autograd.grad(terms["loss_reconstruction"], list(models.encoder.parameters()), allow_unused=True)
    expected = math.sqrt(sum(float(g.pow(2).sum()) for g in grads if g is not None))
    assert out["grad_encoder/reconstruction"] == pytest.approx(expected, rel=1e-4)


def _tiny_trainer(tmp_path, data_dir, name, epochs=1, health_expert_steps=300, **kw):
    cfg = tiny_config(tmp_path / name, data_dir, budget={"health_expert_steps": health_expert_steps, "epochs": epochs},
                      **kw)
    return build(cfg)


def test_diagnostics_leave_training_unchanged(tmp_path, data_dir):
    """Two epochs with the encoder-gradient diagnostic and the target-expert check on and off,
    and with the other diagnostics run an extra time: the models and SAC end bit-identical."""
    runs = {}
    for name, every, extra in (("off", 0, False), ("on", 1, True)):
        trainer = _tiny_trainer(tmp_path, data_dir, name, diffil={"health_grad_every": every}, epochs=2,
                                health_expert_steps=300 if extra else 0)
        if extra:  # the label/reward diagnostics an extra time, before the real epoch
            health(trainer, torch.zeros(len(trainer.buffers["target_learner"]), 1))
        train(trainer)
        runs[name] = trainer
    assert "grad_encoder/reconstruction" in runs["on"].history[0]
    assert "grad_encoder/reconstruction" not in runs["off"].history[0]
    # the target-expert check from the first epoch with learner rows in B^TL
    assert "reward/expert_per_step" not in runs["on"].history[0]
    on = runs["on"].history[1]
    assert math.isfinite(on["reward/learner_per_step"]) and math.isfinite(on["reward/expert_per_step"])
    assert math.isfinite(on["reward/random_per_step"])
    assert on["reward/true_progress"] is not None
    assert "reward/expert_per_step" not in runs["off"].history[1]
    for a, b in ((runs["off"].learner.models, runs["on"].learner.models), (runs["off"].sac.loss, runs["on"].sac.loss)):
        for (k, va), vb in zip(a.state_dict().items(), b.state_dict().values()):
            assert torch.equal(va, vb), k
    assert runs["off"].eval_returns == runs["on"].eval_returns


def test_recalibrated_reward_batchnorm_reads_like_training_mode(tmp_path, data_dir):
    trainer = _tiny_trainer(tmp_path, data_dir, "recal", diffil={"reward_batchnorm": "recalibrated"})
    train(trainer)
    row = trainer.history[0]
    assert row["labels/max_mode_gap"] < 0.1  # eval-mode labels now read as the losses' batch statistics do
    bn = trainer.learner.models.label_seq.net[0]
    assert not torch.equal(bn.running_var, torch.ones_like(bn.running_var))



def test_a_negative_reward_form_relabels_b_tl_with_log_of_the_label_product(tmp_path, data_dir):
    """``diffil.reward_form=negative``: the learner's reward, its bounds and the relabelled
    ``B^TL`` rewards are ``log(F_s*F_f + eps)`` (<= 0), and the epoch's health line is written."""
    import math

    run = _tiny_trainer(tmp_path, data_dir, "negative", diffil={"reward_form": "negative"})
    assert run.learner.reward.form == "negative" and run.learner.reward_range == (math.log(1e-12), 0.0)
    train(run)
    from torchrl_diffil.data.buffer import relabel_frame_buffer

    rewards = relabel_frame_buffer(run.buffers["target_learner"], run.learner.reward)
    assert (rewards <= 0).all() and (rewards < 0).any() and "health/verdict" in run.history[0]

def test_a_frozen_diffil_keeps_its_models_and_reward_while_sac_goes_on(tmp_path, data_dir):
    """``diffil.freeze_after_epochs=1``: from epoch 2 (here across a resume) no model step runs
    and the label nets' BatchNorm statistics stay (every tensor of the models is unchanged, so
    the reward is fixed); SAC keeps training."""
    import copy

    run = _tiny_trainer(tmp_path, data_dir, "freeze", diffil={"freeze_after_epochs": 1})
    train(run)
    assert run.learner.frozen and any(k.startswith("model/") for k in run.history[0])
    models = {k: v.clone() for k, v in run.learner.models.state_dict().items()}
    sac = {k: v.clone() for k, v in run.sac.loss.state_dict().items()}
    cfg = copy.deepcopy(run.cfg)
    cfg.budget.epochs, cfg.resume = 2, True
    resumed = build(cfg)
    train(resumed)
    row = resumed.history[1]
    assert row["diffil/frozen"] == 1.0 and not any(k.startswith("model/") for k in row)
    for k, v in resumed.learner.models.state_dict().items():
        assert torch.equal(v, models[k]), k
    assert any(not torch.equal(v, sac[k]) for k, v in resumed.sac.loss.state_dict().items())


def test_a_checkpoint_without_the_model_step_count_refuses_to_freeze(tmp_path, data_dir):
    run = _tiny_trainer(tmp_path, data_dir, "old")
    state = run.learner.state_dict()
    del state["diffil_model_steps_done"]
    frozen = _tiny_trainer(tmp_path, data_dir, "new", diffil={"freeze_after_epochs": 3})
    with pytest.raises(ValueError, match="predates diffil.freeze_after_epochs"):
        frozen.learner.load_state_dict(state)


def test_a_target_without_a_shipped_expert_runs_with_the_expert_checks_off(tmp_path, data_dir):
    """Acrobot is only ever a target and ships no expert: the run goes on, and says which checks are off."""
    from torchrl_diffil.data import FrameBuffer
    from torchrl_diffil.trainers import imitation as il

    cfg = tiny_config(tmp_path, data_dir, scenario=dict(id="pend-to-acrobot", source="pend", target="acrobot"))
    with pytest.warns(UserWarning, match="no expert shipped for the target 'acrobot'.*checks are off"):
        assert il.make_health_rows(cfg, {"target_random": FrameBuffer(capacity=1)}) == {}


def test_true_reward_per_step_counts_the_steps_a_terminated_episode_did_not_live_to():
    """ip pays 1 per step alive: per row every episode looks alike; per step of the horizon an
    episode that fell after 3 steps earns 3/10, as its return over a 10-step evaluation would."""
    from torchrl_diffil.trainers.health import true_reward_per_step

    reward = torch.ones(5)
    terminated = torch.tensor([0, 0, 1, 0, 0])  # a 3-step episode that fell, then 2 rows of one still alive
    step_count = torch.tensor([0, 1, 2, 0, 1])
    assert true_reward_per_step(reward, terminated, step_count, 10) == pytest.approx(5 / (5 + 7))
    assert true_reward_per_step(reward, terminated, step_count) == pytest.approx(1.0)  # no horizon: the rows' mean
    # nothing terminated (the DMC targets): the rows' mean whatever the horizon
    assert true_reward_per_step(torch.tensor([0.5, 0.1]), torch.zeros(2), torch.tensor([0, 1]), 1000) == \
        pytest.approx(0.3)


def test_a_survival_targets_collapse_is_flagged_on_the_horizons_scale():
    """idp-to-ip seed 0, epochs 86-88 after the freeze: the evaluations fell from 1000 to 7 and 41
    of 1000 steps with no flag, since per row ip pays 1 to every policy (random, expert and learner
    alike: no scale). Per step of the 1000-step horizon (ip's random rows ~0.006, the expert 1.0)
    the fall is a collapse; and the fixed reward, which paid the ip expert 0.0 per step, paid the
    fallen episodes 0.008: exploited too."""
    from torchrl_diffil.trainers.health import true_reward_per_step

    H = 1000

    def per_step(lengths):  # rows of episodes of these lengths, each shorter than H ended by a fall
        steps = torch.cat([torch.arange(n) for n in lengths])
        term = torch.cat([(torch.arange(n) == n - 1) & (n < H) for n in lengths])
        return true_reward_per_step(torch.ones(len(steps)), term, steps, H)

    random_rows = per_step([6, 8, 5, 7])
    assert random_rows == pytest.approx(26 / 4000)
    ones = torch.ones(4)
    rows = []
    for paid, lengths, ret in ((0.39, [1000], 1000.0), (0.386, [1000], 7.0), (0.008, [7, 41, 40, 42], 41.0)):
        out = reward_exploitation(paid * ones, per_step(lengths), 0.0 * ones, 1.0, random_rows)
        rows.append({**_healthy_row(), **out, "eval/return_per_step": ret / H})
    assert rows[0]["reward/true_progress"] == pytest.approx(1.0)
    assert rows[2]["reward/true_progress"] < 0.15
    assert health_flags(rows[0], []) == [] and health_flags(rows[1], rows[:1]) == []  # one fallen evaluation
    flags = health_flags(rows[2], rows[:2])
    assert sorted(f.split(" (")[0] for f in flags) == ["learner collapsed", "reward exploited"]
    # per row, as before: no scale, no flag
    flat = reward_exploitation(0.008 * ones, ones, 0.0 * ones, ones, 1.0)
    assert flat["reward/true_progress"] is None and health_flags({**_healthy_row(), **flat}, rows[:2]) == []
