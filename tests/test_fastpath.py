"""Importing the package changes nothing; the opt-in runtime settings change speed only, never results."""
import json
import os
import subprocess
import sys

import torch
from tensordict import TensorDict, TensorDictBase

from torchrl_diffil import runtime

# the variables the tests below need unset in their child processes
_RUNTIME_VARS = (*runtime.RECIPE_ENVIRON, runtime.FASTPATH_VARIABLE)


def _python(code: str, **environ) -> dict:
    """Run ``code`` in a fresh interpreter (``environ``: variables to set, ``None`` to unset);
    returns the JSON it prints last."""
    env = {k: v for k, v in os.environ.items() if k not in _RUNTIME_VARS}
    env.update({k: v for k, v in environ.items() if v is not None})
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


_IMPORT_EVERYTHING = """
import importlib, json, os, pkgutil
import torchrl  # imported first: torchrl itself sets LAZY_LEGACY_OP on import
environ = dict(os.environ)
from tensordict import TensorDictBase
from_any = TensorDictBase.__dict__["from_any"]
import torchrl_diffil
names = sorted(m.name for m in pkgutil.walk_packages(torchrl_diffil.__path__, "torchrl_diffil."))
for name in names:
    importlib.import_module(name)
changed = sorted(k for k in set(environ) | set(os.environ) if environ.get(k) != os.environ.get(k))
print(json.dumps({"modules": names, "environ_changed": changed,
                  "from_any_unchanged": TensorDictBase.__dict__["from_any"] is from_any}))
"""


def test_importing_the_package_changes_neither_environ_nor_tensordict():
    """``import torchrl_diffil`` and every subpackage: os.environ and ``from_any`` stay as they were."""
    r = _python(_IMPORT_EVERYTHING)
    assert "torchrl_diffil.envs.registry" in r["modules"] and "torchrl_diffil.runtime" in r["modules"]
    assert r["environ_changed"] == []
    assert r["from_any_unchanged"]


_DEFAULTS = """
import json, os
from torchrl_diffil.runtime import fastpath_installed, use_recipe_defaults
before = fastpath_installed()
did = use_recipe_defaults()
again = use_recipe_defaults()
print(json.dumps({"before": before, "fastpath": fastpath_installed(), "reported": did.fastpath,
                  "set": did.environ_set, "set_again": again.environ_set,
                  "environ": {k: os.environ.get(k) for k in ("MUJOCO_GL", "LP_NUM_THREADS")}}))
"""


def test_use_recipe_defaults_installs_the_fast_path_and_fills_unset_variables():
    r = _python(_DEFAULTS)
    assert not r["before"] and r["fastpath"] and r["reported"]
    assert r["environ"] == {"MUJOCO_GL": "egl", "LP_NUM_THREADS": "0"} == r["set"]
    assert r["set_again"] == {}  # idempotent


def test_use_recipe_defaults_respects_the_users_variables():
    r = _python(_DEFAULTS, MUJOCO_GL="osmesa", LP_NUM_THREADS="3", TORCHRL_DIFFIL_FASTPATH="0")
    assert r["environ"] == {"MUJOCO_GL": "osmesa", "LP_NUM_THREADS": "3"}
    assert r["set"] == {}
    assert not r["fastpath"] and not r["reported"]


def test_use_recipe_defaults_warns_when_mujoco_was_imported_first():
    code = ("import json, warnings, mujoco; from torchrl_diffil.runtime import use_recipe_defaults\n"
            "with warnings.catch_warnings(record=True) as w:\n"
            "    warnings.simplefilter('always'); use_recipe_defaults()\n"
            "print(json.dumps([str(x.message) for x in w]))")
    assert any("no effect" in m for m in _python(code))


def test_tensors_pass_through_and_everything_else_is_converted_as_before():
    runtime.install_fastpath()  # (conftest already did, through use_recipe_defaults)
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

    runtime.install_fastpath()
    torch.manual_seed(0)
    mod = TensorDictModule(torch.nn.Linear(4, 2), in_keys=["x"], out_keys=["y"])
    td = TensorDict({"x": torch.randn(5, 4)}, [5])
    fast = mod(td.clone())["y"]
    original = runtime._replaced
    runtime.uninstall_fastpath()
    try:
        assert not runtime.fastpath_installed() and TensorDictBase.__dict__["from_any"] is original
        slow = mod(td.clone())["y"]
    finally:
        runtime.install_fastpath()
    torch.testing.assert_close(fast, slow, rtol=0, atol=0)
