"""Centreline point smoothing: a Whittaker smoother whose weight is given or chosen from the data.

The smoother is the discrete cubic smoothing spline along chord length: it minimises

    sum_i |z_i - p_i|^2 + lam * sum_i h_i |z''_i|^2

over the smoothed points ``z`` (m), ``p`` the given points, ``z''`` the second divided
difference (1/m) and ``h_i`` the local spacing (m), so ``lam`` is in m^3 and
``lam ** 0.25`` (m) is the length over which it averages. The x and y coordinates are
smoothed independently with the same ``lam``; a closed loop's penalty wraps round.

The weight is chosen in one of two ways (:func:`smooth`):

``smoothing = <number>``
    ``lam`` such that the points move by that RMS distance (m).
``smoothing = "auto"``
    From the data, for the curvature (what a lap simulation reads):

    1. the points' noise ``sigma`` (m RMS per coordinate) is the white-noise floor of
       their periodogram, the median over the top quarter of the frequencies (wavelengths
       under 2.7 spacings, where a track's own geometry has little power);
    2. ``lam`` is the smallest weight that leaves a curvature noise of at most
       ``KAPPA_NOISE_TOL`` (1/m RMS), predicted from ``sigma`` and the smoother's
       frequency response at the median spacing. Points whose noise already gives less
       are kept as they are (``lam = 0``);
    3. but the points may move by no more than the noise itself, ``sqrt(2) sigma`` RMS
       (the discrepancy principle): on coarse points (Formula Student cones 4 m apart)
       the weight of step 2 would round the corners off, moving geometry, not noise.

    A cleanly sampled track is thus loaded as it is, and noisy GPS or survey points are
    smoothed as much as their noise needs.

Why not generalised cross-validation, and the measurements: ``docs/smoothing.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import InputError

AUTO = "auto"  #: the data-chosen smoothing
#: 1/m RMS, curvature noise "auto" may leave (1 % of a 10 m corner's curvature)
KAPPA_NOISE_TOL = 1e-3
NOISE_BAND = 0.75  #: lowest frequency (fraction of Nyquist) of the noise floor
#: median / mean of the periodogram of white noise in x and y: chi-squared with 4 dof
#: (a loop), 2 dof (an open path, extended oddly: a sine transform, real modes only)
_MEDIAN_OVER_MEAN = {True: 0.8392, False: math.log(2.0)}
#: help text of the command-line ``--smoothing`` option (qss, ocp, track info)
OPTION_HELP = ("point tracks (TUM, FS, GPS, GPX): 'auto' (default: the weight chosen from "
               "the points' noise), an RMS shift of the points in m, or 0 (off)")


@dataclass(frozen=True)
class SmoothingReport:
    """What the smoother chose and did.

    Attributes
    ----------
    method : str
        ``"auto"`` (chosen from the data), ``"rms"`` (a given RMS shift) or ``"none"``.
    lam : float
        Penalty weight (m^3); 0 for none.
    noise_m : float
        Estimated noise of the points (m RMS per coordinate); NaN unless ``method`` is
        ``"auto"``.
    kappa_noise : float
        Curvature noise predicted to remain (1/m RMS); NaN unless ``method`` is
        ``"auto"``.
    rms_shift_m, max_shift_m : float
        RMS and largest distance the points moved (m).
    reason : str
        One line saying what was chosen and why.
    """

    method: str
    lam: float
    noise_m: float
    kappa_noise: float
    rms_shift_m: float
    max_shift_m: float
    reason: str

    @property
    def bandwidth_m(self) -> float:
        """Length (m) over which the smoother averages, ``lam ** 0.25``."""
        return self.lam ** 0.25

    def meta(self) -> dict[str, Any]:
        """Return the report as ``Track.meta`` entries (``smoothing_*`` keys)."""
        return {"smoothing_choice": self.reason, "smoothing_method": self.method,
                "smoothing_m": self.rms_shift_m, "smoothing_max_shift_m": self.max_shift_m,
                "smoothing_lambda_m3": self.lam, "smoothing_bandwidth_m": self.bandwidth_m,
                "smoothing_noise_m": self.noise_m,
                "smoothing_kappa_noise_1pm": self.kappa_noise}


def parse_option(value: Any, source: str | None = None,
                 where: str | None = "smoothing") -> Any:
    """Return a smoothing option as ``"auto"`` or a float >= 0 (m RMS); None stays None.

    Parameters
    ----------
    value : str, float or None
        ``"auto"`` or a number (m, RMS shift of the points; 0 is off), also as text
        (a command-line value); None (the loader's default) is returned as is.
    source, where : str, optional
        Named in the error (e.g. the file and ``"smoothing"``, or ``"--smoothing"``).

    Returns
    -------
    float, str or None
        ``"auto"``, the number, or None.

    Raises
    ------
    InputError
        If ``value`` is neither ``"auto"`` nor a finite number >= 0.
    """
    if value is None:
        return None
    if isinstance(value, str) and value.strip().lower() == AUTO:
        return AUTO
    try:
        v = float(value) if not isinstance(value, bool) else math.nan
    except (TypeError, ValueError):
        v = math.nan
    if not (math.isfinite(v) and v >= 0):
        raise InputError(f"smoothing must be 'auto' or a number >= 0 m (RMS shift of the "
                         f"points, 0 = off), got {value!r}", source, where)
    return v


def smooth(x: np.ndarray, y: np.ndarray, closed: bool, smoothing: float | str = AUTO,
           source: str = "") -> tuple[np.ndarray, np.ndarray, SmoothingReport]:
    """Smooth centreline points with a given RMS shift or a weight chosen from the data.

    Parameters
    ----------
    x, y : ndarray
        Points (m), no repeats, at least 3.
    closed : bool
        Whether the points form a loop (the penalty wraps round).
    smoothing : float or str
        ``"auto"`` (see the module docstring), an RMS shift (m) > 0, or 0 (points
        kept).
    source : str
        File named in errors.

    Returns
    -------
    xs, ys : ndarray
        Smoothed points (m).
    report : SmoothingReport
        Method, weight, noise estimate and shifts.

    Raises
    ------
    InputError
        If ``smoothing`` is bad or a given RMS shift is too large for the track.
    """
    smoothing = parse_option(smoothing, source)
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if smoothing == 0:
        return x.copy(), y.copy(), SmoothingReport("none", 0.0, math.nan, math.nan, 0.0, 0.0,
                                                   "off (points kept as given)")
    sm = _Smoother(x, y, closed)
    if smoothing == AUTO:
        noise = noise_estimate(x, y, closed)
        lam, left = sm.lam_for_kappa_noise(noise, KAPPA_NOISE_TOL)
        why = (f"auto: estimated point noise {noise:.2g} m RMS ({noise / sm.spacing:.2g} of "
               f"the {sm.spacing:.3g} m spacing)")
        if lam == 0.0:
            return x.copy(), y.copy(), SmoothingReport(
                "auto", 0.0, noise, left, 0.0, 0.0,
                f"{why} leaves a curvature noise of {left:.2g} 1/m <= {KAPPA_NOISE_TOL:g}: "
                "points kept as given")
        xs, ys = sm.fit(lam)
        rms, mx = _shifts(xs - x, ys - y)
        cap = math.sqrt(2.0) * noise  # the noise's own RMS distance (2-D)
        if rms <= cap:
            reason = (f"{why}; weight {lam:.3g} m^3 (averages over {lam ** 0.25:.2f} m) "
                      f"for a curvature noise of {left:.2g} 1/m; points moved {rms:.2g} m "
                      f"RMS, {mx:.2g} m max")
            return xs, ys, SmoothingReport("auto", lam, noise, left, rms, mx, reason)
        # more would move the geometry, not the noise: stop at the noise's own distance
        lam = sm.lam_for_rms(cap, source)
        left = sm.kappa_noise(noise, lam)
        xs, ys = sm.fit(lam)
        rms, mx = _shifts(xs - x, ys - y)
        reason = (f"{why}; weight {lam:.3g} m^3 (averages over {lam ** 0.25:.2f} m) moves "
                  f"the points by the noise, {rms:.2g} m RMS ({mx:.2g} m max), the most it "
                  f"may, and leaves a curvature noise of {left:.2g} 1/m (aim "
                  f"{KAPPA_NOISE_TOL:g})")
        return xs, ys, SmoothingReport("auto", lam, noise, left, rms, mx, reason)
    target = float(smoothing)
    lam = sm.lam_for_rms(target, source)
    xs, ys = sm.fit(lam)
    rms, mx = _shifts(xs - x, ys - y)
    reason = (f"given: {target:g} m RMS shift (weight {lam:.3g} m^3, averages over "
              f"{lam ** 0.25:.2f} m); {mx:.2g} m max")
    return xs, ys, SmoothingReport("rms", lam, math.nan, math.nan, rms, mx, reason)


def noise_estimate(x: np.ndarray, y: np.ndarray, closed: bool) -> float:
    """Estimate the points' noise (m RMS per coordinate) from their periodogram's floor.

    White noise of variance ``sigma^2`` in x and in y gives a flat periodogram
    ``(|X_k|^2 + |Y_k|^2) / n`` of mean ``2 sigma^2`` and a chi-squared spread (4 dof;
    2 for an open path); a track's own geometry has little power at wavelengths of a few spacings.
    The median over the top quarter of the frequencies (``NOISE_BAND``), over the
    median/mean ratio of that distribution, gives ``2 sigma^2``. The points are taken as
    evenly spaced; an open path is detrended and extended oddly to make it periodic.

    Parameters
    ----------
    x, y : ndarray
        Points (m), at least 3.
    closed : bool
        Whether the points form a loop.

    Returns
    -------
    float
        Noise estimate ``sigma`` (m RMS per coordinate).
    """
    power = _periodogram(x, y, closed)
    theta = np.linspace(0.0, math.pi, len(power))
    floor = float(np.median(power[theta > NOISE_BAND * math.pi]))
    return math.sqrt(0.5 * floor / _MEDIAN_OVER_MEAN[bool(closed)])


# ---------------------------------------------------------------------- internals
def _shifts(dx: np.ndarray, dy: np.ndarray) -> tuple[float, float]:
    d2 = dx ** 2 + dy ** 2
    return math.sqrt(float(np.mean(d2))), math.sqrt(float(np.max(d2)))


class _Smoother:
    """The penalty of one point set, with fits and the weight searches."""

    def __init__(self, x: np.ndarray, y: np.ndarray, closed: bool):
        import scipy.sparse as sp

        self.x, self.y, self.closed = x, y, closed
        n = self.n = len(x)
        h = np.hypot(np.diff(x), np.diff(y))
        if closed:
            h = np.append(h, math.hypot(x[0] - x[-1], y[0] - y[-1]))
            i = np.arange(n)
            im, ip = (i - 1) % n, (i + 1) % n
        else:
            i = np.arange(1, n - 1)
            im, ip = i - 1, i + 1
        h1 = np.maximum(h[im], 1e-9)
        h2 = np.maximum(h[i], 1e-9)
        wgt = np.sqrt(0.5 * (h1 + h2))
        a = 2.0 / (h1 * (h1 + h2))
        c = 2.0 / (h2 * (h1 + h2))
        vals = np.stack([a, -(a + c), c], axis=1) * wgt[:, None]
        cols = np.stack([im, i, ip], axis=1)
        rows = np.repeat(np.arange(len(i)), 3)
        d2 = sp.csr_matrix((vals.ravel(), (rows, cols.ravel())), shape=(len(i), n))
        self.pen = (d2.T @ d2).tocsc()
        self.eye = sp.identity(n, format="csc")
        self.spacing = float(np.median(h))

    def fit(self, lam: float) -> tuple[np.ndarray, np.ndarray]:
        from scipy.sparse.linalg import splu

        lu = splu((self.eye + lam * self.pen).tocsc())
        return lu.solve(self.x), lu.solve(self.y)

    def rss(self, lam: float) -> float:
        xs, ys = self.fit(lam)
        return float(np.sum((xs - self.x) ** 2 + (ys - self.y) ** 2))

    def lam_for_kappa_noise(self, sigma: float, tol: float) -> tuple[float, float]:
        """Smallest weight (m^3) leaving a curvature noise <= ``tol`` (1/m RMS).

        Predicted at the median spacing ``h`` from the frequency response: a mode at
        ``theta`` has second difference ``q / h^2`` (``q = 2 - 2 cos theta``) and is
        kept by ``g = 1 / (1 + lam q^2 / h^3)``, so white noise ``sigma`` leaves a
        curvature variance of ``sigma^2 mean(g^2 q^2 / h^4)``. Returns ``(lam, noise
        left)``, with ``lam = 0`` if the points' own noise is within ``tol``.
        """
        if self.kappa_noise(sigma, 0.0) <= tol:
            return 0.0, self.kappa_noise(sigma, 0.0)
        h = self.spacing
        lo, hi = 4.0 * math.log10(h) - 8.0, 4.0 * math.log10(h) + 12.0
        while hi - lo > 0.002:
            mid = 0.5 * (lo + hi)
            if self.kappa_noise(sigma, 10.0 ** mid) > tol:
                lo = mid
            else:
                hi = mid
        return 10.0 ** hi, self.kappa_noise(sigma, 10.0 ** hi)

    def kappa_noise(self, sigma: float, lam: float) -> float:
        """Curvature noise (1/m RMS) that white noise ``sigma`` (m) leaves at weight ``lam``."""
        h = self.spacing
        q = 2.0 - 2.0 * np.cos(np.linspace(0.0, math.pi, 2049))
        g = 1.0 / (1.0 + lam * q ** 2 / h ** 3)
        return sigma * math.sqrt(float(np.mean((q / h ** 2) ** 2 * g ** 2)))

    def lam_for_rms(self, target: float, source: str) -> float:
        """Weight (m^3) whose fit moves the points by ``target`` m RMS (bisection)."""
        def rms(loglam: float) -> float:
            return math.sqrt(self.rss(10.0 ** loglam) / self.n)

        lo, hi = -8.0, 16.0
        if rms(hi) < target:
            raise InputError(f"smoothing {target:g} m (RMS) is too large for this track; "
                             "expected a shift well below its size", source, "smoothing")
        while hi - lo > 0.005:
            mid = 0.5 * (lo + hi)
            if rms(mid) > target:
                hi = mid
            else:
                lo = mid
        return 10.0 ** lo


def _periodogram(x: np.ndarray, y: np.ndarray, closed: bool) -> np.ndarray:
    """``(|X_k|^2 + |Y_k|^2) / m`` of the points as a periodic sequence of length m."""
    seqs = []
    for v in (np.asarray(x, dtype=float), np.asarray(y, dtype=float)):
        if closed:
            v = v - v.mean()
        else:  # remove the end-to-end trend, then extend oddly: continuous and periodic
            v = v - np.linspace(v[0], v[-1], len(v))
            v = np.concatenate([v, -v[-2:0:-1]])
        seqs.append(v)
    m = len(seqs[0])
    return (np.abs(np.fft.rfft(seqs[0])) ** 2 + np.abs(np.fft.rfft(seqs[1])) ** 2) / m
