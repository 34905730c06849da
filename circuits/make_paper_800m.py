"""Rebuild ``paper_800m.csv``, the reconstructed 800 m evaluation circuit of the paper.

The paper ("A Basic Study on Hybrid Systems for Small Race Car to Improve Dynamic
Performance Using Lap Time Simulation") evaluates its car on "an 800 m closed circuit with
a series of left and right turns" (its Figure 13), which we cannot see. This module lays
out a Formula-Student-autocross-like circuit of straights and constant-radius corners
(radius 6 m hairpin to 35 m sweeper), with corner angles summing to +360 deg, and solves
the lengths of three straights (headings 0, 90 and 180 deg) so that the lap is exactly
800 m long and ends where it starts. Run ``python circuits/make_paper_800m.py`` to rewrite
the CSV; ``tests/test_circuits.py`` checks that the shipped file matches.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

TOTAL_M = 800.0  #: m, lap length
HALF_WIDTH_M = 2.0  #: m, each side (4 m track, Formula Student autocross-like)

#: (type, length m or None to solve, radius m) for straights;
#: (type, angle deg, radius m) for corners.
LAYOUT: list[tuple[str, float | None, float]] = [
    ("Straight", None, 0.0),     # start/finish straight, heading east (solved)
    ("Left", 90.0, 35.0),        # sweeper, now heading north
    ("Straight", None, 0.0),     # (solved)
    ("Right", 30.0, 15.0),       # chicane
    ("Left", 60.0, 15.0),
    ("Right", 30.0, 15.0),
    ("Straight", 31.36, 0.0),
    ("Left", 135.0, 8.0),        # hairpin into the infield, heading south-west
    ("Straight", 30.39, 0.0),
    ("Right", 135.0, 7.0),       # hairpin back to north
    ("Straight", 39.16, 0.0),
    ("Left", 90.0, 25.0),        # sweeper, now heading west
    ("Straight", None, 0.0),     # back straight (solved)
    ("Left", 40.0, 10.0),        # slalom
    ("Right", 80.0, 10.0),
    ("Left", 40.0, 10.0),
    ("Straight", 32.24, 0.0),
    ("Left", 90.0, 15.0),        # now heading south
    ("Straight", 27.18, 0.0),
    ("Right", 90.0, 10.0),       # out to the west
    ("Straight", 15.56, 0.0),
    ("Left", 180.0, 6.0),        # tightest hairpin, back to east
    ("Straight", 20.77, 0.0),
    ("Right", 90.0, 10.0),       # south again
    ("Straight", 27.18, 0.0),
    ("Left", 45.0, 30.0),        # fast S-bend
    ("Straight", 30.00, 0.0),
    ("Right", 45.0, 30.0),
    ("Straight", 11.80, 0.0),
    ("Left", 90.0, 12.0),        # onto the start/finish straight
    ("Straight", 30.26, 0.0),
]


def _segments(free: list[float]) -> list[tuple[str, float, float]]:
    """Return (type, length m, radius m) with the solved straights filled in."""
    out, i = [], 0
    for kind, value, radius in LAYOUT:
        if kind == "Straight":
            if value is None:
                out.append((kind, free[i], 0.0))
                i += 1
            else:
                out.append((kind, value, 0.0))
        else:
            out.append((kind, round(radius * math.radians(value), 4), radius))
    return out


def _end(segs: list[tuple[str, float, float]]) -> tuple[float, float, float]:
    """Exact end point (m) and heading (rad) of a segment list started at the origin."""
    x = y = psi = 0.0
    for kind, length, radius in segs:
        k = 0.0 if kind == "Straight" else (1.0 if kind == "Left" else -1.0) / radius
        if k == 0.0:
            x, y = x + length * math.cos(psi), y + length * math.sin(psi)
        else:
            x += (math.sin(psi + k * length) - math.sin(psi)) / k
            y -= (math.cos(psi + k * length) - math.cos(psi)) / k
        psi += k * length
    return x, y, psi


def solve() -> list[tuple[str, float, float]]:
    """Return the closed 800 m segment list (lengths rounded to 0.1 mm)."""
    nfree = sum(1 for kind, v, _ in LAYOUT if kind == "Straight" and v is None)
    x0, y0, _ = _end(_segments([0.0] * nfree))
    fixed = sum(seg[1] for seg in _segments([0.0] * nfree))
    a = np.ones((3, nfree))
    for i in range(nfree):
        unit = [0.0] * nfree
        unit[i] = 1.0
        xi, yi, _ = _end(_segments(unit))
        a[1, i], a[2, i] = xi - x0, yi - y0
    free = np.linalg.solve(a, [TOTAL_M - fixed, -x0, -y0])
    return _segments([round(float(v), 4) for v in free])


def write(path: Path) -> Path:
    """Write the circuit as an OpenLAP-style segment list CSV."""
    segs = solve()
    x, y, psi = _end(segs)
    lines = [
        "# paper_800m: RECONSTRUCTION of the 800 m evaluation circuit (Figure 13) of",
        "# 'A Basic Study on Hybrid Systems for Small Race Car to Improve Dynamic",
        "# Performance Using Lap Time Simulation'. The paper gives only 'an 800 m closed",
        "# circuit with a series of left and right turns'; this layout is ours, not the",
        "# paper's: FS-autocross-like corners of 6 to 35 m radius, built by",
        "# circuits/make_paper_800m.py (three straights solved so the lap closes).",
        f"# Lap {sum(s[1] for s in segs):.4f} m, end point {math.hypot(x, y) * 1000:.2f} mm "
        f"from the start, net heading {math.degrees(psi):.4f} deg.",
        "# name: paper_800m",
        "# closed: true",
        f"# w_left_m: {HALF_WIDTH_M}",
        f"# w_right_m: {HALF_WIDTH_M}",
        "Type,Section Length [m],Corner Radius [m]",
    ]
    lines += [f"{kind},{length:.4f},{radius:g}" for kind, length, radius in segs]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).with_name("paper_800m.csv")
    print(write(out))
