"""Vehicle parameters: bad input names file, line and field; dotted paths; round trips."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import pytest

from hybridlap import InputError, Vehicle, bundled_vehicles, load_vehicle, qss, vehicle_from_dict
from hybridlap.params import RPM

PAPER_TOML = bundled_vehicles()["paper"].read_text(encoding="utf-8")


def _write(tmp_path: Path, text: str, name: str = "car.toml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def _line_of(text: str, pattern: str) -> int:
    """1-based line number of the first line matching ``pattern`` (regex)."""
    for i, line in enumerate(text.splitlines(), start=1):
        if re.search(pattern, line):
            return i
    raise AssertionError(f"{pattern!r} not in the text")


def _edit(old: str, new: str) -> str:
    assert PAPER_TOML.count(old) == 1, old
    return PAPER_TOML.replace(old, new)


def _error(path: Path, **kw) -> InputError:
    with pytest.raises(InputError) as info:
        load_vehicle(path, **kw)
    return info.value


# --------------------------------------------------------------------- bad files
# (name, edit of paper.toml, line pattern in the edited file or None, field, expected text)
BAD_FILES = [
    ("unknown_key", ("mu_y = 1.5", "mu_y = 1.5\ngrip_bonus = 2.0"), r"^grip_bonus",
     "[tyre] grip_bonus", r"unknown key 'grip_bonus'.*expected one of: .*mu_x"),
    ("negative_mass", ("mass = 369.7 ", "mass = -369.7 "), r"^mass = -369\.7",
     "mass", r"expected a number > 0 \(kg\), got -369\.7"),
    ("zero_tyre_radius", ("radius = 0.128", "radius = 0.0"), r"^radius = 0\.0",
     "[tyre] radius", r"expected a number > 0 \(m\)"),
    ("gears_not_decreasing", ("ratios = [2.642, 1.812,", "ratios = [1.812, 2.642,"),
     r"^ratios", "[gearbox] ratios", r"strictly decreasing"),
    ("torque_table_order", ("speed_rpm = [3000, 3500, 4000,", "speed_rpm = [3000, 4000, 3500,"),
     r"^speed_rpm", "[engine] speed_rpm", r"strictly increasing \(rpm\)"),
    ("torque_table_length", ("torque_nm = [15.0, 16.0, ", "torque_nm = [16.0, "),
     r"^torque_nm", "[engine] torque_nm", r"8 values for 9 speeds.*one torque \(N\*m\)"),
    ("string_for_number", ("primary = 3.12", 'primary = "three"'), r"^primary",
     "[gearbox] primary", r"expected a number .*got 'three'"),
    ("number_for_bool", ("regen = true ", "regen = 1 "), r"^regen", "[driveline] regen",
     r"expected true or false, got 1"),
    ("text_in_list", ("ratios = [2.642, 1.812,", 'ratios = [2.642, "x",'), r"^ratios",
     "[gearbox] ratios", r"expected a list of numbers"),
    ("efficiency_above_one", ("efficiency = 0.90 ", "efficiency = 1.5 "),
     r"^efficiency = 1\.5", "[driveline] efficiency", r"expected a number <= 1"),
    ("bad_shift_rule", ('shift = "rpm"', 'shift = "auto"'), r"^shift =", "[gearbox] shift",
     r"expected 'best' or 'rpm'"),
    # physical sanity ranges (issue 17): a value no car has is refused on load
    ("tiny_mass", ("mass = 369.7 ", "mass = 1e-30 "), r"^mass = 1e-30", "mass",
     r"expected a number within \[10, 50000\] \(kg\), the physical sanity range, got 1e-30"),
    ("huge_tyre_radius", ("radius = 0.128", "radius = 1e6"), r"^radius = 1e6", "[tyre] radius",
     r"within \[0\.05, 2\] \(m\).*got 1000000\.0"),
    ("rev_limit_out_of_range", ("rev_limit_rpm = 10000 ", "rev_limit_rpm = 1e7 "),
     r"^rev_limit_rpm", "[engine] rev_limit_rpm", r"within \[1, 50000\] \(rpm\)"),
    ("torque_out_of_range", ("torque_nm = [15.0,", "torque_nm = [15e9,"), r"^torque_nm",
     "[engine] torque_nm", r"within \[0, 100000\] \(N\*m\).*got 15000000000\.0"),
    ("engine_table_too_big", ("primary = 3.12", "primary = 0.01"), r"^ratios",
     "[gearbox] ratios", r"1\.708e\+04 m/s at the rev limit.*at most 2000 m/s"),
]


@pytest.mark.parametrize("case", BAD_FILES, ids=[c[0] for c in BAD_FILES])
def test_bad_vehicle_file_names_file_line_field_and_expectation(tmp_path, case):
    name, (old, new), line_pat, field, expected = case
    text = _edit(old, new)
    path = _write(tmp_path, text, f"{name}.toml")
    err = _error(path)
    msg = str(err)
    assert err.source == str(path)
    assert str(path) in msg
    assert field in msg, msg
    line = _line_of(text, line_pat)
    assert f"line {line}:" in msg, msg
    assert re.search(expected, msg), msg


def test_missing_required_key_is_named_with_unit(tmp_path):
    path = _write(tmp_path, _edit("mass = 369.7 ", "# mass removed "))
    msg = str(_error(path))
    assert str(path) in msg
    assert "missing required key 'mass'" in msg
    assert "kg" in msg


def test_missing_required_key_in_section(tmp_path):
    path = _write(tmp_path, _edit("mu_x = 1.4 ", "# no mu_x "))
    msg = str(_error(path))
    assert str(path) in msg and "[tyre] mu_x" in msg and "missing required key" in msg


def test_missing_required_section(tmp_path):
    text = re.sub(r"\[tyre\].*?\n\n", "", PAPER_TOML, flags=re.S)
    assert "[tyre]" not in text
    msg = str(_error(_write(tmp_path, text)))
    assert "missing required section [tyre]" in msg


def test_no_power_source(tmp_path):
    text = re.sub(r"\[(engine|gearbox|motor)\].*?\n\n", "", PAPER_TOML, flags=re.S)
    msg = str(_error(_write(tmp_path, text)))
    assert "at least one power source" in msg


def test_invalid_toml_names_file_and_line(tmp_path):
    text = _edit("mass = 369.7 ", "mass = 369.7.1 ")
    path = _write(tmp_path, text)
    msg = str(_error(path))
    assert str(path) in msg and "not valid TOML" in msg
    assert f"line {_line_of(text, r'^mass = ')}" in msg


def test_missing_file_lists_bundled_names(tmp_path):
    msg = str(_error(tmp_path / "nope.toml"))
    assert "nope.toml" in msg and "paper" in msg and "fs_combustion" in msg


# --------------------------------------------------------------------- overrides
@pytest.mark.parametrize("path, fragment", [
    ("driveline.fnal_drive", "unknown parameter 'fnal_drive'; expected one of: driven_axle, "
                             "efficiency, final_drive"),
    ("engin.rev_limit_rpm", "unknown section 'engin'"),
    ("mass.value", "unknown section 'mass'"),
    ("driveline", "unknown parameter 'driveline'"),
])
def test_unknown_set_path(path, fragment):
    with pytest.raises(InputError) as info:
        load_vehicle("paper", {path: "3"})
    msg = str(info.value)
    assert info.value.source == "--set"
    assert path in msg and fragment in msg, msg


@pytest.mark.parametrize("path, value, fragment", [
    ("mass", "-5", "mass: expected a number > 0 (kg), got -5"),
    ("mass", "heavy", "mass: expected a number (kg), got 'heavy'"),
    ("gearbox.ratios", "[1.0, 2.0]", "[gearbox] ratios: gear ratios must be strictly decreasing"),
    ("engine.rev_limit_rpm", "2000", "[engine] rev_limit_rpm: must be above idle_speed_rpm"),
    ("driveline.regen", "maybe", "[driveline] regen: expected true or false"),
])
def test_bad_override_value_is_validated(path, value, fragment):
    with pytest.raises(InputError) as info:
        load_vehicle("paper", {path: value})
    msg = str(info.value)
    assert "paper.toml" in msg and "overrides" in msg
    assert fragment in msg, msg


def test_override_api_forms_agree():
    a = load_vehicle("paper", {"driveline.final_drive": 12})
    b = load_vehicle("paper", **{"driveline.final_drive": 12})
    c = load_vehicle("paper", driveline__final_drive="12")
    d = load_vehicle("paper").with_({"driveline.final_drive": "12.0"})
    assert a == b == c == d
    assert a.driveline.final_drive == 12.0
    assert a != load_vehicle("paper")


def test_rpm_key_is_stored_in_rad_per_s(paper):
    v = paper.with_({"engine.rev_limit_rpm": 9000})
    assert v.engine.rev_limit == pytest.approx(9000 * 2 * math.pi / 60, rel=1e-12)
    assert v.get("engine.rev_limit_rpm") == v.engine.rev_limit  # get returns SI
    assert v.get("engine.rev_limit") == v.engine.rev_limit
    assert v.to_dict()["engine"]["rev_limit_rpm"] == pytest.approx(9000)
    # the SI field name takes SI values
    w = paper.with_({"engine.rev_limit": 9000 * RPM})
    assert w.engine.rev_limit == pytest.approx(v.engine.rev_limit, rel=1e-12)
    # a list in rpm is converted element-wise
    speeds = paper.to_dict()["engine"]["speed_rpm"]
    x = paper.with_({"engine.speed_rpm": [s + 1.0 for s in speeds[:-1]] + [speeds[-1]]})
    assert x.engine.speed[0] == pytest.approx((speeds[0] + 1.0) * RPM)


@pytest.mark.parametrize("path, value, key, unit", [
    ("engine.rev_limit", "900", "engine.rev_limit_rpm", "rpm"),
    ("battery.capacity", "1540", "battery.capacity_wh", "Wh"),
    ("chassis.max_steer", "25", "chassis.max_steer_deg", "degrees"),
    ("motor.max_speed", "500", "motor.max_speed_rpm", "rpm"),
])
def test_si_names_are_refused_where_file_units_are_expected(tmp_path, path, value, key, unit):
    """On the command line and in files a unit-suffixed key is spelt with its unit: the
    SI name would be read in another unit than the one the user has in mind."""
    with pytest.raises(InputError) as info:
        load_vehicle("paper", {path: value})
    assert info.value.source == "--set" and key in str(info.value) and unit in str(info.value)
    section, name = path.split(".")
    bad = tmp_path / "si.toml"
    bad.write_text(_edit(f"\n{key.split('.')[1]} =", f"\n{name} ="))
    err = _error(bad)
    assert str(bad) in str(err) and f"[{section}] {name}" in str(err), err
    assert key.split(".")[1] in str(err) and unit in str(err)
    # code may still give SI values by the SI name (Vehicle.with_)
    v0 = load_vehicle("paper").get(path)
    assert load_vehicle("paper").with_({path: 0.99 * v0}).get(path) == pytest.approx(0.99 * v0)


def test_si_names_in_si_units_already_are_accepted(paper):
    """``torque`` for ``torque_nm``: the same unit, nothing to misread."""
    torque = paper.to_dict()["engine"]["torque_nm"]
    v = load_vehicle("paper", {"engine.torque": [0.9 * t for t in torque]})
    assert v.engine.torque == pytest.approx(tuple(0.9 * t for t in torque))


def test_get_dotted_paths(paper):
    assert paper.get("mass") == paper.mass
    assert paper.get("driveline.final_drive") == paper.driveline.final_drive
    assert paper.get("gearbox.ratios") == paper.gearbox.ratios
    assert paper.get("battery.capacity_wh") == pytest.approx(1540.0 * 3600.0)
    with pytest.raises(InputError, match="unknown parameter 'nope'"):
        paper.get("tyre.nope")
    ev = paper.with_({})  # no-op copy
    assert ev is paper


def test_with_leaves_original_and_revalidates(paper):
    v = paper.with_({"driveline.final_drive": 7, "driveline.motor_ratio": 5})
    assert (v.driveline.final_drive, v.driveline.motor_ratio) == (7.0, 5.0)
    assert paper.driveline.final_drive == pytest.approx(3.145)
    with pytest.raises(dataclasses.FrozenInstanceError):
        paper.mass = 1.0  # type: ignore[misc]
    with pytest.raises(InputError):
        paper.with_({"driveline.final_drive": 0})


# --------------------------------------------------------------------- round trips
@pytest.mark.parametrize("name", sorted(bundled_vehicles()))
def test_to_dict_round_trip(name):
    veh = load_vehicle(name)
    again = vehicle_from_dict(veh.to_dict(), source="round trip")
    assert again == veh
    assert again.to_dict() == veh.to_dict()


def test_round_trip_with_overrides(paper):
    v = paper.with_({"engine.rev_limit_rpm": 9500, "battery.capacity_wh": 1000,
                     "chassis.max_steer_deg": 20})
    again = vehicle_from_dict(v.to_dict())
    assert again == v
    assert again.chassis.max_steer == pytest.approx(math.radians(20))


def test_every_field_has_unit_and_description():
    def walk(cls):
        for f in dataclasses.fields(cls):
            sub = f.metadata.get("section")
            if sub is not None:
                yield from walk(sub)
            else:
                yield cls, f

    seen = list(walk(Vehicle))
    assert len(seen) > 30
    for cls, f in seen:
        assert f.metadata.get("unit"), (cls.__name__, f.name)
        assert f.metadata.get("desc"), (cls.__name__, f.name)


# --------------------------------------------------------------------- power sources
def _ev_text() -> str:
    text = re.sub(r"\[(engine|gearbox)\].*?\n\n", "", PAPER_TOML, flags=re.S)
    return text.replace('name = "paper"', 'name = "paper_ev"')


def test_engine_only_car_loads_and_laps(oval_track):
    veh = load_vehicle("fs_combustion")
    assert veh.motor is None and veh.engine is not None
    res = qss.solve(veh, oval_track())
    assert res.success, res.message
    assert res.lap_time > 0
    assert np.all(res.channels["motor_force"] == 0)
    assert np.max(res.channels["engine_force"]) > 0
    assert np.all(res.channels["gear"] >= 1)


def test_ev_loads_and_laps(tmp_path, oval_track):
    veh = load_vehicle(_write(tmp_path, _ev_text(), "ev.toml"))
    assert veh.engine is None and veh.gearbox is None and veh.motor is not None
    res = qss.solve(veh, oval_track())
    assert res.success, res.message
    assert res.lap_time > 0
    assert np.all(res.channels["engine_force"] == 0)
    assert np.max(res.channels["motor_force"]) > 0
    assert np.all(res.channels["motor_share"][res.channels["motor_force"] > 0] == 1.0)
    # the hybrid (same car plus an engine) is never slower than its EV part
    hybrid = qss.solve(load_vehicle("paper"), oval_track())
    assert hybrid.lap_time <= res.lap_time * (1 + 1e-9)


def test_ev_rejects_gearbox_keys_via_set(tmp_path):
    path = _write(tmp_path, _ev_text(), "ev.toml")
    with pytest.raises(InputError, match="gearbox"):
        load_vehicle(path, {"gearbox.primary": 3})


# --------------------------------------------------------------------- sanity and reading
def test_sanity_ranges_name_real_fields_and_hold_the_bundled_cars():
    from hybridlap import params

    for path, (lo, hi) in params.SANITY_RANGES.items():
        *heads, last = path.split(".")
        cls = Vehicle
        for h in heads:
            cls = next(f for f in dataclasses.fields(cls) if f.name == h).metadata["section"]
        f = next(f for f in dataclasses.fields(cls) if f.name == last)
        assert f.metadata["kind"] in ("float", "floats", "optfloat"), path
        assert lo < hi, path
    for name in bundled_vehicles():
        load_vehicle(name)  # inside every range


def test_sanity_ranges_apply_to_set_and_with():
    with pytest.raises(InputError, match=r"\[tyre\] radius: expected a number within"):
        load_vehicle("paper", {"tyre.radius": "1e6"})  # was a 63.7 GiB MemoryError
    with pytest.raises(InputError, match=r"mass: expected a number within \[10, 50000\]"):
        load_vehicle("paper").with_({"mass": 1e-30})
    at_edge = load_vehicle("paper").with_({"mass": 10.0, "tyre.radius": 2.0})
    assert at_edge.mass == 10.0 and at_edge.tyre.radius == 2.0


def test_engine_table_size_is_bounded():
    from hybridlap import params, physics

    paper = load_vehicle("paper")
    e, gb, r = paper.engine, paper.gearbox, paper.tyre.radius
    edge = e.rev_limit * r / (params.MAX_ENGINE_SHAFT_SPEED * gb.ratios[-1])  # primary
    with pytest.raises(InputError, match=r"\[gearbox\] ratios: .* at most 2000 m/s"):
        paper.with_({"gearbox.primary": 0.99 * edge})
    tab = physics.engine_tables(paper.with_({"gearbox.primary": 1.01 * edge}))
    assert 0.9 * params.MAX_ENGINE_SHAFT_SPEED < tab.u_max <= params.MAX_ENGINE_SHAFT_SPEED
    # the table runs on over the band above the top gear's rev limit (past the speed cap)
    assert len(tab.gear) <= (1 + gb.rev_blend / e.rev_limit) * params.MAX_ENGINE_SHAFT_SPEED \
        / 0.005 + 2


def _fifo(p: Path) -> None:
    import os

    os.mkfifo(p)


@pytest.mark.parametrize("make, needle", [
    (lambda p: p.mkdir(), "is a directory"),
    (lambda p: p.write_bytes(PAPER_TOML.encode("utf-16")), "is UTF-16"),
    (lambda p: p.write_bytes(PAPER_TOML.encode("utf-16-le")), "line 1: is binary"),
    (lambda p: p.write_bytes(b"name = 'x'\n\x00\x01\x02"), "line 2: is binary"),
    (lambda p: p.write_bytes(PAPER_TOML.replace("paper", "p\xe4per").encode("latin-1")),
     "byte 0xe4"),
    (lambda p: p.write_bytes(b""), "is empty"),
    (_fifo, "not a regular file"),
], ids=["directory", "utf16", "utf16-no-bom", "binary", "latin1", "empty", "fifo"])
def test_unreadable_vehicle_file_is_one_clean_error(tmp_path, make, needle):
    p = tmp_path / "car.toml"
    make(p)
    err = _error(p)
    assert err.source == str(p) and needle in str(err), str(err)
    assert "vehicle TOML file" in str(err)


@pytest.mark.parametrize("key, value, expected", [
    ("gearbox.rev_cut", "nope", "rev_cut: expected 'blend' or 'cap'"),
    ("gearbox.shift_band", "middle", "shift_band: expected 'below' or 'centred'"),
    ("gearbox.rev_blend_rpm", -1.0, "rev_blend_rpm"),
])
def test_bad_rev_cut_and_shift_band_name_the_key(key, value, expected):
    with pytest.raises(InputError, match=r"\[gearbox\] " + re.escape(expected)):
        load_vehicle("paper", {key: value})
