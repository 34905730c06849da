"""Issue 14's servo fidelity: a reference planned on the plant's model, honestly reported.

- :func:`servo.planning_vehicle`: the plant's axle model (rear drive, steer drag) and a
  friction margin, checked;
- the study's bad margins exit 2 (that it reports the closed loop against the tracked
  reference and against the plain point-mass lap is in tests/test_servo.py's study test).
"""

from __future__ import annotations

import math

import pytest
from conftest import circle

import hybridlap
from hybridlap import InputError, axles, qss, servo

planning_vehicle = servo.planning_vehicle


@pytest.fixture(scope="module")
def veh():
    return hybridlap.load_vehicle("paper")


def test_planning_vehicle_defaults_are_the_vehicle(veh):
    assert planning_vehicle(veh) is veh


def test_planning_vehicle_plant_and_margin(veh):
    p = planning_vehicle(veh, "plant", 0.9)
    assert p.driveline.driven_axle == "rear" and p.chassis.steer_drag
    assert p.tyre.mu_x == pytest.approx(0.9 * veh.tyre.mu_x, rel=1e-15)
    assert p.tyre.mu_y == pytest.approx(0.9 * veh.tyre.mu_y, rel=1e-15)
    # everything else is the car's: name, gearing, geometry
    assert (p.name, p.driveline.final_drive, p.chassis.lf, p.chassis.cog_height) == (
        veh.name, veh.driveline.final_drive, veh.chassis.lf, veh.chassis.cog_height)
    assert not axles.is_point_mass(p) and axles.is_point_mass(veh)
    # and the plant's model is slower than the point mass on a corner-limited circle
    tr = circle(6.0)
    assert qss.solve(planning_vehicle(veh, "plant"), tr).lap_time > qss.solve(veh, tr).lap_time


@pytest.mark.parametrize("model,margin,match", [
    ("vehicle", 0.0, "friction margin"), ("vehicle", 1.5, "friction margin"),
    ("vehicle", math.nan, "friction margin"), ("bicycle", 1.0, "reference model")])
def test_planning_vehicle_bad_input(veh, model, margin, match):
    with pytest.raises(InputError, match=match):
        planning_vehicle(veh, model, margin)


def test_governor_band_is_checked(veh):
    tr = hybridlap.load_track("skidpad")
    ref = servo.reference_from_result(qss.solve(veh, tr), veh, tr)
    with pytest.raises(InputError, match="governor band"):
        servo.ClosedLoop(veh, tr, ref, servo.ServoOptions(n_gains=1, governor_band=0.0))


@pytest.mark.parametrize("argv,match", [(["--friction-margin", "0"], "friction margin"),
                                        (["--governor-band", "-1"], "governor band")])
def test_study_bad_margin_exits_2(tmp_path, capsys, argv, match):
    from hybridlap.studies import servo as study

    assert study.main(["--reference", "qss", "--quick", *argv, "--out",
                       str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert match in err and len(err.strip().splitlines()) == 1, err
