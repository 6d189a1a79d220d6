"""Failure handling: non-finite losses stop the run and keep the last good checkpoint; files
that are not ours fail to load cleanly."""
import pytest
import torch

from _tiny import tiny_config
from torchrl_diffil.trainers.common import atomic_save, safe_load
from _recipe import build, model_phase, run_diffil, train
from torchrl_diffil.trainers.imitation import NonFiniteError


def _cfg(tmp_path, data_dir, epochs=1, **kw):
    return tiny_config(tmp_path / "run", data_dir, budget={"epochs": epochs}, **kw)


def test_nan_loss_stops_with_its_name_and_keeps_checkpoint(tmp_path, data_dir, monkeypatch):
    cfg = _cfg(tmp_path, data_dir)
    trainer = build(cfg)
    train(trainer)  # epoch 1: a good checkpoint
    good = (tmp_path / "run" / "checkpoint.pt").read_bytes()
    cfg.budget.epochs = 2
    real = trainer.learner.loss.generator_loss

    def poisoned(td, features=None):
        out = real(td, features=features)
        out["loss_reconstruction"] = out["loss_reconstruction"] * float("nan")
        return out

    monkeypatch.setattr(trainer.learner.loss, "generator_loss", poisoned)
    with pytest.raises(NonFiniteError, match="loss_reconstruction.*epoch 1"):
        train(trainer)
    assert (tmp_path / "run" / "checkpoint.pt").read_bytes() == good
    assert int(safe_load(tmp_path / "run" / "checkpoint.pt")["epoch"]) == 1


def test_skip_mode_skips_non_finite_steps(tmp_path, data_dir, monkeypatch):
    cfg = _cfg(tmp_path, data_dir, on_nan="skip")
    trainer = build(cfg)
    real = trainer.learner.loss.critic_loss
    before = [p.detach().clone() for p in trainer.learner.models.critic_parameters()]

    def poisoned(td, features=None):
        out = real(td, features=features)
        out["loss_critic"] = out["loss_critic"] * float("inf")
        return out

    monkeypatch.setattr(trainer.learner.loss, "critic_loss", poisoned)
    model_phase(trainer)
    after = list(trainer.learner.models.critic_parameters())
    assert all(torch.equal(a, b) for a, b in zip(before, after))  # no step was taken


class Foreign:  # an arbitrary pickled object: weights_only loading must refuse it
    pass


def test_loading_a_foreign_file_fails_cleanly(tmp_path):
    bad = tmp_path / "foreign.pt"
    torch.save({"obj": Foreign()}, bad)
    with pytest.raises(ValueError, match="foreign.pt.*not a valid"):
        safe_load(bad)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="junk.pt"):
        safe_load(junk)


def test_atomic_save_keeps_the_old_file_when_a_write_fails(tmp_path):
    path = tmp_path / "ck.pt"
    atomic_save({"a": torch.ones(2)}, path)

    class Unpicklable:
        def __reduce__(self):
            raise RuntimeError("boom mid-write")

    with pytest.raises(RuntimeError, match="boom"):
        atomic_save({"a": Unpicklable()}, path)
    assert torch.equal(safe_load(path)["a"], torch.ones(2))
    assert [p.name for p in tmp_path.iterdir()] == ["ck.pt"]  # no temp file left behind


def test_resume_from_a_corrupt_checkpoint_names_it(tmp_path, data_dir):
    cfg = _cfg(tmp_path, data_dir, resume=True)
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "checkpoint.pt").write_bytes(b"\x00" * 100)
    with pytest.raises(ValueError, match="checkpoint.pt"):
        build(cfg)


def test_a_run_made_under_an_older_rendering_refuses_to_resume(tmp_path):
    """A run whose B^TL holds frames of an env's earlier rendering (``RENDER_REVISIONS``) is not
    resumed into a mix of two views: a clear error, nothing built or overwritten."""
    import json

    from torchrl_diffil.trainers.config import ConfigError
    from torchrl_diffil.trainers.run import check_render_revisions

    cfg = tiny_config(tmp_path / "run", tmp_path / "data", resume=True)  # pend-to-cs
    run = tmp_path / "run"
    run.mkdir()
    (run / "checkpoint.pt").write_bytes(b"old run")
    (run / "metrics.json").write_text(json.dumps({"epochs_done": 3}))  # from before revisions were recorded
    with pytest.raises(ConfigError, match=r"env 'cs' rendered as revision 1 \(now 2.*cannot resume"):
        run_diffil(cfg)
    assert not (tmp_path / "data").exists() and not (run / "config.yaml").exists()
    assert (run / "checkpoint.pt").read_bytes() == b"old run"
    with pytest.raises(ConfigError, match="so it cannot be analysed"):
        check_render_revisions(cfg, run, purpose="be analysed")  # what analysis.load_run checks
    (run / "metrics.json").write_text(json.dumps({"render_revisions": {"pend": 1, "cs": 2}}))
    check_render_revisions(cfg, run)  # made under the current rendering: resumable


def test_a_run_of_a_registered_env_described_otherwise_refuses_to_resume(tmp_path):
    """A registered env's description (camera, task, size) is recorded in metrics.json; a resume
    under another registration of the same id is refused, naming both."""
    import json

    from torchrl_diffil.envs import register_envs, registered_description, unregister_env
    from torchrl_diffil.trainers.config import ConfigError
    from torchrl_diffil.trainers.run import check_render_revisions

    entry = {"id": "pend_view", "dm_control": {"domain": "pendulum", "task": "swingup"}, "state_dim": 3,
             "action_dim": 1, "image_size": 32, "expert_episode_length": 1000, "random_episode_length": 200,
             "family": "pendulum", "camera": {"lookat": [0.0, 0.0, 0.6], "distance": 2.0}}
    register_envs([entry])
    try:
        cfg = tiny_config(tmp_path / "run", tmp_path / "data", resume=True)
        cfg.scenario.target = "pend_view"
        from torchrl_diffil.trainers.imitation import env_descriptions

        assert env_descriptions(cfg) == {"pend_view": registered_description("pend_view")}  # what a run records
        run = tmp_path / "run"
        run.mkdir()
        recorded = {"render_revisions": {"pend": 1, "pend_view": 1}, "env_descriptions": {"pend_view": "another camera"}}
        (run / "metrics.json").write_text(json.dumps(recorded))
        with pytest.raises(ConfigError, match=r"env 'pend_view' was registered as 'another camera', now as .*cannot resume"):
            check_render_revisions(cfg, run)
        recorded["env_descriptions"]["pend_view"] = registered_description("pend_view")
        (run / "metrics.json").write_text(json.dumps(recorded))
        check_render_revisions(cfg, run)  # registered as it was: resumable
    finally:
        unregister_env("pend_view")


def test_full_disk_at_checkpoint_write_names_the_path(tmp_path, monkeypatch):
    import errno

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(torch, "save", full)
    with pytest.raises(OSError, match=r"could not write checkpoint .*ck\.pt.*No space left"):
        atomic_save({"a": torch.ones(1)}, tmp_path / "ck.pt")
    assert list(tmp_path.iterdir()) == []


def test_dm_control_physics_error_becomes_a_truncation(monkeypatch):
    import numpy as np
    from dm_control.rl.control import PhysicsError

    from torchrl_diffil.envs import make_env

    env = make_env("cheetah", seed=0, episode=20, from_pixels=False)
    backend = env.base_env.backend
    td = env.reset()

    def diverge(n):
        raise PhysicsError("Physics state is invalid. Warning(s) raised: mjWARN_BADQACC")

    monkeypatch.setattr(backend.physics, "step", diverge)
    td = env.rand_step(td)
    assert td["next", "truncated"].item() and not td["next", "terminated"].item()
    assert env.base_env.physics_failures == 1
    monkeypatch.undo()
    td = env.reset()  # the next episode starts normally
    assert np.isfinite(td["observation"].numpy()).all()


def test_gymnasium_nan_state_becomes_a_truncation(monkeypatch):
    import numpy as np

    from torchrl_diffil.envs import make_env

    env = make_env("idp", seed=0, episode=20, from_pixels=False)
    gym_env = env.base_env.backend._env
    real = gym_env.step

    def nan_step(action):
        obs, *rest = real(action)
        return (np.full_like(obs, np.nan), *rest)

    td = env.reset()
    monkeypatch.setattr(gym_env, "step", nan_step)
    td = env.rand_step(td)
    assert td["next", "truncated"].item()
    assert torch.isfinite(td["next", "observation"]).all()  # the last finite state is kept


def test_a_resume_under_other_settings_than_the_run_records_is_refused_unless_a_fork(tmp_path):
    """A run stored with the paper's B^TR weight, resumed by a command that leaves the option at
    today's pend-to-cs default (10), would train its last epochs under a setting its records
    then claim for the whole run: refused, naming the key and the override that keeps the run
    as it was; ``fork=true`` continues under the new settings; the same settings resume."""
    import json
    from dataclasses import asdict

    import yaml

    from torchrl_diffil.trainers.config import ConfigError
    from torchrl_diffil.trainers.run import prepare_run_dir

    run = tmp_path / "run"
    made = tiny_config(run, tmp_path / "data", diffil={"lambda_label_seq_target_random": None})
    run.mkdir()
    (run / "checkpoint.pt").write_bytes(b"old run")
    (run / "metrics.json").write_text(json.dumps({"render_revisions": {"pend": 1, "cs": 2}}))
    (run / "config.yaml").write_text(yaml.safe_dump(asdict(made), sort_keys=False))
    stored = (run / "config.yaml").read_text()
    resumed = tiny_config(run, tmp_path / "data", resume=True)  # pend-to-cs: 10 today
    with pytest.raises(ConfigError, match=r"diffil.lambda_label_seq_target_random: None then, 10.0 now.*add "
                                          r"`diffil.lambda_label_seq_target_random=null`.*or fork=true"):
        prepare_run_dir(resumed)
    assert (run / "config.yaml").read_text() == stored and (run / "checkpoint.pt").read_bytes() == b"old run"
    prepare_run_dir(tiny_config(run, tmp_path / "data", resume=True, diffil={"lambda_label_seq_target_random": None}))
    prepare_run_dir(tiny_config(run, tmp_path / "data", resume=True, fork=True))
    assert yaml.safe_load((run / "config.yaml").read_text())["diffil"]["lambda_label_seq_target_random"] == 10.0


def test_segments_record_each_training_process_and_mark_older_checkpoints_unrecorded(tmp_path, data_dir):
    """A process records its segment only when it has epochs left to train; a checkpoint from
    before segments were recorded reads as one unrecorded segment from epoch 0."""
    from torchrl_diffil.trainers.imitation import ImitationRun, checkpoint_segments

    cfg = _cfg(tmp_path, data_dir, epochs=2)
    run = ImitationRun(cfg=cfg, run_dir=tmp_path, buffers={}, replay=None, learner=None, sac=None, env=None,
                       eval_env=None)
    seg = run.begin_segment()
    assert run.segments == [seg] and seg["from_epoch"] == 0 and seg["machine"]["cpus"]
    run.epoch = 2  # its budget run: a resume trains nothing and records nothing
    run.begin_segment()
    assert len(run.segments) == 1
    assert checkpoint_segments({}) == [{"from_epoch": 0, "commit": None, "machine": None, "unrecorded": True}]
    stored = torch.frombuffer(bytearray(b'[{"from_epoch": 0}]'), dtype=torch.uint8)
    assert checkpoint_segments({"segments_json": stored}) == [{"from_epoch": 0}]


def test_a_second_process_on_a_run_directory_is_refused(tmp_path):
    """Two processes training one out_dir (a command started twice) would interleave checkpoints:
    while one holds the directory, another is refused with the directory named."""
    import subprocess
    import sys

    from torchrl_diffil.trainers.config import ConfigError
    from torchrl_diffil.trainers.run import run_dir_lock

    code = ("import sys; from torchrl_diffil.trainers.run import run_dir_lock\n"
            "with run_dir_lock(sys.argv[1]): print('ok')")
    with run_dir_lock(tmp_path / "run"):
        other = subprocess.run([sys.executable, "-c", code, str(tmp_path / "run")], capture_output=True, text=True)
        assert other.returncode != 0 and "another process is training the run in" in other.stderr
        with pytest.raises(ConfigError, match="another process"):  # a second open in this process, too
            with run_dir_lock(tmp_path / "run"):
                pass
    done = subprocess.run([sys.executable, "-c", code, str(tmp_path / "run")], capture_output=True, text=True)
    assert done.stdout.strip() == "ok"  # released when the first is done
