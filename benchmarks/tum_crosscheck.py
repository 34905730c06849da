"""Cross-check hybridlap's QSS against TUM laptime-simulation with an engine-only car.

    python benchmarks/tum_crosscheck.py --tum PATH [--tum-python PY] [--tracks NAME ...]
        [--vehicle fs_combustion] [--blend-rpm 250 25] [--ds 5] [--json FILE]

TUM laptime-simulation (https://github.com/TUMFTM/laptime-simulation, LGPL-3.0) is not
part of hybridlap and none of its code is copied here: this script imports and runs it
from ``--tum``, a checkout of that repository (``git clone`` it anywhere). It needs
numpy, matplotlib and ``trajectory-planning-helpers`` (PyPI); ``--tum-python`` names an
interpreter that has them, for instance a venv made for it::

    git clone https://github.com/TUMFTM/laptime-simulation /tmp/tumls
    python3 -m venv /tmp/tumls/.venv
    /tmp/tumls/.venv/bin/pip install numpy matplotlib trajectory-planning-helpers
    python benchmarks/tum_crosscheck.py --tum /tmp/tumls --tum-python /tmp/tumls/.venv/bin/python

(``trajectory-planning-helpers`` imports ``quadprog`` for a function TUM's lap simulation
does not use; the TUM side stubs that import if ``quadprog`` cannot be loaded.)

What is run, per track (TUM's own racelines, ``laptimesim/input/tracks/racelines``):

1. TUM's ``Track`` (its spline, ``interp_stepsize_des = --ds``, its 10 m curvature filter)
   and its forward/backward-plus solver (``Lap.simulate_lap``, flying lap found by its
   ``find_v_start``) with a car built to match the hybridlap vehicle (``--vehicle``);
2. hybridlap's ``qss.solve`` (flying lap) on TUM's curvature, written as a curvature
   table (``s_m,kappa_1pm``, ``length_m``), so both see identical geometry; once per
   ``--blend-rpm`` (``gearbox.shift_blend_rpm``).

The matched car (what each TUM parameter is set to):

- mass, ``g``, air density, ``c_w_a = C_D A``, ``f_roll`` (times the total normal load,
  downforce included, as in hybridlap) and ``eta_g`` (driveline efficiency): hybridlap's;
- a point mass: ``h_cog = 0`` (no longitudinal or lateral load transfer), ``lf = lr``,
  downforce split equally (``c_z_a_f = c_z_a_r = C_L A / 2``), so each axle carries the
  share of the load that it carries of the lateral force; ``topology = "AWD"`` (drive on
  both axles, like hybridlap's one friction ellipse); no load sensitivity
  (``dmux_dfz = dmuy_dfz = 0``); ``mux``, ``muy`` hybridlap's, ``tire_model_exp = 2``
  (the friction ellipse), track friction 1; ``limit_braking_weak_side = None``;
- powertrain: TUM's ``torque(n)`` replaced (in a subclass) by hybridlap's full-load torque
  table (the idle-speed torque below idle, 0 past the rev limit), a constant tyre radius
  (TUM's speed-dependent circumference replaced by hybridlap's radius),
  ``i_trans = 1 / (primary * gear * final drive)``, ``e_i = 1`` (hybridlap has no
  rotating-mass factor), no electric motor (``pow_e_motor = 0``, strategy ``NONE``, no
  recuperation); ``n_shift`` per gear where hybridlap's hard-cut envelope changes gear
  (its ``shift = "best"`` or ``"rpm"`` rule), the rev limit in the top gear;
- driver: ``vel_subtr_corner = 0``, no speed limit, no DRS, no lift and coast.

Left different (TUM's model, kept as TUM has it): its explicit forward step and its
iterated backward step, and the 0.2 m/s grid of its cornering-speed search.

Output: a markdown table (track, length, TUM lap, hybridlap lap per blend, gap in %).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

DEFAULT_TRACKS = ("Norisring", "BrandsHatch", "Oschersleben", "Spielberg", "Catalunya",
                  "Monza")


# ---------------------------------------------------------------------- TUM side (worker)
def _tum_worker(spec: dict[str, Any]) -> dict[str, Any]:
    """Run TUM's QSS for one track with the matched car; runs in TUM's interpreter."""
    import types

    try:
        import quadprog  # noqa: F401
    except ImportError:  # only needed by a tph function the lap simulation never calls
        sys.modules["quadprog"] = types.ModuleType("quadprog")
    sys.path.insert(0, spec["tum"])
    import laptimesim  # TUM's package, from the checkout
    import numpy as np

    car = spec["car"]
    tmp = Path(spec["tmp"])
    veh_pars = {
        "powertrain_type": "hybrid",
        "general": {"lf": 1.0, "lr": 1.0, "h_cog": 0.0, "sf": 1.2, "sr": 1.2,
                    "m": car["mass"], "f_roll": car["crr"], "c_w_a": car["cd_a"],
                    "c_z_a_f": 0.5 * car["cl_a"], "c_z_a_r": 0.5 * car["cl_a"],
                    "g": car["g"], "rho_air": car["rho"], "drs_factor": 0.0},
        "engine": {"topology": "AWD", "pow_max": 1.0e5, "pow_diff": 1.0e4,
                   "n_begin": 9000.0, "n_max": 10000.0, "n_end": 11000.0, "be_max": 1.0,
                   "pow_e_motor": 0.0, "eta_e_motor": 1.0, "eta_e_motor_re": 0.0,
                   "eta_etc_re": 0.0, "vel_min_e_motor": 1.0e9, "torque_e_motor_max": 0.0},
        "gearbox": {"i_trans": car["i_trans"], "n_shift": car["n_shift_rpm"],
                    "e_i": [1.0] * len(car["i_trans"]), "eta_g": car["eta"]},
        "tires": {"f": {"circ_ref": 2 * math.pi * car["r"], "fz_0": 1000.0,
                        "mux": car["mu_x"], "muy": car["mu_y"], "dmux_dfz": 0.0,
                        "dmuy_dfz": 0.0},
                  "r": {"circ_ref": 2 * math.pi * car["r"], "fz_0": 1000.0,
                        "mux": car["mu_x"], "muy": car["mu_y"], "dmux_dfz": 0.0,
                        "dmuy_dfz": 0.0},
                  "tire_model_exp": 2.0}}
    veh_file = tmp / "matched_car.ini"
    veh_file.write_text("[VEH_PARS]\nveh_pars=" + json.dumps(veh_pars) + "\n")
    name = spec["track"]
    trk_file = tmp / "track_pars.ini"
    trk_file.write_text("[TRACK_PARS]\ntrack_pars=" + json.dumps({name: {
        "s12": 1.0, "s23": 2.0, "mu_mean": 1.0, "drs1_act": 0.0, "drs1_deact": 0.0,
        "drs2_act": 0.0, "drs2_deact": 0.0, "pitspeed": 20.0, "pit_in": 0.0,
        "pit_out": 0.0}}) + "\n")

    speed = np.asarray(car["speed_rad_s"])
    torque = np.asarray(car["torque_nm"])
    idle, rev, r = car["idle_rad_s"], car["rev_rad_s"], car["r"]

    class MatchedCar(laptimesim.src.car_hybrid.CarHybrid):
        """TUM's car with hybridlap's torque table and a constant tyre radius."""

        def torque(self, n: float) -> float:  # n in 1/s
            w = max(2 * math.pi * float(n), idle)
            return float(np.interp(w, speed, torque)) if w <= rev * (1 + 1e-12) else 0.0

        def _Car__circumref_driven_tire(self, vel: float) -> float:  # noqa: N802
            return 2 * math.pi * r

    step = spec.get("corner_step")
    if step:  # a finer cornering-speed search than TUM's 0.2 m/s grid (--tum-corner-step)
        def fits(car: Any, v: float, kappa: float, mu: float) -> bool:
            """TUM's own test: lateral potential left on both axles, drive beats drag."""
            a_y = v * v * kappa
            fyf, fyr = car.calc_lat_forces(a_y=a_y)
            p = car.tire_force_pots(vel=v, a_x=0.0, a_y=a_y, mu=mu)
            pyf, pyr = p[1] + p[4], p[7] + p[10]
            if not (abs(fyf) < pyf and abs(fyr) < pyr):
                return False
            fx = car.calc_f_x_pot(f_x_pot_fl=p[0], f_x_pot_fr=p[3], f_x_pot_rl=p[6],
                                  f_x_pot_rr=p[9], f_y_pot_f=pyf, f_y_pot_r=pyr, f_y_f=fyf,
                                  f_y_r=fyr, force_use_all_wheels=False,
                                  limit_braking_weak_side=None)
            return fx >= car.air_res(vel=v, drs=False) + car.roll_res(
                f_z_tot=p[2] + p[5] + p[8] + p[11])

        def v_max_cornering(self: Any, kappa: float, mu: float,
                            vel_subtr_corner: float = 0.5) -> float:
            lo, hi = 1.0, 110.0  # TUM's search range (m/s)
            if fits(self, hi, kappa, mu):
                return hi - vel_subtr_corner
            while hi - lo > step:  # bisection: fits(lo), not fits(hi)
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if fits(self, mid, kappa, mu) else (lo, mid)
            return lo - vel_subtr_corner

        MatchedCar.v_max_cornering = v_max_cornering  # type: ignore[method-assign]

    track_opts = {"trackname": name, "flip_track": False, "mu_weather": 1.0,
                  "interp_stepsize_des": spec["ds"], "curv_filt_width": 10.0,
                  "use_drs1": False, "use_drs2": False, "use_pit": False}
    track = laptimesim.src.track.Track(pars_track=track_opts, parfilepath=str(trk_file),
                                       trackfilepath=spec["raceline"])
    carobj = MatchedCar(parfilepath=str(veh_file))
    driver_opts = {"vel_subtr_corner": 0.0, "vel_lim_glob": None, "yellow_s1": False,
                   "yellow_s2": False, "yellow_s3": False, "yellow_throttle": 1.0,
                   "initial_energy": 0.0, "em_strategy": "NONE", "use_recuperation": False,
                   "use_lift_coast": False, "lift_coast_dist": 0.0}
    driver = laptimesim.src.driver.Driver(carobj=carobj, pars_driver=driver_opts,
                                          trackobj=track, stepsize=track.stepsize)
    solver_opts = {"vehicle": veh_file.name, "series": "F1", "limit_braking_weak_side": None,
                   "v_start": spec["v_start"], "find_v_start": True, "max_no_em_iters": 1,
                   "es_diff_max": 1.0}
    debug = {"use_plot": False, "use_debug_plots": False, "use_plot_comparison_tph": False,
             "use_print": False, "use_print_result": False}
    lap = laptimesim.src.lap.Lap(driverobj=driver, trackobj=track, pars_solver=solver_opts,
                                 debug_opts=debug)
    lap.simulate_lap()
    return {"lap_time_s": float(lap.t_cl[-1]), "s_m": track.dists_cl[:-1].tolist(),
            "kappa_1pm": np.asarray(track.kappa).tolist(), "length_m": float(track.dists_cl[-1]),
            "v_start_mps": float(lap.vel_cl[0]), "v_end_mps": float(lap.vel_cl[-1]),
            "v_mps": np.asarray(lap.vel_cl[:-1]).tolist()}


# ---------------------------------------------------------------------- hybridlap side
def matched_car(veh: Any) -> dict[str, Any]:
    """TUM parameters of an engine-only hybridlap vehicle (see the module docstring)."""
    import dataclasses

    import numpy as np

    from hybridlap import physics
    from hybridlap.params import G

    if veh.engine is None or veh.motor is not None:
        raise SystemExit(f"{veh.name}: the cross-check needs an engine-only car")
    e, gb, dl = veh.engine, veh.gearbox, veh.driveline
    fd, r = dl.final_drive, veh.tyre.radius
    ratios = np.asarray(gb.ratios) * gb.primary * fd  # crank / wheel speed
    # where the hard-cut envelope changes gear: TUM's n_shift (engine speed in that gear)
    hard = dataclasses.replace(veh, gearbox=dataclasses.replace(gb, shift_blend=1e-9))
    v = np.linspace(0.01, e.rev_limit * r / ratios[-1], 200001)
    gear = physics.gear_choice(v * fd, hard)[0]
    n_shift = []
    for k in range(1, len(ratios)):
        up = np.nonzero(gear > k)[0]
        v_up = v[up[0]] if up.size else e.rev_limit * r / ratios[k - 1]
        n_shift.append(min(v_up * ratios[k - 1] / r, e.rev_limit) * 60 / (2 * math.pi))
    n_shift.append(e.rev_limit * 60 / (2 * math.pi))
    return {"mass": veh.mass, "crr": veh.tyre.rolling_resistance, "cd_a": veh.aero.cd_a,
            "cl_a": veh.aero.cl_a, "rho": veh.aero.air_density, "g": G,
            "mu_x": veh.tyre.mu_x, "mu_y": veh.tyre.mu_y, "r": r, "eta": dl.efficiency,
            "i_trans": (1.0 / ratios).tolist(), "n_shift_rpm": n_shift,
            "speed_rad_s": list(e.speed), "torque_nm": list(e.torque),
            "idle_rad_s": e.idle_speed, "rev_rad_s": e.rev_limit}


def hybridlap_lap(veh: Any, tum: dict[str, Any], blend_rpm: float, tmp: Path,
                  name: str) -> float:
    """hybridlap's QSS flying lap (s) on TUM's curvature with the given shift blend."""
    from hybridlap import load_track, qss

    table = tmp / f"{name}_kappa.csv"
    rows = [f"{s:.6f},{k:.9e}" for s, k in zip(tum["s_m"], tum["kappa_1pm"], strict=True)]
    table.write_text(f"# name: {name}\n# closed: true\n# length_m: {tum['length_m']:.6f}\n"
                     "s_m,kappa_1pm\n" + "\n".join(rows) + "\n")
    car = veh.with_({"gearbox.shift_blend_rpm": blend_rpm})
    res = qss.solve(car, load_track(table), start="flying")
    if not res.success:
        raise RuntimeError(f"{name}: hybridlap QSS failed: {res.message}")
    return float(res.lap_time)


def run_tum(args: argparse.Namespace, spec: dict[str, Any]) -> dict[str, Any]:
    """Run the TUM side in ``--tum-python`` (a subprocess) and return its result."""
    proc = subprocess.run([args.tum_python, os.path.abspath(__file__), "--worker"],
                          input=json.dumps(spec), capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"TUM run for {spec['track']} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    """Run the cross-check and print the table."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--tum", help="checkout of TUMFTM/laptime-simulation")
    p.add_argument("--tum-python", default=sys.executable,
                   help="interpreter with TUM's requirements (default: this one)")
    p.add_argument("--tracks", nargs="+", default=list(DEFAULT_TRACKS), metavar="NAME",
                   help="TUM raceline names (laptimesim/input/tracks/racelines/NAME.csv)")
    p.add_argument("--vehicle", default="fs_combustion", help="engine-only hybridlap car")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="vehicle override (hybridlap --set syntax); repeatable")
    p.add_argument("--no-motor", action="store_true",
                   help="drop the car's motor and battery (e.g. the paper car, engine only)")
    p.add_argument("--blend-rpm", nargs="+", type=float, default=[250.0], metavar="RPM",
                   help="gearbox.shift_blend_rpm values for hybridlap (default 250)")
    p.add_argument("--ds", type=float, default=5.0, help="TUM interp_stepsize_des (m)")
    p.add_argument("--tum-corner-step", type=float, default=None, metavar="M/S",
                   help="search TUM's cornering speed by bisection to this resolution "
                        "(m/s) instead of its own 0.2 m/s grid, which rounds it down "
                        "(a diagnostic: the rest of TUM's model is unchanged)")
    p.add_argument("--v-start", type=float, default=20.0,
                   help="TUM's first-run start speed (m/s); it then finds the flying one")
    p.add_argument("--json", default=None, metavar="FILE", help="also write rows as JSON")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        print(json.dumps(_tum_worker(json.loads(sys.stdin.read()))))
        return 0
    if not args.tum:
        p.error("--tum PATH (a checkout of TUMFTM/laptime-simulation) is required")
    from hybridlap import load_vehicle, vehicle_from_dict
    from hybridlap.options import parse_sets

    veh = load_vehicle(args.vehicle, overrides=parse_sets(args.set))
    if args.no_motor:
        data = veh.to_dict()
        data.pop("motor", None)
        data.pop("battery", None)
        veh = vehicle_from_dict(data, source=f"{args.vehicle} without motor")
    car = matched_car(veh)
    racelines = Path(args.tum) / "laptimesim" / "input" / "tracks" / "racelines"
    rows = []
    print(f"car {veh.name} (final drive {veh.driveline.final_drive:g}); TUM n_shift (rpm) "
          + ", ".join(f"{n:.0f}" for n in car["n_shift_rpm"]) + f"; TUM step {args.ds:g} m")
    head = "| track | length (m) | TUM (s) | " + " | ".join(
        f"hybridlap {b:g} rpm (s) | gap {b:g} rpm (%)" for b in args.blend_rpm) + " |"
    print(head)
    print("|" + "---|" * (3 + 2 * len(args.blend_rpm)))
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        for name in args.tracks:
            spec = {"tum": str(Path(args.tum).resolve()), "tmp": td, "track": name,
                    "raceline": str(racelines / f"{name}.csv"), "ds": args.ds,
                    "v_start": args.v_start, "car": car, "corner_step": args.tum_corner_step}
            tum = run_tum(args, spec)
            row: dict[str, Any] = {"track": name, "length_m": tum["length_m"],
                                   "tum_lap_s": tum["lap_time_s"], "hybridlap": {}}
            cells = [name, f"{tum['length_m']:.0f}", f"{tum['lap_time_s']:.3f}"]
            for b in args.blend_rpm:
                t = hybridlap_lap(veh, tum, b, tmp, name)
                gap = 100.0 * (t - tum["lap_time_s"]) / tum["lap_time_s"]
                row["hybridlap"][f"{b:g}"] = {"lap_s": t, "gap_pct": gap}
                cells += [f"{t:.3f}", f"{gap:+.3f}"]
            rows.append(row)
            print("| " + " | ".join(cells) + " |", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
