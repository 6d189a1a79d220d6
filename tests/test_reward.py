"""Behaviour of the DIFF-IL reward transform and bulk relabelling (torchrl_diffil.transforms.reward)."""
import pytest
import torch
from _synthetic_env import SyntheticPixelEnv
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import Compose, SerialEnv, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_diffil.modules import make_diffil_models
from torchrl_diffil.objectives import diffil_reward, DIFFILLoss
from torchrl_diffil.transforms.reward import DIFFILReward, relabel_rewards_from_features

SIZE = 32


@pytest.fixture
def models():
    models = make_diffil_models(SIZE)
    # give the label nets' BatchNorm non-trivial running statistics, as after training
    with torch.no_grad():
        for net in (models.label_frame, models.label_seq):
            bn = net.net[0]
            bn.running_mean.normal_()
            bn.running_var.uniform_(0.5, 2.0)
    return models


def _pixels(*shape):
    return torch.randint(0, 256, shape, dtype=torch.uint8)


def _expected(models, pixels_seq, frame=None, use_frame_label=True):
    """Eq. (A.6) computed by hand from the networks, in eval mode."""
    models.eval()
    with torch.no_grad():
        z = models.encoder(pixels_seq)
        seq_logit = models.label_seq(z.flatten(-2))
        frame_logit = None
        if use_frame_label:
            z_frame = z[..., -1, :] if frame is None else models.encoder(frame)
            frame_logit = models.label_frame(z_frame)
        p = torch.sigmoid(seq_logit) * (torch.sigmoid(frame_logit) if use_frame_label else 1.0)
        manual = -torch.log(1 - p + 1e-12)
        torch.testing.assert_close(manual, diffil_reward(seq_logit, frame_logit))
    models.train()
    return manual


@pytest.mark.parametrize("batch", [(), (3,), (2, 3)])
def test_reward_matches_formula_any_batch(models, batch):
    seq = _pixels(*batch, 4, 3, SIZE, SIZE)
    reward = DIFFILReward(models).compute_reward(seq)
    assert reward.shape == (*batch, 1) and reward.dtype == torch.float32
    torch.testing.assert_close(reward, _expected(models, seq))
    assert (reward > 0).all()


def test_reward_options(models):
    seq, frame = _pixels(5, 4, 3, SIZE, SIZE), _pixels(5, 3, SIZE, SIZE)
    seq_only = DIFFILReward(models, use_frame_label=False).compute_reward(seq)
    torch.testing.assert_close(seq_only, _expected(models, seq, use_frame_label=False))
    current = DIFFILReward(models, frame_index="current").compute_reward(seq, frame)
    torch.testing.assert_close(current, _expected(models, seq, frame))
    assert not torch.allclose(current, DIFFILReward(models).compute_reward(seq))
    with pytest.raises(ValueError, match="frame_index"):
        DIFFILReward(models, frame_index="previous")
    with pytest.raises(ValueError, match="label_seq"):
        DIFFILReward(models.encoder)
    loss = DIFFILLoss.from_method("no_frame_label", models)
    torch.testing.assert_close(DIFFILReward.from_loss(loss).compute_reward(seq), seq_only)



def test_reward_forms_of_the_label_product(models):
    """``diffil.reward_form``: the same label product p under each form, in the transform and
    the bulk relabelling alike; the bounds the saturation flags use follow the form."""
    import math

    from torchrl_diffil.modules.reward import reward_form_range, reward_from_probability

    p = torch.tensor([0.0, 0.25, 1.0])
    assert reward_from_probability(p, "negative", 1e-12)[1].item() == pytest.approx(math.log(0.25))
    assert reward_from_probability(p, "mixed", 1e-12)[1].item() == pytest.approx(math.log(1 / 3))
    assert reward_from_probability(p, "positive", 1e-12)[1].item() == pytest.approx(-math.log(0.75))
    assert reward_from_probability(p, "negative", 1e-12)[0].item() == pytest.approx(math.log(1e-12))
    seq = _pixels(5, 4, 3, SIZE, SIZE)
    positive = DIFFILReward(models).compute_reward(seq)
    negative = DIFFILReward(models, form="negative")
    product = -torch.expm1(-positive.double())  # p = 1 - exp(-R) of Eq. A.6 (eps aside)
    torch.testing.assert_close(negative.compute_reward(seq).double(), torch.log(product + 1e-12), rtol=1e-4, atol=1e-5)
    frames, seq_index = _episodes_stored_once([3, 6])
    torch.testing.assert_close(negative.rewards_from_features(negative.encode_frames(frames), seq_index),
                               negative.compute_reward(frames[seq_index]))
    assert DIFFILReward(models).reward_range == reward_form_range("positive", 1e-12) == (0.0, -math.log(1e-12))
    assert negative.reward_range == (math.log(1e-12), 0.0)
    with pytest.raises(ValueError, match="form"):
        DIFFILReward(models, form="log")

def test_reward_uses_eval_mode_and_restores_it(models):
    seq = _pixels(6, 4, 3, SIZE, SIZE)
    transform = DIFFILReward(models)
    stats = models.label_seq.net[0].running_mean.clone()
    one = transform.compute_reward(seq[:1])
    many = transform.compute_reward(seq)
    torch.testing.assert_close(one, many[:1])  # per-sample: running statistics, not batch ones
    assert all(m.training for m in models.modules())
    torch.testing.assert_close(models.label_seq.net[0].running_mean, stats)
    assert not many.requires_grad


def test_replay_buffer_transform_rewards_at_sample_time(models):
    transform = DIFFILReward(models)
    rb = ReplayBuffer(storage=LazyTensorStorage(32), transform=transform, batch_size=8)
    data = TensorDict(
        {
            "pixels": _pixels(32, 3, SIZE, SIZE),
            ("next", "pixels_seq"): _pixels(32, 4, 3, SIZE, SIZE),
            ("next", "reward"): torch.zeros(32, 1),  # stale reward written at collection time
        },
        batch_size=[32],
    )
    rb.extend(data)
    sample = rb.sample()
    torch.testing.assert_close(sample["next", "reward"], _expected(models, sample["next", "pixels_seq"]))
    assert (rb.storage.get(torch.arange(32))["next", "reward"] == 0).all()  # storage untouched
    # the models change -> sampled rewards follow (they are never stale)
    with torch.no_grad():
        models.label_seq.net[-1].bias.add_(1.0)
    sample = rb.sample()
    torch.testing.assert_close(sample["next", "reward"], _expected(models, sample["next", "pixels_seq"]))


def test_current_frame_in_replay_buffer(models):
    transform = DIFFILReward(models, frame_index="current")
    td = TensorDict(
        {"pixels": _pixels(4, 3, SIZE, SIZE), ("next", "pixels_seq"): _pixels(4, 4, 3, SIZE, SIZE)}, batch_size=[4]
    )
    out = transform(td)
    torch.testing.assert_close(out["next", "reward"], _expected(models, td["next", "pixels_seq"], td["pixels"]))


def _episodes_stored_once(lengths):
    """Frames of consecutive episodes stored once, and the [N, 4] gather index of each frame's
    sequence (padded at the episode start with the episode's first frame)."""
    starts = torch.cat([torch.zeros(1, dtype=torch.long), torch.tensor(lengths).cumsum(0)[:-1]])
    start_of = torch.cat([torch.full((n,), int(s)) for s, n in zip(starts, lengths)])
    idx = torch.arange(int(sum(lengths)))
    seq_index = torch.stack([torch.maximum(idx - k, start_of) for k in (3, 2, 1, 0)], dim=-1)
    return _pixels(len(idx), 3, SIZE, SIZE), seq_index


def test_relabel_from_features_equals_transform(models):
    frames, seq_index = _episodes_stored_once([3, 6, 5])
    assert seq_index[0].tolist() == [0, 0, 0, 0] and seq_index[4].tolist() == [3, 3, 3, 4]
    pixels_seq = frames[seq_index]  # what a sequence transform would hand to the reward
    transform = DIFFILReward(models)
    features = transform.encode_frames(frames, batch_size=5)
    torch.testing.assert_close(
        transform.rewards_from_features(features, seq_index), transform.compute_reward(pixels_seq)
    )
    # the module-level function, and the appendix's F_f(z_t) via an explicit frame index
    current_index = torch.clamp(seq_index[:, -1] - 1, min=0)
    current = DIFFILReward(models, frame_index="current")
    torch.testing.assert_close(
        relabel_rewards_from_features(
            features, seq_index, models.label_seq, models.label_frame, frame_index=current_index
        ),
        current.compute_reward(pixels_seq, frames[current_index]),
    )
    # the transform's own method decides which frame F_f sees, from its frame_index option
    torch.testing.assert_close(
        current.rewards_from_features(features, seq_index, current_index=current_index),
        current.compute_reward(pixels_seq, frames[current_index]),
    )
    with pytest.raises(ValueError, match="current_index"):
        current.rewards_from_features(features, seq_index)
    assert all(m.training for m in models.modules())


@pytest.mark.parametrize("frame_index", ["next", "current"])
def test_env_transform(models, frame_index):
    env = TransformedEnv(
        SyntheticPixelEnv(SIZE), Compose(StepCounter(), DIFFILReward(models, frame_index=frame_index))
    )
    check_env_specs(env)
    assert env.reward_spec.shape == (1,) and env.reward_spec.dtype == torch.float32
    rollout = env.rollout(6)
    frame = rollout["pixels"] if frame_index == "current" else None
    torch.testing.assert_close(rollout["next", "reward"], _expected(models, rollout["next", "pixels_seq"], frame))
    # the sequence ends at the frame (t+1), padded at the start
    assert (rollout["next", "pixels_seq"][:, -1] == rollout["next", "pixels"]).all()


def test_serial_env_transform(models):
    env = TransformedEnv(SerialEnv(2, lambda: SyntheticPixelEnv(SIZE)), DIFFILReward(models))
    check_env_specs(env)
    rollout = env.rollout(3)
    assert rollout["next", "reward"].shape == (2, 3, 1)
    torch.testing.assert_close(rollout["next", "reward"], _expected(models, rollout["next", "pixels_seq"]))


def test_plain_torchrl_loop_trains_diffil(models):
    """Collector + replay buffers + DIFFILLoss with the 5:1 schedule, nothing project-specific."""
    reward = DIFFILReward(models)
    max_steps = 8

    def make_env(low, high, seed):
        return TransformedEnv(SyntheticPixelEnv(SIZE, max_steps=max_steps, low=low, high=high, seed=seed), StepCounter())

    def static_buffer(low, high, seed):
        rb = ReplayBuffer(storage=LazyTensorStorage(64), batch_size=4)
        data = make_env(low, high, seed).rollout(32, break_when_any_done=False)
        data["episode_length"] = torch.full_like(data["step_count"], max_steps)
        rb.extend(data["next"].exclude("reward").update({"episode_length": data["episode_length"]}))
        return rb

    buffers = {
        "source_expert": static_buffer(128, 256, 1),
        "source_random": static_buffer(128, 256, 2),
        "target_random": static_buffer(0, 128, 3),
    }
    learner = ReplayBuffer(storage=LazyTensorStorage(64), transform=reward, batch_size=4)
    collector = Collector(
        make_env(0, 128, 4).append_transform(reward), policy=None, frames_per_batch=16, total_frames=32
    )
    loss_fn = DIFFILLoss(models)
    opts = {
        "critic": torch.optim.Adam(models.critic_parameters(), 1e-3),
        "generator": torch.optim.Adam(models.generator_parameters(), 1e-3),
        "frame_label": torch.optim.Adam(models.frame_label_parameters(), 1e-3),
    }
    before = {n: p.clone() for n, p in models.named_parameters()}
    step = 0
    for data in collector:
        assert torch.isfinite(data["next", "reward"]).all()
        learner.extend(data.reshape(-1))
        for _ in range(5):
            tl = learner.sample()
            torch.testing.assert_close(tl["next", "reward"], _expected(models, tl["next", "pixels_seq"]))
            td = TensorDict({k: rb.sample() for k, rb in buffers.items()}, batch_size=[])
            td["target_learner"] = tl["next"]
            opts["critic"].zero_grad()
            loss_fn.critic_loss(td)["loss_critic"].backward()
            opts["critic"].step()
            step += 1
            if step % 5 == 0:
                for opt in opts.values():
                    opt.zero_grad()
                out = loss_fn.generator_loss(td)
                sum(v for k, v in out.items() if k.startswith("loss_")).backward()
                opts["generator"].step()
                opts["frame_label"].step()
                assert all(torch.isfinite(v) for v in out.values())
    collector.shutdown()
    assert step == 10
    changed = {n.split(".")[0] for n, p in models.named_parameters() if not torch.equal(p, before[n])}
    assert changed == {
        "encoder", "decoder_source", "decoder_target", "critic_frame", "critic_seq", "label_frame", "label_seq"
    }
