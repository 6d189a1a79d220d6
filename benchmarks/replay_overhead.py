"""What the torchrl ReplayBuffer around the frame buffers costs per epoch.

The trainer draws every model batch (four buffers x ``model_batch_size`` sequences, 100
times an epoch at the paper's settings) through ``torchrl.data.ReplayBuffer`` objects over
``FrameStorage`` instead of calling ``FrameBuffer.gather`` directly. Both give the same rows
(tested in tests/test_replay.py); this measures the time, the two variants interleaved in
blocks in one process (benchmarks/_timing.py), on one thread.

    .venv/bin/python benchmarks/replay_overhead.py   # writes benchmarks/results/replay_overhead.json
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402

from _timing import interleaved_rates  # noqa: E402
from torchrl_diffil.runtime import machine_info  # noqa: E402
from torchrl_diffil.data.buffer import TRANSITION_KEYS, FrameBuffer, frame_replay_buffer  # noqa: E402

KEYS = ("pixels_seq", "step_count", "episode_length")


def _rows(n: int, H: int = 1000, size: int = 32) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    step = (torch.arange(n) % H).reshape(-1, 1)
    shapes = {"pixels": (3, size, size), "next_pixels": (3, size, size), "observation": (5,),
              "next_observation": (5,), "action": (1,)}
    td = TensorDict({k: torch.zeros(n, *shapes.get(k, (1,))) for k in TRANSITION_KEYS}, [n])
    td["pixels"] = torch.randint(0, 256, (n, 3, size, size), dtype=torch.uint8, generator=g)
    td["next_pixels"] = torch.roll(td["pixels"], -1, 0)
    td["step_count"], td["episode_length"] = step, torch.full((n, 1), H)
    return td


def main(n: int = 50_000, batch: int = 128, steps: int = 2000, block: int = 100) -> dict:
    torch.set_num_threads(1)
    buffers = [FrameBuffer(data=_rows(n)) for _ in range(4)]
    g_direct, g_rb = torch.Generator().manual_seed(1), torch.Generator().manual_seed(1)
    rbs = [frame_replay_buffer(b, keys=KEYS, generator=g_rb) for b in buffers]

    def direct(k):
        for _ in range(k):
            TensorDict({str(i): b.gather(b.sample_indices(batch, g_direct), keys=KEYS) for i, b in enumerate(buffers)}, [])

    def replay(k):
        for _ in range(k):
            TensorDict({str(i): rb.sample(batch) for i, rb in enumerate(rbs)}, [])

    rates = interleaved_rates({"direct_gather": direct, "replay_buffer": replay}, steps, block)
    per_batch_ms = {k: 1000 / v for k, v in rates.items()}
    res = {
        "what": "one model batch: 4 buffers x 128 four-frame sequences at 32 px from 50K-row buffers",
        "model_batches_per_s": rates, "ms_per_model_batch": per_batch_ms,
        "overhead_ms_per_batch": per_batch_ms["replay_buffer"] - per_batch_ms["direct_gather"],
        "overhead_s_per_epoch_at_100_model_steps": (per_batch_ms["replay_buffer"] - per_batch_ms["direct_gather"]) * 100 / 1000,
        "batches_timed_each": steps, "block": block, "threads": 1,
        "machine": machine_info(),
    }
    out = ROOT / "benchmarks" / "results" / "replay_overhead.json"
    out.write_text(json.dumps(res, indent=2))
    print(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    main()
