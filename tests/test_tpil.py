"""TPIL (Stadie et al. 2017) in the shared harness: the loss module's keys and labels, the
gradient reversal, who each term trains, the reward, and one real epoch."""
import math

import pytest
import torch
from tensordict import TensorDict

from _batches import BUFFERS, diffil_batch
from _tiny import tiny_config
from torchrl_diffil.data.buffer import FrameBuffer, relabel_frame_buffer
from torchrl_diffil.modules.networks import concat_sequence_features
from torchrl_diffil.modules.tpil import make_tpil_models
from torchrl_diffil.objectives.tpil import (
    TPILLoss,
    domain_confusion_loss,
    expert_classification_loss,
    gradient_reversal,
    tpil_reward,
)
from torchrl_diffil.transforms import SequenceReward

SIZE = 32


@pytest.fixture
def models():
    torch.manual_seed(0)
    return make_tpil_models(SIZE)


def _grads(module):
    return [p.grad for p in module.parameters()]


def _nonzero(grads):
    return any(g is not None and g.abs().sum() > 0 for g in grads)


def _none_or_zero(grads):
    return all(g is None or g.abs().sum() == 0 for g in grads)


# --- the loss module ---------------------------------------------------------------------------
def test_outputs_are_the_two_losses_and_per_buffer_diagnostics(models):
    loss = TPILLoss(models)
    out = loss(diffil_batch(3))
    expected = {"loss_expert", "loss_domain", "domain_bce", "acc_domain"}
    expected |= {f"{k}_{b}" for k in ("acc_expert", "expert_prob", "acc_domain") for b in BUFFERS}
    assert set(out.keys()) == expected
    assert all(v.shape == () and torch.isfinite(v) for v in out.values())
    assert out["loss_expert"].requires_grad and out["loss_domain"].requires_grad
    assert not out["acc_domain"].requires_grad and not out["domain_bce"].requires_grad
    torch.testing.assert_close(out["loss_domain"], 0.2 * out["domain_bce"])
    assert loss.out_keys == ["loss_expert", "loss_domain"]
    assert loss.in_keys == [(b, "pixels_seq") for b in BUFFERS]


def test_set_keys_renames_the_inputs_and_restores_them(models):
    loss = TPILLoss(models)
    td = diffil_batch(2)
    ref = loss(td)
    loss.set_keys(source_expert="se", pixels_seq="frames")
    assert loss.in_keys[0] == ("se", "frames") and loss.in_keys[1] == ("source_random", "frames")
    renamed = TensorDict({("se" if b == "source_expert" else b): TensorDict(frames=td[b, "pixels_seq"], batch_size=[2])
                          for b in BUFFERS}, batch_size=[])
    out = loss(renamed)
    for key in ref.keys():
        torch.testing.assert_close(out[key], ref[key])
    with pytest.raises(KeyError, match="'se', 'frames'"):
        loss(td)
    loss.set_keys()
    assert loss.in_keys == [(b, "pixels_seq") for b in BUFFERS]


def test_labels_on_constant_heads_equal_the_hand_computation(models):
    """With both heads' last layers set to a constant logit, the losses are the BCE of that
    logit under TPIL's labels: B^SE expert, the rest non-expert; source vs target domain."""
    b, c = 0.7, -0.4
    for head, bias in ((models.expert_disc, b), (models.domain_disc, c)):
        last = head.net[-1]
        torch.nn.init.zeros_(last.weight)
        torch.nn.init.constant_(last.bias, bias)
    sp = torch.nn.functional.softplus
    td = diffil_batch(4)
    out = TPILLoss(models, domain_loss_weight=0.5)(td)
    # 4 rows per buffer: one buffer labelled 1, three labelled 0 (B^TR included)
    torch.testing.assert_close(out["loss_expert"], (sp(torch.tensor(-b)) + 3 * sp(torch.tensor(b))) / 4)
    torch.testing.assert_close(out["loss_domain"], 0.5 * (sp(torch.tensor(-c)) + sp(torch.tensor(c))) / 2)
    assert out["acc_expert_source_expert"] == 1 and out["acc_expert_target_learner"] == 0
    assert out["acc_domain"] == 0.5 and out["acc_domain_target_random"] == 1
    torch.testing.assert_close(out["expert_prob_source_random"], torch.sigmoid(torch.tensor(b)))
    # without B^TR among the non-experts: one expert buffer, two non-expert ones
    out = TPILLoss(models, target_random_nonexpert=False)(td)
    torch.testing.assert_close(out["loss_expert"], (sp(torch.tensor(-b)) + 2 * sp(torch.tensor(b))) / 3)


def test_equations_on_known_values():
    logit = torch.tensor([[0.0], [math.log(3.0)]])
    label = torch.tensor([[1.0], [0.0]])
    # -log sigmoid(0) = ln 2; -log(1 - 3/4) = ln 4
    torch.testing.assert_close(expert_classification_loss(logit, label), torch.tensor(1.5 * math.log(2.0)))
    torch.testing.assert_close(domain_confusion_loss(logit, 1 - label), torch.tensor(
        0.5 * (math.log(2.0) + -math.log(0.75))))
    d = torch.tensor([[math.log(3.0)]])  # D = 0.75
    torch.testing.assert_close(tpil_reward(d, "gail"), torch.tensor([[math.log(4.0)]]))
    torch.testing.assert_close(tpil_reward(d, "prob"), torch.tensor([[0.75]]))
    torch.testing.assert_close(tpil_reward(d, "logit"), torch.tensor([[math.log(0.75) - math.log(0.25)]]))
    # saturated discriminator: the GAIL reward tops out at -ln eps
    torch.testing.assert_close(tpil_reward(torch.tensor([[100.0]]), "gail", eps=1e-12), torch.tensor([[-math.log(1e-12)]]))
    with pytest.raises(ValueError):
        tpil_reward(d, "bad")


def test_gradient_reversal_is_identity_forward_and_scaled_negation_backward():
    x = torch.randn(3, 5, requires_grad=True)
    w = torch.randn(3, 5)
    y = gradient_reversal(x, 0.3)
    assert torch.equal(y, x)
    (y * w).sum().backward()
    torch.testing.assert_close(x.grad, -0.3 * w)


def test_each_term_trains_exactly_its_networks(models):
    loss = TPILLoss(models)
    td = diffil_batch(3)
    out = loss(td)
    out["loss_expert"].backward(retain_graph=True)
    assert _nonzero(_grads(models.encoder)) and _nonzero(_grads(models.expert_disc))
    assert _none_or_zero(_grads(models.domain_disc))
    models.zero_grad(set_to_none=True)
    out["loss_domain"].backward()
    assert _nonzero(_grads(models.encoder)) and _nonzero(_grads(models.domain_disc))
    assert _none_or_zero(_grads(models.expert_disc))


def test_the_encoder_receives_the_reversed_domain_gradient(models):
    """The encoder's gradient of loss_domain is -grl_lambda times that of the same loss
    without the reversal; the domain classifier's is not reversed."""
    td = diffil_batch(3)
    enc, dom = list(models.encoder.parameters()), list(models.domain_disc.parameters())
    out = TPILLoss(models, grl_lambda=0.3, domain_loss_weight=0.5)(td)
    g_rev = torch.autograd.grad(out["loss_domain"], enc + dom)
    loss = TPILLoss(models)
    frame = loss.encode(td).frame
    is_source = torch.zeros(frame.shape[0], frame.shape[1], 1)
    is_source[:6] = 1.0  # B^SE, B^SR: the first 2 x 3 rows
    plain = 0.5 * domain_confusion_loss(models.domain_disc(frame), is_source)
    g_plain = torch.autograd.grad(plain, enc + dom)
    for a, b in zip(g_rev[:len(enc)], g_plain[:len(enc)]):
        torch.testing.assert_close(a, -0.3 * b)
    for a, b in zip(g_rev[len(enc):], g_plain[len(enc):]):
        torch.testing.assert_close(a, b)
    # lambda = 0: the domain classifier still learns, the encoder ignores it
    out = TPILLoss(models, grl_lambda=0.0)(td)
    assert _none_or_zero(torch.autograd.grad(out["loss_domain"], enc))


def test_domain_frames_last_sees_one_frame_per_sequence(models):
    td = diffil_batch(2)
    loss = TPILLoss(models, domain_frames="last")
    z = loss.encode(td).frame[:, -1:]
    is_source = torch.zeros(z.shape[0], 1, 1)
    is_source[:4] = 1.0
    torch.testing.assert_close(loss(td)["domain_bce"], domain_confusion_loss(models.domain_disc(z), is_source))
    with pytest.raises(ValueError, match="domain_frames"):
        TPILLoss(models, domain_frames="first")


# --- the reward --------------------------------------------------------------------------------
def _episode_rows(ep_lengths, seed=0):
    """Consistent random 32x32 transitions (next_pixels is the next row's pixels within an episode)."""
    g = torch.Generator().manual_seed(seed)
    parts = []
    for H in ep_lengths:
        frames = torch.randint(0, 256, (H + 1, 3, SIZE, SIZE), dtype=torch.uint8, generator=g)
        done = torch.zeros(H, 1, dtype=torch.bool)
        done[-1] = True
        z = torch.zeros(H, 1)
        parts.append(TensorDict({
            "pixels": frames[:-1], "next_pixels": frames[1:], "observation": z, "next_observation": z,
            "action": z, "reward": z, "terminated": done.clone(), "truncated": torch.zeros_like(done), "done": done,
            "step_count": torch.arange(H).reshape(-1, 1), "episode_length": torch.full((H, 1), H),
        }, [H]))
    return torch.cat(parts)


def test_reward_transform_equals_the_bulk_relabel_and_the_formula(models):
    loss = TPILLoss(models)
    reward = SequenceReward(loss.reward_encoder, loss.reward_head, modules=loss.reward_modules)
    buf = FrameBuffer(capacity=20)
    rows = _episode_rows([6, 9, 12])
    buf.extend(rows[:10])
    buf.extend(rows[10:])  # wrapped: the oldest stored row is mid-episode
    bulk = relabel_frame_buffer(buf, reward)
    gathered = buf.gather(torch.arange(len(buf)))
    direct = reward(gathered.clone())["next", "reward"]
    torch.testing.assert_close(bulk, direct, rtol=1e-4, atol=1e-5)
    with torch.no_grad():
        logit = models.expert_disc(concat_sequence_features(models.encoder(gathered["next", "pixels_seq"])))
    torch.testing.assert_close(direct, -torch.log(1 - torch.sigmoid(logit) + 1e-12), rtol=1e-4, atol=1e-5)
    assert all(m.training for m in models.modules())  # modes restored


def test_reward_range_follows_the_reward_kind(models):
    assert TPILLoss(models).reward_range == pytest.approx((0.0, -math.log(1e-12)))
    assert TPILLoss(models, reward="prob").reward_range == (0.0, 1.0)
    assert TPILLoss(models, reward="logit").reward_range is None


# --- the learner and the trainer ---------------------------------------------------------------
def _cfg(tmp_path, data_dir=None, **tpil):
    from torchrl_diffil.trainers.learners import TPILConfig

    return tiny_config(tmp_path / "run", data_dir or tmp_path, "tpil", tpil=TPILConfig(**tpil))


def test_a_model_step_updates_every_network_once_and_skips_on_a_failed_check(tmp_path):
    from torchrl_diffil.trainers.learners import TPILLearner, learner_class

    assert learner_class("tpil") is TPILLearner
    learner = TPILLearner(_cfg(tmp_path), SIZE, torch.device("cpu"))
    before = {k: v.clone() for k, v in learner.modules.state_dict().items()}
    out = learner.model_step(diffil_batch(4), 1, lambda losses, where: False)
    assert {"loss_expert", "loss_domain", "acc_domain"} <= set(out)
    assert all(torch.equal(v, before[k]) for k, v in learner.modules.state_dict().items())
    learner.model_step(diffil_batch(4), 1, lambda losses, where: True)
    after = learner.modules.state_dict()
    for prefix in ("encoder.", "expert_disc.", "domain_disc."):
        assert any(not torch.equal(after[k], before[k]) for k in before if k.startswith(prefix)), prefix
    assert set(learner.optimizers()) == {"model"}
    with pytest.raises(ValueError, match="tpil.reward"):
        TPILLearner(_cfg(tmp_path, reward="log"), SIZE, torch.device("cpu"))


def test_one_epoch_of_the_real_trainer(tmp_path, data_dir):
    from _recipe import build, train

    cfg = _cfg(tmp_path, data_dir)
    trainer = build(cfg)
    train(trainer)
    row = trainer.history[0]
    for key in ("model/loss_expert", "model/loss_domain", "model/acc_domain", "model/acc_expert_source_expert",
                "model/acc_expert_target_learner", "tpil/acc_domain", "tpil/expert_prob_target_learner",
                "reward/mean"):
        assert math.isfinite(row[key]), key
    assert trainer.learner.reward_range == pytest.approx((0.0, -math.log(1e-12)))
    assert not any(f.startswith("reward constant") for f in row.get("health/flags", []))
