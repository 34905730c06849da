"""The track model: centreline arc length, curvature, widths and geometry.

A :class:`Track` is built either from centreline points (``Track.from_xy``), whose
curvature comes from a smoothing spline, or from a curvature profile
(``Track.from_curvature``), whose x, y are integrated. Both solvers read ``s``,
``kappa``, ``w_left`` and ``w_right``; the OCP also uses ``x``, ``y`` and ``heading`` to
draw the racing line.

Curvature smoothing is a first-order effect on lap time for coarse centrelines. The
``smoothing`` argument of :meth:`Track.from_xy` is the RMS distance (m) the points may
move under a penalised (Whittaker) smoother, :func:`hybridlap.importers.smooth_xy`; an
interpolating spline through the smoothed points then gives the curvature. 0 keeps the
points as given.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .errors import InputError

DEFAULT_SMOOTHING = 0.10  #: m, an RMS shift of the points (for ``smoothing=DEFAULT_SMOOTHING``)


MAX_POINTS = 1_000_000  #: most points a track may have, read or after resampling
MIN_DS = 0.01  #: m, finest mesh spacing accepted
MIN_LENGTH = 1.0  #: m, shortest track accepted on load
MAX_LENGTH = 100_000.0  #: m, longest track accepted (the Isle of Man TT course is 60.7 km)
MAX_COORD = 1.0e7  #: m, largest |x| or |y| of a centreline point
MAX_CURVATURE = 1.0  #: 1/m, largest |curvature| accepted on load (radius >= 1 m)
CLOSURE_GAP_MAX = 50.0  #: m, largest end-to-start gap of a closed lap, whatever its size


def check_mesh(length: float, ds: float, source: str = "", what: str = "ds") -> int:
    """Return the number of points of a ``ds`` mesh on a track, or raise if it is too fine.

    Checked before any array is built, so an absurd spacing is a clean error, not a
    MemoryError or a hang.

    Parameters
    ----------
    length : float
        Track length (m).
    ds : float
        Spacing asked for (m).
    source : str
        File named in errors.
    what : str
        The option named in errors.

    Returns
    -------
    int
        About ``length / ds`` points.

    Raises
    ------
    InputError
        If the track is longer than ``MAX_LENGTH``, ``ds < MIN_DS`` or the mesh would need
        more than ``MAX_POINTS`` points.
    """
    if not length <= MAX_LENGTH:
        raise InputError(f"the track is {length / 1000:.4g} km long; expected at most "
                         f"{MAX_LENGTH / 1000:g} km (check the units: metres)", source, "length")
    need = length / ds if ds > 0 else math.inf
    if ds < MIN_DS or need > MAX_POINTS:
        lo = max(MIN_DS, length / MAX_POINTS)
        raise InputError(f"spacing {ds:g} m on this {length:.4g} m track would need "
                         f"{need:.4g} points; expected a spacing of at least {lo:.3g} m "
                         f"(never under {MIN_DS:g} m, and at most {MAX_POINTS:,} points)",
                         source, what)
    return int(round(need))


def _segments_intersect(x: np.ndarray, y: np.ndarray, closed: bool) -> tuple[int, int] | None:
    """Return the first pair ``(i, j)``, ``i < j``, of non-adjacent crossing segments, or None.

    Segment ``i`` runs from point ``i`` to ``i + 1`` (to point 0 for the last of a closed
    polyline). A point of one segment lying on the other counts (two non-adjacent
    points at the same place); collinear neighbours do not. A uniform grid, with
    segments cut into pieces no longer than a cell, finds the candidate pairs: about
    O(n log n) for a track-like polyline (the sort), instead of testing all n^2 pairs.
    """
    px, py = (np.append(x, x[0]), np.append(y, y[0])) if closed else (x, y)
    px, py = np.asarray(px, dtype=float), np.asarray(py, dtype=float)
    m = len(px) - 1
    if m < 4 or not (np.all(np.isfinite(px)) and np.all(np.isfinite(py))):
        return None
    ax, ay, bx, by = px[:-1], py[:-1], px[1:], py[1:]
    dx, dy = bx - ax, by - ay
    seg = np.hypot(dx, dy)
    total = float(seg.sum())
    if not total > 0:
        return None
    cell = max(float(np.median(seg)), total / (4.0 * m))  # at most ~5 m pieces in all
    k = np.maximum(1, np.ceil(seg / cell)).astype(np.int64)
    par = np.repeat(np.arange(m), k)
    j = np.arange(par.size) - np.repeat(np.cumsum(k) - k, k)
    t0, t1 = j / k[par], (j + 1) / k[par]
    qx0, qx1 = ax[par] + t0 * dx[par], ax[par] + t1 * dx[par]
    qy0, qy1 = ay[par] + t0 * dy[par], ay[par] + t1 * dy[par]
    x0, y0 = float(px.min()), float(py.min())
    ix0 = np.floor((np.minimum(qx0, qx1) - x0) / cell).astype(np.int64)
    ix1 = np.floor((np.maximum(qx0, qx1) - x0) / cell).astype(np.int64)
    iy0 = np.floor((np.minimum(qy0, qy1) - y0) / cell).astype(np.int64)
    iy1 = np.floor((np.maximum(qy0, qy1) - y0) / cell).astype(np.int64)
    ncol = int(ix1.max()) + 2
    keys, owners = [], []
    for ox in (0, 1):  # a piece spans at most 2 x 2 cells
        for oy in (0, 1):
            sel = (ix0 + ox <= ix1) & (iy0 + oy <= iy1)
            keys.append((iy0[sel] + oy) * ncol + ix0[sel] + ox)
            owners.append(par[sel])
    key = np.concatenate(keys)
    own = np.concatenate(owners)
    order = np.argsort(key, kind="stable")
    key, own = key[order], own[order]
    # pairs of entries sharing a cell: compare each entry with the ones `off` places on
    found: list[np.ndarray] = []
    idx = np.arange(key.size - 1)
    off = 1
    while idx.size:
        idx = idx[key[idx] == key[idx + off]]
        a, b = own[idx], own[idx + off]
        keep = a != b
        found.append(np.minimum(a, b)[keep] * m + np.maximum(a, b)[keep])
        off += 1
        idx = idx[idx + off < key.size]
    if not found:
        return None
    code = np.unique(np.concatenate(found))
    i, jj = code // m, code % m
    gap = jj - i
    far = gap > 1
    if closed:
        far &= gap < m - 1
    i, jj = i[far], jj[far]

    def orient(p: np.ndarray, rx: np.ndarray, ry: np.ndarray) -> np.ndarray:
        return dx[p] * (ry - ay[p]) - dy[p] * (rx - ax[p])

    cross = ((orient(i, ax[jj], ay[jj]) * orient(i, bx[jj], by[jj]) < 0)
             & (orient(jj, ax[i], ay[i]) * orient(jj, bx[i], by[i]) < 0))
    # a point of one segment on the other (a loop sampled exactly at its crossing, where
    # two non-adjacent points coincide) is a crossing too
    for p, q in ((i, jj), (jj, i)):
        for rx, ry in ((ax[q], ay[q]), (bx[q], by[q])):
            on_line = np.abs(orient(p, rx, ry)) <= 1e-9 * seg[p] ** 2
            u = ((rx - ax[p]) * dx[p] + (ry - ay[p]) * dy[p]) / np.maximum(seg[p] ** 2, 1e-300)
            cross |= on_line & (u >= 0.0) & (u <= 1.0)
    if not np.any(cross):
        return None
    first = int(np.argmax(cross))  # codes are sorted: the first in (i, j) order
    return int(i[first]), int(jj[first])


@dataclass(frozen=True, eq=False)
class Track:
    """A track centreline with curvature and widths, sampled along arc length.

    Attributes
    ----------
    name : str
        Track name.
    s : ndarray
        Arc length of each point (m), from 0. A closed track's last point lies one step
        before the start; ``length`` includes that step.
    kappa : ndarray
        Centreline curvature (1/m), positive turning left.
    w_left, w_right : ndarray
        Distance from the centreline to the left and right edges (m).
    x, y : ndarray
        Centreline position (m).
    closed : bool
        Whether the lap ends where it starts.
    length : float
        Lap length (m).
    source : str
        File or origin of the track, named in error messages ("" if built in code).
    closure_gap : float
        Closed tracks: distance (m) from the centreline's end to its start before
        closing (of the input points, or of the integrated curvature); 0 if open.
    meta : dict
        Reader and smoother notes (e.g. ``format``, ``smoothing_m``), for reports.
    """

    name: str
    s: np.ndarray
    kappa: np.ndarray
    w_left: np.ndarray
    w_right: np.ndarray
    x: np.ndarray
    y: np.ndarray
    closed: bool
    length: float
    source: str = ""
    closure_gap: float = 0.0
    meta: dict[str, Any] = field(default_factory=dict)

    # ------------------------------------------------------------------ builders
    @classmethod
    def from_curvature(cls, s: np.ndarray, kappa: np.ndarray, w_left: Any = 0.0,
                       w_right: Any = 0.0, *, closed: bool, name: str = "track",
                       source: str = "", length: float | None = None,
                       x0: float = 0.0, y0: float = 0.0, heading0: float = 0.0) -> Track:
        """Build a track from a curvature profile; x, y are integrated from it.

        Parameters
        ----------
        s : array
            Arc length (m), strictly increasing from 0.
        kappa : array
            Curvature (1/m) at ``s``.
        w_left, w_right : float or array
            Half widths (m).
        closed : bool
            Whether the lap is closed; then ``length`` (default: ``s[-1]`` plus the
            last step) closes it.
        name : str
            Track name.
        source : str
            File or origin, named in error messages.
        length : float, optional
            Lap length (m); default ``s[-1]``, plus the last step if closed.
        x0, y0 : float
            Start position of the integrated centreline (m).
        heading0 : float
            Start heading (rad).
        """
        s = np.asarray(s, dtype=float)
        kappa = np.asarray(kappa, dtype=float)
        _check_profile(s, kappa, source)
        wl = np.broadcast_to(np.asarray(w_left, dtype=float), s.shape).copy()
        wr = np.broadcast_to(np.asarray(w_right, dtype=float), s.shape).copy()
        _check_widths(wl, wr, source)
        if length is None:
            length = float(s[-1] + (s[-1] - s[-2])) if closed else float(s[-1])
        if (closed and length <= s[-1]) or (not closed and length < s[-1]):
            raise InputError(f"lap length {length:g} m must exceed the last s {s[-1]:g} m",
                             source)
        x, y, _ = _integrate(s, kappa, x0, y0, heading0)
        gap = 0.0
        if closed:
            se = np.append(s, length)
            xe, ye, _ = _integrate(se, np.append(kappa, kappa[0]), x0, y0, heading0)
            gap = float(math.hypot(xe[-1] - xe[0], ye[-1] - ye[0]))
        return cls(name, s - s[0], kappa, wl, wr, x, y, closed, float(length - s[0]), source,
                   gap)

    @classmethod
    def from_xy(cls, x: np.ndarray, y: np.ndarray, w_right: Any = 0.0, w_left: Any = 0.0, *,
                closed: bool, name: str = "track", source: str = "",
                smoothing: float | str = "auto", ds: float | None = None,
                check_crossing: bool = True) -> Track:
        """Build a track from centreline points, smoothed, with curvature from a spline.

        Parameters
        ----------
        x, y : array
            Centreline points (m).
        w_right, w_left : float or array
            Distances to the right and left edges (m) at each point.
        closed : bool
            Whether the points form a loop (the last point need not repeat the first).
        name : str
            Track name.
        source : str
            File or origin, named in error messages.
        smoothing : float or str
            ``"auto"`` (default: the weight chosen from the points' noise by generalised
            cross-validation, as the point-format loaders do), or the RMS distance (m) the
            points may move under the smoother; 0 keeps them.
        ds : float, optional
            Output spacing (m); default: the median input spacing, at most 1 m and at
            least ``MIN_DS``.
        check_crossing : bool
            Refuse a closed centreline that crosses itself (a caller that has checked
            already, naming file lines, passes False).

        Raises
        ------
        InputError
            Too few or non-finite points, a crossing closed loop, or a mesh finer than
            ``MIN_DS`` or of more than ``MAX_POINTS`` points.
        """
        from scipy.interpolate import splev, splprep

        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        n = len(x)
        if n < 3:
            raise InputError(f"a track needs at least 3 points, got {n}", source)
        if n > MAX_POINTS:
            raise InputError(f"{n:,} points; expected at most {MAX_POINTS:,}", source)
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            bad = int(np.nonzero(~(np.isfinite(x) & np.isfinite(y)))[0][0])
            raise InputError(f"non-finite coordinate at point {bad + 1}", source)
        wr = np.broadcast_to(np.asarray(w_right, dtype=float), x.shape).copy()
        wl = np.broadcast_to(np.asarray(w_left, dtype=float), x.shape).copy()
        _check_widths(wl, wr, source)
        if smoothing != "auto" and (isinstance(smoothing, str | bool)
                                    or not isinstance(smoothing, int | float)
                                    or smoothing < 0 or not math.isfinite(smoothing)):
            raise InputError(f"smoothing must be 'auto' or a distance >= 0 m, got "
                             f"{smoothing!r}", source)
        # drop repeated points
        step = np.hypot(np.diff(x), np.diff(y))
        keep = np.concatenate([[True], step > 1e-9])
        x, y, wr, wl = x[keep], y[keep], wr[keep], wl[keep]
        step = np.hypot(np.diff(x), np.diff(y))
        spacing = float(np.median(step))
        gap = float(math.hypot(x[-1] - x[0], y[-1] - y[0]))
        if closed:
            if gap < 1e-6 * max(spacing, 1.0):
                x, y, wr, wl = x[:-1], y[:-1], wr[:-1], wl[:-1]
                gap = float(math.hypot(x[-1] - x[0], y[-1] - y[0]))
            if gap > min(max(5.0 * spacing, 0.02 * float(step.sum())), CLOSURE_GAP_MAX):
                raise InputError(
                    f"declared closed, but the last point is {gap:.1f} m from the first "
                    f"(median spacing {spacing:.2f} m); expected a loop, or declare it open",
                    source)
        if len(x) < 3:
            raise InputError("a track needs at least 3 distinct points", source)
        # an open path may cross itself (skidpad figure-of-eight); a closed lap may not
        hit = _segments_intersect(x, y, closed) if closed and check_crossing else None
        if hit is not None:
            raise InputError(f"the centreline crosses itself (segments {hit[0] + 1} and "
                             f"{hit[1] + 1}); expected a simple curve", source)
        shift = 0.0
        if isinstance(smoothing, str) or smoothing > 0:  # a str is "auto" here
            from .importers import smooth_xy  # the one smoother, shared with the loaders

            x, y, shift = smooth_xy(x, y, closed, smoothing, source=source)
        xs, ys = (np.append(x, x[0]), np.append(y, y[0])) if closed else (x, y)
        chord = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(xs), np.diff(ys)))])
        h = ds if ds is not None else max(min(spacing, 1.0), MIN_DS)
        if not h > 0:
            raise InputError(f"spacing must be > 0 m, got {h!r}", source)
        check_mesh(float(chord[-1]), h, source)  # before the dense sampling below
        u = chord / chord[-1]
        npts = len(xs)
        k = 3 if npts > 3 else 2
        sval = 0.0  # interpolate the (smoothed) points: a smoothing spline ripples
        try:
            tck, _ = splprep([xs, ys], u=u, s=sval, per=1 if closed else 0, k=k, quiet=2)
        except Exception as exc:  # scipy raises bare ValueError/TypeError on bad geometry
            raise InputError(f"cannot fit a centreline spline: {exc}", source) from None
        # arc length of the spline by dense sampling
        ud = np.linspace(0.0, 1.0, max(min(20 * npts, 400_000), 4 * npts, 2000) + 1)
        dx, dy = splev(ud, tck, der=1)
        speed = np.hypot(dx, dy)
        sd = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(ud))])
        length = float(sd[-1])
        if h >= length:
            raise InputError(f"spacing {h:g} m is not smaller than the track ({length:.1f} m)",
                             source)
        m = max(3, int(round(length / h)))
        s_new = np.linspace(0.0, length, m, endpoint=not closed)
        u_new = np.interp(s_new, sd, ud)
        px, py = splev(u_new, tck)
        d1x, d1y = splev(u_new, tck, der=1)
        d2x, d2y = splev(u_new, tck, der=2)
        kappa = (d1x * d2y - d1y * d2x) / np.maximum(np.hypot(d1x, d1y), 1e-12) ** 3
        s_in = np.interp(u[: len(x)], ud, sd)
        if closed:
            wl_new = _periodic_interp(s_new, s_in, wl, length)
            wr_new = _periodic_interp(s_new, s_in, wr, length)
        else:
            wl_new = np.interp(s_new, s_in, wl)
            wr_new = np.interp(s_new, s_in, wr)
        return cls(name, s_new, np.asarray(kappa), wl_new, wr_new, np.asarray(px),
                   np.asarray(py), closed, length, source, gap if closed else 0.0,
                   {"smoothing_m": smoothing, "smoothing_max_shift_m": shift,
                    "input_points": int(len(x)),
                    "input_spacing_m": spacing})

    # ------------------------------------------------------------------ derived
    @property
    def n(self) -> int:
        """Number of points."""
        return len(self.s)

    @property
    def ds(self) -> np.ndarray:
        """Step to the next point (m); for a closed track, the last wraps to the start."""
        if self.closed:
            return np.diff(np.append(self.s, self.length))
        return np.diff(self.s)

    @property
    def heading(self) -> np.ndarray:
        """Centreline heading (rad) at each point, from the points' geometry (a copy)."""
        return self._heading.copy()

    @functools.cached_property
    def _heading(self) -> np.ndarray:
        # computed once per track (the arrays of a Track are not changed after it is made)
        xs, ys = self.x, self.y
        if self.closed:
            dx = np.roll(xs, -1) - np.roll(xs, 1)
            dy = np.roll(ys, -1) - np.roll(ys, 1)
        else:
            dx, dy = np.gradient(xs), np.gradient(ys)
        return np.unwrap(np.arctan2(dy, dx))

    def resample(self, ds: float) -> Track:
        """Return the track resampled at uniform spacing ``ds``.

        Parameters
        ----------
        ds : float
            Spacing (m).

        Raises
        ------
        InputError
            If ``ds`` is not positive, not smaller than the track, finer than ``MIN_DS``
            or would give more than ``MAX_POINTS`` points.
        """
        if not (isinstance(ds, int | float) and math.isfinite(ds) and ds > 0):
            raise InputError(f"spacing must be a number > 0 m, got {ds!r}", self.source or
                             self.name, "ds")
        if ds >= self.length:
            raise InputError(f"spacing {ds:g} m is not smaller than the track "
                             f"({self.length:.1f} m)", self.source or self.name, "ds")
        check_mesh(self.length, float(ds), self.source or self.name)
        if self.closed:
            m = max(3, int(round(self.length / ds)))
            s_new = np.linspace(0.0, self.length, m, endpoint=False)

            def f(a: np.ndarray) -> np.ndarray:
                return _periodic_interp(s_new, self.s, a, self.length)
        else:
            m = max(2, int(round(self.length / ds))) + 1
            s_new = np.linspace(0.0, self.length, m)

            def f(a: np.ndarray) -> np.ndarray:
                return np.interp(s_new, self.s, a)
        return replace(self, s=s_new, kappa=f(self.kappa), w_left=f(self.w_left),
                       w_right=f(self.w_right), x=f(self.x), y=f(self.y))

    def with_width(self, w_left: float, w_right: float | None = None) -> Track:
        """Return a copy with constant half widths; ``with_width(0)`` for zero width.

        Parameters
        ----------
        w_left : float
            Distance from the centreline to the left edge (m).
        w_right : float, optional
            Distance to the right edge (m); default ``w_left``.
        """
        w_right = w_left if w_right is None else w_right
        return replace(self, w_left=np.full(self.n, float(w_left)),
                       w_right=np.full(self.n, float(w_right)))

    def info(self) -> dict[str, Any]:
        """Return the track's figures: length, closure gap, minimum radius, widths."""
        kmax = float(np.max(np.abs(self.kappa)))
        return {
            "name": self.name,
            "source": self.source,
            "closed": self.closed,
            "length_m": self.length,
            "points": self.n,
            "spacing_m": float(np.mean(self.ds)),
            "closure_gap_m": self.closure_gap,
            "min_radius_m": (1.0 / kmax) if kmax > 0 else math.inf,
            "width_min_m": float(np.min(self.w_left + self.w_right)),
            "width_max_m": float(np.max(self.w_left + self.w_right)),
            **{k: v for k, v in self.meta.items()},
        }


def _integrate(s: np.ndarray, kappa: np.ndarray, x0: float, y0: float,
               h0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ds = np.diff(s)
    psi = h0 + np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * ds)])
    # midpoint heading for each step: exact for piecewise-constant curvature steps
    pm = 0.5 * (psi[1:] + psi[:-1])
    x = x0 + np.concatenate([[0.0], np.cumsum(np.cos(pm) * ds)])
    y = y0 + np.concatenate([[0.0], np.cumsum(np.sin(pm) * ds)])
    return x, y, psi


def _periodic_interp(s_new: np.ndarray, s: np.ndarray, a: np.ndarray, length: float) -> np.ndarray:
    return np.interp(s_new, np.append(s, length), np.append(a, a[0]))


def _check_profile(s: np.ndarray, kappa: np.ndarray, source: str) -> None:
    if s.ndim != 1 or s.shape != kappa.shape:
        raise InputError("s and kappa must be 1-D arrays of the same length", source)
    if len(s) < 3:
        raise InputError(f"a track needs at least 3 points, got {len(s)}", source)
    for name, a in (("s", s), ("kappa", kappa)):
        bad = np.nonzero(~np.isfinite(a))[0]
        if bad.size:
            raise InputError(f"non-finite {name} at point {int(bad[0]) + 1}", source)
    if np.any(np.diff(s) <= 0):
        i = int(np.nonzero(np.diff(s) <= 0)[0][0])
        raise InputError(f"s must increase strictly (m); point {i + 2} does not", source)


def _check_widths(wl: np.ndarray, wr: np.ndarray, source: str) -> None:
    for name, w in (("left width", wl), ("right width", wr)):
        bad = np.nonzero(~np.isfinite(w) | (w < 0))[0]
        if bad.size:
            raise InputError(f"{name} at point {int(bad[0]) + 1} is {w[bad[0]]!r}; expected "
                             "a distance >= 0 m", source)
