"""The epoch's cost accounting: FLOP counts of a model phase and the epoch-cost benchmark's
amortisation (benchmarks/epoch_cost.py)."""
import importlib.util
import json
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from torchrl_diffil.modules import Encoder
from torchrl_diffil.modules.fused import fused_conv_available, unfused_convolutions
from torchrl_diffil.trainers.flops import FlopCount, model_step_flops

ROOT = Path(__file__).resolve().parents[1]


def test_flop_count_of_the_encoder_follows_its_layer_shapes():
    enc = Encoder(32)
    # per 32 px frame: six 3x3 convolutions (2 * out_ch * out_pixels * in_ch * 9) and the linear layer
    shapes = [(3, 16, 32), (16, 16, 16), (16, 32, 16), (32, 32, 8), (32, 64, 8), (64, 64, 4)]
    per_frame = sum(2 * co * side * side * ci * 9 for ci, co, side in shapes) + 2 * 64 * 4 * 4 * 32
    with unfused_convolutions(), FlopCount() as count:
        enc(torch.zeros(5, 3, 32, 32, dtype=torch.uint8))
    assert count.total == 5 * per_frame
    with unfused_convolutions():
        assert not fused_conv_available()
    assert fused_conv_available() == _fused_before  # restored after the block


_fused_before = fused_conv_available()


def test_model_step_flops_leaves_the_learner_and_rng_unchanged(tmp_path):
    from contextlib import nullcontext

    from _tiny import tiny_config

    from torchrl_diffil.objectives import BUFFER_NAMES
    from torchrl_diffil.trainers.learners import DIFFILLearner

    torch.manual_seed(0)
    learner = DIFFILLearner(tiny_config(tmp_path, tmp_path), 32, torch.device("cpu"), autocast=nullcontext)
    n = 8
    batch = TensorDict({name: TensorDict(
        pixels_seq=torch.randint(0, 256, (n, 4, 3, 32, 32), dtype=torch.uint8),
        step_count=torch.randint(0, 1000, (n, 1)), episode_length=torch.full((n, 1), 1000), batch_size=[n])
        for name in BUFFER_NAMES}, batch_size=[])
    before = {k: v.clone() for k, v in learner.modules.state_dict().items()}
    opt_before = [json.dumps(str(o.state_dict()["state"].keys())) for o in learner.optimizers().values()]
    rng = torch.get_rng_state()
    flops = model_step_flops(learner, batch, 5)
    assert flops > 0
    assert torch.equal(torch.get_rng_state(), rng)
    for k, v in learner.modules.state_dict().items():
        assert torch.equal(v, before[k]), k
    assert [json.dumps(str(o.state_dict()["state"].keys())) for o in learner.optimizers().values()] == opt_before


def _epoch_cost_module():
    spec = importlib.util.spec_from_file_location("epoch_cost_bench", ROOT / "benchmarks" / "epoch_cost.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _row(epoch, wall, health, eval_s=11.0):
    phases = {"model": 60.0, "relabel": 4.0, "health": health, "rl": 15.0, "collect": 3.0, "eval": eval_s}
    row = {f"time/{k}_s": v for k, v in phases.items()}
    row.update({"epoch": epoch, "time/epoch_s": sum(phases.values()), "time/wall_s": wall, "perf/model_gflop": 3600.0})
    return row


def test_epoch_cost_amortises_evaluation_and_the_gradient_diagnostic():
    mod = _epoch_cost_module()
    rows = [_row(1, 200.0, 9.0), _row(2, 0.0, 4.0), _row(3, 0.0, 2.0)]  # gradient diagnostic on even epochs
    for prev, row in zip(rows, rows[1:]):  # 1.5 s an epoch beyond its phases: checkpoint, metrics, logging
        row["time/wall_s"] = prev["time/wall_s"] + row["time/epoch_s"] + 1.5
    metrics = {"history": rows, "config": {"budget": {"eval_episodes": 1, "final_eval_episodes": 10,
                                                      "tl_init_size": 20000}}}
    out = mod.epoch_cost(metrics)
    p = out["phases"]
    assert p["eval"] == pytest.approx(11.0 / 11 * (1 + 10 / 10))  # one episode an epoch + 10 every 10th
    assert p["health"] == pytest.approx(2.0 + (4.0 - 2.0) / 5)
    assert p["checkpoint_log"] == pytest.approx(1.5)
    assert p["model"] == 60.0 and out["model_gflop"] == 3600.0
    assert out["epoch_s"] == pytest.approx(sum(p.values()))
    with pytest.raises(ValueError, match="at least 3 epochs"):
        mod.epoch_cost({"history": rows[:2], "config": metrics["config"]})
    assert out["bf16"] is False
    summary = mod.summarise([{**out, "epoch_s": 2 * out["epoch_s"]}], [out], {"float32": 90.0}, "abc")
    assert summary["speedup"] == pytest.approx(2.0)
    assert summary["model_gflops_per_s"] == pytest.approx(3600.0 / 60.0)
    assert summary["model_share_of_peak"] == pytest.approx(60.0 / 90.0)
    assert "| pend-to-cs | beside |" in mod.table({"settings": {"pend-to-cs": {"beside": summary}}})
    # a bf16 new state is measured against the bf16 matmul rate
    bf16 = mod.epoch_cost({**metrics, "config": {**metrics["config"], "bf16": True}})
    summary = mod.summarise([out], [bf16], {"float32": 90.0, "bfloat16": 300.0}, "abc")
    assert summary["bf16"] and not summary["baseline_bf16"]
    assert summary["model_share_of_peak"] == pytest.approx(60.0 / 300.0)


def test_bf16_auto_is_decided_at_start_up_and_recorded(monkeypatch):
    from torchrl_diffil.trainers.config import ConfigError, DIFFILRunConfig, resolve_bf16, validate
    from torchrl_diffil.trainers.run import run_config
    import torchrl_diffil.modules.fused as fused

    for native in (True, False):
        monkeypatch.setattr(fused, "cpu_bf16_supported", lambda native=native: native)
        assert resolve_bf16("auto", "cpu") is native
    assert resolve_bf16(True, "cpu") is True and resolve_bf16(False, "cpu") is False
    cfg = run_config({"bf16": "auto"})
    assert cfg.bf16 is False  # the last patched CPU: no native bf16; the resolved value is what config.yaml records
    with pytest.raises(ConfigError, match="'bf16' = 'maybe'.*valid: true, false, auto"):
        validate(DIFFILRunConfig(bf16="maybe"))
