"""Track smoothing, measured: what ``smoothing="auto"`` keeps and removes.

    python benchmarks/smoothing_check.py [--seeds 3]

Two tables (markdown), with the paper car at a corner-limited gearing (final drive 2,
motor reduction 1):

1. an exactly sampled ellipse (a = 60 m, b = 25 m, 1,200 points, exact minimum radius
   b^2/a = 10.42 m) written as a TUM file, clean and with 5 cm Gaussian noise per
   coordinate (seeded), loaded with ``smoothing`` 0, 0.10 m (the old fixed default) and
   ``"auto"``: minimum radius and QSS lap against the clean unsmoothed lap;
2. the bundled point-format circuits: ``"auto"``'s noise estimate, weight, shift and lap
   against 0 and the old defaults (0.10 m; 0.5 m for GPS).
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

A, B, N = 60.0, 25.0, 1200
OLD_DEFAULT = {"tum": 0.10, "fs": 0.10, "gps": 0.5, "gpx": 0.5}
BUNDLED = ("norisring", "brands_hatch", "fsds_competition_1", "toijala_lonlat")


def _write_tum(path: Path, x: np.ndarray, y: np.ndarray) -> Path:
    rows = [f"{a:.6f},{b:.6f},3.0,3.0" for a, b in zip(x, y, strict=True)]
    path.write_text("# x_m,y_m,w_tr_right_m,w_tr_left_m\n" + "\n".join(rows) + "\n")
    return path


def main(argv: list[str] | None = None) -> int:
    """Print the two tables."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, default=3, help="noise seeds for the noisy ellipse")
    args = p.parse_args(argv)
    from hybridlap import InputError, load_track, load_vehicle, qss

    car = load_vehicle("paper").with_({"driveline.final_drive": 2.0,
                                       "driveline.motor_ratio": 1.0})

    def run(path: str | Path, sm: float | str) -> tuple[float, float, dict]:
        tr = load_track(path, smoothing=sm)
        res = qss.solve(car, tr, start="flying")
        return 1.0 / float(np.max(np.abs(tr.kappa))), float(res.lap_time), tr.meta

    t = np.linspace(0.0, 2.0 * math.pi, N, endpoint=False)
    x, y = A * np.cos(t), B * np.sin(t)
    r_exact = B * B / A
    with tempfile.TemporaryDirectory() as td:
        clean = _write_tum(Path(td) / "ellipse.csv", x, y)
        _, lap0, _ = run(clean, 0.0)
        print(f"ellipse: exact min radius {r_exact:.3f} m; clean lap, smoothing 0: "
              f"{lap0:.3f} s (paper car, FD 2, MR 1)\n")
        print("| points | smoothing | min radius (m) | vs exact | lap (s) | vs clean lap "
              "| noise estimate (m) |")
        print("|---|---|---|---|---|---|---|")
        cases = [("clean", clean)]
        for seed in range(args.seeds):
            rng = np.random.default_rng(seed)
            cases.append((f"5 cm noise, seed {seed}", _write_tum(
                Path(td) / f"ellipse_{seed}.csv", x + 0.05 * rng.standard_normal(N),
                y + 0.05 * rng.standard_normal(N))))
        for label, path in cases:
            for sm in (0.0, 0.10, "auto"):
                try:
                    r, lap, meta = run(path, sm)
                except InputError as exc:  # a noisy polyline may cross itself
                    print(f"| {label} | {sm} | {exc.detail[:40]} | | | | |")
                    continue
                noise = meta.get("smoothing_noise_m", math.nan)
                print(f"| {label} | {sm} | {r:.3f} | {100 * (r / r_exact - 1):+.2f} % | "
                      f"{lap:.3f} | {100 * (lap / lap0 - 1):+.3f} % | "
                      + ("" if not math.isfinite(noise) else f"{noise:.3g}") + " |")
    print("\n| circuit | format | noise estimate (m) | weight (m^3) | shift RMS (m) | "
          "min radius 0 / old / auto (m) | lap 0 / old / auto (s) |")
    print("|---|---|---|---|---|---|---|")
    for name in BUNDLED:
        fmt = load_track(name, smoothing=0).meta["format"]
        r0, l0, _ = run(name, 0.0)
        r1, l1, _ = run(name, OLD_DEFAULT[fmt])
        r2, l2, meta = run(name, "auto")
        print(f"| {name} | {fmt} | {meta['smoothing_noise_m']:.3g} | "
              f"{meta['smoothing_lambda_m3']:.3g} | {meta['smoothing_m']:.3g} | "
              f"{r0:.2f} / {r1:.2f} / {r2:.2f} | {l0:.3f} / {l1:.3f} / {l2:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
