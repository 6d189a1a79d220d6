"""New environments by registration: register_env / register_envs (the YAML form), rendering
through make_env, clear errors, experts from a user path, and a registered env as a source
(train_expert.py env=<id> with an envs: entry, then its expert dataset)."""
import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
import torch

from torchrl_diffil.data import load_or_build_dataset
from torchrl_diffil.data.experts import EXPERTS_VARIABLE, expert_fingerprint, expert_info, expert_weights, load_expert
from torchrl_diffil.envs import (
    ENV_SPECS, PAPER_ENV_IDS, Camera, EnvRegistrationError, EnvSpec, GymnasiumTask, backend_from_description,
    check_env_id, load_envs_file,
    make_env, register_env, register_envs, registered_env_ids, registered_expert, same_rendering, unregister_env,
)

ROOT = Path(__file__).resolve().parents[1]

#: the issue's example, at 48 px (not pend's 32) so the declared size is visibly the one used
PEND_FAR = {
    "id": "pend_far", "dm_control": {"domain": "pendulum", "task": "swingup"},
    "state_dim": 3, "action_dim": 1, "image_size": 48, "expert_episode_length": 1000, "random_episode_length": 200,
    "family": "pendulum", "camera": {"lookat": [0.0, 0.0, 0.6], "distance": 2.5, "azimuth": 90.0, "elevation": 0.0},
    "visual_radii": {"pole": 0.045},
}


@pytest.fixture(autouse=True)
def clean_registry(monkeypatch):
    """Every test starts and ends with the paper's ten envs only (no id leaks into other tests)."""
    monkeypatch.delenv(EXPERTS_VARIABLE, raising=False)
    assert registered_env_ids() == () and tuple(ENV_SPECS) == PAPER_ENV_IDS
    yield
    for env_id in registered_env_ids():
        unregister_env(env_id)
    assert tuple(ENV_SPECS) == PAPER_ENV_IDS


def _entry(**changes):
    entry = json.loads(json.dumps(PEND_FAR))
    for k, v in changes.items():
        if v is None:
            entry.pop(k)
        else:
            entry[k] = v
    return entry


# ------------------------------------------------------------------------------- rendering
def test_registered_dm_control_env_renders_its_declared_size_with_its_camera():
    assert register_envs([PEND_FAR]) == ["pend_far"]
    assert check_env_id("PEND_FAR") == "pend_far" and ENV_SPECS["pend_far"].family == "pendulum"
    env = make_env("pend_far", seed=3)
    td = env.rollout(5)
    assert td["pixels"].shape == (5, 3, 48, 48) and td["pixels"].dtype == torch.uint8
    assert td["pixels_seq"].shape == (5, 4, 3, 48, 48) and td["observation"].shape == (5, 3)
    assert td["pixels"].float().std() > 5  # the pendulum is in view, not a blank frame
    # same physics as pend under the same seed, seen through another camera
    far, pend = make_env("pend_far", seed=3, image_size=32).reset(), make_env("pend", seed=3).reset()
    torch.testing.assert_close(far["observation"], pend["observation"])
    assert not torch.equal(far["pixels"], pend["pixels"])
    assert make_env("pend_far", episode="random", from_pixels=False).rollout(500).shape[0] == 200


def test_a_registered_locomotion_copy_takes_the_paper_velocity_reward_by_name():
    """``dm_control: {..., reward: forward_speed}``: the copy's reward is the paper cheetah's
    (the torso's forward velocity, Appendix B.2), not the task's own; the same states, a
    different view."""
    entry = {"id": "cheetah_side", "dm_control": {"domain": "cheetah", "task": "run", "reward": "forward_speed"},
             "state_dim": 17, "action_dim": 6, "image_size": 64, "expert_episode_length": 200,
             "random_episode_length": 200, "family": "mujoco", "camera": {"name": "side"}}
    register_envs([entry, {**entry, "id": "cheetah_task_reward", "dm_control": {"domain": "cheetah", "task": "run"}}])
    env_ids = ("cheetah_side", "cheetah", "cheetah_task_reward")
    envs = {e: make_env(e, seed=0, from_pixels=False) for e in env_ids}
    torch.manual_seed(0)
    actions = torch.rand(20, 6) * 2 - 1
    rewards = {}
    for e, env in envs.items():
        td = env.reset()
        out = []
        for a in actions:
            td["action"] = a
            td = env.step(td)
            out.append(float(td["next", "reward"]))
            td = td["next"]
        rewards[e] = out
    assert rewards["cheetah_side"] == pytest.approx(rewards["cheetah"])
    assert rewards["cheetah_task_reward"] != pytest.approx(rewards["cheetah"])


def test_registered_gymnasium_env_renders_through_make_env():
    spec = EnvSpec("IP-alt", 4, 1, 24, 1000, 50, "pendulum")
    register_env("ip_alt", spec, GymnasiumTask("InvertedPendulum-v4", Camera(lookat=(0.0, 0.0, 0.3), distance=3.0),
                                               visual_radii={"cpole": 0.07}))
    td = make_env("ip_alt", seed=0).rollout(4)
    assert td["pixels"].shape == (4, 3, 24, 24) and td["pixels_seq"].shape == (4, 4, 3, 24, 24)
    assert td["pixels"].float().std() > 5
    torch.testing.assert_close(make_env("ip_alt", seed=0).reset()["observation"],
                               make_env("ip", seed=0).reset()["observation"])
    assert make_env("ip_alt").action_spec.shape == (1,)


def test_yaml_file_form_and_idempotent_registration(tmp_path):
    import yaml

    path = tmp_path / "envs.yaml"
    path.write_text(yaml.safe_dump({"envs": [PEND_FAR, {**PEND_FAR, "id": "pend_near", "camera": {"distance": 1.5}}]}))
    entries = load_envs_file(path)
    assert register_envs(entries) == ["pend_far", "pend_near"]
    assert register_envs(entries) == ["pend_far", "pend_near"]  # identical entries again: a no-op
    assert registered_env_ids() == ("pend_far", "pend_near")
    with pytest.raises(EnvRegistrationError, match=r"envs\[0\] \(id 'pend_far'\): conflicts .* backend differ"):
        register_envs([_entry(camera={"distance": 9.0})])


# ------------------------------------------------------------------------------- errors
def test_duplicate_and_paper_ids_are_refused():
    spec = EnvSpec("Pend-far", 3, 1, 32, 1000, 200, "pendulum")
    from torchrl_diffil.envs import DMControlTask

    register_env("pend_far", spec, DMControlTask("pendulum", "swingup"))
    with pytest.raises(EnvRegistrationError, match="'pend_far' is already registered; pass replace=True"):
        register_env("pend_far", spec, DMControlTask("pendulum", "swingup"))
    register_env("pend_far", EnvSpec("Pend-far", 3, 1, 40, 1000, 200, "pendulum"),
                 DMControlTask("pendulum", "swingup"), replace=True)
    assert ENV_SPECS["pend_far"].image_size == 40
    with pytest.raises(EnvRegistrationError, match="'pend' is one of the paper's envs"):
        register_env("pend", spec, DMControlTask("pendulum", "swingup"), replace=True)
    with pytest.raises(EnvRegistrationError, match="must be lowercase"):
        register_env("pend-far", spec, DMControlTask("pendulum", "swingup"))
    with pytest.raises(ValueError, match="EnvSpec field 'family' = 'robot'"):
        EnvSpec("X", 3, 1, 32, 1000, 200, "robot")


def test_wrong_sizes_and_unknown_tasks_name_the_problem_and_register_nothing():
    with pytest.raises(EnvRegistrationError,
                       match=r"envs\[0\] \(id 'pend_far'\): .*state has 3 dims, the spec's state_dim is 4"):
        register_envs([_entry(state_dim=4)])
    with pytest.raises(EnvRegistrationError, match="action has 1 dims, the spec's action_dim is 2"):
        register_envs([_entry(action_dim=2)])
    with pytest.raises(EnvRegistrationError, match="unknown dm_control task 'pendulum/spin'; the tasks of domain "
                                                   "'pendulum' are: swingup"):
        register_envs([_entry(dm_control={"domain": "pendulum", "task": "spin"})])
    with pytest.raises(EnvRegistrationError, match="Environment `NoSuchPendulum` doesn't exist"):
        register_envs([_entry(dm_control=None, gymnasium={"id": "NoSuchPendulum-v4"})])
    with pytest.raises(EnvRegistrationError, match="not a MuJoCo env"):
        register_envs([_entry(dm_control=None, gymnasium={"id": "CartPole-v1"}, state_dim=4)])
    assert registered_env_ids() == ()


@pytest.mark.parametrize("changes, message", [
    (dict(family=None), "missing key 'family'"),
    (dict(colour=[1, 0, 0]), "unknown key 'colour'; valid keys are: id, dm_control, gymnasium"),
    (dict(gymnasium={"id": "InvertedPendulum-v4"}), "exactly one backend key of dm_control, gymnasium"),
    (dict(image_size="32"), "key 'image_size' = '32': must be a positive int"),
    (dict(expert_episode_length=0), "key 'expert_episode_length' = 0: must be a positive int"),
    (dict(family="robot"), "key 'family' = 'robot': must be one of pendulum, mujoco"),
    (dict(id="Pend_Far"), "key 'id' = 'Pend_Far': must be lowercase"),
    (dict(id="cs"), "key 'id' = 'cs' is one of the paper's envs"),
    (dict(dm_control={"domain": "pendulum"}), "dm_control: missing key 'task'"),
    (dict(camera={"fov": 45}), "camera: unknown key 'fov'; valid keys are: name, lookat"),
    (dict(camera={"lookat": [0.0, 0.6]}), r"camera.lookat = \[0.0, 0.6\]: must be a list of 3 numbers"),
    (dict(camera={"name": "nope"}), r"camera 'nope' is not a camera of the model; its cameras: \['fixed', 'lookat'\]"),
    (dict(visual_radii={"rod": 0.05}), "visual_radii names geom 'rod', which its model does not have"),
    (dict(visual_radii={"pole": -1}), r"visual_radii.pole = -1: must be a positive number"),
    (dict(dm_control={"domain": "pendulum", "task": "swingup", "reward": "speed"}),
     "dm_control.reward = 'speed': valid: forward_speed, horizontal_velocity"),
])
def test_bad_yaml_entry_names_the_entry_and_the_key(changes, message):
    entry = _entry(**changes)
    with pytest.raises(EnvRegistrationError, match=rf"^envs\[1\] \(id '{entry['id']}'\): .*{message}"):
        register_envs([{**PEND_FAR, "id": "pend_ok"}, entry])
    assert registered_env_ids() == ()  # the good entry before it was not kept either


def test_entries_must_be_a_list_and_ids_unique_within_it():
    with pytest.raises(EnvRegistrationError, match="envs must be a list of env entries, got dict"):
        register_envs(PEND_FAR)
    with pytest.raises(EnvRegistrationError, match=r"envs\[1\] \(id 'pend_far'\): .*already used by envs\[0\]"):
        register_envs([PEND_FAR, PEND_FAR])
    with pytest.raises(EnvRegistrationError, match=r"envs\[0\] = 3: must be a mapping"):
        register_envs([3])
    assert register_envs(None) == [] and register_envs([]) == []


def test_registered_env_without_an_expert_says_how_to_get_one(tmp_path):
    register_envs([PEND_FAR])
    with pytest.raises(FileNotFoundError, match=r"registered env 'pend_far'.*train_expert.py env=pend_far"):
        expert_info("pend_far")
    register_envs([_entry(id="pend_x", expert=str(tmp_path / "nope" / "actor.pt"))])
    with pytest.raises(FileNotFoundError, match="registered with expert=.*nope/actor.pt'.*which does not exist"):
        expert_fingerprint("pend_x")


# ------------------------------------------------------------------------------- as a source
def _hydra_value(v):
    """A Python value in hydra's override grammar."""
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_hydra_value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, list):
        return "[" + ", ".join(_hydra_value(x) for x in v) + "]"
    return str(v)


@pytest.fixture(scope="module")
def trained_expert(tmp_path_factory):
    """recipes/train_expert.py env=pend_far with the entry inline (``envs=[...]``), tiny budget."""
    tmp = tmp_path_factory.mktemp("expert")
    out = tmp / "experts" / "pend_far"
    env = {k: v for k, v in os.environ.items() if k not in ("HYDRA_FULL_ERROR", EXPERTS_VARIABLE)}
    env.update({"MUJOCO_GL": "egl", "PYTHONWARNINGS": "ignore", "OMP_NUM_THREADS": "1"})
    args = ["env=pend_far", f"envs={_hydra_value([PEND_FAR])}", "total_steps=300", "init_random_steps=100",
            "steps_per_batch=100", "eval_every=300", "eval_episodes=1", "batch_size=32", "buffer_size=1000",
            f"out_dir={out}", f"hydra.run.dir={tmp / 'hydra'}"]
    res = subprocess.run([sys.executable, str(ROOT / "recipes" / "train_expert.py"), *args], cwd=tmp, env=env,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    return out


def test_train_expert_recipe_trains_a_registered_env(trained_expert):
    assert (trained_expert / "actor.pt").is_file() and (trained_expert / "checkpoint.pt").is_file()
    training = json.loads((trained_expert / "training.json").read_text())
    assert training["config"]["env_id"] == "pend_far" and training["steps"] == 300


def test_recipes_register_a_file_or_a_list_and_refuse_a_bad_entry_in_one_line(tmp_path):
    """The recipes' ``envs=`` value (in-process: the subprocess above runs the list form)."""
    import yaml

    from torchrl_diffil.trainers.config import ConfigError
    from torchrl_diffil.trainers.run import register_config_envs, user_error_message

    path = tmp_path / "envs.yaml"
    path.write_text(yaml.safe_dump({"envs": [PEND_FAR]}))
    assert register_config_envs(str(path)) == ["pend_far"] and register_config_envs([]) == []
    with pytest.raises(ConfigError) as err:
        register_config_envs([_entry(id="pend_bad", family="robot")])
    assert user_error_message(err.value) == ("config key 'envs': envs[0] (id 'pend_bad'): key 'family' = 'robot': "
                                             "must be one of pendulum, mujoco")
    with pytest.raises(ConfigError, match=r"config key 'envs': envs file '.*nope.yaml' does not exist"):
        register_config_envs(str(tmp_path / "nope.yaml"))


def test_registered_expert_builds_a_dataset_fingerprinted_by_its_weights(trained_expert, tmp_path, monkeypatch):
    weights = trained_expert / "actor.pt"
    register_envs([_entry(expert=str(trained_expert))])  # the out_dir (or its actor.pt) as the entry's expert
    assert registered_expert("pend_far") == trained_expert and expert_weights("pend_far") == weights
    assert expert_info("pend_far")["source"] == "registered" and expert_info("pend_far")["steps"] == 300
    fp = expert_fingerprint("pend_far")
    buf = load_or_build_dataset("pend_far", "expert", size=300, data_dir=tmp_path, progress=False)
    assert len(buf) == 300 and buf.data["pixels"].shape[1:] == (3, 48, 48)
    (path,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    manifest = json.loads((path / "manifest.json").read_text())
    assert manifest["env_id"] == "pend_far" and manifest["policy_hash"] == fp and manifest["episode_length"] == 1000
    # the expert acts as the one trained: its actions are the stored ones
    td = buf.data[:5]
    torch.testing.assert_close(load_expert("pend_far")(td.select("observation").clone())["action"], td["action"])

    # the same weights found through $TORCHRL_DIFFIL_EXPERTS: same fingerprint, the dataset is reused
    unregister_env("pend_far")
    register_envs([PEND_FAR])
    monkeypatch.setenv(EXPERTS_VARIABLE, str(trained_expert.parent))
    assert expert_info("pend_far")["source"] == EXPERTS_VARIABLE and expert_fingerprint("pend_far") == fp
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        load_or_build_dataset("pend_far", "expert", size=300, data_dir=tmp_path, progress=False)
    assert not [w for w in caught if "not reusable" in str(w.message)]

    # another expert (other weights): another fingerprint, and the cached dataset is rebuilt
    other = tmp_path / "other" / "actor.pt"
    other.parent.mkdir()
    state = torch.load(weights, weights_only=True)
    torch.save({k: v + 0.1 if v.is_floating_point() else v for k, v in state.items()}, other)
    register_env("pend_far", ENV_SPECS["pend_far"], backend_from_description(PEND_FAR), expert=other, replace=True)
    assert expert_fingerprint("pend_far") != fp
    with pytest.warns(UserWarning, match="manifest mismatch on 'policy_hash'"):
        load_or_build_dataset("pend_far", "expert", size=300, data_dir=tmp_path, progress=False)
    assert json.loads((path / "manifest.json").read_text())["policy_hash"] == expert_fingerprint("pend_far")


def test_a_registered_env_with_another_camera_gets_another_dataset(tmp_path):
    """The dataset cache knows what a registered env renders: the same id with another camera is
    another dataset, never the old frames."""
    register_envs([_entry(id="pend_cam")])
    near = load_or_build_dataset("pend_cam", "random", size=20, data_dir=tmp_path, progress=False)
    unregister_env("pend_cam")
    register_envs([_entry(id="pend_cam", camera={**PEND_FAR["camera"], "distance": 8.0})])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a new directory, not a "rebuilding" of the old one
        far = load_or_build_dataset("pend_cam", "random", size=20, data_dir=tmp_path, progress=False)
    assert len([d for d in tmp_path.iterdir() if d.is_dir()]) == 2
    assert torch.equal(near.data["observation"], far.data["observation"])  # the same episodes
    assert not torch.equal(near.data["pixels"], far.data["pixels"])  # seen from elsewhere


def test_same_rendering_tells_a_copy_of_a_paper_env_from_another_view():
    """A registered copy of pend's camera and thickening is pend, frame for frame; another camera
    distance is the same physics seen elsewhere; other sizes are named without stepping."""
    pend_camera = {"lookat": [0.0, 0.0, 0.6], "distance": 1.35 / 0.8284, "azimuth": 90.0, "elevation": 0.0}
    register_envs([_entry(id="pend_copy", image_size=32, camera=pend_camera),
                   _entry(id="pend_wide", image_size=32, camera={**pend_camera, "distance": 3.0}),
                   _entry(id="pend_48")])
    copy = same_rendering("pend_copy", "pend", steps=10, seed=1)
    assert copy["same"] and copy["steps"] == 10 and copy["max_pixel_diff"] == 0.0 and not copy["done_differs"]
    wide = same_rendering("pend_wide", "pend", steps=10, seed=1)
    assert not wide["same"] and wide["max_pixel_diff"] > 0 and wide["max_observation_diff"] == 0.0
    sized = same_rendering("pend_48", "pend", steps=10)
    assert not sized["same"] and sized["spec_differences"] == {"image_size": (48, 32)} and sized["steps"] == 0


def test_an_identity_check_reads_nan_and_a_different_ending_as_differences():
    from torchrl_diffil.envs.registry import max_abs_difference

    nan = torch.tensor([1.0, float("nan")])
    assert max_abs_difference(nan, nan) == float("inf") and max_abs_difference(nan, torch.ones(2)) == float("inf")
    assert max_abs_difference(torch.tensor([True]), torch.tensor([False])) == 1.0
    assert max_abs_difference(torch.tensor([2, 5], dtype=torch.uint8), torch.tensor([5, 2], dtype=torch.uint8)) == 3.0


def test_a_camera_that_tracks_a_body_keeps_it_centred():
    """``camera.track_body``: the free camera's lookat x follows the body, so the cart (and the
    pole's pivot) stays in the middle of the frame wherever the cart is on its rail."""
    import mujoco

    from torchrl_diffil.envs import find_transform
    from torchrl_diffil.transforms import MujocoRender

    cs_fixed = {"id": "cs_fixed", "dm_control": {"domain": "cartpole", "task": "swingup"}, "state_dim": 5,
                "action_dim": 1, "image_size": 64, "expert_episode_length": 1000, "random_episode_length": 200,
                "family": "pendulum", "camera": {"lookat": [0.0, 0.0, 1.0], "distance": 4.6}}
    with pytest.raises(EnvRegistrationError, match=r"camera track_body 'wagon' is not a body of the model; its "
                                                   r"bodies: \['world', 'cart', 'pole_1'\]"):
        register_envs([{**cs_fixed, "id": "cs_wagon", "camera": {"track_body": "wagon"}}])
    register_envs([cs_fixed])

    def cart_column(env_id):  # the mean column of the orange cart-and-pole pixels, per cart position
        env = make_env(env_id, seed=0, image_size=64)
        env.reset()
        render, backend = find_transform(env, MujocoRender), env.base_env.backend
        cols = []
        for x in (-1.5, 0.0, 1.5):
            backend.data.qpos[0] = x
            mujoco.mj_forward(backend.model, backend.data)
            rgb = render.render().float()
            orange = (rgb[0] > 150) & (rgb[2] < 120)
            cols.append(float(orange.nonzero()[:, 1].float().mean()))
        return cols

    # the paper's cs follows the cart (rendering revision 2); a camera without track_body is fixed
    fixed, tracked = cart_column("cs_fixed"), cart_column("cs")
    assert fixed[2] - fixed[0] > 30  # the fixed camera sees the cart move across the frame
    assert max(tracked) - min(tracked) < 2 and abs(tracked[1] - 31.5) < 3


def test_the_default_camera_frames_the_bodies_not_the_floor():
    """A registered env without a camera of its own is framed by its bodies: gymnasium's
    Swimmer-v5 (a 40 m floor plane, a 3 m swimmer) fills most of a 64 px frame's width, where
    MuJoCo's own default (which frames the floor's extent) drew it 1-2 px tall."""
    import math

    import mujoco
    import numpy as np

    from torchrl_diffil.envs import DEFAULT_CAMERA_REVISION, GymnasiumTask

    backend = GymnasiumTask("Swimmer-v5")()
    cam, model = backend.camera, backend.model
    # the swimmer's three 1 m segments lie along x around the origin: the view's centre and scale
    assert np.allclose(cam.lookat, (0.0, 0.0, 0.0), atol=0.05)
    fov_height = 2 * cam.distance * math.tan(math.radians(model.vis.global_.fovy) / 2)
    assert 3.0 < fov_height < 6.0 < float(model.stat.extent)
    backend.reset(0)
    renderer = mujoco.Renderer(model, 64, 64)
    renderer.update_scene(backend.data, camera=cam.make(model))
    img = renderer.render().astype(int)
    body = (img[..., 0] - img[..., 2]) > 60  # the swimmer is orange, the floor black / pale green
    cols = np.flatnonzero(body.any(0))
    assert cols.size and cols.max() - cols.min() >= 40  # spans most of the 64 px width
    assert DEFAULT_CAMERA_REVISION >= 2
