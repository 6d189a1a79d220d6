"""The frame buffers inside torchrl's ReplayBuffer: storage, writer, sampler, reward transform."""
import torch
from torchrl.data import ReplayBuffer

from test_data import _rows
from torchrl_diffil.data.buffer import FrameBuffer, FrameStorage, frame_replay_buffer, relabel_frame_buffer
from torchrl_diffil.envs import make_env
from torchrl_diffil.modules import make_diffil_models
from torchrl_diffil.transforms import DIFFILReward


def test_replay_buffer_writes_fifo_and_samples_what_the_frame_buffer_gathers():
    buf = FrameBuffer(capacity=8)
    rb = frame_replay_buffer(buf, batch_size=5, generator=torch.Generator().manual_seed(3))
    assert isinstance(rb, ReplayBuffer) and isinstance(rb.storage, FrameStorage)
    assert rb.extend(_rows([6])).tolist() == [0, 1, 2, 3, 4, 5]
    assert rb.extend(_rows([4])).tolist() == [6, 7, 0, 1]  # FIFO: the two oldest rows replaced
    assert len(rb) == 8 and buf.oldest == 2
    batch = rb.sample()
    expected = buf.gather(buf.sample_indices(5, torch.Generator().manual_seed(3)))
    assert set(batch.keys(True, True)) == set(expected.keys(True, True))
    for key in expected.keys(True, True):
        assert torch.equal(batch[key], expected[key]), key


def test_a_keys_view_gathers_only_those_keys():
    buf = FrameBuffer(data=_rows([5, 7]))
    keys = ("pixels_seq", "step_count", "episode_length")
    rb = frame_replay_buffer(buf, keys=keys, generator=torch.Generator().manual_seed(0))
    batch = rb.sample(6)
    assert set(batch.keys()) == set(keys)
    full = buf.gather(buf.sample_indices(6, torch.Generator().manual_seed(0)))
    assert torch.equal(batch["pixels_seq"], full["pixels_seq"])


def test_diffil_reward_as_the_buffer_transform_matches_the_bulk_relabel():
    env = make_env("pend", seed=0, episode=9)
    buf = FrameBuffer(capacity=30)
    models = make_diffil_models(32).eval()
    reward = DIFFILReward(models)
    rb = frame_replay_buffer(buf, generator=torch.Generator().manual_seed(1), transform=reward)
    from torchrl_diffil.data import transitions_from_rollout

    rb.extend(transitions_from_rollout(env.rollout(40, break_when_any_done=False)))  # wraps
    bulk = relabel_frame_buffer(buf, reward)
    idx = buf.sample_indices(16, torch.Generator().manual_seed(1))
    sampled = rb.sample(16)["next", "reward"]
    torch.testing.assert_close(sampled, bulk[idx], rtol=1e-4, atol=1e-5)


def test_replay_buffer_state_round_trip_resumes_the_same_draws():
    g = torch.Generator().manual_seed(5)
    rb = frame_replay_buffer(FrameBuffer(capacity=20), batch_size=4, generator=g)
    rb.extend(_rows([6, 9]))
    rb.sample()
    state = {"storage": rb.storage.state_dict(), "sampler": rb.sampler.state_dict()}
    nxt = rb.sample()
    other = frame_replay_buffer(FrameBuffer(capacity=20), batch_size=4, generator=torch.Generator())
    other.storage.load_state_dict(state["storage"])
    other.sampler.load_state_dict(state["sampler"])
    again = other.sample()
    assert torch.equal(again["pixels_seq"], nxt["pixels_seq"])


def test_replay_buffer_dumps_and_loads(tmp_path):
    rb = frame_replay_buffer(FrameBuffer(capacity=20), batch_size=4, generator=torch.Generator().manual_seed(2))
    rb.extend(_rows([7, 5]))
    rb.dumps(tmp_path / "rb")
    nxt = rb.sample()
    other = frame_replay_buffer(FrameBuffer(capacity=20), batch_size=4, generator=torch.Generator())
    other.loads(tmp_path / "rb")
    assert len(other) == 12
    assert torch.equal(other.sample()["pixels_seq"], nxt["pixels_seq"])


def test_start_rows_come_last_from_episode_starts_and_zero_keeps_the_uniform_draws():
    buf = FrameBuffer(data=_rows([5, 7, 3]))  # episodes start at rows 0, 5 and 12
    assert buf.episode_start_rows().tolist() == [0, 5, 12]
    uniform = buf.sample_indices(8, torch.Generator().manual_seed(2))
    assert torch.equal(buf.sample_indices(8, torch.Generator().manual_seed(2), start_rows=0), uniform)
    rb = frame_replay_buffer(buf, keys=("pixels_seq", "step_count"), generator=torch.Generator().manual_seed(2),
                             start_rows=3)
    for _ in range(5):
        steps = rb.sample(8)["step_count"].flatten()
        assert steps[-3:].tolist() == [0, 0, 0]
    # the uniform part still reaches rows past the episode starts
    assert (buf.sample_indices(64, torch.Generator().manual_seed(0), start_rows=3)[:-3] % 5 != 0).any()


def test_start_rows_fail_clearly_without_an_episode_start_or_beyond_the_batch():
    import pytest

    buf = FrameBuffer(data=_rows([6]))
    with pytest.raises(ValueError, match=r"start_rows=5: must lie in \[0, 4\]"):
        buf.sample_indices(4, start_rows=5)
    wrapped = FrameBuffer(capacity=4)
    wrapped.extend(_rows([6]))  # the FIFO kept rows t = 2..5: no episode start is stored
    with pytest.raises(RuntimeError, match="no episode-start row"):
        wrapped.sample_indices(4, start_rows=1)


def test_the_runs_model_and_recalibration_batches_take_start_rows_and_diagnostics_stay_uniform():
    from torchrl_diffil.objectives import BUFFER_NAMES
    from torchrl_diffil.trainers.config import DIFFILRunConfig
    from torchrl_diffil.trainers.learners.diffil import DIFFILConfig
    from torchrl_diffil.trainers.imitation import make_replay_buffers

    buffers = {n: FrameBuffer(data=_rows([5, 7])) for n in BUFFER_NAMES}
    keys = ("pixels_seq", "step_count", "episode_length")
    for method, expected in (("diffil", 2), ("no_frame_label", 2), ("tpil", 0)):
        cfg = DIFFILRunConfig(method=method, diffil=DIFFILConfig(start_rows_per_buffer=2))
        replay = make_replay_buffers(cfg, buffers, keys)
        for n in BUFFER_NAMES:
            assert replay.model[n].sampler.start_rows == expected, (method, n)
            assert replay.recalibration[n].sampler.start_rows == expected, (method, n)
            assert replay.diagnostics[n].sampler.start_rows == 0
        if expected:
            assert replay.model["source_expert"].sample(6)["step_count"].flatten()[-2:].tolist() == [0, 0]
