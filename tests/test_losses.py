"""Behaviour of the DIFF-IL losses (torchrl_diffil.objectives.diffil)."""
import math

import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict

from _batches import BUFFERS, diffil_batch, diffil_buffer

from torchrl_diffil.modules import make_diffil_models
from torchrl_diffil.objectives import (
    diffil_reward,
    DIFFILLoss,
    feature_consistency_loss,
    frame_time_label_loss,
    gradient_penalty,
    METHODS,
    reconstruction_loss,
    sequence_label_loss,
    time_labels,
    wgan_critic_loss,
    wgan_generator_loss,
)

SIZE = 32
FRAME_LABELS = [f"frame_label_{b}" for b in BUFFERS]
NETS = ("encoder", "decoder_source", "decoder_target", "critic_frame", "critic_seq", "label_frame", "label_seq")


def _buffer(b=4, H=50):
    return diffil_buffer(b, H, SIZE)


def _batch(b=4):
    return diffil_batch(b, SIZE)


@pytest.fixture
def models():
    return make_diffil_models(SIZE)


def _grad_owners(models, loss):
    """Names of the networks whose parameters receive a gradient from ``loss``, checked per parameter."""
    models.zero_grad(set_to_none=True)
    loss.backward(retain_graph=True)
    owners = set()
    for net in NETS:
        params = list(getattr(models, net).parameters())
        reached = [p.grad is not None for p in params]
        if any(reached):
            # every parameter of a trained network is in the graph, and the network moves
            assert all(reached), f"{net}: only some parameters received a gradient"
            assert sum(p.grad.abs().sum() for p in params) > 0, f"{net}: all-zero gradient"
            owners.add(net)
    return owners


# --- the equations on known values ----------------------------------------------------------
def test_wgan_losses_known_values():
    s, t = torch.tensor([[3.0], [1.0]]), torch.tensor([[0.5], [-0.5]])
    assert wgan_critic_loss(s, t).item() == pytest.approx(-2.0)  # -(2 - 0)
    assert wgan_generator_loss(s, t).item() == pytest.approx(2.0)


def test_gradient_penalty_linear_critic_is_analytic():
    """For D(x) = w.x the input gradient is w everywhere: GP = (||w|| - 1)^2, and
    dGP/dw = 2 (||w|| - 1) w / ||w||."""
    critic = torch.nn.Linear(3, 1)
    with torch.no_grad():
        critic.weight.copy_(torch.tensor([[2.0, 0.0, 0.0]]))
    gp = gradient_penalty(critic, torch.randn(5, 3), torch.randn(5, 3))
    assert gp.item() == pytest.approx(1.0)  # (2 - 1)^2
    gp.backward()
    torch.testing.assert_close(critic.weight.grad, torch.tensor([[2.0, 0.0, 0.0]]))
    assert critic.bias.grad is None or critic.bias.grad.abs().sum() == 0


def test_gradient_penalty_interpolates():
    """D(x) = ||x||^2 / 2 has gradient x: GP = mean((||d s + (1-d) t|| - 1)^2)."""
    source = torch.tensor([[3.0, 0.0], [0.0, 1.0]])
    target = torch.tensor([[1.0, 0.0], [0.0, 0.0]])
    delta = torch.tensor([[0.5], [0.25]])
    gp = gradient_penalty(lambda x: 0.5 * x.pow(2).sum(-1, keepdim=True), source, target, delta)
    # interpolates (2, 0) and (0, 0.25): ((2 - 1)^2 + (0.25 - 1)^2) / 2
    assert gp.item() == pytest.approx((1.0 + 0.5625) / 2)
    with pytest.raises(ValueError, match="shapes must match"):
        gradient_penalty(torch.nn.Linear(2, 1), source, target[:1])


def test_gradient_penalty_does_not_reach_inputs():
    source = torch.randn(4, 3, requires_grad=True)
    gradient_penalty(torch.nn.Linear(3, 1), source, torch.randn(4, 3)).backward()
    assert source.grad is None


def test_time_labels_known_values():
    t, H = torch.tensor([0, 50, 100]), torch.tensor([100, 100, 100])
    torch.testing.assert_close(time_labels(t, H), torch.tensor([0.5, 0.75, 1.0]))
    torch.testing.assert_close(time_labels(t, H, expert=False), torch.zeros(3))
    mask = torch.tensor([True, False, True])
    torch.testing.assert_close(time_labels(t, H, expert=mask), torch.tensor([0.5, 0.0, 1.0]))


def test_reward_known_values():
    zero = torch.zeros(2, 1)
    torch.testing.assert_close(diffil_reward(zero, zero), torch.full((2, 1), -math.log(0.75)))
    torch.testing.assert_close(diffil_reward(zero), torch.full((2, 1), -math.log(0.5)))
    big = torch.full((1, 1), 100.0)
    r = diffil_reward(big, big)
    assert torch.isfinite(r).all() and r.item() == pytest.approx(-math.log(1e-12), rel=1e-3)
    # monotone in both labels
    assert diffil_reward(torch.ones(1), torch.zeros(1)) > diffil_reward(torch.zeros(1), torch.zeros(1))
    assert diffil_reward(torch.zeros(1), torch.ones(1)) > diffil_reward(torch.zeros(1), torch.zeros(1))


def test_label_losses_known_values():
    log2 = math.log(2.0)
    zero = torch.zeros(4, 1)
    label = torch.tensor([[1.0], [1.0], [0.0], [0.0]])
    assert sequence_label_loss(zero, label, zero, 10.0, 1e-3).item() == pytest.approx(10 * log2 + 1e-3 * log2)
    # target sequences are always labelled 0: a confident 0 costs nothing there
    assert sequence_label_loss(zero, label, torch.full((4, 1), -50.0), 1.0, 1.0).item() == pytest.approx(log2)
    # the B^TR weight variant: the first 2 target rows (B^TR) weighted 10, the other 2 (B^TL) 1e-3,
    # E_T still the mean over all 4; equal weights are Eq. (A.4) itself
    mixed = sequence_label_loss(zero, label, zero, 10.0, 1e-3, lambda_target_random=10.0, target_random_rows=2)
    assert mixed.item() == pytest.approx(10 * log2 + (2 * 10.0 + 2 * 1e-3) / 4 * log2)
    same = sequence_label_loss(zero, label, zero, 10.0, 1e-3, lambda_target_random=1e-3, target_random_rows=2)
    assert same.item() == pytest.approx(sequence_label_loss(zero, label, zero, 10.0, 1e-3).item())
    # its gradient reaches the B^TR logits 10 / 1e-3 times as strongly as the B^TL ones
    logit_t = torch.zeros(4, 1, requires_grad=True)
    sequence_label_loss(zero, label, logit_t, 10.0, 1e-3, lambda_target_random=10.0, target_random_rows=2).backward()
    assert logit_t.grad[0].item() == pytest.approx(1e4 * logit_t.grad[3].item())
    y = torch.tensor([[0.75]])
    logit = torch.logit(y)
    # soft-target BCE is minimised at sigmoid(logit) = y, where it equals the entropy of y
    entropy = -(0.75 * math.log(0.75) + 0.25 * math.log(0.25))
    assert frame_time_label_loss(logit, y).item() == pytest.approx(entropy, rel=1e-5)


def test_target_random_label_weight_changes_only_the_sequence_label_term(models):
    """``lambda_label_seq_target_random`` (a study variant) re-weights B^TR's rows in Eq. (A.4)
    and nothing else; the models' weights are shared, so every other term is equal."""
    torch.manual_seed(0)
    batch = _batch()
    paper, variant = DIFFILLoss(models), DIFFILLoss(models, lambda_label_seq_target_random=10.0)
    feats = paper.encode(batch)
    a, b = paper.generator_loss(batch, features=feats), variant.generator_loss(batch, features=feats)
    for key in ("loss_generator", "loss_reconstruction", "loss_consistency", "loss_label_frame"):
        torch.testing.assert_close(a[key], b[key])
    assert b["loss_label_seq"].item() > a["loss_label_seq"].item()
    # buffers of unequal sizes: exactly the B^TR rows (2 of them) carry the variant's weight
    uneven = TensorDict({name: diffil_buffer(n, size=SIZE) for name, n in zip(BUFFERS, (3, 4, 2, 5))},
                        batch_size=[])
    feats = variant.encode(uneven)
    logit = models.label_seq(feats.seq)
    target = logit[7:]  # after B^SE (3) and B^SR (4)
    weight = torch.tensor([10.0] * 2 + [1e-3] * 5).unsqueeze(-1)
    label = torch.zeros_like(logit[:7])
    label[:3] = 1.0
    expected = variant.lambda_label_seq_source * F.binary_cross_entropy_with_logits(logit[:7], label) \
        + (weight * F.binary_cross_entropy_with_logits(target, torch.zeros_like(target), reduction="none")).mean()
    got = variant.generator_loss(uneven, features=feats)["loss_label_seq"]
    torch.testing.assert_close(got, expected)
    from torchrl_diffil.trainers.config import ConfigError, DIFFILConfig, DIFFILRunConfig, validate

    with pytest.raises(ConfigError, match=r"config key 'diffil.lambda_label_seq_target_random' = -1.0: must be >= 0"):
        validate(DIFFILRunConfig(diffil=DIFFILConfig(lambda_label_seq_target_random=-1.0)))


def test_feature_consistency_stops_gradient_of_target():
    z = torch.randn(3, 4, requires_grad=True)
    z_hat = torch.randn(3, 4, requires_grad=True)
    feature_consistency_loss(z_hat, z).backward()
    assert z.grad is None and z_hat.grad is not None


# --- the loss module ------------------------------------------------------------------------
def test_forward_outputs(models):
    out = DIFFILLoss(models)(_batch())
    assert {k for k in out.keys() if k.startswith("loss_")} == {
        "loss_critic", "loss_generator", "loss_reconstruction", "loss_consistency", "loss_label_seq",
        "loss_label_frame",
    }
    for key in ("wasserstein_frame", "wasserstein_seq", "gradient_penalty"):
        assert not out[key].requires_grad
    for b in BUFFERS:
        assert 0 <= out[f"acc_seq_{b}"] <= 1 and 0 < out[f"frame_label_{b}"] < 1
        assert not out[f"acc_seq_{b}"].requires_grad
    assert all(v.shape == () and torch.isfinite(v) for v in out.values())


@pytest.mark.parametrize(
    "key, expected",
    [
        ("loss_critic", {"critic_frame", "critic_seq"}),
        ("loss_generator", {"encoder"}),
        ("loss_reconstruction", {"encoder", "decoder_source", "decoder_target"}),
        ("loss_consistency", {"encoder", "decoder_source", "decoder_target"}),
        ("loss_label_seq", {"encoder", "label_seq"}),
        ("loss_label_frame", {"label_frame"}),
    ],
)
def test_each_loss_trains_only_its_networks(models, key, expected):
    out = DIFFILLoss(models)(_batch())
    assert _grad_owners(models, out[key]) == expected


def test_split_entry_points_route_gradients(models):
    loss_fn = DIFFILLoss(models)
    critic = loss_fn.critic_loss(_batch())
    assert set(critic.keys()) == {"loss_critic", "wasserstein_frame", "wasserstein_seq", "gradient_penalty"}
    assert _grad_owners(models, critic["loss_critic"]) == {"critic_frame", "critic_seq"}
    gen = loss_fn.generator_loss(_batch())
    total = sum(v for k, v in gen.items() if k.startswith("loss_"))
    assert _grad_owners(models, total) == set(NETS) - {"critic_frame", "critic_seq"}


def test_shared_encoder_pass_gives_the_same_losses_and_routing(models):
    """One ``encode`` pass reused by the critic and the generator step (the trainer's generator
    steps) gives the same values as separate passes, and the critic still trains only D_f/D_s."""
    loss_fn, td = DIFFILLoss(models), _batch()
    torch.manual_seed(0)
    separate_c = loss_fn.critic_loss(td)
    separate_g = loss_fn.generator_loss(td)
    torch.manual_seed(0)
    feats = loss_fn.encode(td)
    shared_c = loss_fn.critic_loss(td, features=feats)
    assert _grad_owners(models, shared_c["loss_critic"]) == {"critic_frame", "critic_seq"}
    shared_g = loss_fn.generator_loss(td, features=feats)
    for ref, got in ((separate_c, shared_c), (separate_g, shared_g)):
        for key in ref.keys():
            torch.testing.assert_close(got[key], ref[key], msg=key)
    total = sum(v for k, v in shared_g.items() if k.startswith("loss_"))
    assert _grad_owners(models, total) == set(NETS) - {"critic_frame", "critic_seq"}


def test_summed_objective_gives_each_group_only_its_own_gradient(models):
    """Backward of the sum of all loss_* equals, per parameter group, backward of its own losses."""
    out = DIFFILLoss(models)(_batch())

    def grads(loss):
        models.zero_grad(set_to_none=True)
        loss.backward(retain_graph=True)
        return {n: p.grad.clone() for n, p in models.named_parameters() if p.grad is not None}

    total = grads(sum(v for k, v in out.items() if k.startswith("loss_")))
    own = {
        **grads(out["loss_critic"]),
        **grads(out["loss_label_frame"]),
        **grads(out["loss_generator"] + out["loss_reconstruction"] + out["loss_consistency"] + out["loss_label_seq"]),
    }
    assert total.keys() == own.keys() == {n for n, _ in models.named_parameters()}
    for name in total:
        torch.testing.assert_close(total[name], own[name], msg=name)


def test_generator_leaves_critic_state_untouched(models):
    loss_fn = DIFFILLoss(models)
    before = {k: v.clone() for k, v in models.critic_frame.state_dict().items()}
    loss_fn.generator_loss(_batch())
    for k, v in models.critic_frame.state_dict().items():
        torch.testing.assert_close(v, before[k], msg=k)  # BatchNorm running stats included


def test_input_not_mutated(models):
    td = _batch()
    ref = td.clone()
    DIFFILLoss(models)(td)
    assert set(td.keys(True)) == set(ref.keys(True))
    assert (td == ref).all()


def test_time_labels_enter_the_frame_loss(models):
    """The frame label target of SE frames is (t/H + 1)/2: at t = H it is 1, at t = 0 it is 0.5."""
    loss_fn = DIFFILLoss(models, lambda_label_frame=1.0)
    td = _batch()
    losses = []
    for t in (0, 50):
        td["source_expert", "step_count"].fill_(t)
        losses.append(loss_fn.generator_loss(td)["loss_label_frame"])
    assert losses[0] != losses[1]


def test_the_expert_frame_target_regresses_every_expert_frame_on_one(models):
    """frame_label_target="expert": Eq. A.5's BCE with 1 on B^SE frames (0 on B^SR), whatever t."""
    td = _batch()
    td["source_expert", "step_count"].fill_(0)  # the time label would be 0.5 here
    torch.manual_seed(0)
    out = DIFFILLoss(models, lambda_label_frame=1.0, frame_label_target="expert").generator_loss(td)
    torch.manual_seed(0)
    feats = DIFFILLoss(models).encode(td)
    logit = models.label_frame(feats.frame.detach())
    n_se, n_sr = feats.sizes[0], feats.sizes[1]
    expected = F.binary_cross_entropy_with_logits(
        logit[:n_se + n_sr], torch.cat([torch.ones(n_se, 1), torch.zeros(n_sr, 1)]))
    torch.testing.assert_close(out["loss_label_frame"], expected)
    with pytest.raises(ValueError, match="frame_label_target must be one of"):
        DIFFILLoss(models, frame_label_target="late")


def test_set_keys(models):
    loss_fn = DIFFILLoss(models)
    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        loss_fn.set_keys(not_a_key="x")
    td = _batch()
    renamed = TensorDict(batch_size=[])
    for b in BUFFERS:
        renamed["se" if b == "source_expert" else b] = td[b].clone().rename_key_("pixels_seq", "frames")
    renamed["se"].set(("meta", "t"), renamed["se"].pop("step_count"))
    torch.manual_seed(1)
    ref = loss_fn(td)
    loss_fn.set_keys(source_expert="se", pixels_seq="frames", step_count=("meta", "t"))
    assert ("se", "frames") in loss_fn.in_keys
    torch.manual_seed(1)
    out = loss_fn(renamed)
    for key in ref.keys():
        torch.testing.assert_close(out[key], ref[key], msg=key)
    # None restores a key's default (torchrl's LossModule convention, via default_keys)
    loss_fn.set_keys(source_expert=None, pixels_seq=None, step_count=None)
    assert loss_fn.tensor_keys.pixels_seq == "pixels_seq" and ("source_expert", "pixels_seq") in loss_fn.in_keys
    torch.manual_seed(1)
    torch.testing.assert_close(loss_fn(td)["loss_critic"], ref["loss_critic"])


def test_input_errors(models):
    loss_fn = DIFFILLoss(models)
    td = _batch()
    td["target_random"] = TensorDict(pixels_seq=torch.zeros(4, 3, 3, SIZE, SIZE, dtype=torch.uint8), batch_size=[4])
    with pytest.raises(ValueError, match=r"target_random.*\[\.\.\., 4, 3, 32, 32\]"):
        loss_fn(td)
    td = _batch()
    td["source_expert", "step_count"] = torch.zeros(4, 2, dtype=torch.long)
    td["source_expert", "episode_length"] = torch.full((4, 2), 50)
    with pytest.raises(ValueError, match="time labels"):
        loss_fn.generator_loss(td)


def test_unequal_buffer_sizes(models):
    td = TensorDict(
        {"source_expert": _buffer(3), "source_random": _buffer(5), "target_random": _buffer(2), "target_learner": _buffer(4)},
        batch_size=[],
    )
    out = DIFFILLoss(models)(td)
    assert all(torch.isfinite(v) for v in out.values())


@pytest.mark.parametrize(
    "method, absent, weights",
    [
        ("diffil", set(), (0.5, 0.5)),
        ("no_seq_wgan", {"wasserstein_seq"}, (1.0, 0.0)),
        ("no_frame_label", {"loss_label_frame", *FRAME_LABELS}, (0.5, 0.5)),
        ("seq_only", {"wasserstein_frame", "loss_label_frame", *FRAME_LABELS}, (0.0, 1.0)),
    ],
)
def test_ablation_switches(models, method, absent, weights):
    loss_fn = DIFFILLoss.from_method(method, models)
    assert loss_fn.wgan_weights == weights
    out = loss_fn(_batch())
    full = DIFFILLoss(models)(_batch())
    assert set(full.keys()) - set(out.keys()) == absent
    assert set(out.keys()) <= set(full.keys())
    critics = {"critic_frame", "critic_seq"}
    trained = {name for name, w in zip(("critic_frame", "critic_seq"), weights) if w}
    assert _grad_owners(models, out["loss_critic"]) == trained
    gen_owner = _grad_owners(models, out["loss_generator"])
    assert gen_owner == {"encoder"} and not gen_owner & critics
    has_frame_label = method in ("diffil", "no_seq_wgan")
    assert loss_fn.use_frame_label == has_frame_label
    assert ("loss_label_frame" in loss_fn.out_keys) == has_frame_label


def test_constructor_errors(models):
    with pytest.raises(ValueError, match="Unknown DIFF-IL method"):
        DIFFILLoss.from_method("gail", models)
    with pytest.raises(ValueError, match="Unknown DIFF-IL method"):  # a comparison method has its own loss
        DIFFILLoss.from_method("tpil", models)
    with pytest.raises(ValueError, match="sequence_only"):
        DIFFILLoss(models, sequence_only=True, use_seq_wgan=False)
    assert {n for n, m in METHODS.items() if m.learner == "diffil"} == {"diffil", "no_seq_wgan", "no_frame_label", "seq_only"}


# --- learning on a toy pair of domains -----------------------------------------------------
def _domain_pool(n, source, g):
    """Source: bright squares on grey. Target: dim squares on dark noise."""
    if source:
        img, value = torch.full((n, 3, SIZE, SIZE), 90.0), 230.0
    else:
        img, value = 20.0 + 25.0 * torch.rand((n, 3, SIZE, SIZE), generator=g), 70.0
    pos = torch.randint(0, SIZE - 8, (n, 2), generator=g)
    for i, (r, c) in enumerate(pos.tolist()):
        img[i, :, r : r + 8, c : c + 8] = value
    return img.to(torch.uint8)


def test_critic_separates_domains_and_generator_closes_the_gap():
    """Critic training separates two visibly different domains (positive Wasserstein estimates,
    source ranked above target); generator steps against that critic then shrink its estimate."""
    g = torch.Generator().manual_seed(0)
    pools = {"source": _domain_pool(128, True, g), "target": _domain_pool(128, False, g)}

    def batch(b=4):
        def buf(domain):
            return TensorDict(
                pixels_seq=pools[domain][torch.randint(0, 128, (b, 4), generator=g)],
                step_count=torch.randint(0, 50, (b, 1), generator=g),
                episode_length=torch.full((b, 1), 50),
                batch_size=[b],
            )

        return TensorDict(
            source_expert=buf("source"), source_random=buf("source"),
            target_random=buf("target"), target_learner=buf("target"), batch_size=[],
        )

    models = make_diffil_models(SIZE)
    loss_fn = DIFFILLoss(models, lambda_disc=1.0, lambda_gen=1.0, gp_scaled_by_disc=False)  # unit weights: the mechanics
    eval_batch = batch(32)

    def estimates():
        out = loss_fn.critic_loss(eval_batch)
        return out["wasserstein_frame"].item(), out["wasserstein_seq"].item()

    def source_above_target():
        """Fraction of (source, target) frame pairs the frame critic ranks correctly (AUC)."""
        with torch.no_grad():
            z = models.encoder(torch.cat([pools["source"], pools["target"]]))
            score = models.critic_frame(z)
        return (score[:128] > score[128:].T).float().mean().item()

    critic_opt = torch.optim.Adam(models.critic_parameters(), 1e-3)
    for _ in range(60):
        critic_opt.zero_grad()
        loss_fn.critic_loss(batch())["loss_critic"].backward()
        critic_opt.step()
    w_frame, w_seq = estimates()
    assert w_frame > 0 and w_seq > 0
    assert source_above_target() > 0.9

    # the encoder descends L_gen (Eq. A.2) against the critics as they are now
    gen_opt = torch.optim.SGD(models.encoder.parameters(), lr=1e-2)
    history = [w_frame + w_seq]
    for _ in range(8):
        gen_opt.zero_grad()
        loss_fn.generator_loss(batch())["loss_generator"].backward()
        gen_opt.step()
        history.append(sum(estimates()))
    assert history[-1] < 0.8 * history[0], history
    assert all(later < earlier for earlier, later in zip(history, history[1:])), history


def test_numeric_shortcuts_keep_the_losses():
    """channels_last gives the same losses (float rounding); bf16 autocast stays close."""
    td = diffil_batch(6)
    results = {}
    for name, cl, bf16 in [("fp32", False, False), ("channels_last", True, False), ("bf16", True, True)]:
        torch.manual_seed(0)
        models = make_diffil_models(SIZE, channels_last=cl)
        loss = DIFFILLoss(models)
        torch.manual_seed(1)  # same GP interpolation draws
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            out = loss(td)
        results[name] = {k: float(v) for k, v in out.items() if k.startswith("loss_")}
    for k, v in results["fp32"].items():
        assert results["channels_last"][k] == pytest.approx(v, rel=1e-4, abs=1e-5), k
        assert results["bf16"][k] == pytest.approx(v, rel=0.1, abs=0.05), k


def test_gp_placement_readings():
    """Appendix A.1: lambda_disc*W + lambda_gp*GP; main text: lambda_disc*(W + lambda_gp*GP)."""
    from tensordict import TensorDict

    def batch(b=4):
        return TensorDict(pixels_seq=torch.randint(0, 256, (b, 4, 3, 32, 32), dtype=torch.uint8),
                          step_count=torch.zeros(b, 1, dtype=torch.long), episode_length=torch.full((b, 1), 50),
                          batch_size=[b])

    td = TensorDict({k: batch() for k in BUFFERS}, batch_size=[])
    models = make_diffil_models(SIZE)
    out = {}
    for inside in (False, True):
        torch.manual_seed(3)
        out[inside] = DIFFILLoss(models, lambda_disc=50.0, gp_scaled_by_disc=inside).critic_loss(td)
    w = -(0.5 * out[False]["wasserstein_frame"] + 0.5 * out[False]["wasserstein_seq"])  # the mixed critic term
    gp = out[False]["gradient_penalty"]
    torch.testing.assert_close(out[False]["loss_critic"].detach(), 50.0 * w + 10.0 * gp, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(out[True]["loss_critic"].detach(), 50.0 * (w + 10.0 * gp), rtol=1e-4, atol=1e-4)


def test_reconstruction_scale_multiplies_only_the_image_error(models):
    """reconstruction_scale=65536 is the authors' squared error on the 0-255 scale: the image
    term grows by exactly that factor and nothing else changes."""
    td = _batch()
    torch.manual_seed(3)
    plain = DIFFILLoss(models, reconstruction_scale=1.0).generator_loss(td)
    torch.manual_seed(3)
    scaled = DIFFILLoss(models, reconstruction_scale=65536.0).generator_loss(td)
    torch.testing.assert_close(scaled["loss_reconstruction"], 65536.0 * plain["loss_reconstruction"])
    for key in ("loss_generator", "loss_consistency", "loss_label_seq", "loss_label_frame"):
        torch.testing.assert_close(scaled[key], plain[key], msg=key)
    a, b = torch.rand(2, 3, 8, 8), torch.rand(2, 3, 8, 8)
    torch.testing.assert_close(reconstruction_loss(a, b, 256.0 ** 2), ((a - b) * 256).pow(2).mean())


def test_critic_rows_choose_the_buffers_the_critics_compare(models):
    """critic_rows="domains": B^SE U B^SR against B^TR U B^TL (paper §4.1); "random": B^SR
    against B^TR only. Scored in one BatchNorm batch of all four buffers either way."""
    td = _batch()
    estimates = {}
    for rows in ("domains", "random"):
        loss = DIFFILLoss(models, critic_rows=rows)
        feats = loss.encode(td)
        out = loss.critic_loss(td, features=feats)
        scores = {name: critic(z.detach()).split(feats.sizes)
                  for name, critic, z in (("frame", models.critic_frame, feats.frame), ("seq", models.critic_seq, feats.seq))}
        for name, (se, sr, tr, tl) in scores.items():
            src, tgt = (torch.cat([se, sr]), torch.cat([tr, tl])) if rows == "domains" else (sr, tr)
            torch.testing.assert_close(out[f"wasserstein_{name}"], (src.mean() - tgt.mean()).detach())
        gen = loss.generator_loss(td, features=feats)["loss_generator"]
        assert torch.isfinite(gen)
        estimates[rows] = float(out["wasserstein_frame"])
    assert estimates["domains"] != estimates["random"]
    with pytest.raises(ValueError, match="critic_rows"):
        DIFFILLoss(models, critic_rows="expert")


#: DIFF-IL's fp32 losses on the fixed batch of the test below, computed with the code before
#: the epoch-cost work (commit 9a8cd20: one CNN call per batch): a change of the kernels' order
#: (chunks, fusion) must leave them within float rounding
_PINNED_LOSSES = {
    "loss_critic@0": 48484.26953125, "loss_generator@0": -0.005086930468678474,
    "loss_reconstruction@0": 5498.3447265625, "loss_consistency@0": 0.0008533442160114646,
    "loss_label_seq@0": 6.915340900421143, "loss_label_frame@0": 6.856066703796387,
    "loss_critic@1": 43996.4765625, "loss_generator@1": -0.007324747275561094,
    "loss_reconstruction@1": 5498.3720703125, "loss_consistency@1": 0.000874712597578764,
    "loss_label_seq@1": 6.251276016235352, "loss_label_frame@1": 6.863338470458984,
}


def test_fp32_losses_of_a_fixed_batch_are_pinned():
    """pend-to-cs weights, 64 rows per buffer (1,024 frames: several CPU chunks), seeded
    models and batch; the losses before and after one Adam step of the encoder side."""
    from torchrl_diffil.objectives import BUFFER_NAMES, DIFFILLoss

    torch.manual_seed(0)
    models = make_diffil_models(32, channels_last=True)
    loss = DIFFILLoss(models, lambda_disc=50.0, lambda_gen=0.5, lambda_recon=0.5, reconstruction_scale=65536.0,
                      lambda_fcon=1.0, lambda_gp=10.0, alpha=0.5, lambda_label_seq_source=10.0,
                      lambda_label_seq_target=1e-3, lambda_label_frame=10.0, gp_scaled_by_disc=True)
    g = torch.Generator().manual_seed(1)
    n = 64
    batch = TensorDict({name: TensorDict(
        pixels_seq=torch.randint(0, 256, (n, 4, 3, 32, 32), dtype=torch.uint8, generator=g),
        step_count=torch.randint(0, 1000, (n, 1), generator=g), episode_length=torch.full((n, 1), 1000),
        batch_size=[n]) for name in BUFFER_NAMES}, batch_size=[])
    opt = torch.optim.Adam(models.generator_parameters(), 1e-3)
    got = {}
    for step in range(2):
        torch.manual_seed(2)
        crit = loss.critic_loss(batch)
        gen = loss.generator_loss(batch)
        for k, v in list(crit.items()) + list(gen.items()):
            if k.startswith("loss_"):
                got[f"{k}@{step}"] = float(v.detach())
        opt.zero_grad()
        sum(v for k, v in gen.items() if k.startswith("loss_") and k != "loss_label_frame").backward()
        opt.step()
    assert got.keys() == _PINNED_LOSSES.keys()
    for k, ref in _PINNED_LOSSES.items():
        assert got[k] == pytest.approx(ref, rel=1e-4, abs=1e-5), k
