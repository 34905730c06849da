"""run.json: every results folder records its arguments, vehicle, version, commit and machine."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from hybridlap.cli import app as cli

import hybridlap
from hybridlap import load_vehicle
from hybridlap.provenance import git_commit, run_record

ROOT = Path(__file__).resolve().parents[1]


def test_qss_out_writes_run_json(tmp_path, capsys):
    out = tmp_path / "lap"
    rc = cli.main(["qss", "--vehicle", "paper", "--track", "skidpad",
                   "--set", "driveline.final_drive=2", "--out", str(out)])
    capsys.readouterr()
    assert rc == 0
    rec = json.loads((out / "run.json").read_text())
    assert rec["command"] == "hybridlap qss"
    assert rec["arguments"]["track"] == "skidpad"
    assert rec["arguments"]["set"] == ["driveline.final_drive=2"]
    car = load_vehicle("paper", overrides={"driveline.final_drive": "2"})
    assert rec["vehicles"]["vehicle"] == json.loads(json.dumps(car.to_dict()))
    assert rec["vehicles"]["vehicle"]["driveline"]["final_drive"] == 2.0
    assert rec["hybridlap_version"] == hybridlap.__version__
    assert rec["extra"]["track"]["name"] == "skidpad"
    assert rec["machine"]["cores"] >= 1 and rec["date"].endswith("+00:00")
    assert set(rec["packages"]) >= {"numpy", "casadi"}


def test_git_commit_is_the_checkout_head():
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                          text=True)
    if head.returncode != 0:
        pytest.skip("not a git checkout")
    assert git_commit()["commit"] == head.stdout.strip()


def test_git_commit_outside_a_checkout_is_none(tmp_path):
    assert git_commit(tmp_path) is None


def _git(where: Path, *args: str) -> None:
    subprocess.run(["git", "-C", str(where), "-c", "user.email=t@t", "-c", "user.name=t",
                    *args], check=True, capture_output=True)


def test_git_commit_of_a_copy_inside_another_checkout_is_none(tmp_path):
    """A package installed into a venv inside some other project's checkout is not that
    project's code: no commit (the other project's HEAD was recorded before)."""
    _git(tmp_path, "init", "-q")
    (tmp_path / "README").write_text("another project\n")
    _git(tmp_path, "add", "README")
    _git(tmp_path, "commit", "-q", "-m", "x")
    pkg = tmp_path / ".venv" / "lib" / "hybridlap"
    pkg.mkdir(parents=True)
    (pkg / "provenance.py").write_text("# a copy\n")
    assert git_commit(pkg / "provenance.py") is None
    assert git_commit(tmp_path)["commit"]  # the checkout's own files: its commit


def test_git_commit_counts_an_untracked_module_as_dirty(tmp_path):
    _git(tmp_path, "init", "-q")
    (tmp_path / "a.py").write_text("x = 1\n")
    _git(tmp_path, "add", "a.py")
    _git(tmp_path, "commit", "-q", "-m", "x")
    (tmp_path / "notes.txt").write_text("not code\n")
    assert git_commit(tmp_path)["dirty"] is False
    (tmp_path / "env" / "lib").mkdir(parents=True)  # a venv's modules: not the source
    (tmp_path / "env" / "lib" / "site.py").write_text("z = 3\n")
    assert git_commit(tmp_path)["dirty"] is False
    (tmp_path / "b.py").write_text("y = 2\n")  # a new module beside the tracked one
    assert git_commit(tmp_path)["dirty"] is True


def test_record_is_plain_json():
    import numpy as np
    rec = run_record("x", {"a": np.float64(1.5), "b": [np.nan], "p": Path("/tmp")})
    assert rec["arguments"] == {"a": 1.5, "b": [None], "p": "/tmp"}
    json.dumps(rec, allow_nan=False)


def test_batch_folder_writes_run_json(tmp_path):
    job = tmp_path / "tiny.toml"
    job.write_text('name = "tiny"\nsolver = "qss"\ncircuits = ["skidpad"]\n'
                   'vehicles = ["paper"]\n[grid]\ndriveline.final_drive = [1.5, 3.0]\n',
                   encoding="utf-8")
    out = tmp_path / "out"
    assert cli.main(["batch", str(job), "--out", str(out), "--workers", "1",
                     "--quiet"]) == 0
    rec = json.loads((out / "run.json").read_text())
    assert rec["command"] == "hybridlap batch" and rec["extra"]["tasks"] == 2
    assert rec["vehicles"]["paper"]["mass"] == load_vehicle("paper").mass
    assert rec["extra"]["circuits"][0]["name"] == "skidpad"
