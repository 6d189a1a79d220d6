"""D3IL (``method=d3il``): its losses, gradient routing, reward and one epoch of the trainer."""
import math

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from _tiny import tiny_config
from torchrl_diffil.data import FrameBuffer, relabel_frame_buffer
from torchrl_diffil.modules.d3il import make_d3il_models
from torchrl_diffil.objectives import BUFFER_NAMES
from torchrl_diffil.objectives.d3il import (
    D3ILLoss,
    d3il_reward,
    feature_norm_regularization,
    feature_similarity_loss,
    reward_discriminator_loss,
    summed_wasserstein_estimate,
)
from torchrl_diffil.trainers.learners.d3il import D3ILConfig, D3ILLearner, d3il_reward_transform

SIZE = 8  # the smallest frame the DIFF-IL CNNs take: fast tests


def _batch(b=3, size=SIZE, keys=None):
    keys = keys or {n: n for n in BUFFER_NAMES}
    return TensorDict({keys[n]: TensorDict({"pixels_seq": torch.randint(0, 256, (b, 4, 3, size, size),
                                                                         dtype=torch.uint8)}, [b])
                       for n in BUFFER_NAMES}, [])


@pytest.fixture
def loss():
    return D3ILLoss(make_d3il_models(SIZE))


def _grads(modules):
    return [p.grad for m in modules for p in m.parameters()]


def _reached(module) -> bool:
    return any(p.grad is not None and p.grad.abs().sum() > 0 for p in module.parameters())


def _untouched(module) -> bool:
    return all(p.grad is None or not p.grad.any() for p in module.parameters())


# --------------------------------------------------------------------------------- outputs
def test_outputs_are_finite_scalars_with_per_buffer_diagnostics(loss):
    out = loss(_batch())
    for key in (*D3ILLoss.FEATURE_LOSS_KEYS, *D3ILLoss.REWARD_LOSS_KEYS):
        assert out[key].shape == () and torch.isfinite(out[key]), key
    assert set(loss.out_keys) == {k for k in out.keys() if k.startswith("loss_")}
    for name in BUFFER_NAMES:  # every buffer's reconstruction and cycle errors, and who separates it
        assert {f"recon_error_{name}", f"cycle_error_{name}", f"acc_behaviour_domain_{name}",
                f"acc_domain_domain_{name}"} <= set(out.keys())
    for key in ("acc_reward_source_expert", "acc_reward_target_random", "acc_reward_target_learner"):
        assert 0 <= out[key] <= 1
    for key in ("wasserstein_image_source", "wasserstein_image_target", "gradient_penalty"):
        assert torch.isfinite(out[key])
    assert out["gradient_penalty"] == max(v for k, v in out.items() if k.startswith("gp_") and k != "gp_reward")


def test_buffers_of_different_sizes_are_refused(loss):
    td = _batch()
    td["target_learner"] = _batch(b=2)["target_learner"]
    with pytest.raises(ValueError, match="same batch size"):
        loss.feature_loss(td)


def test_set_keys_reads_renamed_entries(loss):
    names = {"source_expert": "se", "source_random": "sr", "target_random": "tr", "target_learner": "tl"}
    td = _batch(keys=names)
    td = TensorDict({k: v.rename_key_("pixels_seq", "frames") for k, v in td.items()}, [])
    loss.set_keys(**names, pixels_seq="frames")
    assert loss.in_keys == [(names[n], "frames") for n in BUFFER_NAMES]
    assert torch.isfinite(loss(td)["loss_reward"])
    loss.set_keys()  # defaults back
    assert loss.in_keys == [(n, "pixels_seq") for n in BUFFER_NAMES]


# ------------------------------------------------------------------------ gradient routing
def test_each_loss_trains_exactly_its_networks(loss):
    m = loss.models
    td = _batch()
    feature_model, critics, reward = m.feature_model_modules(), m.critic_modules(), [m.reward_discriminator]
    out = loss.feature_loss(td)

    (out["loss_image_critic"] + out["loss_feature_critic"]).backward(retain_graph=True)
    assert all(_reached(c) for c in critics)
    assert all(g is None for g in _grads(feature_model + reward))

    m.zero_grad(set_to_none=True)
    sum(v for k, v in out.items() if k.startswith("loss_") and not k.endswith("critic")).backward(retain_graph=True)
    assert all(_reached(f) for f in feature_model)
    assert all(g is None for g in _grads(critics + reward))

    m.zero_grad(set_to_none=True)  # terms on real sequences only reach the encoders, never a generator
    (out["loss_feature_prediction"] + out["loss_feature_regularization"]).backward()
    assert all(_reached(getattr(m, f"{kind}_encoder_{d}")) for kind in ("domain", "behaviour")
               for d in ("source", "target"))
    assert _untouched(m.generator_source) and _untouched(m.generator_target)

    m.zero_grad(set_to_none=True)
    loss.reward_loss(td)["loss_reward"].backward()
    assert _reached(m.reward_discriminator)
    assert all(g is None for g in _grads(feature_model + critics))


# ------------------------------------------------------------------- hand computations
def test_reward_forms_by_hand():
    logit = torch.tensor([[-2.0], [0.0], [3.0], [40.0]])
    eps = 1e-7
    p = [1 / (1 + math.exp(-v)) for v in logit.flatten().tolist()]
    mixed = [math.log(q + eps) - math.log(1 - q + eps) for q in p]
    torch.testing.assert_close(d3il_reward(logit, "mixed", eps).flatten(), torch.tensor(mixed), rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(d3il_reward(logit, "positive", eps).flatten(),
                               torch.tensor([-math.log(1 - q + eps) for q in p]), rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(d3il_reward(logit, "negative", eps).flatten(),
                               torch.tensor([math.log(q + eps) for q in p]), rtol=1e-4, atol=1e-5)
    assert d3il_reward(torch.tensor([0.0]))[0].abs() < 1e-6  # D = 1/2: the mixed reward is 0
    with pytest.raises(ValueError, match="reward form"):
        d3il_reward(logit, "gail")


def test_feature_terms_by_hand():
    z = torch.tensor([[3.0, 4.0], [0.0, 0.0]])
    assert feature_norm_regularization(z, 1.0) == pytest.approx(((5 - 1) ** 2 + 1) / 2)
    assert feature_norm_regularization(z, 0.0) == pytest.approx(25 / 4)  # the code's l2_regularize
    a, b = torch.tensor([[1.0, 2.0], [3.0, 2.0]]), torch.tensor([[0.0, 0.0]])
    assert feature_similarity_loss(a, b) == pytest.approx((2 ** 2 + 2 ** 2) / 2)
    w = summed_wasserstein_estimate([torch.tensor([1.0, 3.0]), torch.tensor([5.0])], [torch.tensor([0.0, 2.0])])
    assert w == pytest.approx(2 + 5 - 1)


def _linear(in_dim, weight):
    lin = nn.Linear(in_dim, 1)
    with torch.no_grad():
        lin.weight.copy_(weight)
        lin.bias.fill_(0.25)
    return lin


def test_reward_loss_by_hand(loss):
    """A linear reward discriminator ``w.z + b``: its input gradient is ``w`` everywhere, so the
    penalty is ``(||w|| - 1)^2``, and the BCE is that of its logits on the loss's own rows."""
    m = loss.models
    w = torch.full((1, m.behaviour_dim), 0.05)
    m.reward_discriminator = _linear(m.behaviour_dim, w)
    td = _batch(b=4)
    z_expert, z_nonexpert, k = loss.reward_features(td)
    assert z_expert.shape == z_nonexpert.shape == (4, m.behaviour_dim) and k == 2
    le, ln = z_expert @ w.T + 0.25, z_nonexpert @ w.T + 0.25
    bce = -(torch.log(torch.sigmoid(le)).sum() + torch.log(1 - torch.sigmoid(ln)).sum()) / 8
    expected = bce + 100.0 * (w.norm() - 1) ** 2
    torch.testing.assert_close(loss.reward_loss(td)["loss_reward"], expected, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(reward_discriminator_loss(le, ln), bce)
    # the non-expert rows are B^TR's first k rows then B^TL's
    enc = m.behaviour_encoder_target
    torch.testing.assert_close(z_nonexpert[:k], enc(td["target_random", "pixels_seq"][:k]).flatten(1))
    torch.testing.assert_close(z_nonexpert[k:], enc(td["target_learner", "pixels_seq"][:2]).flatten(1))


def test_feature_critic_wiring_by_hand(loss):
    """The expertise critic scores B^SE behaviour features against B^SR's (code term 1-3):
    with a linear critic its Wasserstein estimate and penalty are known."""
    m = loss.models
    w = torch.linspace(-0.1, 0.1, m.behaviour_dim).reshape(1, -1)
    m.critic_behaviour_expertise = _linear(m.behaviour_dim, w)
    td = _batch()
    out = loss.feature_loss(td)
    enc = m.behaviour_encoder_source
    z_se = enc(td["source_expert", "pixels_seq"]).flatten(1)
    z_sr = enc(td["source_random", "pixels_seq"]).flatten(1)
    torch.testing.assert_close(out["wasserstein_behaviour_expertise"], ((z_se - z_sr) @ w.T).mean(),
                               rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(out["gp_behaviour_expertise"], (w.norm() - 1) ** 2)


# ------------------------------------------------------------------------ reward transform
def _frame_buffer(lengths=(5, 7, 6), capacity=14, size=SIZE):
    """Episodes stored in a FIFO that wrapped (the oldest stored row is mid-episode)."""
    step = torch.cat([torch.arange(n) for n in lengths])
    done = torch.cat([torch.arange(n) == n - 1 for n in lengths]).reshape(-1, 1)
    ep_len = torch.cat([torch.full((n,), n) for n in lengths]).reshape(-1, 1)
    n = len(step)
    pixels = torch.randint(0, 256, (n, 3, size, size), dtype=torch.uint8)
    next_pixels = torch.cat([pixels[1:], pixels[:1]]).clone()
    next_pixels[done.flatten()] = torch.randint(0, 256, (int(done.sum()), 3, size, size), dtype=torch.uint8)
    rows = TensorDict({
        "pixels": pixels, "next_pixels": next_pixels, "observation": torch.randn(n, 3),
        "next_observation": torch.randn(n, 3), "action": torch.randn(n, 1), "reward": torch.randn(n, 1),
        "terminated": torch.zeros(n, 1, dtype=torch.bool), "truncated": done, "done": done,
        "step_count": step.reshape(-1, 1), "episode_length": ep_len,
    }, [n])
    buf = FrameBuffer(capacity=capacity)
    buf.extend(rows[:9])
    buf.extend(rows[9:])
    return buf


@pytest.mark.parametrize("networks", ["original", "shared"])
def test_bulk_relabel_equals_the_reward_transform(networks):
    """Per-frame features stored once (shared CNNs) or each sequence encoded (the original
    stacked encoder): the same rewards as the transform on every gathered row."""
    loss = D3ILLoss(make_d3il_models(SIZE, networks=networks))
    transform = d3il_reward_transform(loss)
    assert transform.encoder is loss.models.behaviour_encoder_target  # shared, not copied
    buf = _frame_buffer()
    bulk = relabel_frame_buffer(buf, transform)
    direct = transform(buf.gather(torch.arange(len(buf))))["next", "reward"]
    torch.testing.assert_close(bulk, direct, rtol=1e-4, atol=1e-5)
    # the reward is the mixed form of the discriminator on E_b^T of o_seq,t+1
    seqs = buf.gather(torch.arange(len(buf)))["next", "pixels_seq"]
    with torch.no_grad():
        logit = loss.models.reward_discriminator(loss.models.behaviour_encoder_target(seqs).flatten(1))
    torch.testing.assert_close(bulk, d3il_reward(logit), rtol=1e-4, atol=1e-5)


# -------------------------------------------------------------------------------- learner
def _learner(**d3il):
    from torchrl_diffil.trainers.config import DIFFILRunConfig

    cfg = DIFFILRunConfig(method="d3il", channels_last=False, d3il=D3ILConfig(**d3il))
    return D3ILLearner(cfg, SIZE, torch.device("cpu"))


def test_feature_model_freezes_after_feature_steps_and_resumes_its_count():
    learner = _learner(feature_steps=1, feature_batch_size=2)
    ok = lambda td, where: True  # noqa: E731
    first = learner.model_step(_batch(b=4), 1, ok)
    assert "loss_reconstruction" in first and first["feature_model_step"] == 1.0 and learner.feature_model_frozen
    frozen = {k: v.clone() for k, v in learner.models.state_dict().items()}
    second = learner.model_step(_batch(b=4), 2, ok)
    assert "loss_reconstruction" not in second and "loss_reward" in second and second["feature_model_step"] == 0
    after = learner.models.state_dict()
    moved = {k for k in frozen if not torch.equal(frozen[k], after[k])}
    assert moved and all(k.startswith("reward_discriminator.") for k in moved)
    fresh = _learner(feature_steps=1, feature_batch_size=2)
    fresh.load_state_dict(learner.state_dict())
    assert fresh.feature_steps_done == 1 and fresh.feature_model_frozen


def test_config_values_are_checked():
    with pytest.raises(ValueError, match="d3il.reward_form"):
        _learner(reward_form="gail")
    with pytest.raises(ValueError, match="d3il.feature_batch_size"):
        _learner(feature_batch_size=0)
    with pytest.raises(ValueError, match="d3il.pretrain_from.*only d3il.schedule=pretrain"):
        _learner(schedule="joint", pretrain_from="partial.pt")


def test_reward_form_sets_the_saturation_range():
    top = -math.log(1e-7)
    assert _learner().reward_range == pytest.approx((-top, top))  # the mixed reward is signed
    assert _learner(reward_form="positive").reward_range == pytest.approx((0.0, top))


def test_one_epoch_of_the_trainer(tmp_path, data_dir):
    """The real trainer, one tiny epoch of the joint schedule: the feature model trains for 3 of
    the 5 model steps, the reward discriminator for all; every logged loss is finite."""
    from _recipe import build, train

    cfg = tiny_config(tmp_path / "run", data_dir, "d3il", d3il=D3ILConfig(schedule="joint", feature_steps=3,
                                                                         feature_batch_size=4))
    trainer = build(cfg)
    summary = train(trainer)
    row = trainer.history[0]
    losses = {k: v for k, v in row.items() if k.startswith("model/loss_")}
    assert {f"model/{k}" for k in (*D3ILLoss.FEATURE_LOSS_KEYS, *D3ILLoss.REWARD_LOSS_KEYS)} == set(losses)
    assert all(math.isfinite(v) for v in losses.values())
    assert row["model/feature_model_step"] == pytest.approx(3 / 5)  # frozen for the last 2 steps
    assert row["d3il/feature_steps_done"] == 3.0
    assert 0 <= row["d3il/reward_prob_target_learner"] <= 1
    assert math.isfinite(row["reward/mean"]) and row["reward/std"] > 0
    assert trainer.learner.feature_steps_done == 3
    assert summary["epochs_done"] == 1


def _benchmark(name, monkeypatch):
    """The module of ``benchmarks/<name>.py``, loaded without changing this process's settings."""
    import importlib.util
    from pathlib import Path

    monkeypatch.setattr("torchrl_diffil.runtime.use_recipe_defaults", lambda: None)  # keep this process as it is
    monkeypatch.setattr(torch, "set_num_threads", lambda n: None)
    path = Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"{name}_bench", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_reward_inputs_check_scores_each_group_and_refuses_other_methods(tmp_path, data_dir, monkeypatch):
    """benchmarks/d3il_reward_inputs.py on a one-epoch run: a mean D in [0, 1] for each of the
    five groups (translated source expert and random, target expert, random and learner)."""
    import json
    from dataclasses import asdict

    import yaml
    from _recipe import build, train

    run = tmp_path / "run"
    train(build(tiny_config(run, data_dir, "d3il", d3il=D3ILConfig(schedule="joint", feature_steps=1,
                                                                   feature_batch_size=4))))
    mod = _benchmark("d3il_reward_inputs", monkeypatch)
    out = tmp_path / "inputs.json"
    mod.main([str(run), "--name", "t", "--rows", "4", "--out", str(out)])
    d = json.loads(out.read_text())["mean_D"]
    assert set(d) == {"translated_source_expert", "translated_source_random", "target_expert", "target_random",
                      "target_learner"}
    assert all(0 <= v <= 1 for v in d.values())
    diffil_run = tmp_path / "diffil"  # a DIFF-IL run directory: its config is enough to refuse it
    diffil_run.mkdir()
    (diffil_run / "config.yaml").write_text(yaml.safe_dump(asdict(tiny_config(diffil_run, data_dir)), sort_keys=False))
    with pytest.raises(SystemExit, match="reads a D3IL reward discriminator"):
        mod.main([str(diffil_run), "--name", "t", "--out", str(out)])


# ------------------------------------------------------------------ the original networks
def test_original_networks_have_the_codes_shapes_and_pixel_scale():
    from torchrl_diffil.modules.d3il import PooledDomainEncoder, StackedBehaviourEncoder, StackedImageCritic, TiledGenerator

    px = torch.randint(0, 256, (2, 4, 3, 32, 32), dtype=torch.uint8)
    enc = StackedBehaviourEncoder(32)
    z_b = enc(px)
    assert z_b.shape == (2, 4096) and (z_b >= 0).all()  # the 8x8x64 map after a ReLU, no dense layer
    z_d = PooledDomainEncoder(32)(px[:, -1])
    assert z_d.shape == (2, 8)
    images = TiledGenerator(32)(z_d, z_b)
    assert images.shape == (2, 4, 3, 32, 32)
    assert StackedImageCritic(32)(images).shape == (2, 1)
    scaled = enc.preprocess(px)
    assert 0 < scaled.min() and scaled.max() < 1  # the code's (x + 0.5) / 256
    with pytest.raises(ValueError, match="multiple of 4"):
        StackedBehaviourEncoder(30)
    with pytest.raises(ValueError, match="sequences"):
        enc(px[:, :3])


def test_the_domain_feature_reaches_every_generator_layer():
    from torchrl_diffil.modules.d3il import TiledGenerator

    gen = TiledGenerator(16)
    z_d = torch.randn(2, 8, requires_grad=True)
    grads = []
    def keep(module, inputs):
        inputs[0].retain_grad()
        grads.append(inputs[0])
    for layer in gen.layers:  # the gradient into each layer's domain channels (the first 8 inputs)
        layer.register_forward_pre_hook(keep)
    gen(z_d, torch.rand(2, 1024)).sum().backward()
    assert len(grads) == 7
    assert all(g.grad is not None and g.grad[:, :8].abs().sum() > 0 for g in grads)


def test_shared_networks_remain_selectable(loss):
    shared = D3ILLoss(make_d3il_models(SIZE, networks="shared"))
    out = shared(_batch())
    assert all(torch.isfinite(out[k]) for k in (*D3ILLoss.FEATURE_LOSS_KEYS, *D3ILLoss.REWARD_LOSS_KEYS))
    assert shared.models.behaviour_dim == 4 * 32 and loss.models.behaviour_dim == 64 * (SIZE // 4) ** 2


# --------------------------------------------------------------- the pre-training schedule
def _pretrain_cfg(tmp_path, data_dir, name, seed=0, **d3il):
    d3il = {"feature_steps": 3, "feature_batch_size": 2, "pretrain_check_every": 2, "reward_steps_per_epoch": 2,
            "pretrain_probe_steps": 2, **d3il}
    return tiny_config(tmp_path / name, data_dir, "d3il", seed=seed, d3il=D3ILConfig(**d3il))


def _feature_state(learner):
    return {k: v.clone() for k, v in learner.feature_model_state().items()}


class _Scalars:
    """What a run gives its torchrl logger (``log_scalar``'s name and step)."""

    def __init__(self):
        self.logged = []

    def log_scalar(self, name, value, step=None):
        self.logged.append((name, step))


def test_pretraining_is_cached_shared_by_seeds_frozen_and_rejected_when_settings_differ(tmp_path, data_dir, capsys,
                                                                                         monkeypatch):
    import json

    from _recipe import build, train
    from torchrl_diffil.trainers.imitation import run_image_size, static_dataset_loader
    from torchrl_diffil.trainers.learners import d3il
    from torchrl_diffil.trainers.learners.d3il import pretrained_feature_model

    cfg = _pretrain_cfg(tmp_path, data_dir, "s0")
    monkeypatch.setattr(d3il, "PRETRAIN_LINE_EVERY", 1)  # a progress line on every step between checks
    scalars = _Scalars()
    first = build(cfg, scalars)
    out = capsys.readouterr().out
    assert "pre-training step 1/3" in out and "h left" in out  # the progress line (no bar: progress=false)
    assert "pre-training step 2/3" in out and "pre-training step 3/3" in out and out.count("h left") == 1
    for key in ("probe_d_target_expert", "probe_d_target_random", "probe_d_translated_expert",
                "probe_d_translated_random", "s_per_step"):
        assert {(f"d3il_pretrain/{key}", 2), (f"d3il_pretrain/{key}", 3)} <= set(scalars.logged), key
    [cache] = list((data_dir / "d3il_pretrained").glob("pend-to-cs_*"))
    manifest = json.loads((cache / "manifest.json").read_text())
    assert manifest["settings"]["feature_steps"] == 3 and not (cache / "partial.pt").exists()
    checks = json.loads((cache / "pretrain.json").read_text())["checks"]
    assert [c["step"] for c in checks] == [2, 3]
    assert all(0 <= c[k] <= 1 for c in checks for k in ("probe_d_target_expert", "probe_d_target_random",
                                                           "probe_d_translated_random"))
    assert ", translated random " in out
    pretrained = _feature_state(first.learner)
    actor_at_start = {k: v.clone() for k, v in first.sac.actor.state_dict().items()}
    reward_at_start = {k: v.clone() for k, v in first.learner.models.reward_discriminator.state_dict().items()}
    train(first)  # phase 2: the reward discriminator (2 steps) and SAC; the feature model stays
    after = first.learner.feature_model_state()
    assert all(torch.equal(pretrained[k], after[k]) for k in pretrained)
    row = first.history[0]
    assert row["model/feature_model_step"] == 0 and row["d3il/feature_steps_done"] == 3
    reward_opt = first.learner.optimizers()["reward"]
    assert {int(st["step"]) for st in reward_opt.state.values()} == {2}  # reward_steps_per_epoch

    second = build(_pretrain_cfg(tmp_path, data_dir, "s1", seed=1))  # another seed: the same cached model
    assert "pre-trained feature model from" in capsys.readouterr().out
    assert all(torch.equal(pretrained[k], v) for k, v in second.learner.feature_model_state().items())
    again = build(_pretrain_cfg(tmp_path, data_dir, "s0_again"))  # seed 0 again, from the cache: the same start
    assert all(torch.equal(actor_at_start[k], v) for k, v in again.sac.actor.state_dict().items())
    assert all(torch.equal(reward_at_start[k], v)
               for k, v in again.learner.models.reward_discriminator.state_dict().items())

    load = static_dataset_loader(cfg)
    datasets = {**load(0, BUFFER_NAMES[:3]), **load(0, ("target_expert",), size=64)}
    logs = []
    manifest["datasets"]["target_random"] = "0" * 64  # a stored model made from other data
    (cache / "manifest.json").write_text(json.dumps(manifest))
    def learner(c):  # the run's precision: it is part of the manifest
        return D3ILLearner(c, run_image_size(c), torch.device("cpu"), autocast=lambda: torch.autocast(
            "cpu", dtype=torch.bfloat16, enabled=first.learner.bf16))
    pretrained_feature_model(learner(cfg), cfg, datasets, log=logs.append)
    assert any("not reusable (manifest differs on datasets)" in line for line in logs)
    other_cfg = _pretrain_cfg(tmp_path, data_dir, "lr", feature_lr=1e-4)  # another setting: another model
    pretrained_feature_model(learner(other_cfg), other_cfg, datasets, log=logs.append)
    assert logs[-1].startswith("d3il pre-training step 3/3")
    assert len(list((data_dir / "d3il_pretrained").glob("pend-to-cs_*"))) == 2


def _pretrain_killed_at_the_third_step(learner, cfg, datasets, root):
    """Runs a pre-training that is killed as its third step starts (its checkpoint of step 2 stays)."""
    from torchrl_diffil.trainers.learners.d3il import pretrained_feature_model

    calls, step = [], learner.feature_step

    def dies_at_the_third(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return step(*args, **kwargs)
    learner.feature_step = dies_at_the_third
    with pytest.raises(KeyboardInterrupt):
        pretrained_feature_model(learner, cfg, datasets, root=root, log=lambda line: None)


@pytest.mark.parametrize("check_every,save_every", [(2, 1_000), (4, 2)], ids=["at-a-check", "between-checks"])
def test_a_killed_pretraining_continues_to_the_same_model(tmp_path, data_dir, monkeypatch, check_every, save_every):
    """Killed after its first checkpoint (at a check, or between checks), the pre-training
    continues from it and ends with the weights and checks of an uninterrupted one (the RNG
    states are part of the checkpoint)."""
    from torchrl_diffil.trainers.imitation import run_image_size, static_dataset_loader
    from torchrl_diffil.trainers.learners import d3il
    from torchrl_diffil.trainers.learners.d3il import pretrained_feature_model

    monkeypatch.setattr(d3il, "PRETRAIN_SAVE_EVERY", save_every)
    cfg = _pretrain_cfg(tmp_path, data_dir, "kill", feature_steps=4, pretrain_check_every=check_every)
    load = static_dataset_loader(cfg)
    datasets = load(0, BUFFER_NAMES[:3])

    def learner():  # the same initial weights each time, as a restarted run has
        torch.manual_seed(0)
        return D3ILLearner(cfg, run_image_size(cfg), torch.device("cpu"))
    whole = learner()
    whole_manifest = pretrained_feature_model(whole, cfg, datasets, root=tmp_path / "whole", log=lambda line: None)

    _pretrain_killed_at_the_third_step(learner(), cfg, datasets, tmp_path / "killed")
    logs, resumed = [], learner()
    manifest = pretrained_feature_model(resumed, cfg, datasets, root=tmp_path / "killed", log=logs.append)
    assert "d3il: pre-training continues at step 2" in logs
    want, got = whole.feature_model_state(), resumed.feature_model_state()
    assert all(torch.equal(want[k], got[k]) for k in want)
    assert manifest["checks"] == whole_manifest["checks"]
    assert [c["step"] for c in manifest["checks"]] == list(range(check_every, 5, check_every))


def test_a_shorter_pretraining_starts_from_a_longer_ones_checkpoint(tmp_path, data_dir):
    """``d3il.pretrain_from``: a 2-step pre-training started from a 4-step one's 2-step checkpoint
    is finished at once, with the model and checks of one trained from step 0; a checkpoint of
    other settings, or past ``feature_steps``, is refused by name."""
    import shutil

    from torchrl_diffil.trainers.imitation import run_image_size, static_dataset_loader
    from torchrl_diffil.trainers.learners.d3il import pretrained_feature_model

    def learner(cfg):
        torch.manual_seed(0)
        return D3ILLearner(cfg, run_image_size(cfg), torch.device("cpu"))
    short = _pretrain_cfg(tmp_path, data_dir, "short", feature_steps=2)
    datasets = static_dataset_loader(short)(0, BUFFER_NAMES[:3])
    fresh = learner(short)
    fresh_manifest = pretrained_feature_model(fresh, short, datasets, root=tmp_path / "fresh", log=lambda line: None)

    long = _pretrain_cfg(tmp_path, data_dir, "long", feature_steps=4)
    _pretrain_killed_at_the_third_step(learner(long), long, datasets, tmp_path / "long")
    (checkpoint,) = (tmp_path / "long").glob("d3il_pretrained/*/partial.pt")
    copy = tmp_path / "step2.pt"
    shutil.copy(checkpoint, copy)

    started = _pretrain_cfg(tmp_path, data_dir, "started", feature_steps=2, pretrain_from=str(copy))
    logs, got = [], learner(started)
    manifest = pretrained_feature_model(got, started, datasets, root=tmp_path / "started", log=logs.append)
    assert f"d3il: pre-training continues at step 2 (started from {copy})" in logs
    want, have = fresh.feature_model_state(), got.feature_model_state()
    assert all(torch.equal(want[k], have[k]) for k in want)
    assert manifest["checks"] == fresh_manifest["checks"] and manifest["continued_from_step"] == 2
    # the entry is the 2-step pre-training's: found by a run without pretrain_from
    assert pretrained_feature_model(learner(short), short, datasets, root=tmp_path / "started",
                                    log=lambda line: None)["continued_from"] == str(copy)

    other = _pretrain_cfg(tmp_path, data_dir, "other", feature_steps=2, feature_lr=1e-3, pretrain_from=str(copy))
    with pytest.raises(ValueError, match=r"differs on settings\.feature_lr \(only d3il\.feature_steps may differ\)"):
        pretrained_feature_model(learner(other), other, datasets, root=tmp_path / "other", log=lambda line: None)
    early = _pretrain_cfg(tmp_path, data_dir, "early", feature_steps=1, pretrain_from=str(copy))
    with pytest.raises(ValueError, match="taken at step 2, past d3il.feature_steps=1"):
        pretrained_feature_model(learner(early), early, datasets, root=tmp_path / "early", log=lambda line: None)
    missing = _pretrain_cfg(tmp_path, data_dir, "missing", feature_steps=2, pretrain_from=str(tmp_path / "nope.pt"))
    with pytest.raises(FileNotFoundError, match="no such file"):
        pretrained_feature_model(learner(missing), missing, datasets, root=tmp_path / "missing", log=lambda line: None)


def test_the_pretrain_probe_script_reproduces_a_checkpoints_stored_check(tmp_path, data_dir, monkeypatch):
    """benchmarks/d3il_pretrain_probe.py on a killed pre-training's checkpoint: the check at its
    step again, equal to the one the pre-training stored, with the translated random group."""
    import json
    from dataclasses import asdict
    from pathlib import Path

    import yaml

    from torchrl_diffil.trainers.imitation import run_image_size, static_dataset_loader
    from torchrl_diffil.trainers.learners.d3il import pretraining_datasets

    cfg = _pretrain_cfg(tmp_path, data_dir, "probe", feature_steps=4)
    run = Path(cfg.out_dir)
    run.mkdir(parents=True)
    (run / "config.yaml").write_text(yaml.safe_dump(asdict(cfg), sort_keys=False))
    datasets = pretraining_datasets(cfg, static_dataset_loader(cfg))  # with the probe's target expert, as a run
    torch.manual_seed(0)
    _pretrain_killed_at_the_third_step(D3ILLearner(cfg, run_image_size(cfg), torch.device("cpu")), cfg, datasets,
                                       tmp_path / "cache")
    (checkpoint,) = (tmp_path / "cache").glob("d3il_pretrained/*/partial.pt")
    mod = _benchmark("d3il_pretrain_probe", monkeypatch)
    out = tmp_path / "probe.json"
    (row,) = mod.main([str(run), str(checkpoint), "--name", "t", "--out", str(out)])["checks"]
    assert row["step"] == 2 and row["reproduces_stored"] is True
    assert 0 <= row["probe_d_translated_random"] <= 1
    assert json.loads(out.read_text())["checks"] == [row]
    other = json.loads(out.read_text())
    other["checks"].append({**row, "step": 4})  # a row of a step not probed again is kept, a probed one replaced
    out.write_text(json.dumps(other))
    mod.main([str(run), str(checkpoint), "--name", "t", "--out", str(out)])
    assert [r["step"] for r in json.loads(out.read_text())["checks"]] == [2, 4]


def test_the_pretrained_model_is_the_same_whichever_seeds_job_trains_it(tmp_path, data_dir):
    """The cache is shared by seeds: its model starts from the weights of the run of
    ``d3il.pretrain_seed``, not from those of the job that happens to train it first."""
    from torchrl_diffil.trainers.imitation import run_image_size, static_dataset_loader
    from torchrl_diffil.trainers.learners.d3il import pretrained_feature_model

    cfg = _pretrain_cfg(tmp_path, data_dir, "who", feature_steps=2)
    datasets = static_dataset_loader(cfg)(0, BUFFER_NAMES[:3])
    starts, ends = [], []
    for seed in (0, 1):  # the runs of two seeds start from different weights
        torch.manual_seed(seed)
        learner = D3ILLearner(cfg, run_image_size(cfg), torch.device("cpu"))
        starts.append(_feature_state(learner))
        pretrained_feature_model(learner, cfg, datasets, root=tmp_path / f"s{seed}", log=lambda line: None)
        ends.append(learner.feature_model_state())
    assert not all(torch.equal(starts[0][k], starts[1][k]) for k in starts[0])
    assert all(torch.equal(ends[0][k], ends[1][k]) for k in ends[0])


def test_old_d3il_configs_read_as_the_joint_schedule_on_shared_networks():
    from torchrl_diffil.trainers.config import config_from_dict, variant_options

    old = {"method": "d3il", "d3il": {"feature_steps": 50000, "feature_lr": None, "reward_target_random_share": 0.5}}
    assert variant_options(old) == {"d3il.schedule": "joint", "d3il.networks": "shared", "d3il.feature_lr": None}
    cfg = config_from_dict(old)
    assert (cfg.d3il.schedule, cfg.d3il.networks) == ("joint", "shared")
    assert variant_options({"method": "diffil", "d3il": {"feature_steps": 50000}}) == {}  # not a D3IL run
    partial = config_from_dict({"method": "d3il", "d3il": {"feature_steps": 1000}})  # by hand: today's defaults
    assert (partial.d3il.schedule, partial.d3il.networks, partial.d3il.feature_steps) == ("pretrain", "original", 1000)
    ablation = {"method": "no_frame_label", "diffil": {"critic_rows": "random"}}  # an ablation reads diffil's
    assert variant_options(ablation) == {"diffil.critic_rows": "random"}
