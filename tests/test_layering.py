"""The package's layers: every import points down (docs/design.md#package-layering)."""
import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "torchrl_diffil"
#: lowest first; a module may import its own layer and the ones before it
LAYERS = ("modules", "objectives", "transforms", "envs", "data", "trainers", "analysis")


def _imported_subpackages(path: Path, source: str | None = None):
    """``(line, subpackage)`` of every import of a ``torchrl_diffil.<subpackage>`` in ``path``
    (or in ``source``, read as if it were that file)."""
    package = path.relative_to(PKG.parent).parts[:-1]  # e.g. ("torchrl_diffil", "data")
    for node in ast.walk(ast.parse(path.read_text() if source is None else source)):
        targets = []
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                mod = (*base, *(node.module.split(".") if node.module else ()))
            else:
                mod = tuple((node.module or "").split("."))
            targets = [mod] if node.module else [(*mod, a.name) for a in node.names]
        elif isinstance(node, ast.Import):
            targets = [tuple(a.name.split(".")) for a in node.names]
        for t in targets:
            if len(t) >= 2 and t[0] == "torchrl_diffil" and t[1] in LAYERS:
                yield node.lineno, t[1]


def test_imports_only_point_down_the_layers():
    offenders = []
    for path in PKG.rglob("*.py"):
        rel = path.relative_to(PKG).parts
        if rel[0] not in LAYERS:
            continue  # the package root and runtime.py sit outside the layers and import none
        own = LAYERS.index(rel[0])
        for line, sub in _imported_subpackages(path):
            if LAYERS.index(sub) > own:
                offenders.append(f"{path.relative_to(PKG.parent)}:{line} imports torchrl_diffil.{sub}")
    assert offenders == []


def test_the_root_modules_import_no_layer():
    for path in (PKG / "__init__.py", PKG / "runtime.py"):
        assert list(_imported_subpackages(path)) == [], path


def test_the_check_sees_an_upward_import():
    """The walker resolves relative imports: an upward one would be reported."""
    probe = PKG / "modules" / "probe.py"
    assert list(_imported_subpackages(probe, "from ..trainers.config import ConfigError\n")) == [(1, "trainers")]
    assert list(_imported_subpackages(probe, "from . import networks\nfrom ..modules import sac\n")) == [(1, "modules"), (2, "modules")]
