"""The environment suite: specs against the paper's table, rollouts, seeding, bad ids."""
import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from torchrl_diffil.envs import ENV_SPECS, REACHER_TARGETS, SCENARIOS, make_backend, make_env

ENV_IDS = list(ENV_SPECS)

PAPER_TABLE = {  # paper Appendix B.2, Table app:tab_envdim
    "ip": (4, 1, 32, 1000, 50), "idp": (11, 1, 32, 1000, 50), "re2": (11, 2, 48, 50, 50),
    "re3": (14, 3, 48, 50, 50), "pend": (3, 1, 32, 1000, 200), "cs": (5, 1, 32, 1000, 200),
    "acrobot": (6, 1, 32, 1000, 200), "cheetah": (17, 6, 64, 200, 200),
    "walker": (24, 6, 64, 200, 200), "hopper": (15, 4, 64, 200, 200),
}


def test_specs_match_paper_table():
    assert set(ENV_SPECS) == set(PAPER_TABLE)
    for env_id, (s, a, px, he, hr) in PAPER_TABLE.items():
        spec = ENV_SPECS[env_id]
        assert (spec.state_dim, spec.action_dim, spec.image_size,
                spec.expert_episode_length, spec.random_episode_length) == (s, a, px, he, hr)


def test_scenarios_are_table1():
    assert len(SCENARIOS) == 14
    assert SCENARIOS["pend-to-cs"] == ("pend", "cs")
    assert SCENARIOS["walker-to-cheetah"] == ("walker", "cheetah")
    for src, tgt in SCENARIOS.values():
        assert src in ENV_SPECS and tgt in ENV_SPECS and src != tgt
    assert all(src != "acrobot" for src, _ in SCENARIOS.values())  # acrobot is target only


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_env_specs_and_rollout(env_id):
    spec = ENV_SPECS[env_id]
    env = make_env(env_id, seed=0, episode=12)
    check_env_specs(env, seed=0)
    td = env.rollout(20, break_when_any_done=False)
    px = spec.image_size
    assert td["observation"].shape[-1] == spec.state_dim
    assert td["observation"].dtype == torch.float32
    assert td["action"].shape[-1] == spec.action_dim
    assert td["pixels"].shape[-3:] == (3, px, px) and td["pixels"].dtype == torch.uint8
    assert td["pixels_seq"].shape[-4:] == (4, 3, px, px)
    assert td["next", "reward"].shape[-1] == 1
    assert td["pixels"].float().std() > 0, "frame is blank"
    # the newest frame of the sequence is the frame itself
    assert torch.equal(td["pixels_seq"][:, -1], td["pixels"])
    assert torch.equal(td["next", "pixels_seq"][:, -1], td["next", "pixels"])
    # StepCounter truncates at the requested episode length
    assert td["step_count"].max() <= 12
    env.close()


@pytest.mark.parametrize("env_id", ["pend", "re3", "hopper"])
def test_sequence_reset_padding_no_leak(env_id):
    """pixels_seq at an episode start is the first frame repeated; nothing leaks across."""
    env = make_env(env_id, seed=1, episode=6)
    td = env.rollout(15, break_when_any_done=False)  # auto-resets at steps 6 and 12
    starts = (td["step_count"].squeeze(-1) == 0).nonzero().squeeze(-1).tolist()
    assert starts == [0, 6, 12]
    for s in starts:
        seq = td["pixels_seq"][s]
        for k in range(4):
            assert torch.equal(seq[k], td["pixels"][s])
        # one step in: three copies of the first frame, then the new frame
        seq1 = td["pixels_seq"][s + 1]
        assert torch.equal(seq1[2], td["pixels"][s]) and torch.equal(seq1[3], td["pixels"][s + 1])
    # inside an episode the window slides by one frame
    assert torch.equal(td["pixels_seq"][4][:3], td["pixels_seq"][3][1:])
    # frames differ across the reset (the new episode does not start from the old state)
    assert not torch.equal(td["pixels"][5], td["pixels"][6])


@pytest.mark.parametrize("env_id", ["ip", "re2", "cs", "walker"])
def test_same_seed_same_frames(env_id):
    def run(seed):
        env = make_env(env_id, seed=seed, episode=10)
        torch.manual_seed(seed)
        return env.rollout(10, break_when_any_done=False)

    a, b, c = run(3), run(3), run(4)
    assert torch.equal(a["pixels"], b["pixels"]) and torch.equal(a["observation"], b["observation"])
    assert not torch.equal(a["observation"], c["observation"])


def test_episode_lengths_from_table():
    env = make_env("pend", episode="random", from_pixels=False)
    td = env.rollout(1000)
    assert td.shape[0] == ENV_SPECS["pend"].random_episode_length
    assert td["next", "truncated"][-1].item()
    with pytest.raises(ValueError, match="episode kind"):
        make_env("pend", episode="forever")


def test_unknown_ids_list_valid_ones():
    with pytest.raises(KeyError, match="valid env ids are: ip, idp"):
        make_env("halfcheetah")
    from torchrl_diffil.envs import check_scenario_id

    with pytest.raises(KeyError, match="pend-to-cs"):
        check_scenario_id("pend-to-walker")


def test_reacher_targets_and_reward():
    radii = np.linalg.norm(REACHER_TARGETS, axis=1)
    assert np.allclose(sorted(set(radii.round(6))), [0.15, 0.2])
    for n, dim in [(2, 11), (3, 14)]:
        from torchrl_diffil.envs.backends import ReacherBackend

        b = ReacherBackend(n, target_index=5)
        obs = b.reset(0)
        assert obs.shape == (dim,)
        assert np.allclose(obs[2 * n:2 * n + 2], REACHER_TARGETS[5])
        _, r, _ = b.step(np.zeros(n))
        tip = b.data.xpos[b.model.body("fingertip").id][:2]
        assert r == pytest.approx(-np.linalg.norm(tip - REACHER_TARGETS[5]), abs=1e-6)
        assert np.allclose(b.data.qpos[n:n + 2], REACHER_TARGETS[5])  # target does not move


def test_reacher_target_visible():
    """The red target ball shows up in the frame, at the side of the arena it sits on."""
    env = make_env("re2", seed=0)
    env.base_env.backend.target_index = 0  # (0.15, 0): right of centre
    px = env.reset()["pixels"].int()
    red = (px[0] > 180) & (px[1] < 80) & (px[2] < 80)
    assert red.sum() >= 4
    cols = red.nonzero()[:, 1].float()
    assert cols.mean() > px.shape[-1] / 2


def test_locomotion_reward_is_forward_velocity():
    b = make_backend("cheetah")
    b.reset(0)
    _, r, _ = b.step(np.zeros(6))
    assert r == pytest.approx(float(b.physics.speed()))


def test_dm_control_reset_depends_on_the_seed_only():
    """DMCBackend.reset(seed) reseeds the task's RandomState in place: same initial state as a
    fresh back-end, whatever the back-end did before."""
    used, fresh = make_backend("cs"), make_backend("cs")
    used.reset(1)
    for _ in range(5):
        used.step(np.ones(1))
    assert np.array_equal(used.reset(7), fresh.reset(7))
    assert not np.array_equal(fresh.reset(7), fresh.reset(8))


def test_find_transform_by_type():
    from torchrl.envs import CatFrames, StepCounter

    from torchrl_diffil.envs import find_transform
    from torchrl_diffil.transforms import MujocoRender

    env = make_env("pend", seed=0, episode=5)
    env.reset()
    render = find_transform(env, MujocoRender)
    assert isinstance(render, MujocoRender) and render.render().shape == (3, 32, 32)
    assert isinstance(find_transform(env, CatFrames), CatFrames)
    with pytest.raises(LookupError, match="no MujocoRender.*StepCounter"):
        find_transform(make_env("pend", from_pixels=False), MujocoRender)
    assert isinstance(find_transform(make_env("pend", from_pixels=False), StepCounter), StepCounter)


def test_physics_instability_truncates(monkeypatch):
    from torchrl_diffil.envs.backends import PhysicsInstability

    env = make_env("pend", seed=0, episode=50)
    backend = env.base_env.backend

    def boom(action):
        raise PhysicsInstability("diverged")

    td = env.reset()
    td = env.rand_step(td)
    monkeypatch.setattr(backend, "step", boom)
    td = env.rand_step(env.step_mdp(td))
    assert td["next", "truncated"].item() and td["next", "done"].item()
    assert not td["next", "terminated"].item()
    assert env.base_env.physics_failures == 1


def test_frame_sequence_in_replay_buffer():
    """The sequence transform (TorchRL CatFrames) applied at sampling time to stored frames
    reproduces the online pixels_seq."""
    from torchrl.data import LazyTensorStorage, ReplayBuffer, SliceSampler

    from torchrl_diffil.transforms import frame_sequence

    env = make_env("cs", seed=0, episode=8)
    data = env.rollout(8)
    assert "pixels_seq" in data.keys()
    cat = frame_sequence(in_key="pixels", out_key="pixels_seq")[-1]  # the CatFrames part
    online = data["pixels_seq"]
    rb = ReplayBuffer(storage=LazyTensorStorage(100), sampler=SliceSampler(slice_len=8, traj_key=None, end_key=("next", "done")),
                      batch_size=8)
    stored = data.exclude("pixels_seq", ("next", "pixels_seq"))
    stored.set("pixels_seq", stored["pixels"].unsqueeze(-4))
    rb.extend(stored)
    sample = rb.sample()
    out = cat(sample.reshape(1, -1).clone().refine_names(None, "time"))
    assert torch.equal(out["pixels_seq"].reshape(online.shape), online)


_FRAMES_CODE = """
import hashlib, torch, torchrl_diffil
from torchrl_diffil.envs import make_env
torch.manual_seed(0)
env = make_env("cs", seed=3, episode="random")
td = env.rollout(20, break_when_any_done=False)
print(hashlib.sha256(td["pixels"].numpy().tobytes()).hexdigest())
"""


def test_single_threaded_software_rendering_gives_the_same_frames():
    """use_recipe_defaults()'s LP_NUM_THREADS=0 (render in the calling thread) only changes speed."""
    import os
    import subprocess
    import sys

    def digest(threads):
        env = {**os.environ, "LP_NUM_THREADS": threads}
        out = subprocess.run([sys.executable, "-c", _FRAMES_CODE], capture_output=True, text=True, env=env,
                             timeout=300, check=True)
        return out.stdout.split()[-1]

    assert digest("0") == digest("2")
