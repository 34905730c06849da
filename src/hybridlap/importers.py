"""Track file loaders, picked by content or extension.

:func:`load_track` takes a bundled circuit name (see :func:`bundled_tracks`) or a path,
sniffs the format from the file's first lines and returns a :class:`~hybridlap.Track`.
The formats, described fully in ``circuits/README.md``:

``tum``
    TUM racetrack-database centreline: header ``# x_m,y_m,w_tr_right_m,w_tr_left_m``
    (m). Closed implicitly (``# closed: false`` overrides).
``fs``
    Formula Student centreline (EPFL track_database): header
    ``x,y,right_width,left_width`` (m). Closed unless ``# closed: false`` or the ends are
    far apart.
``segments``
    OpenLAP shape sheet saved as CSV: header ``Type,Section Length [m],Corner Radius [m]``,
    ``Type`` one of Straight/Left/Right. Open/closed by ``# closed: true|false`` or an
    OpenLAP info row ``Config,Closed|Open`` above the header; constant half widths from
    ``# w_left_m:`` / ``# w_right_m:`` (default 0). Piecewise-constant curvature, sampled
    with every segment boundary on a point (step at most 0.5 m, or ``ds``).
``logged``
    OpenLAP logged-data CSV: info rows (``Format``, ``Name``, ..., ``Config``,
    ``Direction``, ``Mirror``, ``Export Frequency``), then ``Distance,Speed,Yaw
    Velocity,...`` and a units row. Curvature is yaw rate / speed.
``curvature``
    Curvature table: header ``s_m,kappa_1pm`` with optional ``w_left_m,w_right_m``;
    ``# closed:`` and ``# length_m:`` (lap length) comments.
``gps``
    Longitude/latitude in degrees, tab-, comma-, semicolon- or space-separated, with an
    optional header naming ``lon``/``lat`` columns (default order: longitude latitude).
``gpx``
    GPX track points ``<trkpt lat=".." lon="..">`` (route or way points if there are no
    track points).

Every format accepts ``# key: value`` comment lines before the data; the keys read are
``name``, ``closed``, ``w_left_m``, ``w_right_m`` and ``length_m``. Other comments are
ignored. Every error is an :class:`~hybridlap.InputError` naming the file, the line
(1-based) or field, and what was expected.

Point formats (TUM, FS, GPS, GPX) are smoothed by :func:`smooth_xy`, a penalised
(Whittaker, discrete cubic smoothing spline) smoother (:mod:`hybridlap.smoothing`), then
interpolated by ``Track.from_xy(..., smoothing=0)``. Its ``smoothing`` argument is
``"auto"`` (the default for every point format, ``DEFAULT_SMOOTHING_BY_FORMAT``: the
weight chosen from the points' estimated noise, so clean points are kept and noisy ones
smoothed as their noise needs), an RMS distance (m) the points may move, or 0 (off).
``track.meta`` records what was chosen and why. ``Track.from_xy`` uses the same smoother
(a knot-reducing spline fit would leave a curvature ripple: docs/decisions/0004).

GPS points are projected to local metres by an equirectangular projection about the
mean position with the WGS-84 meridional and prime-vertical radii at the mean latitude
(a local tangent plane to first order; the scale error is about ``tan(lat0) * dlat``,
under 0.02 % across a 1 km track). Points closer than 0.1 m to the previous one are
dropped, and a closed trace that runs past its start (heading the way it started, and
retracing its first metres) is cut at its closest return; a figure of eight that passes
its start crosswise is kept whole. Numbers are read as GPS only where they are plausible
degrees spanning under ``MAX_GPS_SPAN_DEG``; otherwise the error says what the file looks
like (a TUM file with a mistyped header, an FS file without one). A closed GPS or GPX
trace may cross itself (a bridge); a closed lap of any other format may not.

Limits checked on load (``hybridlap.track``): at most ``MAX_POINTS`` rows and points,
spacing at least ``MIN_DS``, length ``MIN_LENGTH`` to ``MAX_LENGTH``, curvature at most
``MAX_CURVATURE``, closure gap at most ``CLOSURE_GAP_MAX``, and for segment lists and
curvature tables a net heading within ``HEADING_CLOSURE_TOL_DEG`` of +-360 deg. See
``docs/reliability.md``.
"""

from __future__ import annotations

import json
import math
import re
import sys
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from . import diskcache
from . import smoothing as _smoothing
from . import track as _track
from .errors import InputError, read_input
from .track import (
    CLOSURE_GAP_MAX,
    MAX_COORD,
    MAX_CURVATURE,
    MAX_LENGTH,
    MAX_POINTS,
    MIN_DS,
    MIN_LENGTH,
    Track,
    _segments_intersect,
    check_mesh,
)

CIRCUIT_DIR = Path(__file__).resolve().parent.parent.parent / "circuits"
TRACK_SUFFIXES = (".csv", ".txt", ".gpx")

#: Default smoothing by point-based format: ``"auto"`` (weight chosen from the data, see
#: :mod:`hybridlap.smoothing`) or an RMS shift of the points (m).
DEFAULT_SMOOTHING_BY_FORMAT: dict[str, float | str] = {
    "tum": _smoothing.AUTO,
    "fs": _smoothing.AUTO,
    "gps": _smoothing.AUTO,
    "gpx": _smoothing.AUTO,
}
GPS_MIN_STEP = 0.1  #: m, GPS points closer than this to the previous kept point are dropped
SEGMENT_STEP = 0.5  #: m, largest sampling step of a segment list (every boundary is a point)
LOGGED_STEP = 1.0  #: m, default spacing of an OpenLAP logged lap (OpenLAP's mesh size)
LOGGED_FILTER_S = 0.1  #: s, moving-average filter of logged speed and yaw rate (OpenLAP's)
LOGGED_MAX_FREQ = 10_000.0  #: Hz, highest Export Frequency of a logged lap
MAX_GPS_SPAN_DEG = 1.0  #: deg, widest latitude or longitude span of a GPS trace
HEADING_CLOSURE_TOL_DEG = 5.0  #: deg, net heading of a closed curvature lap: +-360 within it
WGS84_A = 6378137.0  #: m, WGS-84 semi-major axis
WGS84_F = 1.0 / 298.257223563  #: WGS-84 flattening

FORMATS = ("tum", "fs", "segments", "logged", "curvature", "gps", "gpx")
POINT_FORMATS = ("tum", "fs", "gps", "gpx")

_META_KEYS = ("name", "closed", "w_left_m", "w_right_m", "length_m")
_META_RE = re.compile(r"^\s*#\s*([A-Za-z_][A-Za-z0-9_ ]*?)\s*:\s*(.*?)\s*$")
_TRUE = ("true", "yes", "1", "closed", "on")
_FALSE = ("false", "no", "0", "open", "off")
_TUM_COLUMNS = ("x_m", "y_m", "w_tr_right_m", "w_tr_left_m")
_OPENLAP_INFO = ("format", "name", "country", "city", "type", "config", "direction",
                 "mirror", "export frequency")


# ---------------------------------------------------------------------- public API
def bundled_tracks() -> dict[str, Path]:
    """Return the bundled circuit files by name (the file stem).

    Only track files (``.csv``, ``.txt``, ``.gpx``) are listed; README and licence files
    are not.

    Returns
    -------
    dict of str to Path
        Circuit name -> file, sorted by name.
    """
    from importlib import resources

    try:
        root = Path(str(resources.files("hybridlap.circuits")))
    except ModuleNotFoundError:  # pragma: no cover
        root = CIRCUIT_DIR
    out: dict[str, Path] = {}
    for p in sorted(root.iterdir()):
        if p.is_file() and p.suffix.lower() in TRACK_SUFFIXES and not p.name.startswith("_"):
            if p.stem in out:  # pragma: no cover - guarded by a test on the circuits folder
                raise RuntimeError(f"two bundled tracks named {p.stem!r}: {out[p.stem]}, {p}")
            out[p.stem] = p
    return out


def load_track(name_or_path: str | Path, ds: float | None = None,
               smoothing: float | str | None = None, *, fmt: str | None = None) -> Track:
    """Load a track by bundled name or path, picking the format from the content.

    Parameters
    ----------
    name_or_path : str or Path
        A bundled circuit name (``bundled_tracks()``) or a track file.
    ds : float, optional
        Output spacing (m). Point formats fit their spline at this spacing, segment
        lists are sampled with steps of at most ``ds``, curvature formats are resampled.
        Default: the format's own (1 m or the input spacing for points, 0.5 m for
        segments, 1 m for logged laps, the file's for curvature tables).
    smoothing : float or str, optional
        Smoothing for point formats (TUM, FS, GPS, GPX), overriding
        ``DEFAULT_SMOOTHING_BY_FORMAT`` (``"auto"``): ``"auto"`` chooses the weight from
        the data (generalised cross-validation), a number is the RMS distance (m) the
        points may move (see :func:`smooth_xy`), 0 interpolates the points. Ignored by
        curvature formats (segments, logged, curvature table), used as given.
    fmt : str, optional
        Force a format (one of ``FORMATS``) instead of sniffing it.

    Returns
    -------
    Track
        With ``meta["format"]`` and, for point formats, the ``smoothing_*`` entries of
        :meth:`hybridlap.smoothing.SmoothingReport.meta`: ``smoothing_choice`` (what was
        chosen and why, one line), ``smoothing_method``, ``smoothing_m`` and
        ``smoothing_max_shift_m`` (RMS and largest distance the points moved, m),
        ``smoothing_lambda_m3`` (the weight) and ``smoothing_noise_m`` (estimated
        lateral noise of the points, m; NaN unless chosen from the data).

    Raises
    ------
    InputError
        Unknown name, unreadable file, unknown format or bad content (file and line
        named).

    Notes
    -----
    A point-format track or logged lap that loaded is kept in the disk cache
    (:mod:`hybridlap.diskcache`, ``~/.cache/hybridlap``): loading the same file with the
    same options again reads it back (the same arrays, bit for bit) without scipy.
    """
    path, label = _resolve(name_or_path)
    if ds is not None and not (isinstance(ds, int | float) and math.isfinite(ds) and ds > 0):
        raise InputError(f"spacing must be a number > 0 m, got {ds!r}", label, "ds")
    if smoothing is not None:
        smoothing = _smoothing.parse_option(smoothing, label, "smoothing")
    f = _File(path, label)
    kind = fmt if fmt is not None else detect_format(f)
    if kind not in FORMATS:
        raise InputError(f"unknown format {kind!r}; expected one of {', '.join(FORMATS)}",
                         label, "fmt")
    if kind in POINT_FORMATS:
        sm = DEFAULT_SMOOTHING_BY_FORMAT[kind] if smoothing is None else smoothing
        track = _load_cached(f, kind, ds, sm)
    elif kind == "logged":  # its filter is scipy's: cached too
        track = _load_cached(f, kind, ds, None)
    else:
        track = _LOADERS[kind](f, ds=ds)
    track.meta["format"] = kind
    _check_track(f, track, kind)
    return track


#: bumped when a cached track's layout changes (part of the disk cache's key)
_TRACK_CACHE_FORMAT = 1
_TRACK_ARRAYS = ("s", "kappa", "w_left", "w_right", "x", "y")


def _load_cached(f: _File, kind: str, ds: float | None, sm: float | str | None) -> Track:
    """Run a point-format or logged-lap loader through the disk cache (:mod:`.diskcache`).

    Fitting a point track (the smoother's cross-validation, scipy's spline) or filtering
    a logged lap (scipy's moving average) costs 0.2-1 s, mostly scipy's import; the
    track depends only on the file's text and label, the format, ``ds``, the smoothing
    (``sm``, None for a logged lap), the limits the loader checks (the modules'
    constants), this package's source and numpy's and scipy's versions, which together
    name the entry. Only a track that loaded is kept: a bad file raises every time.
    """
    # the limits the loader checks are module constants: a changed one is another entry
    limits = [(m.__name__, k, getattr(m, k)) for m in (_track, _smoothing, sys.modules[__name__])
              for k in sorted(vars(m)) if k.isupper() and not k.startswith("_")]
    path = diskcache.entry("tracks", diskcache.code_key(),
                           repr((_TRACK_CACHE_FORMAT, kind, ds, sm, f.label, limits)), f.text)
    z = diskcache.load(path)
    if z is not None:
        try:
            arr = {k: z[k] for k in _TRACK_ARRAYS}
            return Track(name=str(z["name"]), **arr, closed=bool(z["closed"]),
                         length=float(z["length"]), source=str(z["source"]),
                         closure_gap=float(z["closure_gap"]), meta=json.loads(str(z["meta"])))
        except (KeyError, ValueError, TypeError):
            pass  # an entry of another layout: fit again, and replace it
    track = _LOADERS[kind](f, ds=ds) if sm is None else _LOADERS[kind](f, ds=ds, smoothing=sm)
    try:  # numpy scalars as numbers; a value JSON cannot hold: not kept
        meta = json.dumps(track.meta, default=lambda v: v.item())
    except (TypeError, ValueError, AttributeError):
        return track
    arrays: dict[str, Any] = {k: getattr(track, k) for k in _TRACK_ARRAYS}
    arrays.update(name=track.name, closed=track.closed, length=track.length,
                  source=track.source, closure_gap=track.closure_gap, meta=meta)
    diskcache.save(path, arrays)
    return track


def detect_format(f: _File | str | Path) -> str:
    """Return the format name of a track file, from its extension and first lines.

    Parameters
    ----------
    f : path or _File
        The track file.

    Returns
    -------
    str
        One of ``FORMATS``.

    Raises
    ------
    InputError
        If no format matches (the first data line is named).
    """
    if not isinstance(f, _File):
        f = _File(Path(f), str(f))
    if f.path.suffix.lower() == ".gpx" or f.text.lstrip().startswith("<"):
        return "gpx"
    first: tuple[int, str] | None = None
    comment: tuple[int, str] | None = None  # the last comment that is not '# key: value'
    for i, (lineno, raw) in enumerate(f.lines[:60]):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            cells = _norm_cells(line.lstrip("#").split(","))
            if any(c in _TUM_COLUMNS for c in cells):  # a header naming any TUM column
                return "tum"
            if not _META_RE.match(raw) and first is None:
                comment = (lineno, line)
            continue
        cells = _norm_cells(_split_csv(line))
        if first is None:
            first = (lineno, raw)
            if cells[0] == "format":
                return "logged"
            if any(c in _TUM_COLUMNS for c in cells):
                return "tum"
            if "x" in cells or "y" in cells or "right_width" in cells or "left_width" in cells:
                return "fs"
            if "s_m" in cells or "kappa_1pm" in cells:
                return "curvature"
            if _lonlat_header(_split_gps(line)) is not None:
                return "gps"
            if _numeric_lonlat(_split_gps(line)):
                return "gps"
            if _all_numeric(_split_gps(line)):
                raise _not_gps_error(f, lineno, comment, "the first row is not")
        if cells[0] == "distance" and i + 1 < len(f.lines):
            return "logged"
        if "type" in cells and any(c.startswith("section length") or c == "length"
                                   for c in cells):
            return "segments"
        if cells[0] not in _OPENLAP_INFO:
            break
    if first is None:
        raise InputError("no data; expected a track file (formats: "
                         f"{', '.join(FORMATS)})", f.label)
    raise InputError(
        f"unknown track format (first line {first[1].strip()[:60]!r}); expected a TUM "
        "'# x_m,y_m,w_tr_right_m,w_tr_left_m', FS 'x,y,right_width,left_width', segment "
        "'Type,Section Length [m],Corner Radius [m]', OpenLAP logged 'Format,...', "
        "curvature 's_m,kappa_1pm', GPS 'longitude latitude' (deg) or GPX file",
        f.label, f"line {first[0]}")


def write_curvature_table(track: Track, path: str | Path) -> Path:
    """Write a track as a curvature table (``s_m,kappa_1pm,w_left_m,w_right_m``).

    The file reloads with :func:`load_track` to the same s, curvature and widths, so two
    tools can be compared on identical geometry.

    Parameters
    ----------
    track : Track
        The track to write.
    path : str or Path
        Output file.

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    head = [f"# name: {track.name}", f"# closed: {'true' if track.closed else 'false'}"]
    if track.closed:
        head.append(f"# length_m: {track.length:.6f}")
    head.append("s_m,kappa_1pm,w_left_m,w_right_m")
    rows = [f"{s:.6f},{k:.9e},{wl:.4f},{wr:.4f}"
            for s, k, wl, wr in zip(track.s, track.kappa, track.w_left, track.w_right,
                                    strict=True)]
    path.write_text("\n".join(head + rows) + "\n", encoding="utf-8")
    return path


# ---------------------------------------------------------------------- file access
class _File:
    """A text file split into numbered lines, with its ``# key: value`` metadata."""

    def __init__(self, path: Path, label: str):
        self.path = path
        self.label = label
        self.text = read_input(path, "track file", label=label)
        self.lines = [(i + 1, ln) for i, ln in enumerate(self.text.splitlines())]
        self.meta: dict[str, tuple[int, str]] = {}
        for lineno, raw in self.lines:
            m = _META_RE.match(raw)
            if m:
                key = m.group(1).strip().lower().replace(" ", "_")
                if key in _META_KEYS and key not in self.meta:
                    self.meta[key] = (lineno, m.group(2))

    def err(self, message: str, lineno: int | None = None,
            field: str | None = None) -> InputError:
        where = f"line {lineno}" if lineno is not None else field
        return InputError(message, self.label, where)

    def data_lines(self, start: int = 0) -> list[tuple[int, str]]:
        """Non-empty, non-comment lines from index ``start`` of ``lines``."""
        return [(n, ln) for n, ln in self.lines[start:]
                if ln.strip() and not ln.lstrip().startswith("#")]

    def number(self, cell: str, lineno: int, column: str, unit: str) -> float:
        try:
            v = float(cell)
        except ValueError:
            raise self.err(f"{column} is {cell.strip()!r}; expected a number ({unit})",
                           lineno) from None
        if not math.isfinite(v):
            raise self.err(f"{column} is {cell.strip()}; expected a finite number ({unit})",
                           lineno)
        return v

    def meta_bool(self, key: str) -> bool | None:
        if key not in self.meta:
            return None
        lineno, val = self.meta[key]
        return _parse_bool(self, val, lineno, key)

    def meta_float(self, key: str, unit: str, minimum: float = 0.0) -> float | None:
        if key not in self.meta:
            return None
        lineno, val = self.meta[key]
        v = self.number(val, lineno, key, unit)
        if v < minimum:
            raise self.err(f"{key} is {v:g}; expected >= {minimum:g} {unit}", lineno)
        return v

    def name(self) -> str:
        return self.meta["name"][1] if "name" in self.meta else self.path.stem


def _resolve(name_or_path: str | Path) -> tuple[Path, str]:
    text = str(name_or_path)
    p = Path(text)
    bundled = bundled_tracks()
    if not isinstance(name_or_path, Path) and text in bundled and not p.is_file():
        return bundled[text], text
    if p.is_file():
        return p, text
    if text in bundled:
        return bundled[text], text
    if p.exists() or p.is_symlink():  # a directory, device, pipe: read_input says which
        read_input(p, "track file", label=text)
    raise InputError(f"no such track file or bundled circuit; bundled: "
                     f"{', '.join(bundled)}", text)


def _parse_bool(f: _File, val: str, lineno: int, key: str) -> bool:
    v = val.strip().lower()
    if v in _TRUE:
        return True
    if v in _FALSE:
        return False
    raise f.err(f"{key} is {val.strip()!r}; expected true or false (closed or open)", lineno)


def _split_csv(line: str) -> list[str]:
    return [c.strip() for c in line.split(",")]


def _split_gps(line: str) -> list[str]:
    return [c for c in re.split(r"[,;\t ]+", line.strip()) if c]


def _norm_cells(cells: list[str]) -> list[str]:
    return [c.strip().strip('"').strip().lower() for c in cells]


def _strip_unit(cell: str) -> tuple[str, str | None]:
    """Split ``'Section Length [m]'`` into ``('section length', 'm')``."""
    m = re.match(r"^(.*?)\s*[\[(]\s*([^\])]*)\s*[\])]\s*$", cell)
    if m:
        return m.group(1).strip().lower(), m.group(2).strip()
    return cell.strip().lower(), None


def _columns(f: _File, lineno: int, cells: list[str], want: Mapping[str, tuple[str, ...]],
             required: tuple[str, ...], expected: str) -> dict[str, int]:
    """Map canonical column names to indices; raise naming the missing ones."""
    norm = _norm_cells(cells)
    out: dict[str, int] = {}
    for key, aliases in want.items():
        for i, c in enumerate(norm):
            if c in aliases:
                out[key] = i
                break
    missing = [want[k][0] for k in required if k not in out]
    if missing:
        raise f.err(f"missing column(s) {', '.join(missing)}; expected the header "
                    f"{expected}", lineno)
    return out


def _rows(f: _File, lines: list[tuple[int, str]], cols: dict[str, int], ncols: int,
          units: dict[str, str], names: dict[str, str],
          split: Any = _split_csv) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Parse numeric columns of data lines; returns arrays and the line numbers."""
    if len(lines) > MAX_POINTS:
        raise f.err(f"{len(lines):,} data rows; expected at most {MAX_POINTS:,} points",
                    field="data rows")
    fast = _rows_fast(lines, cols, ncols, split)
    if fast is not None:
        return fast
    out: dict[str, list[float]] = {k: [] for k in cols}  # slow path: names the bad line
    linenos: list[int] = []
    for lineno, raw in lines:
        cells = split(raw)
        if len(cells) < ncols:
            raise f.err(f"{len(cells)} value(s); expected {ncols} ({', '.join(names.values())})",
                        lineno)
        for k, i in cols.items():
            out[k].append(f.number(cells[i], lineno, names[k], units[k]))
        linenos.append(lineno)
    return {k: np.asarray(v, dtype=float) for k, v in out.items()}, np.asarray(linenos)


def _rows_fast(lines: list[tuple[int, str]], cols: dict[str, int], ncols: int,
               split: Any) -> tuple[dict[str, np.ndarray], np.ndarray] | None:
    """Parse all rows at once when they are regular and finite, else return None."""
    if not lines:
        return None
    texts = [raw for _, raw in lines]
    if split is _split_csv:
        widths = {t.count(",") for t in texts}
        if len(widths) != 1:
            return None
        width = widths.pop() + 1
        flat: Any = ",".join(texts).split(",")
    else:
        rows = [split(t) for t in texts]
        widths = {len(r) for r in rows}
        if len(widths) != 1:
            return None
        width = widths.pop()
        flat = [c for r in rows for c in r]
    if width < ncols:
        return None
    table = np.array(flat, dtype=object).reshape(len(texts), width)
    try:
        values = table[:, list(cols.values())].astype(float)
    except (ValueError, TypeError):
        return None
    if not np.all(np.isfinite(values)):
        return None
    linenos = np.fromiter((n for n, _ in lines), dtype=np.int64, count=len(lines))
    return {k: values[:, j] for j, k in enumerate(cols)}, linenos


def _check_widths_lines(f: _File, w: np.ndarray, linenos: np.ndarray, column: str) -> None:
    bad = np.nonzero(w < 0)[0]
    if bad.size:
        i = int(bad[0])
        raise f.err(f"{column} is {w[i]:g}; expected a distance >= 0 m", int(linenos[i]))


def _need_points(f: _File, n: int, what: str = "points") -> None:
    if n < 3:
        raise f.err(f"a track needs at least 3 {what}, got {n}", field="data rows")


def _closure_tol(spacing: float, length: float) -> float:
    """Largest end-to-start gap (m) still taken as a closed loop (as Track.from_xy).

    5 median spacings or 2 % of the length, and never more than ``CLOSURE_GAP_MAX``.
    """
    return min(max(5.0 * spacing, 0.02 * length), CLOSURE_GAP_MAX)


def _check_track(f: _File, track: Track, kind: str) -> None:
    """Physical sanity of a loaded track: finite, long enough, no corner under 1 m."""
    for name in ("s", "kappa", "w_left", "w_right", "x", "y"):
        a = getattr(track, name)
        if not np.all(np.isfinite(a)):
            i = int(np.nonzero(~np.isfinite(a))[0][0])
            raise f.err(f"the loaded track has a non-finite {name} at point {i + 1}; "
                        "expected finite geometry", field="geometry")
    if not track.length >= MIN_LENGTH:
        raise f.err(f"the track is {track.length:.3g} m long; expected at least "
                    f"{MIN_LENGTH:g} m", field="length")
    if not track.length <= MAX_LENGTH:
        raise f.err(f"the track is {track.length / 1000:.4g} km long; expected at most "
                    f"{MAX_LENGTH / 1000:g} km (check the units: metres)", field="length")
    k = np.abs(track.kappa)
    i = int(np.argmax(k))
    if k[i] > MAX_CURVATURE:
        hint = (" (raise the smoothing, or check the units: metres)"
                if kind in POINT_FORMATS else " (check the units: metres)")
        raise f.err(f"the curvature reaches {track.kappa[i]:.4g} 1/m (radius {1 / k[i]:.3g} m) "
                    f"at s = {track.s[i]:.1f} m; expected |curvature| <= {MAX_CURVATURE:g} "
                    f"1/m (radius >= {1 / MAX_CURVATURE:g} m){hint}", field="curvature")


# ---------------------------------------------------------------------- point formats
#: a point is a spike where it lies this many median spacings (and SPIKE_MIN_M) from
#: both its neighbours while they are close to each other: a typo or a GPS glitch
SPIKE_FACTOR = 20.0
SPIKE_MIN_M = 20.0


def _check_spikes(f: _File, x: np.ndarray, y: np.ndarray, spacing: float,
                  linenos: np.ndarray, closed: bool | None) -> None:
    """Refuse a point far off the line through its neighbours (naming its line)."""
    n = len(x)
    if n < 4:
        return
    far = max(SPIKE_FACTOR * spacing, SPIKE_MIN_M)
    # each point with its neighbours; the first and the last with each other too unless
    # the file says it is open (a loop whose first or last point is off would load as
    # an open track), and then only where they are much closer than the point is
    prev, nxt = np.roll(np.arange(n), 1), np.roll(np.arange(n), -1)
    d_in = np.hypot(x - x[prev], y - y[prev])
    d_out = np.hypot(x[nxt] - x, y[nxt] - y)
    skip = np.hypot(x[nxt] - x[prev], y[nxt] - y[prev])
    hit = (d_in > far) & (d_out > far) & (skip < 0.5 * np.minimum(d_in, d_out)) \
        & (skip <= far)
    ends = np.array([0, n - 1])
    if closed is False:
        hit[ends] = False
    else:
        hit[ends] &= skip[ends] * SPIKE_FACTOR < np.minimum(d_in[ends], d_out[ends])
    out = np.nonzero(hit)[0]
    if out.size:
        i = int(out[0])
        a, b = int(prev[i]), int(nxt[i])
        raise f.err(f"the point ({x[i]:.6g}, {y[i]:.6g}) m is {d_in[i]:.1f} m and "
                    f"{d_out[i]:.1f} m from its neighbours (lines {linenos[a]} and "
                    f"{linenos[b]}), which are {skip[i]:.1f} m apart, against a "
                    f"median spacing of {spacing:.3g} m; expected a continuous centreline "
                    "(a mistyped or glitched point?)", int(linenos[i]))


def _from_points(f: _File, x: np.ndarray, y: np.ndarray, wr: np.ndarray, wl: np.ndarray,
                 linenos: np.ndarray, *, closed: bool | None, smoothing: float | str,
                 ds: float | None, min_step: float = 1e-9, trim: bool = False,
                 may_cross: bool = False) -> Track:
    """Validate points with file lines named, decide open/closed, fit the spline.

    ``may_cross``: the format allows a closed trace to cross itself (GPS traces of
    tracks with a bridge); otherwise a crossing closed loop is an error.
    """
    _need_points(f, len(x))
    far = np.nonzero(np.maximum(np.abs(x), np.abs(y)) > MAX_COORD)[0]
    if far.size:
        i = int(far[0])
        raise f.err(f"the point ({x[i]:.4g}, {y[i]:.4g}) m is over {MAX_COORD:g} m from the "
                    "origin; expected a track's coordinates in metres", int(linenos[i]))
    # drop points (nearly) repeating the previous kept one
    if np.all(np.hypot(np.diff(x), np.diff(y)) > min_step):
        idx = np.arange(len(x))
    else:
        keep = [0]
        for i in range(1, len(x)):
            j = keep[-1]
            if math.hypot(x[i] - x[j], y[i] - y[j]) > min_step:
                keep.append(i)
        idx = np.asarray(keep)
    x, y, wr, wl, linenos = x[idx], y[idx], wr[idx], wl[idx], linenos[idx]
    _need_points(f, len(x), "distinct points")
    step = np.hypot(np.diff(x), np.diff(y))
    spacing = float(np.median(step))
    total = float(step.sum())
    _check_spikes(f, x, y, spacing, linenos, closed)
    # before smoothing and fitting: a track too long or a mesh too fine is refused first
    if ds is None:
        check_mesh(total, max(min(spacing, 1.0), MIN_DS), f.label,
                   "ds (default: the median point spacing, at most 1 m)")
    else:
        check_mesh(total, float(ds), f.label)
    if trim and closed is not False:
        x, y, wr, wl, linenos = _trim_overlap(x, y, wr, wl, linenos, spacing)
        _need_points(f, len(x), "distinct points")
        step = np.hypot(np.diff(x), np.diff(y))
        total = float(step.sum())
    gap = float(math.hypot(x[-1] - x[0], y[-1] - y[0]))
    tol = _closure_tol(spacing, total)
    if closed is None:
        closed = gap <= tol
    elif closed and gap > tol:
        raise f.err(f"declared closed, but the last point (line {linenos[-1]}) is {gap:.1f} m "
                    f"from the first (line {linenos[0]}); expected at most {tol:.1f} m "
                    f"(5 median spacings or 2 % of the length, at most {CLOSURE_GAP_MAX:g} "
                    "m), or declare it open "
                    "('# closed: false')", field="closed")
    if closed and gap < 1e-3 * spacing:  # the first point repeated at the end
        x, y, wr, wl, linenos = x[:-1], y[:-1], wr[:-1], wl[:-1], linenos[:-1]
        _need_points(f, len(x), "distinct points")
    x, y, report = _smoothing.smooth(x, y, closed, smoothing, source=f.label)
    if closed and not may_cross:
        hit = _segments_intersect(x, y, True)
        if hit is not None:
            n = len(x)
            a, b = hit
            raise f.err(f"the closed centreline crosses itself: the segment from line "
                        f"{linenos[a]} to {linenos[(a + 1) % n]} crosses the one from line "
                        f"{linenos[b]} to {linenos[(b + 1) % n]}; expected a simple loop",
                        field="points")
    if ds is not None and ds >= total + (gap if closed else 0.0):
        raise f.err(f"spacing {ds:g} m is not smaller than the track ({total:.1f} m)",
                    field="ds")
    track = Track.from_xy(x, y, wr, wl, closed=closed, name=f.name(), source=f.label,
                          smoothing=0.0, ds=ds, check_crossing=False)
    track.meta.update(report.meta())
    return track


def smooth_xy(x: np.ndarray, y: np.ndarray, closed: bool, smoothing: float | str,
              source: str = "") -> tuple[np.ndarray, np.ndarray, float]:
    """Smooth centreline points by a penalised (Whittaker) smoother.

    Minimises ``sum |z_i - p_i|^2 + lam * sum_i w_i |z''_i|^2`` over the smoothed points
    ``z`` (``z''`` the second divided difference along chord length, ``w_i`` the local
    spacing: the discrete cubic smoothing spline). ``lam`` is chosen so that the RMS
    distance between smoothed and given points equals ``smoothing``, or, for ``"auto"``,
    by generalised cross-validation (:func:`hybridlap.smoothing.smooth`, which also
    reports the weight and the noise estimate). Unlike a knot-reducing spline fit it
    leaves no curvature ripple: a sampled circle shrinks uniformly by ``smoothing``, and
    its curvature stays constant.

    Parameters
    ----------
    x, y : ndarray
        Points (m), no repeats.
    closed : bool
        Whether the points form a loop (the penalty wraps round).
    smoothing : float or str
        RMS distance (m) between the given and smoothed points (0 keeps them), or
        ``"auto"``.
    source : str
        File named in errors.

    Returns
    -------
    xs, ys : ndarray
        Smoothed points (m).
    max_shift : float
        Largest distance (m) a point moved.

    Raises
    ------
    InputError
        If ``smoothing`` is bad or exceeds what the track's size allows.
    """
    xs, ys, report = _smoothing.smooth(x, y, closed, smoothing, source=source)
    return xs, ys, report.max_shift_m


def _trim_overlap(x: np.ndarray, y: np.ndarray, wr: np.ndarray, wl: np.ndarray,
                  linenos: np.ndarray, spacing: float) -> tuple[np.ndarray, ...]:
    """Cut a closed trace that runs past its start at its closest return to the start."""
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    late = np.nonzero(cum > 0.5 * cum[-1])[0]
    if late.size == 0:
        return x, y, wr, wl, linenos
    d = np.hypot(x[late] - x[0], y[late] - y[0])
    # a return to the start counts only heading the way the trace started (a figure of
    # eight passes its start crosswise half way, and is kept whole)
    k0 = min(3, len(x) - 1)  # directions over 3 steps: GPS noise turns single steps
    h0 = np.array([x[k0] - x[0], y[k0] - y[0]])
    nxt = np.minimum(late + k0, len(x) - 1)
    hx, hy = x[nxt] - x[late], y[nxt] - y[late]
    along = (hx * h0[0] + hy * h0[1]) > 0.7 * np.hypot(hx, hy) * math.hypot(*h0)
    d = np.where(along | (late == len(x) - 1), d, np.inf)
    j = int(late[int(np.argmin(d))])
    dj = float(np.min(d))
    if j == len(x) - 1 or dj > 2.0 * spacing:
        return x, y, wr, wl, linenos
    # and the part past the return must retrace the start
    from scipy.spatial import cKDTree

    tail_len = cum[-1] - cum[j]
    head = np.nonzero(cum <= tail_len + 2.0 * spacing)[0]
    dist, _ = cKDTree(np.column_stack([x[head], y[head]])).query(
        np.column_stack([x[j:], y[j:]]))
    if float(np.max(dist)) > 3.0 * spacing:
        return x, y, wr, wl, linenos
    end = j if dj < 0.5 * spacing else j + 1  # drop a point that repeats the start
    return x[:end], y[:end], wr[:end], wl[:end], linenos[:end]


def _header_index(f: _File, test: Any) -> tuple[int, int, list[str]]:
    """Find the header line; returns (index in f.lines, line number, cells)."""
    for i, (lineno, raw) in enumerate(f.lines):
        line = raw.strip()
        if not line:
            continue
        cells = _split_csv(line.lstrip("#")) if line.startswith("#") else _split_csv(line)
        if test(_norm_cells(cells), line):
            return i, lineno, cells
    raise f.err("no header line found", field="header")


def _load_tum(f: _File, ds: float | None, smoothing: float) -> Track:
    expected = "'# x_m,y_m,w_tr_right_m,w_tr_left_m'"
    i, lineno, cells = _header_index(
        f, lambda c, line: any(k in c for k in _TUM_COLUMNS) or not line.startswith("#"))
    cells = _split_csv(f.lines[i][1].strip().lstrip("#"))
    want = {"x": ("x_m",), "y": ("y_m",), "wr": ("w_tr_right_m",), "wl": ("w_tr_left_m",)}
    cols = _columns(f, lineno, cells, want, ("x", "y"), expected)
    if ("wr" in cols) != ("wl" in cols):  # a raceline file has neither; one alone is wrong
        _columns(f, lineno, cells, want, ("x", "y", "wr", "wl"), expected)
    units = dict.fromkeys(cols, "m")
    names = {"x": "x_m", "y": "y_m", "wr": "w_tr_right_m", "wl": "w_tr_left_m"}
    d, ln = _rows(f, f.data_lines(i + 1), cols, max(cols.values()) + 1, units, names)
    _need_points(f, len(ln))
    wr = d.get("wr", np.full(len(ln), f.meta_float("w_right_m", "m") or 0.0))
    wl = d.get("wl", np.full(len(ln), f.meta_float("w_left_m", "m") or 0.0))
    _check_widths_lines(f, wr, ln, "w_tr_right_m")
    _check_widths_lines(f, wl, ln, "w_tr_left_m")
    closed = f.meta_bool("closed")
    return _from_points(f, d["x"], d["y"], wr, wl, ln,
                        closed=True if closed is None else closed, smoothing=smoothing, ds=ds)


def _load_fs(f: _File, ds: float | None, smoothing: float) -> Track:
    expected = "'x,y,right_width,left_width' (m)"
    i, lineno, cells = _header_index(f, lambda c, line: not line.startswith("#"))
    want = {"x": ("x",), "y": ("y",), "wr": ("right_width", "w_right"),
            "wl": ("left_width", "w_left")}
    cols = _columns(f, lineno, cells, want, ("x", "y"), expected)
    units = dict.fromkeys(cols, "m")
    names = {"x": "x", "y": "y", "wr": "right_width", "wl": "left_width"}
    d, ln = _rows(f, f.data_lines(i + 1), cols, max(cols.values()) + 1, units, names)
    _need_points(f, len(ln))
    wr = d.get("wr", np.full(len(ln), f.meta_float("w_right_m", "m") or 0.0))
    wl = d.get("wl", np.full(len(ln), f.meta_float("w_left_m", "m") or 0.0))
    _check_widths_lines(f, wr, ln, "right_width")
    _check_widths_lines(f, wl, ln, "left_width")
    return _from_points(f, d["x"], d["y"], wr, wl, ln, closed=f.meta_bool("closed"),
                        smoothing=smoothing, ds=ds)


def _lonlat_header(cells: list[str]) -> tuple[int, int] | None:
    """Column indices (lon, lat) if ``cells`` is a header naming them, else None."""
    norm = [_strip_unit(c)[0] for c in _norm_cells(cells)]
    lon = [i for i, c in enumerate(norm) if c in ("lon", "long", "lng", "longitude", "x_deg")
           or c.startswith("longitude")]
    lat = [i for i, c in enumerate(norm) if c in ("lat", "latitude", "y_deg")
           or c.startswith("latitude")]
    if lon and lat:
        return lon[0], lat[0]
    return None


def _all_numeric(cells: list[str]) -> bool:
    if len(cells) < 2:
        return False
    try:
        [float(c) for c in cells]
    except ValueError:
        return False
    return True


def _not_gps_error(f: _File, lineno: int | None, comment: tuple[int, str] | None,
                   what: str) -> InputError:
    """Return the error for numbers that are not a GPS trace, saying what they look like."""
    gps = (f"{what} longitude latitude in degrees (|lon| <= 180, |lat| <= 90, spanning "
           f"under {MAX_GPS_SPAN_DEG:g} deg)")
    if comment is not None:
        return f.err(f"{gps}; with the comment {comment[1][:40]!r} above the numbers it "
                     "looks like a TUM centreline whose header names no known column: "
                     "expected '# x_m,y_m,w_tr_right_m,w_tr_left_m' (m)", comment[0])
    return f.err(f"{gps}; numbers without a header look like x, y in metres: expected the "
                 "FS header 'x,y,right_width,left_width' or the TUM header "
                 "'# x_m,y_m,w_tr_right_m,w_tr_left_m' (m) above them", lineno)


def _comment_before(f: _File, lineno: int) -> tuple[int, str] | None:
    """Return the last comment line before line ``lineno`` that is not "# key: value"."""
    out = None
    for n, raw in f.lines:
        if n >= lineno:
            break
        line = raw.strip()
        if line.startswith("#") and not _META_RE.match(raw):
            out = (n, line)
    return out


def _numeric_lonlat(cells: list[str]) -> bool:
    if len(cells) < 2:
        return False
    try:
        lon, lat = float(cells[0]), float(cells[1])
    except ValueError:
        return False
    return abs(lon) <= 180.0 and abs(lat) <= 90.0


def _project(f: _File, lon: np.ndarray, lat: np.ndarray,
             linenos: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """Project degrees to local metres (equirectangular, WGS-84 radii at the mean lat)."""
    for arr, lim, what in ((lat, 90.0, "latitude"), (lon, 180.0, "longitude")):
        bad = np.nonzero(np.abs(arr) > lim)[0]
        if bad.size:
            i = int(bad[0])
            raise f.err(f"{what} is {arr[i]:g}; expected degrees within [-{lim:g}, {lim:g}] "
                        "(columns: longitude latitude)", int(linenos[i]))
    lat0 = float(np.mean(lat))
    lon0 = float(np.degrees(np.angle(np.mean(np.exp(1j * np.radians(lon))))))
    dlon = (lon - lon0 + 180.0) % 360.0 - 180.0
    span = max(float(np.ptp(lat)), float(np.ptp(dlon)))
    if span > MAX_GPS_SPAN_DEG:
        first = int(linenos[0])
        comment = None if f.path.suffix.lower() == ".gpx" else _comment_before(f, first)
        raise _not_gps_error(f, first, comment, f"the points span {span:.3g} deg; expected")
    phi = math.radians(lat0)
    e2 = WGS84_F * (2.0 - WGS84_F)
    w = math.sqrt(1.0 - e2 * math.sin(phi) ** 2)
    n_radius = WGS84_A / w
    m_radius = WGS84_A * (1.0 - e2) / w**3
    x = n_radius * math.cos(phi) * np.radians(dlon)
    y = m_radius * np.radians(lat - lat0)
    return x, y, {"lon0_deg": lon0, "lat0_deg": lat0}


def _load_gps(f: _File, ds: float | None, smoothing: float) -> Track:
    lines = f.data_lines()
    if not lines:
        raise f.err("no data; expected longitude latitude rows (deg)", field="data rows")
    cols = _lonlat_header(_split_gps(lines[0][1]))
    if cols is not None:
        lines = lines[1:]
    else:
        comment = _comment_before(f, lines[0][0])  # a header may be a comment: '# lat,lon'
        cols = _lonlat_header(_split_gps(comment[1].lstrip("#"))) if comment else None
        cols = (0, 1) if cols is None else cols
    icol = {"lon": cols[0], "lat": cols[1]}
    d, ln = _rows(f, lines, icol, max(cols) + 1, {"lon": "deg", "lat": "deg"},
                  {"lon": "longitude", "lat": "latitude"}, split=_split_gps)
    _need_points(f, len(ln))
    x, y, origin = _project(f, d["lon"], d["lat"], ln)
    return _gps_track(f, x, y, ln, origin, ds, smoothing)


def _gps_track(f: _File, x: np.ndarray, y: np.ndarray, ln: np.ndarray,
               origin: dict[str, float], ds: float | None, smoothing: float) -> Track:
    wl = np.full(len(x), f.meta_float("w_left_m", "m") or 0.0)
    wr = np.full(len(x), f.meta_float("w_right_m", "m") or 0.0)
    track = _from_points(f, x, y, wr, wl, ln, closed=f.meta_bool("closed"),
                         smoothing=smoothing, ds=ds, min_step=GPS_MIN_STEP, trim=True,
                         may_cross=True)
    track.meta.update(origin)
    track.meta["projection"] = "equirectangular, WGS-84 radii at the mean latitude"
    return track


def _load_gpx(f: _File, ds: float | None, smoothing: float) -> Track:
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(f.text)
    except ET.ParseError as exc:
        line = exc.position[0] if hasattr(exc, "position") else None
        raise f.err(f"not valid XML ({exc}); expected a GPX file", line) from None
    pts: dict[str, list[ET.Element]] = {"trkpt": [], "rtept": [], "wpt": []}
    for el in root.iter():
        tag = el.tag.rsplit("}", 1)[-1]
        if tag in pts:
            pts[tag].append(el)
    kind = next((k for k in ("trkpt", "rtept", "wpt") if pts[k]), None)
    if kind is None:
        raise f.err("no <trkpt>, <rtept> or <wpt> points; expected a GPX track",
                    field="gpx")
    linenos = _gpx_lines(f.text, kind, len(pts[kind]))
    lon: list[float] = []
    lat: list[float] = []
    for el, lineno in zip(pts[kind], linenos, strict=True):
        for attr, out in (("lon", lon), ("lat", lat)):
            if attr not in el.attrib:
                raise f.err(f"<{kind}> without a {attr} attribute; expected "
                            f"<{kind} lat=\"..\" lon=\"..\"> in degrees", lineno)
            out.append(f.number(el.attrib[attr], lineno, f"{kind} {attr}", "deg"))
    ln = np.asarray(linenos)
    _need_points(f, len(ln))
    x, y, origin = _project(f, np.asarray(lon), np.asarray(lat), ln)
    return _gps_track(f, x, y, ln, origin, ds, smoothing)


def _gpx_lines(text: str, tag: str, n: int) -> list[int]:
    """Line number (1-based) of each ``<tag`` element, in document order."""
    import bisect

    newlines = [m.start() for m in re.finditer("\n", text)]
    lines = [bisect.bisect_left(newlines, m.start()) + 1
             for m in re.finditer(rf"<(?:\w+:)?{tag}[\s>/]", text)]
    if len(lines) != n:  # pragma: no cover - e.g. tags inside comments or CDATA
        lines = (lines + [0] * n)[:n]
    return lines


# ---------------------------------------------------------------------- curvature formats
def _check_closure(f: _File, track: Track, closed_declared: bool | None, what: str,
                   heading_net: float, spacing: float) -> bool:
    """Decide or validate closure of an integrated curvature profile."""
    gap = track.closure_gap
    tol = _closure_tol(spacing, track.length)
    turns = round(heading_net / (2.0 * math.pi))
    herr = math.degrees(abs(heading_net - 2.0 * math.pi * turns))
    loop = gap <= tol and abs(turns) == 1 and herr <= HEADING_CLOSURE_TOL_DEG
    if closed_declared is None:
        return loop
    if closed_declared and not loop:
        raise f.err(f"declared closed, but the {what} end {gap:.2f} m from the start with a "
                    f"net heading of {math.degrees(heading_net):.1f} deg; expected a loop "
                    f"(gap at most {tol:.1f} m, net heading +-360 deg within "
                    f"{HEADING_CLOSURE_TOL_DEG:g} deg, here off by {herr:.1f} deg), or "
                    "declare it open ('# closed: false')", field="closed")
    return closed_declared


def _check_simple(f: _File, track: Track, s_rows: np.ndarray | None = None,
                  line_rows: np.ndarray | None = None) -> None:
    """Raise if a closed track's integrated centreline crosses itself.

    ``s_rows`` (m, increasing) and ``line_rows`` map arc length to the file line that
    defines it (a segment or a row), to name the lines in the error.
    """
    if not track.closed:
        return
    hit = _segments_intersect(track.x, track.y, True)
    if hit is None:
        return
    s1, s2 = track.s[hit[0]], track.s[hit[1]]
    where = ""
    if s_rows is not None and line_rows is not None and len(s_rows):
        i1, i2 = (int(np.clip(np.searchsorted(s_rows, v, side="right") - 1, 0,
                              len(s_rows) - 1)) for v in (s1, s2))
        where = f", lines {line_rows[i1]} and {line_rows[i2]}"
    raise f.err(f"the closed centreline crosses itself (near s = {s1:.1f} m and "
                f"s = {s2:.1f} m{where}); expected a simple loop", field="geometry")


def _heading_net(s: np.ndarray, kappa: np.ndarray, length: float, closed: bool) -> float:
    if closed:
        se, ke = np.append(s, length), np.append(kappa, kappa[0])
    else:
        se, ke = s, kappa
    return float(np.sum(0.5 * (ke[1:] + ke[:-1]) * np.diff(se)))


def _load_segments(f: _File, ds: float | None) -> Track:
    expected = "'Type,Section Length [m],Corner Radius [m]'"
    info: dict[str, tuple[int, str]] = {}
    hdr = None
    for i, (lineno, raw) in enumerate(f.lines):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        cells = _split_csv(line)
        norm = [_strip_unit(c)[0] for c in _norm_cells(cells)]
        if "type" in norm and any(c in ("section length", "length") for c in norm):
            hdr = (i, lineno, cells)
            break
        if norm[0] in _OPENLAP_INFO and len(cells) > 1:
            info[norm[0]] = (lineno, cells[1])
            continue
        raise f.err(f"expected the header {expected} or an OpenLAP info row "
                    f"(Name, Config, Mirror, ...), got {line[:50]!r}", lineno)
    if hdr is None:
        raise f.err(f"no header; expected {expected}", field="header")
    i, hline, cells = hdr
    norm = []
    for c in cells:
        name, unit = _strip_unit(c.strip('"'))
        if unit is not None and name in ("section length", "length", "corner radius",
                                         "radius") and unit != "m":
            raise f.err(f"column {c!r} is in {unit!r}; expected metres [m]", hline)
        norm.append(name)
    want = {"type": ("type",), "length": ("section length", "length"),
            "radius": ("corner radius", "radius")}
    cols = _columns(f, hline, norm, want, ("type", "length", "radius"), expected)
    kinds: list[int] = []
    lengths: list[float] = []
    radii: list[float] = []
    linenos: list[int] = []
    for lineno, raw in f.data_lines(i + 1):
        row = _split_csv(raw)
        if len(row) <= max(cols.values()):
            raise f.err(f"{len(row)} value(s); expected Type, Section Length [m], "
                        "Corner Radius [m]", lineno)
        t = row[cols["type"]].strip().lower()
        sign = {"straight": 0, "left": 1, "right": -1}.get(t)
        if sign is None:
            raise f.err(f"Type is {row[cols['type']]!r}; expected Straight, Left or Right",
                        lineno)
        length = f.number(row[cols["length"]], lineno, "Section Length", "m")
        if length < 0:
            raise f.err(f"Section Length is {length:g}; expected a length >= 0 m", lineno)
        if sign == 0:
            radius = math.inf
        else:
            radius = f.number(row[cols["radius"]], lineno, "Corner Radius", "m")
            if radius <= 0:
                raise f.err(f"Corner Radius is {radius:g} for a {t} corner; expected a "
                            "radius > 0 m", lineno)
            if radius < 1.0 / MAX_CURVATURE:
                raise f.err(f"Corner Radius is {radius:g} m for a {t} corner; expected a "
                            f"radius >= {1.0 / MAX_CURVATURE:g} m", lineno)
        if length == 0:  # OpenLAP drops zero-length segments
            continue
        kinds.append(sign)
        lengths.append(length)
        radii.append(radius)
        linenos.append(lineno)
    if not kinds:
        raise f.err("no segments; expected rows of Type, Section Length [m], "
                    "Corner Radius [m]", field="data rows")
    kappa_seg = np.array([k / r for k, r in zip(kinds, radii, strict=True)])
    lengths_a = np.asarray(lengths)
    if "mirror" in info:
        ln_, v = info["mirror"]
        if _parse_bool(f, v, ln_, "Mirror"):
            kappa_seg = -kappa_seg
    if "direction" in info:
        ln_, v = info["direction"]
        if v.strip().lower() == "backward":
            kappa_seg, lengths_a = -kappa_seg[::-1], lengths_a[::-1]
        elif v.strip().lower() != "forward":
            raise f.err(f"Direction is {v!r}; expected Forward or Backward", ln_)
    closed = f.meta_bool("closed")
    if closed is None and "config" in info:
        ln_, v = info["config"]
        closed = _parse_bool(f, v, ln_, "Config")
    total = float(lengths_a.sum())
    if not total >= MIN_LENGTH:
        raise f.err(f"the segments add up to {total:.3g} m; expected a track of at least "
                    f"{MIN_LENGTH:g} m", field="data rows")
    step = SEGMENT_STEP if ds is None else float(ds)
    if step >= total:
        raise f.err(f"spacing {step:g} m is not smaller than the track ({total:.1f} m)",
                    field="ds")
    check_mesh(total, step, f.label)
    if len(kinds) > MAX_POINTS:
        raise f.err(f"{len(kinds):,} segments; expected at most {MAX_POINTS:,}",
                    field="data rows")
    wl = f.meta_float("w_left_m", "m") or 0.0
    wr = f.meta_float("w_right_m", "m") or 0.0
    geo = _sample_segments(kappa_seg, lengths_a, step, closed=True)
    heading = float(np.sum(kappa_seg * lengths_a))
    gap = math.hypot(geo["x_end"], geo["y_end"])
    turns = round(heading / (2.0 * math.pi))
    tol = _closure_tol(step, total)
    herr = math.degrees(abs(heading - 2.0 * math.pi * turns))
    loop = gap <= tol and abs(turns) == 1 and herr <= HEADING_CLOSURE_TOL_DEG
    if closed is None:
        closed = loop
    elif closed and not loop:
        raise f.err(f"declared closed, but the segments end {gap:.2f} m from the start with "
                    f"a net heading of {math.degrees(heading):.1f} deg; expected a loop (gap "
                    f"at most {tol:.1f} m, net heading +-360 deg within "
                    f"{HEADING_CLOSURE_TOL_DEG:g} deg, here off by {herr:.1f} deg), or "
                    "declare it open ('# closed: false' or 'Config,Open')", field="closed")
    if not closed:
        geo = _sample_segments(kappa_seg, lengths_a, step, closed=False)
    name = f.name() if "name" in f.meta or "name" not in info else info["name"][1]
    track = Track.from_curvature(geo["s"], geo["kappa"], wl, wr, closed=closed,
                                 name=name, source=f.label,
                                 length=total if closed else None)
    track = replace(track, x=geo["x"], y=geo["y"], closure_gap=gap if closed else 0.0,
                    meta={"segments": len(kinds), "net_heading_deg": math.degrees(heading)})
    seg_lines = np.asarray(linenos)
    if "direction" in info and info["direction"][1].strip().lower() == "backward":
        seg_lines = seg_lines[::-1]
    starts = np.concatenate([[0.0], np.cumsum(lengths_a)[:-1]])
    _check_simple(f, track, starts, seg_lines)
    return track


def _sample_segments(kappa: np.ndarray, lengths: np.ndarray, step: float,
                     closed: bool) -> dict[str, Any]:
    """Sample piecewise-constant curvature with every segment boundary on a point.

    Points inside a segment carry its curvature; a boundary point carries the tighter of
    the two segments' curvatures (the car is at the corner's entry or exit there). x, y
    are exact on the arcs.
    """
    s_l, k_l, x_l, y_l = [], [], [], []
    s0 = x0 = y0 = psi0 = 0.0
    nseg = len(lengths)
    for i in range(nseg):
        length, k = float(lengths[i]), float(kappa[i])
        m = max(1, math.ceil(length / step - 1e-9))
        u = np.arange(m) * (length / m)
        kk = np.full(m, k)
        prev = kappa[i - 1] if (i > 0 or closed) else None
        if prev is not None and nseg > 1 and abs(prev) > abs(k):
            kk[0] = prev
        px, py = _arc(x0, y0, psi0, k, u)
        s_l.append(s0 + u)
        k_l.append(kk)
        x_l.append(px)
        y_l.append(py)
        ex, ey = _arc(x0, y0, psi0, k, np.array([length]))
        x0, y0, psi0, s0 = float(ex[0]), float(ey[0]), psi0 + k * length, s0 + length
    if not closed:
        s_l.append(np.array([s0]))
        k_l.append(np.array([kappa[-1]]))
        x_l.append(np.array([x0]))
        y_l.append(np.array([y0]))
    return {"s": np.concatenate(s_l), "kappa": np.concatenate(k_l),
            "x": np.concatenate(x_l), "y": np.concatenate(y_l), "x_end": x0, "y_end": y0}


def _arc(x0: float, y0: float, psi0: float, k: float,
         u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if abs(k) < 1e-15:
        return x0 + u * math.cos(psi0), y0 + u * math.sin(psi0)
    return (x0 + (np.sin(psi0 + k * u) - math.sin(psi0)) / k,
            y0 - (np.cos(psi0 + k * u) - math.cos(psi0)) / k)


def _load_curvature(f: _File, ds: float | None) -> Track:
    expected = "'s_m,kappa_1pm' (optional ',w_left_m,w_right_m')"
    i, lineno, cells = _header_index(f, lambda c, line: not line.startswith("#"))
    want = {"s": ("s_m",), "k": ("kappa_1pm",), "wl": ("w_left_m",), "wr": ("w_right_m",)}
    cols = _columns(f, lineno, cells, want, ("s", "k"), expected)
    units = {"s": "m", "k": "1/m", "wl": "m", "wr": "m"}
    names = {"s": "s_m", "k": "kappa_1pm", "wl": "w_left_m", "wr": "w_right_m"}
    units = {k: units[k] for k in cols}
    d, ln = _rows(f, f.data_lines(i + 1), cols, max(cols.values()) + 1, units, names)
    _need_points(f, len(ln))
    s, k = d["s"], d["k"]
    tight = np.nonzero(np.abs(k) > MAX_CURVATURE)[0]
    if tight.size:
        j = int(tight[0])
        raise f.err(f"kappa_1pm is {k[j]:g}; expected |curvature| <= {MAX_CURVATURE:g} 1/m "
                    f"(radius >= {1.0 / MAX_CURVATURE:g} m)", int(ln[j]))
    bad = np.nonzero(np.diff(s) <= 0)[0]
    if bad.size:
        j = int(bad[0]) + 1
        raise f.err(f"s_m is {s[j]:g} after {s[j - 1]:g}; expected strictly increasing "
                    "arc length (m)", int(ln[j]))
    n = len(s)
    wl = d.get("wl", np.full(n, f.meta_float("w_left_m", "m") or 0.0))
    wr = d.get("wr", np.full(n, f.meta_float("w_right_m", "m") or 0.0))
    _check_widths_lines(f, wl, ln, "w_left_m")
    _check_widths_lines(f, wr, ln, "w_right_m")
    s = s - s[0]
    length = f.meta_float("length_m", "m")
    if length is not None and length <= s[-1]:
        raise f.err(f"length_m is {length:g}; expected the lap length, more than the last "
                    f"s_m - first s_m = {s[-1]:g} m", f.meta["length_m"][0])
    closed = f.meta_bool("closed")
    if closed is None and length is not None:
        closed = True  # a lap length implies a closed lap
    spacing = float(np.median(np.diff(s)))
    lap = length if length is not None else float(s[-1] + (s[-1] - s[-2]))
    heading = _heading_net(s, k, lap, True)
    trial = Track.from_curvature(s, k, wl, wr, closed=True, name=f.name(), source=f.label,
                                 length=lap)
    closed = _check_closure(f, trial, closed, "integrated curvature would", heading, spacing)
    if closed:
        track = trial
    else:
        if length is not None:
            raise f.err("length_m is given for an open track; expected it only with "
                        "'# closed: true'", f.meta["length_m"][0])
        track = Track.from_curvature(s, k, wl, wr, closed=False, name=f.name(),
                                     source=f.label)
    track.meta["net_heading_deg"] = math.degrees(_heading_net(s, k, track.length, closed))
    _check_simple(f, track, s, ln)
    if ds is not None:
        track = track.resample(ds)
    return track


_LOGGED_UNITS = {
    "distance": {"m": 1.0, "km": 1000.0, "ft": 0.3048, "miles": 1609.34},
    "speed": {"m/s": 1.0, "km/h": 1.0 / 3.6, "mph": 0.44704},
    "yaw velocity": {"rad/s": 1.0, "deg/s": math.pi / 180.0, "rpm": 2 * math.pi / 60.0,
                     "rps": 2 * math.pi},
}


def _load_logged(f: _File, ds: float | None) -> Track:
    from scipy.ndimage import uniform_filter1d

    info: dict[str, tuple[int, list[str]]] = {}
    hdr = None
    for i, (lineno, raw) in enumerate(f.lines):
        cells = _split_csv(raw)
        key = cells[0].lower()
        if key == "distance":
            hdr = (i, lineno, cells)
            break
        if key:
            info[key] = (lineno, cells[1:])
    expected = "'Distance,Speed,Yaw Velocity,...' and a units row 'm,km/h,deg/s,...'"
    if hdr is None:
        raise f.err(f"no channel header; expected {expected} after the info rows",
                    field="header")
    i, hline, cells = hdr
    want = {"distance": ("distance",), "speed": ("speed",), "yaw velocity": ("yaw velocity",)}
    cols = _columns(f, hline, cells, want, tuple(want), expected)
    if i + 1 >= len(f.lines):
        raise f.err(f"no units row; expected {expected}", hline + 1)
    uline, uraw = f.lines[i + 1]
    ucells = _split_csv(uraw)
    scale: dict[str, float] = {}
    for key, j in cols.items():
        unit = ucells[j] if j < len(ucells) else ""
        table = _LOGGED_UNITS[key]
        if unit not in table:
            raise f.err(f"{key} unit is {unit!r}; expected one of {', '.join(table)}", uline)
        scale[key] = table[unit]
    rows = [(n, ln) for n, ln in f.lines[i + 2:] if ln.strip().strip(",")]
    units = {"distance": "m", "speed": "km/h", "yaw velocity": "deg/s"}
    units = {k: ucells[cols[k]] for k in cols} if ucells else units
    names = {"distance": "Distance", "speed": "Speed", "yaw velocity": "Yaw Velocity"}
    d, ln = _rows(f, rows, cols, max(cols.values()) + 1, units, names)
    _need_points(f, len(ln))
    dist = d["distance"] * scale["distance"]
    v = d["speed"] * scale["speed"]
    w = d["yaw velocity"] * scale["yaw velocity"]
    back = np.nonzero(np.diff(dist) < 0)[0]
    if back.size:
        j = int(back[0]) + 1
        raise f.err(f"Distance is {d['distance'][j]:g} after {d['distance'][j - 1]:g}; "
                    "expected non-decreasing distance", int(ln[j]))
    slow = np.nonzero(v <= 0)[0]
    if slow.size:
        j = int(slow[0])
        raise f.err(f"Speed is {d['speed'][j]:g}; expected > 0 to turn yaw rate into "
                    "curvature", int(ln[j]))
    # OpenLAP: keep the first row of each distance, moving-average speed and yaw rate
    _, first = np.unique(dist, return_index=True)
    dist, v, w, ln = dist[first], v[first], w[first], ln[first]
    _need_points(f, len(dist), "distinct distances")
    freq = None
    if "export frequency" in info:
        fl, fc = info["export frequency"]
        freq = f.number(fc[0] if fc else "", fl, "Export Frequency", "Hz")
        if not 0 < freq <= LOGGED_MAX_FREQ:
            raise f.err(f"Export Frequency is {freq:g}; expected > 0 and at most "
                        f"{LOGGED_MAX_FREQ:g} Hz", fl)
    win = min(max(1, round((freq or 0.0) * LOGGED_FILTER_S)), len(dist))
    closed_decl: bool | None = None
    if "config" in info:
        cl, cc = info["config"]
        closed_decl = _parse_bool(f, cc[0] if cc else "", cl, "Config")
    mb = f.meta_bool("closed")
    if mb is not None:
        closed_decl = mb
    mode = "wrap" if closed_decl else "nearest"
    if win > 1:
        v = uniform_filter1d(v, win, mode=mode)
        w = uniform_filter1d(w, win, mode=mode)
    kappa = w / v
    if win > 1:
        kappa = uniform_filter1d(kappa, win, mode=mode)
    if "mirror" in info:
        ml, mc = info["mirror"]
        if _parse_bool(f, mc[0] if mc else "", ml, "Mirror"):
            kappa = -kappa
    s = dist - dist[0]
    if "direction" in info:
        dl, dc = info["direction"]
        dv = (dc[0] if dc else "").lower()
        if dv == "backward":
            s, kappa, ln = s[-1] - s[::-1], -kappa[::-1], ln[::-1]
        elif dv != "forward":
            raise f.err(f"Direction is {dv!r}; expected Forward or Backward", dl)
    length = float(s[-1])
    h = LOGGED_STEP if ds is None else float(ds)
    if h >= length:
        raise f.err(f"spacing {h:g} m is not smaller than the track ({length:.1f} m)",
                    field="ds")
    check_mesh(length, h, f.label)
    tight = np.nonzero(np.abs(kappa) > MAX_CURVATURE)[0]
    if tight.size:
        j = int(tight[0])
        raise f.err(f"Yaw Velocity / Speed gives a curvature of {kappa[j]:.4g} 1/m; expected "
                    f"|curvature| <= {MAX_CURVATURE:g} 1/m (radius >= "
                    f"{1.0 / MAX_CURVATURE:g} m)", int(ln[j]))
    closed = bool(closed_decl)
    m = max(3, int(round(length / h)))
    if closed:  # the last row is the finish line, which is the start
        s_new = np.linspace(0.0, length, m, endpoint=False)
    else:
        s_new = np.linspace(0.0, length, m + 1)
    k_new = np.interp(s_new, s, kappa)
    heading = _heading_net(s, kappa, length, False)
    track = Track.from_curvature(s_new, k_new, 0.0, 0.0, closed=closed, name=_logged_name(
        f, info), source=f.label, length=length if closed else None)
    meta: dict[str, Any] = {"net_heading_deg": math.degrees(heading),
                            "filter_s": LOGGED_FILTER_S if win > 1 else 0.0,
                            "input_points": int(len(dist))}
    if closed:
        turns = round(heading / (2.0 * math.pi))
        herr = math.degrees(heading - 2.0 * math.pi * turns)
        gap = track.closure_gap
        if abs(turns) != 1 or abs(herr) > 60.0 or gap > 0.1 * length:
            raise f.err(f"declared closed (Config), but the logged curvature turns "
                        f"{math.degrees(heading):.0f} deg and ends {gap:.0f} m from the "
                        "start; expected a net heading within 60 deg of +-360 deg and a gap "
                        "under 10 % of the length, or 'Config,Open'", field="Config")
        x, y = _close_map(track, turns)
        meta.update({"heading_error_deg": herr, "closure_gap_raw_m": gap})
        track = replace(track, x=x, y=y)
    track.meta.update(meta)
    _check_simple(f, track, s, ln)
    return track


def _logged_name(f: _File, info: dict[str, tuple[int, list[str]]]) -> str:
    if "name" in f.meta:
        return f.meta["name"][1]
    if "name" in info and info["name"][1] and info["name"][1][0]:
        return info["name"][1][0]
    return f.path.stem


def _close_map(track: Track, turns: int) -> tuple[np.ndarray, np.ndarray]:
    """OpenLAP's map closing: spread the heading and position errors linearly over s.

    Only the drawn centreline (x, y) is corrected; the curvature is kept as logged.
    """
    se = np.append(track.s, track.length)
    ke = np.append(track.kappa, track.kappa[0])
    step = np.diff(se)
    psi = np.concatenate([[0.0], np.cumsum(0.5 * (ke[1:] + ke[:-1]) * step)])
    psi -= se / track.length * (psi[-1] - 2.0 * math.pi * turns)
    pm = 0.5 * (psi[1:] + psi[:-1])
    x = np.concatenate([[0.0], np.cumsum(np.cos(pm) * step)])
    y = np.concatenate([[0.0], np.cumsum(np.sin(pm) * step)])
    x -= se / track.length * x[-1]
    y -= se / track.length * y[-1]
    return x[:-1], y[:-1]


_LOADERS: dict[str, Any] = {
    "tum": _load_tum,
    "fs": _load_fs,
    "segments": _load_segments,
    "logged": _load_logged,
    "curvature": _load_curvature,
    "gps": _load_gps,
    "gpx": _load_gpx,
}
