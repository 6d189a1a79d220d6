"""GWIL (Fickinger et al., ICLR 2022): the GW reward equations, the loss module and its reward
transform, the learner's per-episode rewards and cache over ``B^TL``, and one trainer epoch."""
from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from _tiny import tiny_config
from torchrl_diffil.data import FrameBuffer, TRANSITION_KEYS
from torchrl_diffil.objectives.gwil import (
    GWILLoss,
    gromov_wasserstein_coupling,
    gw_rewards_from_coupling,
    normalized_distance_matrix,
    standardize_rewards,
    state_action_points,
)
from torchrl_diffil.trainers.config import DIFFILRunConfig
from torchrl_diffil.transforms import GWILReward
from torchrl_diffil.trainers.learners import GWILConfig, GWILLearner
from torchrl_diffil.trainers.learners.gwil import episode_segments


def _circle(n=40, turns=1.0):
    t = torch.linspace(0, 2 * math.pi * turns, n).unsqueeze(-1)
    return torch.cat([t.cos(), t.sin()], -1), 0.3 * t.sin()


# ------------------------------------------------------------------------------ the equations
def test_rewards_from_coupling_equal_the_hand_sum():
    """``r_j = -sum_i T_ij sum_kl (C^E_ik - C^A_jl)^2 T_kl`` by explicit loops, and
    ``-sum_j r_j`` is POT's GW objective of the coupling."""
    import ot

    g = torch.Generator().manual_seed(0)
    ce = normalized_distance_matrix(torch.rand(3, 2, generator=g, dtype=torch.float64))
    ca = normalized_distance_matrix(torch.rand(2, 4, generator=g, dtype=torch.float64))
    coupling = torch.rand(3, 2, generator=g, dtype=torch.float64)
    coupling /= coupling.sum()
    hand = torch.zeros(2, dtype=torch.float64)
    for j in range(2):
        for i in range(3):
            for k in range(3):
                for l in range(2):
                    hand[j] -= coupling[i, j] * (ce[i, k] - ca[j, l]) ** 2 * coupling[k, l]
    r = gw_rewards_from_coupling(ce, ca, coupling)
    torch.testing.assert_close(r, hand)
    p, q = coupling.sum(1), coupling.sum(0)  # POT's constC uses the marginals: give it the coupling's own
    const, h1, h2 = ot.gromov.init_matrix(ce, ca, p, q, "square_loss")
    torch.testing.assert_close(-r.sum(), ot.gromov.gwloss(const, h1, h2, coupling))


def test_distance_matrix_and_points():
    x = torch.tensor([[0.0, 0.0], [3.0, 4.0], [6.0, 8.0]])
    d = normalized_distance_matrix(state_action_points(x[:, :1], x[:, 1:]))
    torch.testing.assert_close(d, torch.tensor([[0, 0.5, 1], [0.5, 0, 0.5], [1, 0.5, 0]], dtype=torch.float64))
    assert state_action_points(x).shape == (3, 2) and state_action_points(x, x).shape == (3, 4)
    still = normalized_distance_matrix(torch.ones(5, 3, dtype=torch.float64))  # no motion: zeros, not NaN
    assert torch.equal(still, torch.zeros(5, 5, dtype=torch.float64))


def test_standardize_rewards_matches_the_formula():
    r = torch.tensor([1.0, 2.0, 4.0, 9.0], dtype=torch.float64)
    z = standardize_rewards(r, eps=1e-5)
    torch.testing.assert_close(z, (r - r.mean()) / (1e-5 + r.std(unbiased=False)))
    assert abs(float(z.mean())) < 1e-12 and abs(float(z.std(unbiased=False)) - 1) < 1e-4


@pytest.mark.parametrize("entropic", [False, True])
def test_coupling_is_feasible(entropic):
    obs, act = _circle(30)
    ce = normalized_distance_matrix(state_action_points(obs, act))
    ca = normalized_distance_matrix(torch.randn(20, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(1)))
    t = gromov_wasserstein_coupling(ce, ca, entropic=entropic, epsilon=5e-2)
    assert t.shape == (30, 20) and (t >= 0).all()
    torch.testing.assert_close(t.sum(1), torch.full((30,), 1 / 30, dtype=torch.float64), atol=1e-6, rtol=0)
    torch.testing.assert_close(t.sum(0), torch.full((20,), 1 / 20, dtype=torch.float64), atol=1e-6, rtol=0)


def test_isometric_trajectory_scores_best():
    """GWIL's premise: an agent trajectory isometric to the expert's (here rotated, scaled and
    embedded in another dimension) has GW distance ~0, a random one does not."""
    obs, act = _circle(60)
    loss = GWILLoss(obs, act)
    rot = torch.linalg.qr(torch.randn(3, 3, generator=torch.Generator().manual_seed(0)))[0]
    pts = 2.0 * torch.cat([obs, act], -1) @ rot.T
    iso = loss.trajectory_rewards(torch.cat([pts[:, :2], torch.zeros(60, 3)], -1), pts[:, 2:])
    rand = loss.trajectory_rewards(torch.randn(60, 5), torch.randn(60, 1))
    assert -float(iso.sum()) < 1e-8 < 1e-2 < -float(rand.sum())
    assert iso.shape == (60,) and (rand <= 0).all()


# ------------------------------------------------------------------------------ loss and transform
def test_loss_keys_outputs_and_no_parameters():
    obs, act = _circle(25)
    loss = GWILLoss(obs, act)
    assert list(loss.parameters()) == []  # GWIL trains no network
    td = TensorDict(observation=torch.randn(2, 15, 5), action=torch.randn(2, 15, 1), batch_size=[2, 15])
    out = loss(td)
    assert sorted(out.keys()) == sorted(loss.out_keys) == ["gw_reward_mean", "loss_gw"]
    assert not out["loss_gw"].requires_grad and torch.isfinite(out["loss_gw"]) and out["loss_gw"] > 0
    per_traj = torch.stack([loss.trajectory_rewards(td["observation"][b], td["action"][b]) for b in range(2)])
    torch.testing.assert_close(out["loss_gw"], -per_traj.sum(-1).mean().float())
    # set_keys renames what is read; set_keys() restores the defaults
    loss.set_keys(observation="state", action="u")
    assert loss.in_keys == ["state", "u"]
    renamed = TensorDict(state=td["observation"], u=td["action"], batch_size=[2, 15])
    torch.testing.assert_close(loss(renamed)["loss_gw"], out["loss_gw"])
    loss.set_keys()
    assert loss.in_keys == ["observation", "action"]
    assert GWILLoss(obs, None, include_actions=False).in_keys == ["observation"]
    with pytest.raises(ValueError, match="expert_action"):
        GWILLoss(obs, None)


def test_reward_transform_writes_each_trajectory_reward():
    obs, act = _circle(25)
    loss = GWILLoss(obs, act)
    td = TensorDict(observation=torch.randn(3, 12, 5), action=torch.randn(3, 12, 1), batch_size=[3, 12])
    reward = GWILReward(loss)
    out = reward(td.clone())
    assert out["next", "reward"].shape == (3, 12, 1) and out["next", "reward"].dtype == torch.float32
    for b in range(3):
        torch.testing.assert_close(out["next", "reward"][b, :, 0],
                                   loss.trajectory_rewards(td["observation"][b], td["action"][b]).float())
    loss.set_keys(reward="gw_reward")
    assert ("next", "gw_reward") in GWILReward(loss)(td.clone()).keys(True)
    with pytest.raises(RuntimeError, match="whole trajectories"):
        reward._step(td[:, 0], td[:, 0])


# ------------------------------------------------------------------------------ the learner
def _rows(obs, act, step, done):
    n = obs.shape[0]
    shapes = {"pixels": (3, 2, 2), "next_pixels": (3, 2, 2)}
    rows = TensorDict({k: torch.zeros(n, *shapes.get(k, (1,)), dtype=torch.uint8 if "pixels" in k else torch.float32)
                       for k in TRANSITION_KEYS}, [n])
    rows["observation"], rows["next_observation"], rows["action"] = obs, obs, act
    rows["step_count"] = torch.as_tensor(step).reshape(n, 1).long()
    rows["episode_length"] = torch.full((n, 1), 10)
    rows["done"] = torch.as_tensor(done).reshape(n, 1).bool()
    return rows


def _episode(length, seed, complete=True, start=0):
    g = torch.Generator().manual_seed(seed)
    done = torch.zeros(length, dtype=torch.bool)
    done[-1] = complete
    return _rows(torch.randn(length, 5, generator=g), torch.randn(length, 1, generator=g),
                 torch.arange(start, start + length), done)


def _learner(expert_episode=0, **kw):
    obs, act = _circle(20)
    expert = FrameBuffer(capacity=40)
    for k in range(2):  # two expert episodes of 20 steps
        done = torch.zeros(20, dtype=torch.bool)
        done[-1] = True
        expert.extend(_rows(obs * (k + 1), act, torch.arange(20), done))
    cfg = DIFFILRunConfig(method="gwil", gwil=GWILConfig(expert_episode=expert_episode, **kw))
    return GWILLearner(cfg, 32, torch.device("cpu"), buffers={"source_expert": expert})


def _count_solves(learner):
    calls = []
    inner = learner.loss.trajectory_rewards

    def counted(obs, act=None):
        calls.append(obs.shape[0])
        return inner(obs, act)

    learner.loss.trajectory_rewards = counted
    return calls


def test_episode_segments():
    step = torch.tensor([5, 6, 0, 1, 2, 0, 1, 0])
    done = torch.tensor([0, 1, 0, 0, 0, 0, 0, 0]).bool()  # a cut episode (2..4) then an unfinished one
    assert episode_segments(step, done) == [(0, 2), (2, 5), (5, 7), (7, 8)]
    assert episode_segments(torch.zeros(0), torch.zeros(0)) == []


def test_learner_rewards_are_per_episode_gw_rewards_standardised():
    """The bulk relabelling equals the reward transform applied to each stored episode,
    standardised over the buffer."""
    learner = _learner()
    buf = FrameBuffer(capacity=100)
    eps = [_episode(10, 1), _episode(12, 2), _episode(7, 3, complete=False)]
    for ep in eps:
        buf.extend(ep)
    rewards = learner.rewards(buf, None)
    assert rewards.shape == (29, 1) and rewards.dtype == torch.float32 and torch.isfinite(rewards).all()
    transform = GWILReward(learner.loss)
    raw = torch.cat([transform(TensorDict(observation=ep["observation"], action=ep["action"],
                                          batch_size=ep.batch_size))["next", "reward"] for ep in eps]).double()
    torch.testing.assert_close(rewards, standardize_rewards(raw, 1e-5).float())
    # normalize=False: the raw rewards, each episode's summing to minus its GW distance
    plain = _learner(normalize=False).rewards(buf, None)
    torch.testing.assert_close(plain, raw.float())
    assert learner.reward_range is None and learner.batch_keys == () and learner.static_buffers == ("source_expert",)
    assert learner.diagnostics(None, 1)["gwil/episodes"] == 3


def test_learner_solves_only_new_episodes():
    learner = _learner()
    calls = _count_solves(learner)
    buf = FrameBuffer(capacity=30)
    buf.extend(_episode(10, 1))
    buf.extend(_episode(10, 2))
    first = learner.raw_rewards(buf)
    assert calls == [10, 10]
    again = learner.raw_rewards(buf)  # nothing new: nothing solved, same numbers
    assert calls == [10, 10] and torch.equal(first, again)
    # a new episode, unfinished: only it is solved (as the trajectory so far)
    partial = _episode(10, 3)
    buf.extend(partial[:6])
    learner.raw_rewards(buf)
    assert calls == [10, 10, 6]
    learner.raw_rewards(buf)  # unchanged unfinished episode: reused
    assert calls == [10, 10, 6]
    buf.extend(partial[6:])  # it grew and ended: solved again, whole
    learner.raw_rewards(buf)
    assert calls == [10, 10, 6, 10]
    # the FIFO wraps: 4 rows of episode 1 are overwritten; its 6 surviving rows keep their rewards
    before = learner.raw_rewards(buf)
    buf.extend(_episode(4, 4, complete=False))
    after = learner.raw_rewards(buf)
    assert calls == [10, 10, 6, 10, 4]
    assert buf.oldest == 4
    torch.testing.assert_close(after[4:], before[4:])
    assert learner.diagnostics(None, 1)["gwil/episodes_solved"] == 1


def test_cut_episode_is_kept_once_a_new_one_follows():
    """An episode cut without ``done`` (the random initial fill) is scored as it stands, and
    kept when a new episode starts after it, also once the FIFO cuts its start."""
    learner = _learner()
    calls = _count_solves(learner)
    buf = FrameBuffer(capacity=20)
    buf.extend(_episode(8, 1, complete=False))
    first = learner.raw_rewards(buf)
    buf.extend(_episode(12, 2))  # a new episode after it: the cut one is not solved again
    learner.raw_rewards(buf)
    assert calls == [8, 12]
    buf.extend(_episode(3, 3, complete=False))  # overwrites 3 of its rows
    after = learner.raw_rewards(buf)
    assert calls == [8, 12, 3]
    torch.testing.assert_close(after[3:8], first[3:8])


def test_learner_cache_survives_state_dict_and_checks_the_expert():
    learner = _learner()
    buf = FrameBuffer(capacity=40)
    buf.extend(_episode(10, 1))
    buf.extend(_episode(10, 2))
    rewards = learner.rewards(buf, None)
    state = learner.state_dict()
    resumed = _learner()
    resumed.load_state_dict(state)
    calls = _count_solves(resumed)
    torch.testing.assert_close(resumed.rewards(buf, None), rewards)
    assert calls == []  # rebuilt from the checkpoint, nothing solved
    other = _learner(expert_episode=1)  # another expert: the loaded cache cannot be used
    other.load_state_dict(state)
    calls = _count_solves(other)
    other.rewards(buf, None)
    assert calls == [10, 10]
    fresh = _learner()  # a state without a cache (e.g. older checkpoints) rebuilds it
    fresh.load_state_dict({"models": {}})
    torch.testing.assert_close(fresh.rewards(buf, None), rewards)
    with pytest.raises(ValueError, match="expert_episode"):
        _learner(expert_episode=2)


# ------------------------------------------------------------------------------ the trainer
def test_one_trainer_epoch(tmp_path, data_dir):
    from _recipe import build, train

    cfg = tiny_config(tmp_path / "run", data_dir, "gwil")
    trainer = build(cfg)
    assert set(trainer.buffers) == {"source_expert", "target_learner"}  # only B^SE is read
    train(trainer)
    row = trainer.history[0]
    for key in ("gwil/gw_distance_solved_mean", "gwil/raw_reward_mean", "reward/mean", "reward/std",
                "sac/loss_actor", "eval/return"):
        assert math.isfinite(row[key]), key
    assert row["gwil/episodes_solved"] == 1  # the 200 random initial rows, unfinished
    # standardised over B^TL: (r - mean) / (1e-5 + std) (reward/std is the unbiased std of the 200 rows)
    raw_std = row["gwil/raw_reward_std"]
    assert abs(row["reward/mean"]) < 1e-4
    assert row["reward/std"] == pytest.approx(raw_std / (1e-5 + raw_std) * math.sqrt(200 / 199), rel=1e-4)
    assert "gwil_cache" in torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)
