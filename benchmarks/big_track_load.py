"""Load time of a big point track in each point format (issue 17, item 3).

Writes an N-point closed centreline (0.25 m apart, or ``--spacing``) as TUM, FS, GPS and
GPX files in a temporary folder and loads each with ``load_track``; prints wall and CPU
seconds.

    OMP_NUM_THREADS=1 python benchmarks/big_track_load.py N [smoothing_m] [--spacing m] [--ds m]
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from hybridlap import load_track


def write_files(folder: Path, n: int, spacing: float) -> dict[str, Path]:
    """Write the same N-point loop, points ``spacing`` (m) apart, in the point formats."""
    th = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    r = 1.0 + 0.15 * np.sin(5 * th)
    x, y = r * np.cos(th), 0.7 * r * np.sin(th)
    lap = float(np.sum(np.hypot(np.diff(np.append(x, x[0])), np.diff(np.append(y, y[0])))))
    x, y = x * (spacing * n / lap), y * (spacing * n / lap)
    lat = 47.0 + np.degrees(y / 6_371_000.0)
    lon = 8.0 + np.degrees(x / (6_371_000.0 * math.cos(math.radians(47.0))))
    files = {"tum": folder / "big_tum.csv", "fs": folder / "big_fs.csv",
             "gps": folder / "big_gps.txt", "gpx": folder / "big.gpx"}
    files["tum"].write_text("# x_m,y_m,w_tr_right_m,w_tr_left_m\n" + "".join(
        f"{a:.4f},{b:.4f},1.5,1.5\n" for a, b in zip(x, y, strict=True)))
    files["fs"].write_text("x,y,right_width,left_width\n" + "".join(
        f"{a:.4f},{b:.4f},1.5,1.5\n" for a, b in zip(x, y, strict=True)))
    files["gps"].write_text("".join(f"{a:.9f}\t{b:.9f}\n" for a, b in zip(lon, lat, strict=True)))
    files["gpx"].write_text('<?xml version="1.0"?>\n<gpx version="1.1"><trk><trkseg>\n' + "".join(
        f'<trkpt lat="{b:.9f}" lon="{a:.9f}"></trkpt>\n' for a, b in zip(lon, lat, strict=True))
        + "</trkseg></trk></gpx>\n")
    return files


def main(argv: list[str] | None = None) -> None:
    """Print the load time of each format."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("n", type=int, help="points")
    ap.add_argument("smoothing", type=float, nargs="?", default=None,
                    help="smoothing (m RMS); default: each format's")
    ap.add_argument("--spacing", type=float, default=0.25, help="point spacing (m)")
    ap.add_argument("--ds", type=float, default=None, help="output spacing (m)")
    args = ap.parse_args(argv)
    load_track("norisring")  # a TUM file: the imports and first calls outside the timing
    with tempfile.TemporaryDirectory() as tmp:
        for fmt, path in write_files(Path(tmp), args.n, args.spacing).items():
            w0, c0 = time.perf_counter(), time.process_time()
            tr = load_track(path, ds=args.ds, smoothing=args.smoothing)
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            print(f"{fmt:4s} {args.n} points, {tr.length / 1000:.1f} km -> {tr.n} points, "
                  f"smoothing {tr.meta['smoothing_m']:g} m: {wall:.2f} s wall, {cpu:.2f} s CPU",
                  flush=True)


if __name__ == "__main__":
    main()
