"""hybridlap's axle model against TUM laptime-simulation (load transfer, RWD and AWD).

Usage::

    python benchmarks/tum_loadtransfer.py /tmp/tumls [--tum-python /tmp/tumls/.venv/bin/python]
        [--tracks Catalunya Monza Spielberg] [--step 1.0] [--cog 0.30] [--drives RWD AWD]
        [--cache DIR]

``--cache DIR`` keeps TUM's laps (lap time, curvature, speed profile) as JSON in ``DIR`` and
reuses them: a TUM lap takes minutes, hybridlap's seconds, and TUM's does not depend on
hybridlap. ``benchmarks/tum_scheme.py`` reads that cache.

The TUM repository (a clone of TUMFTM/laptime-simulation) runs in its own interpreter
(``--tum-python``, default ``<path>/.venv/bin/python``): a small driver, written to a
temporary file, builds TUM's Track from its raceline, an electric car from the parameters
below, runs its forward/backward-plus solver, and prints the lap time and TUM's own
curvature. hybridlap then runs its QSS on that curvature table (``s_m, kappa_1pm``), so
both see identical geometry. No TUM code is copied here.

The car is chosen so the two models are the same physics (see docs/load_transfer.md):
one gear, ``e_i = 1`` (no rotating-mass factor), a torque limit high enough that the drive
is power-limited (TUM's tyre radius changes with speed, which cancels in ``P / v``),
equal tyres front and rear, no load sensitivity, ``vel_subtr_corner = 0``, no speed limit,
no DRS, track friction 1.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

import hybridlap
from hybridlap import Track, qss

M, LF, LR, TW = 800.0, 1.6, 1.4, 1.5
CWA, CZA_F, CZA_R, RHO, FROLL = 1.2, 1.2, 1.6, 1.18, 0.02
MU_X, MU_Y, POWER, ETA = 1.5, 1.6, 250e3, 0.96
I_TRANS = 0.1  # wheel revs per motor rev

_DRIVER = r'''
import json, math, sys, configparser, types
sys.path.insert(0, sys.argv[1])
# trajectory_planning_helpers imports quadprog for a function TUM's lap simulation does
# not call; its wheel may not load on this interpreter
sys.modules.setdefault("quadprog", types.ModuleType("quadprog"))
import numpy as np
import laptimesim
opts = json.loads(sys.argv[2])
veh = opts["veh"]
ini = opts["ini"]
with open(ini, "w") as fh:
    fh.write("[VEH_PARS]\nveh_pars=" + json.dumps(veh) + "\n")
track_opts = {"trackname": opts["track"], "flip_track": False, "mu_weather": 1.0,
              "interp_stepsize_des": opts["step"], "curv_filt_width": 10.0, "use_drs1": False,
              "use_drs2": False, "use_pit": False}
import os
repo = sys.argv[1]
track = laptimesim.src.track.Track(
    pars_track=track_opts,
    parfilepath=os.path.join(repo, "laptimesim", "input", "tracks", "track_pars.ini"),
    trackfilepath=os.path.join(repo, "laptimesim", "input", "tracks", "racelines",
                               opts["track"] + ".csv"),
    vel_lim_glob=np.inf, yellow_s1=False, yellow_s2=False, yellow_s3=False)
track.mu[:] = 1.0  # track friction 1 (the tyres carry mu)
car = laptimesim.src.car_electric.CarElectric(parfilepath=ini)
driver_opts = {"vel_subtr_corner": 0.0, "vel_lim_glob": None, "yellow_s1": False,
               "yellow_s2": False, "yellow_s3": False, "yellow_throttle": 0.3,
               "initial_energy": 1e12, "em_strategy": "FCFB", "use_recuperation": False,
               "use_lift_coast": False, "lift_coast_dist": 10.0}
driver = laptimesim.src.driver.Driver(carobj=car, pars_driver=driver_opts, trackobj=track,
                                      stepsize=track.stepsize)
solver_opts = {"vehicle": ini, "series": "FE", "limit_braking_weak_side": None,
               "v_start": 30.0, "find_v_start": True, "max_no_em_iters": 5,
               "es_diff_max": 1.0}
debug = {"use_plot": False, "use_debug_plots": False, "use_plot_comparison_tph": False,
         "use_print": False, "use_print_result": False}
lap = laptimesim.src.lap.Lap(driverobj=driver, trackobj=track, pars_solver=solver_opts,
                             debug_opts=debug)
lap.simulate_lap()
print(json.dumps({"lap_time": float(lap.t_cl[-1]), "stepsize": float(track.stepsize),
                  "kappa": [float(k) for k in track.kappa],
                  "vel": [float(v) for v in lap.vel_cl],
                  "length": float(track.dists_cl[-1])}))
'''


def tum_vehicle(cog: float, topology: str) -> dict:
    """TUM's electric-car parameters for the shared test car."""
    tyre = {"circ_ref": 2.0, "fz_0": 3000.0, "mux": MU_X, "muy": MU_Y, "dmux_dfz": 0.0,
            "dmuy_dfz": 0.0}
    return {"powertrain_type": "electric",
            "general": {"lf": LF, "lr": LR, "h_cog": cog, "sf": TW, "sr": TW, "m": M,
                        "f_roll": FROLL, "c_w_a": CWA, "c_z_a_f": CZA_F, "c_z_a_r": CZA_R,
                        "g": 9.81, "rho_air": RHO, "drs_factor": 0.0},
            "engine": {"topology": topology, "pow_e_motor": POWER, "eta_e_motor": 0.9,
                       "eta_e_motor_re": 0.9, "torque_e_motor_max": 1e5},
            "gearbox": {"i_trans": [I_TRANS], "n_shift": [1e9], "e_i": [1.0], "eta_g": ETA},
            "tires": {"f": dict(tyre), "r": dict(tyre), "tire_model_exp": 2.0}}


def hybridlap_vehicle(cog: float, topology: str) -> hybridlap.Vehicle:
    """The same car in hybridlap: an EV whose drive is ``eta P / v`` (no torque limit)."""
    return hybridlap.vehicle_from_dict({
        "name": f"tum-ev-{topology.lower()}", "mass": M,
        "aero": {"cd_a": CWA, "cl_a": CZA_F + CZA_R, "air_density": RHO,
                 "front_share": CZA_F / (CZA_F + CZA_R)},
        "tyre": {"radius": 0.3, "mu_x": MU_X, "mu_y": MU_Y, "rolling_resistance": FROLL},
        # no-load speed above the top speed's (about 2,300 rpm at r = 0.3 m), not far above:
        # the QSS kernel tabulates the envelope up to it on 8,000 steps
        "motor": {"peak_torque": 1e5, "peak_power": POWER, "no_load_speed_rpm": 5000.0,
                  "rated_voltage": 1.0, "voltage": 1.0, "fade": 1e-6, "efficiency": 1.0},
        "driveline": {"final_drive": 1.0, "motor_ratio": 1.0, "efficiency": ETA,
                      "regen": False, "driven_axle": "rear" if topology == "RWD" else "all"},
        "chassis": {"lf": LF, "lr": LR, "cog_height": cog, "track_width": TW},
    }, source="TUM cross-check car")


def run_tum(tum: Path, python: str, track: str, step: float, cog: float,
            topology: str, cache: Path | None = None) -> dict:
    """Run TUM's solver in its own interpreter; return its lap time, curvature and speeds.

    With ``cache`` (a folder), the result is kept there as JSON (keyed by TUM's commit,
    track, step, cog height and drive) and reused: TUM's lap does not depend on hybridlap.
    """
    key = None
    if cache is not None:
        rev = subprocess.run(["git", "-C", str(tum), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True).stdout.strip() or "unknown"
        key = cache / f"tum-{rev}-{track}-{step:g}-{cog:g}-{topology}.json"
        if key.exists():
            return json.loads(key.read_text())
    with tempfile.TemporaryDirectory() as tmp:
        drv = Path(tmp) / "driver.py"
        drv.write_text(_DRIVER)
        opts = {"veh": tum_vehicle(cog, topology), "ini": str(Path(tmp) / "car.ini"),
                "track": track, "step": step}
        out = subprocess.run([python, str(drv), str(tum), json.dumps(opts)],
                             capture_output=True, text=True, cwd=tmp)
        if out.returncode != 0:
            raise RuntimeError(f"TUM failed on {track}: {out.stderr.strip()[-2000:]}")
    res = json.loads(out.stdout.strip().splitlines()[-1])
    if key is not None:
        key.parent.mkdir(parents=True, exist_ok=True)
        key.write_text(json.dumps(res))
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("tum", type=Path, help="path of a TUMFTM/laptime-simulation clone")
    ap.add_argument("--tum-python", default=None, help="TUM's interpreter")
    ap.add_argument("--tracks", nargs="+", default=["Catalunya", "Monza", "Spielberg"])
    ap.add_argument("--step", type=float, default=1.0, help="TUM's step (m)")
    ap.add_argument("--cog", type=float, default=0.30, help="cog height (m)")
    ap.add_argument("--drives", nargs="+", default=["RWD", "AWD"], choices=["RWD", "AWD"])
    ap.add_argument("--cache", type=Path, default=None,
                    help="folder keeping TUM's laps (reused on the next run)")
    a = ap.parse_args(argv)
    python = a.tum_python or str(a.tum / ".venv" / "bin" / "python")
    print("| track | drive | TUM (s) | hybridlap QSS (s) | difference |")
    print("|---|---|---|---|---|")
    for name in a.tracks:
        for topo in a.drives:
            t = run_tum(a.tum, python, name, a.step, a.cog, topo, a.cache)
            kappa = np.asarray(t["kappa"])
            s = np.arange(kappa.size) * t["stepsize"]
            tr = Track.from_curvature(s, kappa, 5.0, 5.0, closed=True, name=name,
                                      length=t["length"])
            res = qss.solve(hybridlap_vehicle(a.cog, topo), tr)
            d = res.lap_time / t["lap_time"] - 1 if res.success else math.nan
            print(f"| {name} | {topo} | {t['lap_time']:.3f} | {res.lap_time:.3f} | "
                  f"{100 * d:+.3f} % |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
