"""DeGAIL (DisentanGAIL): equations, gradient routing, keys, reward transform, one real epoch."""
import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_diffil.modules.degail import GaussianEncoder, make_degail_models, StatisticsNetwork
from torchrl_diffil.objectives.degail import (
    adapt_mi_constant,
    degail_reward,
    DeGAILLoss,
    discriminator_cross_entropy,
    domain_label_pairs,
    donsker_varadhan_mi,
    dual_constant_loss,
    mi_penalty,
    mine_bias_corrected_loss,
    mine_moving_average,
)
from torchrl_diffil.transforms import SequenceReward

from _batches import BUFFERS
from _tiny import tiny_config

SIZE = 32
LN2 = math.log(2.0)


def _batch(b=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {name: TensorDict(pixels_seq=torch.randint(0, 256, (b, 4, 3, SIZE, SIZE), dtype=torch.uint8, generator=g),
                          batch_size=[b]) for name in BUFFERS},
        batch_size=[],
    )


@pytest.fixture
def loss():
    torch.manual_seed(0)
    return DeGAILLoss(make_degail_models(SIZE))


def _grads(module):
    return [p.grad for p in module.parameters()]


def _reached(module) -> bool:
    return any(g is not None and g.abs().sum() > 0 for g in _grads(module))


def _untouched(module) -> bool:
    return all(g is None or g.abs().sum() == 0 for g in _grads(module))


# ------------------------------------------------------------------------------- equations
def test_equations_match_hand_computations():
    joint, marginal = torch.tensor([1.0, 3.0]), torch.tensor([0.0, math.log(3.0)])
    # DV: (mean T_joint - log mean exp T_marginal) / ln 2 = (2 - ln 2) / ln 2
    assert donsker_varadhan_mi(joint, marginal).item() == pytest.approx((2 - LN2) / LN2)
    # bias-corrected MINE loss with m = 2: -(2 - mean(1, 3) / 2) / ln 2 = -1 / ln 2
    assert mine_bias_corrected_loss(joint, marginal, torch.tensor(2.0)).item() == pytest.approx(-1 / LN2)
    assert mine_moving_average(torch.tensor(1.0), marginal, 0.99).item() == pytest.approx(0.99 + 0.01 * 2.0)
    # BCE: one negative with logit ln 3 (D = 3/4), one expert with logit 0 (D = 1/2)
    neg, exp = torch.tensor([math.log(3.0)]), torch.tensor([0.0])
    assert discriminator_cross_entropy(neg, exp).item() == pytest.approx(-(math.log(0.25) + math.log(0.5)) / 2)
    # label smoothing 0.2: targets 0.1 and 0.9
    smoothed = -(0.1 * math.log(0.75) + 0.9 * math.log(0.25) + 0.9 * math.log(0.5) + 0.1 * math.log(0.5)) / 2
    assert discriminator_cross_entropy(neg, exp, 0.2).item() == pytest.approx(smoothed)
    # the larger of the two bounds, floored at 0
    assert mi_penalty([torch.tensor(-0.3), torch.tensor(0.2)]).item() == pytest.approx(0.2)
    assert mi_penalty([torch.tensor(-0.3), torch.tensor(-0.1)]).item() == 0.0
    # adaptive weight: x1.5 above max_mi, /1.5 below min_mi, clipped
    kw = dict(max_mi=0.99, min_mi=0.495, min_constant=1e-4, max_constant=5.0)
    assert adapt_mi_constant(0.5, 1.0, **kw) == pytest.approx(0.75)
    assert adapt_mi_constant(0.5, 0.2, **kw) == pytest.approx(0.5 / 1.5)
    assert adapt_mi_constant(0.5, 0.7, **kw) == 0.5
    assert adapt_mi_constant(4.0, 1.0, **kw) == 5.0
    # dual: d/dlog(lambda) = max_mi - I, so lambda grows while the estimate exceeds the bound
    log_c = torch.zeros((), requires_grad=True)
    dual_constant_loss(log_c, torch.tensor(0.5), 1e-3).backward()
    assert log_c.grad.item() == pytest.approx(1e-3 - 0.5)
    # rewards (eps = 1e-7): D = 3/4
    logit = torch.tensor([[math.log(3.0)]])
    assert degail_reward(logit, "mixed").item() == pytest.approx(math.log(3.0), rel=1e-5)
    assert degail_reward(logit, "positive").item() == pytest.approx(-math.log(0.25), rel=1e-5)
    assert degail_reward(logit, "negative").item() == pytest.approx(math.log(0.75), rel=1e-5)
    assert degail_reward(torch.zeros(1, 1)).item() == 0.0
    # joint samples: target rows labelled 0, then source rows labelled 1; marginal labels shuffled
    z, d, dm = domain_label_pairs(torch.ones(2, 3), torch.zeros(1, 3), torch.tensor([1, 2, 0]))
    assert z[:, 0].tolist() == [0, 1, 1] and d.flatten().tolist() == [0, 1, 1] and dm.flatten().tolist() == [1, 1, 0]


def test_gaussian_encoder_stddev_is_bounded_and_mean_is_deterministic():
    torch.manual_seed(0)
    enc = GaussianEncoder(SIZE, 8, stddev_scale=0.5)
    x = torch.randint(0, 256, (5, 3, SIZE, SIZE), dtype=torch.uint8)
    mean, std = enc.distribution(x)
    assert ((std >= 0.5 / math.e - 1e-6) & (std <= 0.5 * math.e + 1e-6)).all()
    torch.testing.assert_close(enc(x), mean)
    assert not torch.equal(enc.sample(x), enc.sample(x))
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    torch.testing.assert_close(enc.sample(x, g1), enc.sample(x, g2))
    det = GaussianEncoder(SIZE, 8, stddev_scale=0.0)
    torch.testing.assert_close(det.sample(x), det(x))


def test_statistics_network_measures_domain_information():
    """The MINE estimate climbs towards 1 bit on separable domains and stays near 0 on identical ones."""
    torch.manual_seed(0)
    results = {}
    for name, shift in (("separable", 3.0), ("identical", 0.0)):
        net = StatisticsNetwork(2)
        opt = torch.optim.Adam(net.parameters(), lr=1e-2)
        m = torch.ones(())
        for _ in range(300):
            zs, zt = torch.randn(128, 2) + shift, torch.randn(128, 2) - shift
            z, d, dm = domain_label_pairs(zs, zt, torch.randperm(256))
            joint, marginal = net(z, d), net(z, dm)
            m = mine_moving_average(m, marginal, 0.99)
            opt.zero_grad()
            mine_bias_corrected_loss(joint, marginal, m).backward()
            opt.step()
        with torch.no_grad():
            zs, zt = torch.randn(1024, 2) + shift, torch.randn(1024, 2) - shift
            z, d, dm = domain_label_pairs(zs, zt, torch.randperm(2048))
            results[name] = donsker_varadhan_mi(net(z, d), net(z, dm)).item()
    assert results["separable"] > 0.8
    assert abs(results["identical"]) < 0.1


# ------------------------------------------------------------------------------- loss module
def test_outputs_keys_and_shapes(loss):
    out = loss(_batch())
    assert set(loss.out_keys) == {k for k in out.keys() if k.startswith("loss_")}
    expected = {"gan_loss", "mi_expert", "mi_prior", "mi_penalty_expert", "mi_penalty_prior", "mi_constant",
                "prior_mi_constant", *(f"acc_{b}" for b in BUFFERS), *(f"d_{b}" for b in BUFFERS)}
    assert expected <= set(out.keys())
    for k, v in out.items():
        assert v.shape == () and torch.isfinite(v), k
    for b in BUFFERS:
        assert 0.0 <= out[f"acc_{b}"] <= 1.0 and 0.0 < out[f"d_{b}"] < 1.0
    assert 0.0 <= out["mi_expert"] <= 1.0 and 0.0 <= out["mi_prior"] <= 1.0
    assert out["mi_constant"] == 0.5 and out["prior_mi_constant"].item() == pytest.approx(1.0)
    # the moving averages moved from their initial 1
    assert not torch.equal(loss.mine_average, torch.ones_like(loss.mine_average))
    assert loss.in_keys == [(b, "pixels_seq") for b in BUFFERS]


def test_switches_drop_their_terms():
    torch.manual_seed(0)
    plain = DeGAILLoss(make_degail_models(SIZE, n_statistics=1), mi_constant=0.0, prior_mi_constant=0.0)
    out = plain(_batch())
    assert plain.out_keys == ["loss_discriminator"] == [k for k in out.keys() if k.startswith("loss_")]
    assert "mi_penalty_expert" not in out.keys() and "mi_prior" not in out.keys()
    expert_only = DeGAILLoss(make_degail_models(SIZE), prior_mi_constant=0.0)
    out = expert_only(_batch())
    assert "mi_expert" in out.keys() and "mi_prior" not in out.keys() and "loss_prior_dual" not in out.keys()
    with pytest.raises(ValueError, match="reward"):
        DeGAILLoss(make_degail_models(SIZE), reward="airl")


def test_set_keys_renames_and_restores(loss):
    td = _batch()
    renamed = TensorDict({"se" if b == "source_expert" else b: TensorDict(frames=td[b, "pixels_seq"], batch_size=[4])
                          for b in BUFFERS}, batch_size=[])
    loss.set_keys(source_expert="se", pixels_seq="frames")
    assert loss.in_keys[0] == ("se", "frames") and loss.in_keys[1] == ("source_random", "frames")
    torch.manual_seed(1)
    a = loss.discriminator_loss(renamed)
    loss.set_keys()
    assert loss.in_keys[0] == ("source_expert", "pixels_seq")
    torch.manual_seed(1)
    b = loss.discriminator_loss(td)
    torch.testing.assert_close(a["loss_discriminator"], b["loss_discriminator"])
    with pytest.raises(KeyError):
        loss.discriminator_loss(renamed)


def test_discriminator_loss_equals_hand_computation():
    """Deterministic encoder: the BCE from the discriminator's logits by hand, plus the
    weighted MI penalties the loss reports."""
    torch.manual_seed(0)
    loss = DeGAILLoss(make_degail_models(SIZE, stddev_scale=0.0), mi_constant=0.7, prior_mi_constant=2.0)
    td = _batch(b=3)
    out = loss.discriminator_loss(td)
    with torch.no_grad():
        p = {b: torch.sigmoid(loss.models.discriminator(
            loss.models.encoder(td[b, "pixels_seq"]).flatten(-2))).flatten() for b in BUFFERS}
        terms = [torch.log(p["source_expert"])] + [torch.log(1 - p[b]) for b in BUFFERS[1:]]
        bce = -torch.cat(terms).mean()
    torch.testing.assert_close(out["gan_loss"], bce)
    hand = bce + 0.7 * out["mi_penalty_expert"] + 2.0 * out["mi_penalty_prior"]
    torch.testing.assert_close(out["loss_discriminator"].detach(), hand)
    assert out["acc_source_expert"] == (p["source_expert"] > 0.5).float().mean()
    assert out["acc_target_learner"] == (p["target_learner"] < 0.5).float().mean()


def test_gradients_reach_exactly_their_networks(loss):
    models = loss.models
    td = _batch()
    feats = loss.encode(td)
    loss.statistics_loss(td, features=feats)["loss_statistics"].backward()
    assert _reached(models.statistics[0]) and _reached(models.statistics[1])
    assert all(g is None for g in _grads(models.encoder) + _grads(models.discriminator))
    assert loss.log_prior_mi_constant.grad is None

    models.zero_grad(set_to_none=True)
    loss.discriminator_loss(td, features=feats)["loss_discriminator"].backward()
    assert _reached(models.encoder) and _reached(models.discriminator)
    assert all(g is None for g in _grads(models.statistics)) and loss.log_prior_mi_constant.grad is None

    # the MI penalties alone reach the encoder, not the statistics networks nor the discriminator
    # (once the statistics networks see domain information: a negative bound is floored at 0)
    td["source_expert", "pixels_seq"] //= 8
    td["source_random", "pixels_seq"] //= 8
    feats = loss.encode(td)
    opt = torch.optim.Adam(models.statistics.parameters(), lr=1e-2)
    for _ in range(60):
        opt.zero_grad()
        loss.statistics_loss(td, features=feats)["loss_statistics"].backward()
        opt.step()
    models.zero_grad(set_to_none=True)
    penalties = loss.mi_penalties(feats)  # the latents the networks were fitted on, with their graph
    assert penalties["expert"] > 0 and penalties["prior"] > 0
    sum(penalties.values()).backward()
    assert _reached(models.encoder)
    assert _untouched(models.statistics) and _untouched(models.discriminator)

    models.zero_grad(set_to_none=True)
    loss.dual_loss(torch.tensor(0.3))["loss_prior_dual"].backward()
    assert loss.log_prior_mi_constant.grad is not None
    assert all(g is None for g in _grads(models))


def test_penalty_weights_adapt_and_clamp(loss):
    assert loss.adapt_mi_constant(1.0) == pytest.approx(0.75)
    assert float(loss.mi_constant) == pytest.approx(0.75)
    assert loss.adapt_mi_constant(0.0) == pytest.approx(0.5)
    with torch.no_grad():
        loss.log_prior_mi_constant.fill_(-20.0)
    loss.clamp_prior_mi_constant()
    assert loss.prior_mi_constant.item() == pytest.approx(1e-3)
    # both are in the state dict (checkpointed)
    assert {"mi_constant", "log_prior_mi_constant", "mine_average"} <= set(loss.state_dict())


def test_reward_transform_equals_bulk_relabel_and_head(loss):
    reward = SequenceReward.from_loss(loss)
    g = torch.Generator().manual_seed(0)
    frames = torch.randint(0, 256, (9, 3, SIZE, SIZE), dtype=torch.uint8, generator=g)
    idx = torch.arange(9)
    seq_index = torch.stack([torch.clamp(idx - k, min=0) for k in (3, 2, 1, 0)], dim=-1)
    features = reward.encode_frames(frames, batch_size=4)
    from_transform = reward.compute_reward(frames[seq_index])
    torch.testing.assert_close(reward.rewards_from_features(features, seq_index), from_transform)
    with torch.no_grad():  # the reward is the discriminator on the latent means, eval mode
        loss.models.eval()
        head = loss.reward_head(loss.models.encoder(frames[seq_index]).flatten(-2))
        loss.models.train()
    torch.testing.assert_close(from_transform, head)
    torch.testing.assert_close(reward.compute_reward(frames[seq_index]), from_transform)  # deterministic
    assert all(m.training for m in loss.modules())


# ------------------------------------------------------------------------------- the trainer
def test_one_epoch_of_the_real_trainer(tmp_path, data_dir):
    from _recipe import build, train
    from torchrl_diffil.trainers.imitation import model_batch, run_image_size
    from torchrl_diffil.trainers.learners import DeGAILLearner, learner_class

    cfg = tiny_config(tmp_path / "run", data_dir, "degail")
    cfg.degail.mi_adapt_every = 2
    assert learner_class("degail") is DeGAILLearner
    trainer = build(cfg)
    train(trainer)
    row = trainer.history[0]
    for key in ("loss_discriminator", "loss_statistics", "loss_prior_dual", "gan_loss", "mi_expert", "mi_prior",
                "mi_penalty_expert", "mi_constant", "prior_mi_constant", *(f"acc_{b}" for b in BUFFERS)):
        assert math.isfinite(row[f"model/{key}"]), key
    for key in ("mi_expert", "mi_prior", *(f"d_{b}" for b in BUFFERS), *(f"reward_{b}" for b in BUFFERS)):
        assert math.isfinite(row[f"degail/{key}"]), key
    assert math.isfinite(row["reward/mean"])
    # the signed mixed reward is measured at its two logarithmic ends; 0 is its middle, not an end
    assert 0 <= row["reward/frac_near_min"] <= 1 and 0 <= row["reward/frac_near_max"] <= 1
    assert "reward/frac_near_zero" not in row
    learner = trainer.learner
    # the bulk relabel equals the reward transform on B^TL's gathered rows
    buf = trainer.buffers["target_learner"]
    rewards = learner.rewards(buf, None)
    rows = buf.gather(torch.arange(0, len(buf), 37))
    torch.testing.assert_close(learner.reward(rows)["next", "reward"], rewards[torch.arange(0, len(buf), 37)])
    # diagnostics leave the models and the global RNG as they were
    state = {k: v.clone() for k, v in learner.modules.state_dict().items()}
    rng = torch.get_rng_state()
    learner.diagnostics(model_batch(trainer.replay.diagnostics, cfg.scenario.model_batch_size, trainer.device), 2)
    assert torch.equal(torch.get_rng_state(), rng)
    assert all(torch.equal(v, state[k]) for k, v in learner.modules.state_dict().items())
    assert all(m.training for m in learner.modules.modules())
    # the whole learner state (networks, lambda_E, log lambda_P, MINE averages, optimizers) round-trips
    fresh = DeGAILLearner(cfg, run_image_size(cfg), torch.device("cpu"))
    fresh.load_state_dict(learner.state_dict())
    assert all(torch.equal(v, state[k]) for k, v in fresh.modules.state_dict().items())
