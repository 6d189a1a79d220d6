"""Datasets, frame buffers and experts: rebuild on mismatch, corruption detection,
sequences within episodes, determinism, experts that load and act."""
import json
import os
import warnings

import pytest
import torch
from tensordict import TensorDict

from torchrl_diffil.data import (
    EXPERTS_DIR, DatasetError, FrameBuffer, collect_transitions, load_dataset, load_expert,
    load_or_build_dataset,
)
from torchrl_diffil.data.experts import expert_info
from torchrl_diffil.envs import make_env


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    buf = load_or_build_dataset("pend", "random", size=450, seed=0, data_dir=root, progress=False)
    return root, buf


def _path(root):
    (p,) = [d for d in root.iterdir() if d.is_dir()]
    return p


def test_dataset_layout_and_manifest(tiny):
    root, buf = tiny
    assert len(buf) == 450
    d = buf.data
    assert d["pixels"].dtype == torch.uint8 and d["pixels"].shape[1:] == (3, 32, 32)
    assert d["next_pixels"].shape == d["pixels"].shape
    assert d["observation"].shape[1:] == (3,) and d["action"].shape[1:] == (1,)
    # random episodes of the pendulum family are 200 steps (paper table): 200 + 200 + 50 rows
    assert d["step_count"].reshape(-1).tolist()[:3] == [0, 1, 2]
    assert (d["episode_length"] == 200).all()
    man = json.loads((_path(root) / "manifest.json").read_text())
    for k in ("env_id", "policy", "policy_hash", "seed", "size", "image_size", "code_version", "checksum"):
        assert k in man
    assert man["size"] == 450 and man["env_id"] == "pend"


def test_valid_dataset_is_reused(tiny):
    root, _ = tiny
    p = _path(root)
    mtime = (p / "manifest.json").stat().st_mtime_ns
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "rebuilding" warning
        load_or_build_dataset("pend", "random", size=450, seed=0, data_dir=root, progress=False)
    assert (p / "manifest.json").stat().st_mtime_ns == mtime


def test_mismatch_and_corruption_detected(tmp_path):
    buf = load_or_build_dataset("pend", "random", size=60, seed=1, data_dir=tmp_path, progress=False)
    p = _path(tmp_path)
    original = buf.data["pixels"].clone()
    # manifest mismatch: asking for another seed is a different dataset
    with pytest.raises(DatasetError, match="mismatch on 'seed'"):
        load_dataset(p, {"seed": 2})
    # corrupt bytes: checksum fails; the loader warns and rebuilds rather than using it
    pix = next(p.rglob("pixels.memmap"))
    raw = bytearray(pix.read_bytes())
    raw[100] ^= 0xFF
    pix.write_bytes(bytes(raw))
    with pytest.raises(DatasetError, match="checksum"):
        load_dataset(p)
    with pytest.warns(UserWarning, match="rebuilding"):
        rebuilt = load_or_build_dataset("pend", "random", size=60, seed=1, data_dir=tmp_path, progress=False)
    assert torch.equal(rebuilt.data["pixels"], original)  # same seed: the same bytes again
    # truncated file
    pix = next(p.rglob("pixels.memmap"))
    pix.write_bytes(pix.read_bytes()[:1000])
    with pytest.raises(DatasetError):
        load_dataset(p)
    # missing manifest (a killed write)
    (p / "manifest.json").unlink()
    with pytest.raises(DatasetError, match="no manifest"):
        load_dataset(p)


def test_same_seed_same_bytes():
    a = collect_transitions("re2", None, 60, episode="random", seed=3, progress=False)
    b = collect_transitions("re2", None, 60, episode="random", seed=3, progress=False)
    c = collect_transitions("re2", None, 60, episode="random", seed=4, progress=False)
    assert torch.equal(a["pixels"], b["pixels"]) and torch.equal(a["action"], b["action"])
    assert not torch.equal(a["pixels"], c["pixels"])
    # stopping the last episode at the last row kept gives the same rows, without their time label
    cut = collect_transitions("re2", None, 60, episode="random", seed=3, progress=False, whole_episodes=False)
    assert torch.equal(a["pixels"], cut["pixels"]) and torch.equal(a["action"], cut["action"])
    assert int(cut["episode_length"][-1]) < int(a["episode_length"][-1])  # the cut episode's rows seen


def _rows(ep_lengths, frame_value_of=lambda e, t: e * 100 + t):
    """Synthetic rows whose pixels encode (episode, t) so sequences can be read back."""
    rows = []
    for e, H in enumerate(ep_lengths):
        for t in range(H):
            rows.append((e, t, H))
    n = len(rows)
    pix = torch.zeros(n, 3, 2, 2, dtype=torch.uint8)
    nxt = torch.zeros_like(pix)
    for i, (e, t, H) in enumerate(rows):
        pix[i] = frame_value_of(e, t) % 256
        nxt[i] = frame_value_of(e, t + 1) % 256
    f = lambda *s: torch.zeros(n, *s)  # noqa: E731
    return TensorDict({
        "pixels": pix, "next_pixels": nxt, "observation": f(1), "next_observation": f(1), "action": f(1),
        "reward": f(1), "terminated": torch.zeros(n, 1, dtype=torch.bool), "truncated": torch.zeros(n, 1, dtype=torch.bool),
        "done": torch.zeros(n, 1, dtype=torch.bool),
        "step_count": torch.tensor([[t] for _, t, _ in rows]), "episode_length": torch.tensor([[H] for *_, H in rows]),
    }, [n])


def test_sequences_never_cross_episodes():
    buf = FrameBuffer(data=_rows([5, 2, 6], frame_value_of=lambda e, t: 10 * (e + 1) + t))
    out = buf.gather(torch.arange(13))
    seq = out["pixels_seq"][:, :, 0, 0, 0].tolist()
    assert seq[0] == [10, 10, 10, 10]          # t=0: first frame repeated
    assert seq[2] == [10, 10, 11, 12]
    assert seq[4] == [11, 12, 13, 14]
    assert seq[5] == [20, 20, 20, 20]          # new episode: nothing from the previous one
    assert seq[6] == [20, 20, 20, 21]
    assert seq[12] == [32, 33, 34, 35]
    nxt = out["next", "pixels_seq"][:, :, 0, 0, 0].tolist()
    assert nxt[0] == [10, 10, 10, 11] and nxt[4] == [12, 13, 14, 15]
    assert torch.equal(out["next", "pixels_seq"][:, -1], out["next", "pixels"])


def test_fifo_wraps_and_clamps_to_oldest():
    buf = FrameBuffer(capacity=6)
    data = _rows([10], frame_value_of=lambda e, t: t)
    buf.extend(data[:4])
    buf.extend(data[4:9])  # 9 rows into 6: rows t=3..8 remain
    assert len(buf) == 6
    assert sorted(buf.data["pixels"][:, 0, 0, 0].tolist()) == [3, 4, 5, 6, 7, 8]
    oldest = buf.oldest
    seq = buf.gather(torch.tensor([oldest, (oldest + 2) % 6, (oldest + 5) % 6]))["pixels_seq"][:, :, 0, 0, 0].tolist()
    assert seq[0] == [3, 3, 3, 3]   # t=3 but t=0..2 were overwritten: clamp, never read new rows
    assert seq[1] == [3, 3, 4, 5]
    assert seq[2] == [5, 6, 7, 8]
    # the newest rows in time order, across the wrap
    assert buf.data["pixels"][buf.newest_rows(4), 0, 0, 0].tolist() == [5, 6, 7, 8]
    assert buf.data["pixels"][buf.newest_rows(), 0, 0, 0].tolist() == [3, 4, 5, 6, 7, 8]
    assert buf.newest_rows(99).numel() == 6
    state = buf.state_dict()
    other = FrameBuffer(capacity=6)
    other.load_state_dict(state)
    assert torch.equal(other.gather(torch.arange(6))["pixels_seq"], buf.gather(torch.arange(6))["pixels_seq"])


def test_buffer_matches_online_pixels_seq():
    env = make_env("cs", seed=0, episode=7)
    td = env.rollout(7)
    from torchrl_diffil.data import transitions_from_rollout

    buf = FrameBuffer(data=transitions_from_rollout(td))
    out = buf.gather(torch.arange(7))
    assert torch.equal(out["pixels_seq"], td["pixels_seq"])
    assert torch.equal(out["next", "pixels_seq"], td["next", "pixels_seq"])


def test_shipped_experts_load_safely_and_act():
    from torchrl_diffil.envs import SCENARIOS

    shipped = sorted(p.stem for p in EXPERTS_DIR.glob("*.json"))
    # every source env of Table 1 ships an expert (the datasets issue)
    assert {source for source, _ in SCENARIOS.values()} <= set(shipped)
    for env_id in shipped:
        info = expert_info(env_id)
        assert info["expert_return_mean"] > info["random_return_mean"]
        if info["kind"] == "sac":
            torch.load(EXPERTS_DIR / f"{env_id}.pt", weights_only=True)
        policy = load_expert(env_id)
        env = make_env(env_id, from_pixels=False, seed=0, episode=5)
        td = env.rollout(5, policy)
        assert td["action"].shape[0] == 5 and torch.isfinite(td["action"]).all()


def test_missing_expert_has_clear_error():
    with pytest.raises(FileNotFoundError, match="train_expert.py env=acrobot"):
        expert_info("acrobot")


def test_scripted_pendulum_expert_swings_up():
    env = make_env("pend", from_pixels=False, seed=0, episode=400)
    td = env.rollout(400, load_expert("pend"))
    assert td["next", "reward"][-100:].mean() > 0.8  # upright for the last 100 steps


def test_bulk_relabel_of_a_frame_buffer_matches_the_reward_transform():
    """B^TL relabelled once from per-frame features == DIFFILReward on gathered transitions,
    including episode starts, episode ends and a FIFO that wrapped."""
    from torchrl_diffil.modules import make_diffil_models
    from torchrl_diffil.transforms import DIFFILReward
    from torchrl_diffil.data import relabel_frame_buffer, transitions_from_rollout

    env = make_env("pend", seed=0, episode=9)
    rows = transitions_from_rollout(env.rollout(40, break_when_any_done=False))
    buf = FrameBuffer(capacity=25)
    buf.extend(rows[:17])
    buf.extend(rows[17:40])  # wrapped: the oldest stored row is mid-episode
    models = make_diffil_models(32)
    models.eval()
    reward = DIFFILReward(models)
    bulk = relabel_frame_buffer(buf, reward)
    direct = reward(buf.gather(torch.arange(len(buf))))["next", "reward"]
    torch.testing.assert_close(bulk, direct, rtol=1e-4, atol=1e-5)
    _, extra = buf.next_sequence_index()
    assert extra.numel() < len(buf) // 2  # most next frames are the following row's frame


def test_fast_deterministic_expert_matches_the_actor():
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    shipped = [p.stem for p in EXPERTS_DIR.glob("*.pt")]
    if not shipped:
        pytest.skip("no SAC expert shipped")
    env_id = shipped[0]
    env = make_env(env_id, from_pixels=False, seed=0, episode=20)
    td = env.rollout(20)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        slow = load_expert(env_id, deterministic=False)(td.clone())["action"]
        fast = load_expert(env_id)(td.clone())["action"]
    torch.testing.assert_close(fast, slow, atol=1e-5, rtol=1e-5)


def test_concurrent_builds_share_one_dataset(tmp_path):
    """Two processes asking for the same dataset: one builds, the other waits and reuses it."""
    import subprocess
    import sys

    code = ("import torchrl_diffil, torch; torch.set_num_threads(1);"
            "from torchrl_diffil.data import load_or_build_dataset as f;"
            f"b = f('pend', 'random', size=120, seed=5, data_dir={str(tmp_path)!r}, progress=False);"
            "print(int(b.data['pixels'].sum()))")
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-500:] for o in outs]
    assert outs[0][0].split()[-1] == outs[1][0].split()[-1]
    assert len([d for d in tmp_path.iterdir() if d.is_dir()]) == 1


def test_expert_table_lists_every_shipped_expert():
    import json

    from torchrl_diffil.analysis.paper import expert_table
    from torchrl_diffil.data.experts import EXPERTS_DIR

    table = expert_table()
    shipped = sorted(EXPERTS_DIR.glob("*.json"))
    assert len(table.splitlines()) == 2 + len(shipped)
    for path in shipped:
        r = json.loads(path.read_text())
        row = next(line for line in table.splitlines() if line.startswith(f"| {path.stem} |"))
        assert f"{r['expert_return_mean']:.1f} ± {r['expert_return_std']:.1f}" in row
        assert f"{r['random_return_mean']:.1f} ± {r['random_return_std']:.1f}" in row


def test_sac_loss_same_values_with_and_without_vmap():
    """The twin Q-nets looped (the default, faster here) or vmapped: same losses and gradients."""
    from torchrl.data import Bounded

    from torchrl_diffil.modules.sac import make_sac_actor, make_sac_critic, make_sac_loss

    obs_dim, act_dim, b = 5, 2, 32
    spec = Bounded(-torch.ones(act_dim), torch.ones(act_dim), (act_dim,))
    g = torch.Generator().manual_seed(0)
    td = TensorDict({"observation": torch.randn(b, obs_dim, generator=g), "action": torch.rand(b, act_dim, generator=g),
                     "next": {"observation": torch.randn(b, obs_dim, generator=g), "reward": torch.randn(b, 1, generator=g),
                              "done": torch.zeros(b, 1, dtype=torch.bool), "terminated": torch.zeros(b, 1, dtype=torch.bool)}},
                    [b])
    results = []
    for vmap in (True, False):
        torch.manual_seed(0)
        actor = make_sac_actor(obs_dim, spec)
        loss, _ = make_sac_loss(actor, make_sac_critic(obs_dim, act_dim), vmap=vmap)
        torch.manual_seed(1)  # the actions sampled inside the loss
        out = loss(td.clone())
        (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
        results.append((out, {n: p.grad.clone() for n, p in loss.named_parameters() if p.grad is not None}))
    (out_v, g_v), (out_l, g_l) = results
    for k in ("loss_actor", "loss_qvalue", "loss_alpha"):
        torch.testing.assert_close(out_v[k], out_l[k], rtol=1e-5, atol=1e-6)
    assert g_v.keys() == g_l.keys() and len(g_v) > 0
    for n in g_v:
        torch.testing.assert_close(g_v[n], g_l[n], rtol=1e-4, atol=1e-6, msg=n)


def test_make_sac_actor_is_ready_and_draws_what_seeded_runs_expect():
    """One call builds the actor, runs its forward pass and loads weights. The random draws of
    building it (initialisation, then one action) are pinned: seeded expert and DIFF-IL runs
    depend on them (the value below is what the earlier build-then-``init_lazy`` path drew)."""
    from torchrl.data import Bounded

    from torchrl_diffil.modules.sac import make_sac_actor, make_sac_critic

    spec = Bounded(-torch.ones(1), torch.ones(1), (1,))
    torch.manual_seed(0)
    actor = make_sac_actor(3, spec)
    make_sac_critic(3, 1)
    assert torch.randint(2**62, ()).item() == 1450384923939037225, \
        "building the SAC actor/critic draws differently: seeded runs no longer reproduce earlier numbers"
    assert not any(isinstance(p, torch.nn.parameter.UninitializedParameter) for p in actor.parameters())

    obs = TensorDict({"observation": torch.randn(4, 3)}, [4])
    copy = make_sac_actor(3, spec, weights=actor.state_dict())
    with torch.no_grad():
        torch.testing.assert_close(copy.module[0](obs.clone())["loc"], actor.module[0](obs.clone())["loc"], rtol=0, atol=0)
    with pytest.raises(RuntimeError, match="size mismatch"):
        make_sac_actor(5, spec, weights=actor.state_dict())


def test_load_expert_actor_holds_the_shipped_weights():
    from torchrl_diffil.data import load_expert_actor
    from torchrl_diffil.trainers.expert import load_expert_actor as reexported

    assert reexported is load_expert_actor
    shipped = sorted(p.stem for p in EXPERTS_DIR.glob("*.pt"))
    if not shipped:
        pytest.skip("no SAC expert shipped")
    saved = torch.load(EXPERTS_DIR / f"{shipped[0]}.pt", weights_only=True)
    actor = load_expert_actor(shipped[0], EXPERTS_DIR / f"{shipped[0]}.pt")
    state = actor.state_dict()
    assert state.keys() == saved.keys() and all(torch.equal(state[k], saved[k]) for k in saved)
    with pytest.raises(ValueError, match="not a valid torchrl_diffil checkpoint"):
        load_expert_actor(shipped[0], EXPERTS_DIR / f"{shipped[0]}.json")


def test_td_from_state_rebuilds_a_saved_tensordict():
    from torchrl_diffil.data.serialization import td_from_state
    from torchrl_diffil.trainers.common import td_from_state as reexported

    assert reexported is td_from_state
    td = TensorDict({"a": torch.arange(6).reshape(3, 2), "next": {"b": torch.ones(3, 1, dtype=torch.bool)}}, [3])
    back = td_from_state(td.to_dict())
    assert back.batch_size == torch.Size([3]) and (back == td).all()


def test_paper_results_cover_table1():
    from torchrl_diffil.analysis.paper import PAPER_RESULTS
    from torchrl_diffil.envs import SCENARIOS

    assert set(PAPER_RESULTS) == set(SCENARIOS)
    assert all(set(row) == {"diffil", "d3il", "degail", "gwil", "tpil"} for row in PAPER_RESULTS.values())
    assert PAPER_RESULTS["pend-to-cs"]["diffil"] == (739.51, 48.54)
    assert PAPER_RESULTS["cs-to-pend"]["d3il"] == (646.81, 127.35)


def test_a_shifted_dataset_is_its_own_and_a_manifest_with_other_shifts_is_rejected(tmp_path):
    plain = load_or_build_dataset("pend", "random", size=30, seed=0, data_dir=tmp_path, progress=False)
    brg = load_or_build_dataset("pend", "random", size=30, seed=0, data_dir=tmp_path, progress=False,
                                shifts=[{"colour": "brg"}])
    dirs = sorted(d.name for d in tmp_path.iterdir() if d.is_dir())
    assert len(dirs) == 2 and dirs[0] == "pend_random_30_s0_32px" and dirs[1].startswith("pend_random_30_s0_32px_shift")
    # the same states, the frames with their channels permuted (output r, g, b = input b, r, g)
    assert torch.equal(brg.data["observation"], plain.data["observation"])
    assert torch.equal(brg.data["pixels"], plain.data["pixels"][:, [2, 0, 1]])
    shifted = tmp_path / dirs[1]
    assert json.loads((shifted / "manifest.json").read_text())["shifts"] == [{"colour": "brg"}]
    assert json.loads((tmp_path / dirs[0] / "manifest.json").read_text())["shifts"] is None
    with pytest.raises(DatasetError, match="mismatch on 'shifts'"):
        load_dataset(shifted, {"shifts": [{"colour": "gbr"}]})
    with pytest.raises(DatasetError, match="mismatch on 'shifts'"):
        load_dataset(shifted, {"shifts": None})  # never taken for the plain dataset


def test_a_changed_rendering_gets_its_own_dataset_and_keeps_the_old_one(tmp_path, monkeypatch):
    """``RENDER_REVISIONS``: a paper env whose rendering changed builds its datasets under a new
    name and manifest key; the older dataset is left as it was (never overwritten)."""
    from torchrl_diffil.envs import paper

    old = load_or_build_dataset("pend", "random", size=30, seed=0, data_dir=tmp_path, progress=False)
    monkeypatch.setitem(paper.RENDER_REVISIONS, "pend", 3)
    assert paper.render_revision("pend") == 3 and paper.render_revision("cs") == 2
    new = load_or_build_dataset("pend", "random", size=30, seed=0, data_dir=tmp_path, progress=False)
    dirs = sorted(d.name for d in tmp_path.iterdir() if d.is_dir())
    assert dirs == ["pend_random_30_s0_32px", "pend_random_30_s0_32px_r3"]
    assert json.loads((tmp_path / dirs[1] / "manifest.json").read_text())["render_revision"] == 3
    assert "render_revision" not in json.loads((tmp_path / dirs[0] / "manifest.json").read_text())
    assert torch.equal(new.data["observation"], old.data["observation"])  # same states, re-rendered
    with pytest.raises(DatasetError, match="mismatch on 'render_revision'"):
        load_dataset(tmp_path / dirs[0], {"render_revision": 3})


def test_installing_a_weaker_expert_keeps_the_installed_one_unless_replace(tmp_path, monkeypatch):
    """recipes/install_expert.py measures the new expert first; one that scores below the installed
    expert is refused with both numbers, and nothing is written, unless ``--replace``."""
    import importlib.util
    import shutil
    from pathlib import Path

    from torchrl_diffil.runtime import RECIPE_ENVIRON

    for name, value in RECIPE_ENVIRON.items():  # what the recipe would set, restored after the test
        monkeypatch.setenv(name, os.environ.get(name, value))
    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("install_expert", root / "recipes" / "install_expert.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    experts = tmp_path / "experts"
    experts.mkdir()
    strong = {**expert_info("cs"), "expert_return_mean": 1e9}  # an installed expert no policy beats
    (experts / "cs.json").write_text(json.dumps(strong))
    monkeypatch.setattr(mod, "EXPERTS_DIR", experts)
    run = tmp_path / "run"  # a train_expert.py output: the shipped actor and its training record
    run.mkdir()
    shutil.copyfile(EXPERTS_DIR / "cs.pt", run / "actor.pt")
    (run / "training.json").write_text(json.dumps({"steps": 1, "updates": 1, "wall_time_s": 1.0, "history": [],
                                                   "config": {}}))
    args = ["--env", "cs", "--from", str(run), "--episodes", "1"]
    with pytest.raises(SystemExit, match=r"installed expert scored 1000000000\.0.*--replace"):
        mod.main(args)
    assert json.loads((experts / "cs.json").read_text()) == strong and not (experts / "cs.pt").exists()
    mod.main([*args, "--replace"])
    assert json.loads((experts / "cs.json").read_text())["expert_return_mean"] < 1e9
    assert (experts / "cs.pt").read_bytes() == (EXPERTS_DIR / "cs.pt").read_bytes()


def test_a_target_without_an_expert_has_a_shipped_random_reference(tmp_path, monkeypatch):
    """acrobot ships no expert but its random policy's return (a result's "learned" bar, a curve's
    line); an env with an expert reads it from the expert's record, and ``--random-only`` refuses
    to write a second one for it."""
    import importlib.util
    from pathlib import Path

    from torchrl_diffil.analysis.curves import target_references
    from torchrl_diffil.data.experts import random_reference
    from torchrl_diffil.runtime import RECIPE_ENVIRON

    acrobot = random_reference("acrobot")
    assert acrobot["episode_length"] == 1000 and acrobot["eval_episodes"] == 10
    assert 0 <= acrobot["random_return_mean"] < 100  # swing-up reward is ~0 away from upright
    assert random_reference("cs")["random_return_mean"] == expert_info("cs")["random_return_mean"]
    refs = target_references("pend-to-acrobot")
    assert refs == {"target random policy": acrobot["random_return_mean"]}  # and no expert line

    for name, value in RECIPE_ENVIRON.items():
        monkeypatch.setenv(name, os.environ.get(name, value))
    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("install_expert", root / "recipes" / "install_expert.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    monkeypatch.setattr(mod, "RANDOM_REFERENCES", tmp_path / "random")
    with pytest.raises(SystemExit, match="an expert is found"):
        mod.main(["--env", "cs", "--random-only", "--episodes", "1"])
    assert not (tmp_path / "random").exists()
    mod.main(["--env", "acrobot", "--random-only", "--episodes", "2"])
    written = json.loads((tmp_path / "random" / "acrobot.json").read_text())
    assert written["eval_episodes"] == 2 and written["episode_length"] == 1000
    assert written["random_return_mean"] >= 0
