"""OCP reliability (issue 4): ``ocp.solve`` converges on the bundled circuits with both cars.

Runs ``benchmarks/ocp_reliability.py``'s cases. Un-marked: the short circuits that solve in
a few seconds (the skidpad with both cars, and the 75 m acceleration run from rest with the
engine-only car: an open circuit, a standing start). The full table (every bundled
circuit, both cars, as in the README) is ``slow``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from conftest import load_script

ROOT = Path(__file__).resolve().parent.parent


def _bench():  # noqa: ANN202 - the benchmark module, loaded from its file
    return load_script(ROOT / "benchmarks" / "ocp_reliability.py")


def _check_row(row: dict) -> None:
    """A converged row: a lap time, the ratios within bounds, never slower than QSS."""
    from hybridlap import ocp

    assert row["success"], f"{row['circuit']} / {row['car']}: {row['status']}"
    assert row["ok"] and row["check"] == "ok", (row["circuit"], row["car"], row["check"])
    lap, q = row["lap_time_s"], row["qss_lap_time_s"]
    assert lap is not None and math.isfinite(lap) and lap > 0
    lo, hi = ocp.DEFAULT_BOUNDS["driveline.final_drive"]
    assert lo - 1e-6 <= row["final_drive"] <= hi + 1e-6
    # QSS on the centreline at the OCP's ratios: with the width the OCP is never slower;
    # on the centreline both solve the same problem
    if row["width"] == "track":
        assert lap <= q * (1 + 1e-4), (row["circuit"], row["car"], lap, q)
    else:
        assert abs(lap - q) <= 1e-3 * q, (row["circuit"], row["car"], lap, q)
    assert row["iterations"] > 0 and row["solve_wall_s"] > 0


@pytest.mark.parametrize("circuit,car", [("skidpad", "paper"), ("skidpad", "fs_combustion"),
                                         ("acceleration_75m", "fs_combustion")])
def test_short_circuits_converge(circuit: str, car: str) -> None:
    row = _bench().run_case(circuit, car)
    _check_row(row)
    assert row["ds_m"] == 1.0
    assert row["width"] == "track"
    assert row["start"] == ("standing" if circuit == "acceleration_75m" else "flying")


def test_check_flags_a_lap_slower_than_qss() -> None:
    b = _bench()
    assert b.plausibility(True, 10.0, 10.0, True) == "ok"
    assert b.plausibility(True, 10.1, 10.0, True).startswith("slower than QSS")
    assert b.plausibility(True, 9.0, 10.0, True) == "ok"
    assert b.plausibility(True, 9.9, 10.0, False).startswith("off QSS")
    assert b.plausibility(False, math.nan, None, True) == "-"


def test_mesh_rule() -> None:
    b = _bench()
    assert b.mesh_for(800.0) == 1.0
    assert b.mesh_for(3903.0) == 2.0
    assert b.mesh_for(3903.0, ds=0.5) == 0.5


@pytest.mark.slow
def test_every_bundled_circuit_both_cars(tmp_path: Path) -> None:
    import hybridlap

    out = tmp_path / "rel.json"
    rc = _bench().main(["--json", str(out)])
    rows = json.loads(out.read_text(encoding="utf-8"))["rows"]
    assert {(r["circuit"], r["car"]) for r in rows} == {
        (c, v) for c in hybridlap.bundled_tracks() for v in ("paper", "fs_combustion")}
    for r in rows:
        _check_row(r)
    assert rc == 0


def test_paired_run_solves_each_case_with_both_option_sets(tmp_path: Path,
                                                           capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "pair.json"
    rc = _bench().main(["--circuits", "skidpad", "--cars", "paper", "--json", str(out),
                        "--base-option", "spline_taylor=false"])
    assert rc == 0
    body = json.loads(out.read_text(encoding="utf-8"))
    assert body["base_options"] == {"spline_taylor": False} and body["solver_options"] == {}
    rows = body["rows"]
    assert [r["variant"] for r in rows] == ["base", "main"]
    for r in rows:
        _check_row(r)
        assert r["cpu_with_build_s"] >= r["solve_cpu_s"] > 0
    assert abs(rows[1]["lap_time_s"] - rows[0]["lap_time_s"]) <= 1e-4 * rows[0]["lap_time_s"]
    text = capsys.readouterr().out
    assert "CPU with build, all:" in text and "base options" in text
