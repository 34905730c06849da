"""The real import graph, lazy imports included: every layer imports only downwards.

Layers, bottom to top: model (``hybridlap`` itself) -> solvers (``hybridlap.qss``,
``hybridlap.ocp``, ``hybridlap.servo``) -> engine (``hybridlap.engine``) -> studies and the
viewer -> the command line (``hybridlap.cli``). Every ``import`` statement in every module is
read from its source (also those inside functions), so a lazy import cannot hide.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: package -> source folder (as pyproject.toml maps them)
FOLDERS = {
    "hybridlap": ROOT / "src" / "hybridlap",
    "hybridlap.qss": ROOT / "qss",
    "hybridlap.ocp": ROOT / "ocp",
    "hybridlap.servo": ROOT / "servo",
    "hybridlap.engine": ROOT / "engine",
    "hybridlap.studies": ROOT / "studies",
    "hybridlap.view": ROOT / "view",
    "hybridlap.cli": ROOT / "cli",
}
LAYER = {"hybridlap": 0, "hybridlap.qss": 1, "hybridlap.ocp": 1, "hybridlap.servo": 1,
         "hybridlap.engine": 2, "hybridlap.studies": 3, "hybridlap.view": 3, "hybridlap.cli": 4}
#: imports a solver may not make of another solver (qss stays free of CasADi and the OCP)
FORBIDDEN_SIDEWAYS = {("hybridlap.qss", "hybridlap.ocp"), ("hybridlap.qss", "hybridlap.servo")}
#: deprecated entry points kept for one version; each imports the CLI under its __main__ guard
SHIMS = {ROOT / "ocp" / "cli.py", ROOT / "studies" / "batch.py"}
#: top-level names that must never be imported any more (they are hybridlap.<name> now)
OLD_NAMES = {"qss", "ocp", "servo", "studies"}


def _package_of(name: str) -> str | None:
    """Return the layer package that module ``name`` belongs to."""
    best = None
    for pkg in LAYER:
        if name == pkg or name.startswith(pkg + "."):
            if best is None or len(pkg) > len(best):
                best = pkg
    return best


def _module_name(path: Path) -> str:
    for pkg, folder in sorted(FOLDERS.items(), key=lambda kv: -len(str(kv[1]))):
        try:
            rel = path.relative_to(folder)
        except ValueError:
            continue
        parts = [pkg, *rel.with_suffix("").parts]
        if parts[-1] == "__init__":
            parts = parts[:-1]
        return ".".join(parts)
    raise AssertionError(path)


def _imports(path: Path) -> list[tuple[int, str]]:
    """Return (line, absolute module name) for every import in the file."""
    mod = _module_name(path)
    pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            out.append((node.lineno, target))
            # ``from hybridlap import qss`` imports the subpackage hybridlap.qss
            out += [(node.lineno, f"{target}.{a.name}") for a in node.names
                    if _package_of(f"{target}.{a.name}") not in (None, _package_of(target))]
    return out


def _sources() -> list[Path]:
    files = []
    for folder in FOLDERS.values():
        if folder.exists():
            files += [p for p in folder.rglob("*.py") if p not in SHIMS]
    return sorted(files)


def _violations() -> list[str]:
    bad = []
    for path in _sources():
        me = _package_of(_module_name(path))
        for line, target in _imports(path):
            where = f"{path.relative_to(ROOT)}:{line} imports {target}"
            if target.split(".")[0] in OLD_NAMES:
                bad.append(f"{where} (old top-level name)")
                continue
            other = _package_of(target)
            if other is None or other == me:
                continue
            if LAYER[other] > LAYER[me]:
                bad.append(f"{where} (layer {LAYER[me]} -> {LAYER[other]})")
            elif (me, other) in FORBIDDEN_SIDEWAYS:
                bad.append(f"{where} (forbidden sideways)")
    return bad


def test_the_source_tree_is_found():
    names = {_module_name(p) for p in _sources()}
    assert {"hybridlap.physics", "hybridlap.qss.kernel", "hybridlap.ocp.solver",
            "hybridlap.engine.runner", "hybridlap.cli.app"} <= names


def test_every_import_goes_down_the_layers():
    assert _violations() == []


def test_the_check_sees_a_lazy_upward_import(tmp_path, monkeypatch):
    # a probe package outside the source tree (other test workers read the real one)
    pkg = tmp_path / "hybridlap"
    pkg.mkdir()
    (pkg / "_layer_probe.py").write_text("def f():\n    from hybridlap.ocp import solve\n"
                                         "    import qss\n")
    monkeypatch.setattr(sys.modules[__name__], "FOLDERS", {"hybridlap": pkg})
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    found = _violations()
    assert any("_layer_probe.py:2 imports hybridlap.ocp" in v for v in found), found
    assert any("_layer_probe.py:3 imports qss" in v for v in found), found


@pytest.mark.parametrize("source, target", [("from .physics import drag", "hybridlap.physics"),
                                            ("from hybridlap import qss", "hybridlap.qss")])
def test_relative_and_subpackage_imports_resolve(tmp_path, monkeypatch, source, target):
    pkg = tmp_path / "hybridlap"
    pkg.mkdir()
    probe = pkg / "_layer_probe2.py"
    probe.write_text(source + "\n")
    monkeypatch.setattr(sys.modules[__name__], "FOLDERS", {"hybridlap": pkg})
    assert target in {t for _, t in _imports(probe)}


def test_tests_and_benchmarks_use_the_namespace():
    """No test or benchmark imports a deprecated top-level name (it would load a copy)."""
    bad = []
    for folder in (ROOT / "tests", ROOT / "benchmarks"):
        for path in folder.rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                         [node.module or ""] if isinstance(node, ast.ImportFrom)
                         and not node.level else [])
                bad += [f"{path.relative_to(ROOT)}:{node.lineno} {n}" for n in names
                        if n.split(".")[0] in OLD_NAMES]
    assert bad == []
