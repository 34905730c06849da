"""The ``hybridlap`` command line.

Subcommands
-----------
``qss``
    One quasi-steady-state lap: ``hybridlap qss --vehicle paper --track paper_800m``.
``track``
    ``track list`` (bundled circuits) and ``track info TRACK`` (figures, and the effect
    of curvature smoothing on the minimum radius and on the QSS lap time).
``vehicle``
    ``vehicle list`` and ``vehicle show NAME|PATH [--set k=v]``.
``ocp``
    The minimum-time optimal-control lap (:mod:`hybridlap.cli.ocp`).
``batch``
    A batch job by file or bundled name (:mod:`hybridlap.engine.runner`).
``gear-opt``, ``validate``, ``energy``, ``servo``
    The studies (``main(argv)`` of :mod:`hybridlap.studies`' packages).

Bad input (a vehicle or track file, an option) prints one line
``hybridlap: error: <message>`` to stderr and exits with status 2; a lap the solver
cannot complete exits with status 1.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from hybridlap.errors import InputError
from hybridlap.options import Parser as _Parser
from hybridlap.options import (
    UsageError as _UsageError,
)
from hybridlap.options import (
    add_car_options,
    add_force,
    add_output_options,
    add_track_options,
    jsonable,
    nonneg_number,
    parse_sets,
    positive_number,
    prepare_out,
)
from hybridlap.smoothing import OPTION_HELP as SMOOTHING_HELP
from hybridlap.smoothing import parse_option

PROG = "hybridlap"

#: subcommands handed to another module's ``main(argv)``: name -> (module, help)
FORWARDED: dict[str, tuple[str, str]] = {
    "ocp": ("hybridlap.cli.ocp", "minimum-time optimal control lap (see 'hybridlap ocp --help')"),
    "batch": ("hybridlap.engine.runner",
              "run a batch job, by file or bundled name (see 'hybridlap batch --help')"),
    "gear-opt": ("hybridlap.studies.gear_opt.app", "the paper's gear-ratio study"),
    "validate": ("hybridlap.studies.validate.app", "the validation report"),
    "energy": ("hybridlap.studies.energy.app", "lap time against an energy budget"),
    "servo": ("hybridlap.studies.servo.app", "the paper's servo in closed loop"),
    "view": ("hybridlap.view.cli", "interactive HTML page of runs: speed, delta, rpm, map, "
             "GGV (see 'hybridlap view --help')"),
}


def _track_record(track: Any) -> dict[str, Any]:
    """Return what ``run.json`` keeps of a track: name, source, length, points, format."""
    meta = {k: v for k, v in getattr(track, "meta", {}).items()
            if isinstance(v, str | int | float | bool)}
    return {"name": track.name, "length_m": float(track.length), "points": int(track.n),
            "closed": bool(track.closed), "meta": meta}


def _default_start(track: Any) -> str:
    return "flying" if track.closed else "standing"


def _load_track(name: str, ds: float | None = None, smoothing: Any = None) -> Any:
    from hybridlap import load_track

    return load_track(name, ds=ds, smoothing=smoothing)


# ---------------------------------------------------------------------------------
# qss
# ---------------------------------------------------------------------------------
def qss_summary(result: Any) -> dict[str, Any]:
    """Return the JSON summary of a QSS lap (``hybridlap qss --json``).

    Parameters
    ----------
    result : LapResult
        The lap.

    Returns
    -------
    dict
        ``result.summary()`` with at least ``solver``, ``success``, ``lap_time_s`` (s),
        ``n_points``, ``top_speed_mps``, ``min_speed_mps`` (m/s), ``final_drive`` and
        ``motor_ratio`` (-). Non-finite numbers are None.
    """
    out = dict(result.summary())
    ok = bool(result.success)
    out.setdefault("solver", result.solver)
    out["success"] = ok
    out["lap_time_s"] = float(result.lap_time) if ok else None
    out.setdefault("n_points", int(len(result.channels.get("s", []))))
    out["top_speed_mps"] = float(result.top_speed) if ok else None
    out["min_speed_mps"] = float(result.min_speed) if ok else None
    for k in ("final_drive", "motor_ratio"):
        out[k] = float(result.params[k]) if k in result.params else None
    return jsonable(out)


def _speed_plot(result: Any, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4))
    try:
        ax.plot(result.channels["s"], result.channels["v"], lw=1.2, label="speed")
        vtop = result.stats.get("vtop_mps")
        if isinstance(vtop, float) and math.isfinite(vtop):
            ax.axhline(vtop, color="0.5", ls="--", lw=0.8,
                       label=f"straight-line top speed {vtop:.2f} m/s")
        ax.legend(loc="lower right", fontsize="small")
        ax.set_xlabel("distance s (m)")
        ax.set_ylabel("speed v (m/s)")
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        fig.tight_layout()
        fig.savefig(path, dpi=120)
    finally:
        plt.close(fig)


def _write_out(result: Any, summary: dict[str, Any], out: Path, title: str,
               track: Any = None) -> list[Path]:
    from hybridlap.result import channels_frame

    try:
        out.mkdir(parents=True, exist_ok=True)
        paths = [out / "channels.csv", out / "speed.png", out / "summary.json"]
        frame = channels_frame(result)
        frame.to_csv(paths[0], index=False)
        if result.success and len(result.channels.get("s", [])):
            _speed_plot(result, paths[1], title)
        else:
            paths.pop(1)
        if track is not None and result.success and "x" in result.channels:
            from hybridlap.plots import track_map

            paths.insert(-1, track_map(result, track, out / "track_map.png"))
        body = dict(summary, column_units=dict(frame.attrs["units"]))
        paths[-1].write_text(json.dumps(body, indent=2, allow_nan=False) + "\n",
                             encoding="utf-8")
    except OSError as exc:
        raise InputError(f"cannot write output: {exc.strerror or exc}", str(out),
                         "--out") from None
    return paths


def cmd_qss(args: argparse.Namespace) -> int:
    """Run one QSS lap and print (or write) the result."""
    from hybridlap import load_vehicle, qss

    veh = load_vehicle(args.vehicle, overrides=parse_sets(args.set))
    smoothing = parse_option(args.smoothing, "--smoothing", None)
    track = _load_track(args.track, ds=args.ds, smoothing=smoothing)
    start = args.start or _default_start(track)
    if args.out is not None:
        prepare_out(args.out, args.force)
    result = qss.solve(veh, track, start=start, v0=args.v0)
    summary = qss_summary(result)
    summary.setdefault("start", start)
    if args.out is not None:
        title = f"{veh.name} on {track.name}: " + (
            f"{result.lap_time:.3f} s" if result.success else "failed")
        from hybridlap.provenance import write_run_json  # only with --out

        written = _write_out(result, summary, Path(args.out), title, track)
        written.append(write_run_json(args.out, "hybridlap qss", args, {"vehicle": veh},
                                      {"track": _track_record(track)}))
    else:
        written = []
    if args.json:
        print(json.dumps(summary, allow_nan=False))
    else:
        _print_qss(summary, track, start)
        for p in written:
            print(f"wrote {p}")
    if not result.success:
        print(f"{PROG}: qss failed: {result.status}: {result.message}", file=sys.stderr)
        return 1
    return 0


def _print_qss(s: dict[str, Any], track: Any, start: str) -> None:
    def num(v: Any, fmt: str) -> str:
        return "n/a" if v is None else format(v, fmt)

    print(f"vehicle       {s.get('vehicle', '')}")
    print(f"track         {track.name} ({track.length:.1f} m, "
          f"{'closed' if track.closed else 'open'}, {track.n} points)")
    print(f"start         {start}")
    print(f"gearing       final drive {s['final_drive']:g}, motor ratio {s['motor_ratio']:g}")
    print(f"lap time      {num(s['lap_time_s'], '.3f')}" + (" s" if s["lap_time_s"] else ""))
    print(f"speed         {num(s['min_speed_mps'], '.2f')} to "
          f"{num(s['top_speed_mps'], '.2f')} m/s")
    print(f"status        {s['status']}: {s['message']}")


# ---------------------------------------------------------------------------------
# track
# ---------------------------------------------------------------------------------
def cmd_track_list(args: argparse.Namespace) -> int:
    """List the bundled circuits with their length and whether they are closed."""
    from hybridlap import bundled_tracks

    names = bundled_tracks()
    if not names:
        print("no bundled circuits")
        return 0
    width = max(len(n) for n in names)
    print(f"{'name':<{width}}  {'length (m)':>10}  closed  file")
    for name, path in names.items():
        try:
            tr = _load_track(name)
            length, closed = f"{tr.length:10.1f}", "yes" if tr.closed else "no"
        except InputError as exc:  # a broken bundled file must not hide the others
            length, closed = f"{'error':>10}", str(exc)
        print(f"{name:<{width}}  {length}  {closed:<6}  {Path(path).name}")
    return 0


def _lap_time(track: Any) -> tuple[float, str]:
    from hybridlap import load_vehicle, qss

    res = qss.solve(load_vehicle("paper"), track, start=_default_start(track))
    return (res.lap_time if res.success else math.nan), res.status


def smoothing_effect(name: str, ds: float | None = None,
                     smoothing: float | str | None = None) -> dict[str, Any]:
    """Measure how curvature smoothing changes a track's minimum radius and lap time.

    Parameters
    ----------
    name : str
        Bundled track name or path.
    ds : float, optional
        Spacing (m) passed to the loader.
    smoothing : float or str, optional
        An extra smoothing (m, RMS lateral deviation) to compare, besides none and the
        loader's default (``"auto"``).

    Returns
    -------
    dict
        ``applies`` (False for formats that carry curvature directly), ``default_m``
        (the RMS shift the default smoothing gave, m), ``default`` (what it chose, text),
        and ``rows``: a list of dicts with ``smoothing_m``, ``min_radius_m`` (m),
        ``lap_time_s`` (s, the paper car's QSS lap, NaN if it fails) and
        ``change_pct`` (% against the default).
    """
    base = _load_track(name, ds=ds)
    if "smoothing_m" not in base.meta:
        return {"applies": False, "default_m": None, "default": None, "rows": []}
    default = float(base.meta["smoothing_m"])
    levels: list[tuple[str, float | None]] = [("none", 0.0), ("default", None)]
    if (isinstance(smoothing, int | float) and not math.isclose(smoothing, default)
            and smoothing != 0):
        levels.append(("given", smoothing))
    rows = []
    for label, sm in levels:
        tr = base if sm is None else _load_track(name, ds=ds, smoothing=sm)
        t, status = _lap_time(tr)
        rows.append({"label": label, "smoothing_m": default if sm is None else sm,
                     "min_radius_m": tr.info()["min_radius_m"], "lap_time_s": t,
                     "status": status})
    t_def = rows[1]["lap_time_s"]
    for r in rows:
        r["change_pct"] = 100.0 * (r["lap_time_s"] - t_def) / t_def if t_def > 0 else math.nan
    return {"applies": True, "default_m": default, "default": base.meta.get("smoothing_choice"),
            "rows": rows}


def cmd_track_info(args: argparse.Namespace) -> int:
    """Print a track's figures and the effect of curvature smoothing."""
    smoothing = parse_option(args.smoothing, "--smoothing", None)
    track = _load_track(args.track, ds=args.ds, smoothing=smoothing)
    info = track.info()
    lines = [
        ("name", info["name"], ""),
        ("source", info.get("source") or "-", ""),
        ("closed", "yes" if info["closed"] else "no", ""),
        ("length", f"{info['length_m']:.2f}", "m"),
        ("closure gap", f"{info['closure_gap_m']:.3f}", "m (input, before closing)"),
        ("min radius", f"{info['min_radius_m']:.2f}", "m"),
        ("width", f"{info['width_min_m']:.2f} to {info['width_max_m']:.2f}", "m (edge to edge)"),
        ("points", f"{info['points']}", ""),
        ("spacing", f"{info['spacing_m']:.3f}", "m (mean)"),
    ]
    known = {"name", "source", "closed", "length_m", "closure_gap_m", "min_radius_m",
             "width_min_m", "width_max_m", "points", "spacing_m"}
    for k, v in info.items():
        if k not in known and isinstance(v, int | float | str | bool):
            label, _, unit = k.rpartition("_")
            if unit not in ("m", "deg", "s", "mps", "m3", "1pm") or not label:
                label, unit = k, ""
            lines.append((label.replace("_", " "),
                          f"{v:g}" if isinstance(v, float) else str(v), unit))
    for label, value, unit in lines:
        print(f"{label:<22}{value} {unit}".rstrip())
    eff = smoothing_effect(args.track, ds=args.ds, smoothing=smoothing)
    print()
    if not eff["applies"]:
        fmt = track.meta.get("format", "this")
        print(f"curvature smoothing: not applicable (the {fmt} format gives curvature "
              "directly)")
        return 0
    print(f"curvature smoothing (default: {eff['default']}); QSS lap of the 'paper' car:")
    print(f"  {'smoothing (m)':>13}  {'min radius (m)':>14}  {'lap time (s)':>12}  "
          f"{'change (%)':>10}")
    for r in eff["rows"]:
        t = "failed" if not math.isfinite(r["lap_time_s"]) else f"{r['lap_time_s']:.3f}"
        pct = "n/a" if not math.isfinite(r["change_pct"]) else f"{r['change_pct']:+.2f}"
        print(f"  {r['smoothing_m']:>13g}  {r['min_radius_m']:>14.2f}  {t:>12}  {pct:>10}"
              f"  ({r['label']})")
    return 0


def cmd_track_plot(args: argparse.Namespace) -> int:
    """Draw a track coloured by the QSS speed of a car (default the bundled ``paper``)."""
    from hybridlap import load_vehicle, qss
    from hybridlap.plots import track_map

    track = _load_track(args.track, ds=args.ds)
    veh = load_vehicle(args.vehicle, overrides=parse_sets(args.set))
    start = _default_start(track)
    result = qss.solve(veh, track, start=start)
    if not result.success:
        print(f"{PROG}: the lap failed ({result.status}: {result.message}); no map drawn",
              file=sys.stderr)
        return 1
    out = Path(args.out if args.out is not None else f"{track.name}_track_map.png")
    try:
        if out.parent != Path(""):
            out.parent.mkdir(parents=True, exist_ok=True)
        track_map(result, track, out)
    except OSError as exc:
        raise InputError(f"cannot write the map: {exc.strerror or exc}", str(out),
                         "--out") from None
    print(f"{out}: {track.name} coloured by the speed of {veh.name} ({start} lap "
          f"{result.lap_time:.3f} s)")
    return 0


# ---------------------------------------------------------------------------------
# vehicle
# ---------------------------------------------------------------------------------
_FILE_UNITS = {"rpm": "rpm", "wh": "Wh", "deg": "deg", "s": "deg/s"}


def _file_unit(f: dataclasses.Field) -> str:
    md = f.metadata
    if md.get("scale", 1.0) == 1.0:
        return md.get("unit", "")
    suffix = (md.get("toml") or f.name).rsplit("_", 1)[-1]
    return _FILE_UNITS.get(suffix, suffix)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, float):
        return format(v, ".12g")  # hide unit-conversion round-off (rpm, Wh, deg)
    return str(v)


def vehicle_toml(veh: Any) -> str:
    """Return a vehicle's resolved parameters as commented TOML (file units).

    The text loads back with :func:`hybridlap.load_vehicle` to the same vehicle; each
    key's comment gives its unit and meaning from the field metadata.
    """
    from hybridlap.params import Vehicle

    data = veh.to_dict()

    def block(cls: type, d: dict[str, Any]) -> list[str]:
        lines = []
        for f in dataclasses.fields(cls):
            if f.metadata.get("section") is not None:
                continue
            key = f.metadata.get("toml") or f.name
            if key not in d:
                lines.append(f"# {key}: not set ({f.metadata.get('desc', '')})")
                continue
            unit = _file_unit(f)
            lines.append(f"{key} = {_toml_value(d[key])}  # {unit}: {f.metadata.get('desc')}")
        return lines

    out = block(Vehicle, data)
    for f in dataclasses.fields(Vehicle):
        sub = f.metadata.get("section")
        if sub is None:
            continue
        out.append("")
        if f.name not in data:
            out.append(f"# [{f.name}]: absent")
            continue
        out.append(f"[{f.name}]")
        out.extend(block(sub, data[f.name]))
    return "\n".join(out) + "\n"


def cmd_vehicle_list(args: argparse.Namespace) -> int:
    """List the bundled vehicles with mass and power sources."""
    from hybridlap import bundled_vehicles, load_vehicle

    names = bundled_vehicles()
    width = max((len(n) for n in names), default=4)
    print(f"{'name':<{width}}  {'mass (kg)':>9}  power sources")
    for name in names:
        try:
            v = load_vehicle(name)
            src = " + ".join(p for p, x in (("engine", v.engine), ("motor", v.motor))
                             if x is not None)
            print(f"{name:<{width}}  {v.mass:9.1f}  {src}")
        except InputError as exc:
            print(f"{name:<{width}}  {'error':>9}  {exc}")
    return 0


def cmd_vehicle_show(args: argparse.Namespace) -> int:
    """Print a vehicle's resolved parameters (TOML with units)."""
    from hybridlap import load_vehicle

    veh = load_vehicle(args.vehicle, overrides=parse_sets(args.set))
    sys.stdout.write(vehicle_toml(veh))
    return 0


def cmd_cache(args: argparse.Namespace) -> int:
    """Show or clear the disk cache of engine tables and fitted tracks."""
    from hybridlap import diskcache

    base = diskcache.root()
    if base is None:
        print("the disk cache is off (HYBRIDLAP_CACHE_DIR is empty)")
        return 0
    if args.cache_command == "clear":
        n, size = diskcache.clear()
        print(f"removed {n} files ({size / 1e6:.2f} MB) from {base}")
        return 0
    use = diskcache.usage()
    print(f"disk cache {base}")
    for kind, (n, size) in sorted(use.items()):
        print(f"  {kind:<14} {n:5d} files  {size / 1e6:8.2f} MB")
    if not use:
        print("  (empty)")
    return 0


# ---------------------------------------------------------------------------------
# forwarded subcommands
# ---------------------------------------------------------------------------------
def _forward(command: str, argv: list[str]) -> int:
    module, _ = FORWARDED[command]
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name and module.startswith(exc.name):
            raise InputError(f"the '{command}' command is not available in this "
                             f"installation (module {module} is missing)") from None
        raise
    entry: Callable[[list[str]], Any] | None = getattr(mod, "main", None)
    if entry is None:
        raise InputError(f"the '{command}' command is not available "
                         f"({module} has no main(argv))")
    # the study names itself as called (its errors, --help and run.json's command)
    own = getattr(mod, "PROG", None)
    named = isinstance(own, str) and own.startswith("python -m ")  # the studies
    if named:
        mod.PROG = f"hybridlap {command}"
    try:
        rc = entry(argv)
    except SystemExit as exc:  # a study's argparse --help / --version
        rc = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    finally:
        if named:
            mod.PROG = own
    return 0 if rc is None else int(rc)



# ---------------------------------------------------------------------------------
# parser and entry point
# ---------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    """Build the ``hybridlap`` argument parser."""
    from hybridlap import __version__

    p = _Parser(prog=PROG, description="Minimum-lap-time toolkit for small hybrid race cars.")
    p.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)

    q = sub.add_parser("qss", help="one quasi-steady-state lap",
                       description="Simulate one lap by the quasi-steady-state method.")
    add_car_options(q)
    add_track_options(q)
    q.add_argument("--start", choices=("flying", "standing", "paper"), default=None,
                   help="flying lap (default on closed tracks), standing start (default "
                        "on open ones) or the paper's 1st-gear 3,500 rpm start")
    q.add_argument("--v0", type=nonneg_number, default=None, metavar="M_S",
                   help="start speed (m/s) of an open lap")
    add_output_options(q, out_help="write channels.csv, speed.png, track_map.png, "
                                   "summary.json and run.json to DIR")
    add_force(q)
    q.set_defaults(func=cmd_qss)

    t = sub.add_parser("track", help="bundled circuits and track figures")
    tsub = t.add_subparsers(dest="track_command", metavar="ACTION", required=True)
    tl = tsub.add_parser("list", help="list the bundled circuits")
    tl.set_defaults(func=cmd_track_list)
    tp = tsub.add_parser("plot", help="the track coloured by a car's QSS speed (PNG)")
    tp.add_argument("track", metavar="TRACK", help="bundled circuit name or track file")
    add_car_options(tp, required=False, default="paper")
    tp.add_argument("--ds", type=positive_number, default=None, metavar="M",
                    help="resample the track to this spacing (m)")
    tp.add_argument("--out", default=None, metavar="FILE",
                    help="the image file (default TRACK_track_map.png here)")
    tp.set_defaults(func=cmd_track_plot)
    ti = tsub.add_parser("info", help="a track's figures and the effect of smoothing")
    ti.add_argument("track", metavar="TRACK", help="bundled circuit name or track file")
    ti.add_argument("--ds", type=positive_number, default=None, metavar="M",
                    help="spacing (m)")
    ti.add_argument("--smoothing", default=None, metavar="M|auto", help=SMOOTHING_HELP)
    ti.set_defaults(func=cmd_track_info)

    v = sub.add_parser("vehicle", help="bundled vehicles and their parameters")
    vsub = v.add_subparsers(dest="vehicle_command", metavar="ACTION", required=True)
    vl = vsub.add_parser("list", help="list the bundled vehicles")
    vl.set_defaults(func=cmd_vehicle_list)
    vs = vsub.add_parser("show", help="print the resolved parameters with units")
    vs.add_argument("vehicle", metavar="NAME|PATH", help="bundled vehicle name or TOML file")
    vs.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a parameter by dotted path; repeatable")
    vs.set_defaults(func=cmd_vehicle_show)

    c = sub.add_parser("cache", help="the disk cache of engine tables and fitted tracks")
    csub = c.add_subparsers(dest="cache_command", metavar="ACTION", required=True)
    csub.add_parser("info", help="where it is, and its files and size by kind")
    csub.add_parser("clear", help="remove its entries (they are rebuilt when needed)")
    c.set_defaults(func=cmd_cache)

    for name, (_, help_text) in FORWARDED.items():
        f = sub.add_parser(name, help=help_text, add_help=False)
        f.add_argument("args", nargs=argparse.REMAINDER)
    return p


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``hybridlap`` command line.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name; default ``sys.argv[1:]``.

    Returns
    -------
    int
        0 on success, 1 if the solver failed, 2 for bad input.
    """
    args_list = list(sys.argv[1:] if argv is None else argv)
    try:
        if args_list and args_list[0] in FORWARDED:
            return _forward(args_list[0], args_list[1:])
        parser = build_parser()
        try:
            args = parser.parse_args(args_list)
        except SystemExit as exc:  # --help / --version
            return int(exc.code or 0) if not isinstance(exc.code, str) else 2
        return int(args.func(args))
    except (InputError, _UsageError) as exc:
        print(f"{PROG}: error: {_one_line(str(exc))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `hybridlap track info X | head`
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError):  # pragma: no cover - stdout not a real file
            pass
        return 141


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
