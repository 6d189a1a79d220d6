"""Importing the package changes nothing; the recipes' opt-in process settings fill unset variables only."""
import json
import os
import subprocess
import sys

from torchrl_diffil import runtime

# the variables the tests below need unset in their child processes
_RUNTIME_VARS = tuple(runtime.RECIPE_ENVIRON)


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
from tensordict import TensorDictBase
from_any = TensorDictBase.__dict__["from_any"]
from torchrl_diffil.runtime import use_recipe_defaults
did = use_recipe_defaults()
again = use_recipe_defaults()
print(json.dumps({"from_any_unchanged": TensorDictBase.__dict__["from_any"] is from_any,
                  "set": did.environ_set, "set_again": again.environ_set,
                  "environ": {k: os.environ.get(k) for k in ("MUJOCO_GL", "LP_NUM_THREADS")}}))
"""


def test_use_recipe_defaults_fills_unset_variables_and_patches_nothing():
    r = _python(_DEFAULTS)
    assert r["from_any_unchanged"]
    assert r["environ"] == {"MUJOCO_GL": "egl", "LP_NUM_THREADS": "0"} == r["set"]
    assert r["set_again"] == {}  # idempotent


def test_use_recipe_defaults_respects_the_users_variables():
    r = _python(_DEFAULTS, MUJOCO_GL="osmesa", LP_NUM_THREADS="3")
    assert r["environ"] == {"MUJOCO_GL": "osmesa", "LP_NUM_THREADS": "3"}
    assert r["set"] == {}


def test_use_recipe_defaults_warns_when_mujoco_was_imported_first():
    code = ("import json, warnings, mujoco; from torchrl_diffil.runtime import use_recipe_defaults\n"
            "with warnings.catch_warnings(record=True) as w:\n"
            "    warnings.simplefilter('always'); use_recipe_defaults()\n"
            "print(json.dumps([str(x.message) for x in w]))")
    assert any("no effect" in m for m in _python(code))


def test_code_version_names_the_clone_it_is_imported_from_and_no_enclosing_repository(tmp_path):
    """A run records the commit of the clone the package is imported from; a copy of the package
    inside some other repository (a venv in a clone, a dotfiles repo) records none of its commits."""
    def git(*args):
        return subprocess.run(["git", *args], cwd=tmp_path, capture_output=True, text=True, check=True).stdout.strip()

    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "mod.py").write_text("x = 1\n")
    git("init", "-q")
    git("add", "pkg/mod.py")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "c")
    ours = runtime.code_version(str(tmp_path / "pkg"))
    assert ours["commit"] == git("rev-parse", "HEAD") and ours["dirty"] is False
    (tmp_path / "pkg" / "mod.py").write_text("x = 2\n")
    assert runtime.code_version(str(tmp_path / "pkg"))["dirty"] is True
    inside = tmp_path / "venv" / "site-packages" / "pkg"
    inside.mkdir(parents=True)
    assert runtime.code_version(str(inside))["commit"] is None
    from torchrl_diffil import __version__
    assert ours["package_version"] == __version__
