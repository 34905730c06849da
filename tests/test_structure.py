"""Packaging and the one command line: the hybridlap namespace only, names found anywhere."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from hybridlap.cli import app as cli

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = ("qss", "ocp", "track", "vehicle", "batch", "gear-opt", "validate", "energy",
            "servo")


def test_every_command_is_listed(capsys):
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(c in out for c in COMMANDS)


@pytest.mark.parametrize("command", ["gear-opt", "validate", "energy", "servo", "batch"])
def test_forwarded_commands_answer_help(capsys, command):
    assert cli.main([command, "--help"]) == 0
    assert "usage" in capsys.readouterr().out.lower()


def test_bundled_job_by_name_from_any_folder(tmp_path):
    r = subprocess.run([sys.executable, "-m", "hybridlap.cli", "batch", "paper_gear_grid",
                        "--check"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "2940 tasks" in r.stdout + r.stderr
    r = subprocess.run([sys.executable, "-m", "hybridlap.cli", "batch", "no_such_job",
                        "--check"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "paper_gear_grid" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("study", ["gear_opt", "validate", "energy", "servo"])
def test_python_m_studies_from_a_checkout(study):
    r = subprocess.run([sys.executable, "-m", f"studies.{study}", "--help"], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "DeprecationWarning" not in r.stderr


def test_old_import_name_warns_and_is_the_same_module():
    code = ("import warnings; warnings.simplefilter('error', DeprecationWarning)\n"
            "try:\n    import qss\nexcept DeprecationWarning:\n    print('warned')\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                       text=True, timeout=300)
    assert "warned" in r.stdout, r.stderr
    code = ("import warnings; warnings.simplefilter('ignore')\n"
            "import qss, hybridlap.qss; assert qss is hybridlap.qss\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q",
                        "-w", str(out), str(ROOT)], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    return zipfile.ZipFile(next(out.glob("hybridlap-*.whl")))


def test_wheel_installs_only_the_hybridlap_namespace(wheel):
    tops = {n.split("/")[0] for n in wheel.namelist()}
    code = {t for t in tops if not t.endswith((".dist-info", ".data"))}
    assert code == {"hybridlap"}, code


def test_wheel_ships_licences_jobs_and_types(wheel):
    names = set(wheel.namelist())
    for lic in ("formula_student", "paul_ricard", "toijala", "tumftm"):
        assert f"hybridlap/circuits/LICENSES/{lic}.txt" in names
    assert any(n.endswith(".dist-info/licenses/LICENSE") or n.endswith("/LICENSE")
               for n in names)
    assert "hybridlap/engine/jobs/paper_gear_grid.toml" in names
    assert "hybridlap/py.typed" in names
    assert "hybridlap/qss/kernel.py" in names and "hybridlap/cli/app.py" in names
    for study in ("gear_opt", "validate", "energy", "servo"):
        assert f"hybridlap/studies/{study}/app.py" in names, study


def test_wheel_holds_every_source_package(wheel):
    """Every folder with an __init__.py under a mapped source folder is in the wheel."""
    import tomllib

    conf = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    names = set(wheel.namelist())
    missing = []
    for pkg, folder in conf["package-dir"].items():
        for init in (ROOT / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT / folder).parts
            if "__pycache__" in rel:
                continue
            mod = "/".join([*pkg.split("."), *rel, "__init__.py"])
            if mod not in names:
                missing.append(mod)
    assert missing == []


def test_study_out_with_an_earlier_run_refuses_unless_force(tmp_path, capsys):
    from hybridlap.studies.gear_opt import app

    argv = ["--track", "skidpad", "--fd-range", "2", "--mr-range", "1", "--no-ocp",
            "--quiet", "--out", str(tmp_path)]
    assert app.main(argv) == 0
    before = (tmp_path / "run.json").read_text()
    capsys.readouterr()
    assert app.main(argv) == 2
    err = capsys.readouterr().err
    assert "--force" in err and len(err.strip().splitlines()) == 1
    assert (tmp_path / "run.json").read_text() == before
    assert app.main([*argv, "--force"]) == 0
