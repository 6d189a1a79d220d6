"""The tensordict ``from_any`` fast path changes speed only, never results."""
import os
import subprocess
import sys

import torch
from tensordict import TensorDict, TensorDictBase

import torchrl_diffil  # noqa: F401  (installs the fast path)
from torchrl_diffil import _fastpath


def test_tensors_pass_through_and_everything_else_is_converted_as_before():
    x = torch.zeros(3)
    assert TensorDict.from_any(x) is x
    p = torch.nn.Parameter(torch.ones(2))
    assert TensorDict.from_any(p) is p
    td = TensorDict.from_any({"a": torch.zeros(2, 3)})
    assert isinstance(td, TensorDictBase) and td["a"].shape == (2, 3)
    nested = TensorDict.from_any({"a": {"b": torch.zeros(2)}}, auto_batch_size=True)
    assert nested.batch_size == torch.Size([2])


def test_same_module_outputs_with_and_without_the_fast_path():
    from tensordict.nn import TensorDictModule

    torch.manual_seed(0)
    mod = TensorDictModule(torch.nn.Linear(4, 2), in_keys=["x"], out_keys=["y"])
    td = TensorDict({"x": torch.randn(5, 4)}, [5])
    fast = mod(td.clone())["y"]
    _fastpath.uninstall()
    try:
        slow = mod(td.clone())["y"]
    finally:
        _fastpath.install()
    torch.testing.assert_close(fast, slow, rtol=0, atol=0)


def test_opt_out_by_environment_variable():
    code = ("import torchrl_diffil; from tensordict import TensorDictBase; "
            "from torchrl_diffil import _fastpath; "
            "print(TensorDictBase.from_any.__func__ is _fastpath._ORIGINAL)")
    env = {**os.environ, "TORCHRL_DIFFIL_FASTPATH": "0"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.stdout.strip().splitlines()[-1] == "True", out.stderr[-500:]
