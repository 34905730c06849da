"""Argparse building blocks shared by every hybridlap command and study.

Layer: model. Nothing here imports a solver, so the studies (which sit below the command
line) and the command line use the same parser class, number types and option groups.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from .errors import InputError


class UsageError(Exception):
    """An argparse error, re-raised so that :func:`main` prints one line."""


class Parser(argparse.ArgumentParser):
    """ArgumentParser that raises instead of printing usage and exiting."""

    def error(self, message: str) -> None:  # type: ignore[override]
        """Raise :class:`_UsageError` with argparse's message."""
        raise UsageError(f"{message} (see '{self.prog} --help')")


def parse_sets(items: Sequence[str] | None) -> dict[str, str]:
    """Parse repeated ``--set key=value`` options into an override dict.

    Parameters
    ----------
    items : sequence of str
        Each ``"dotted.path=value"``; the value is parsed by the vehicle loader.

    Returns
    -------
    dict
        ``{"dotted.path": "value"}`` in the order given (a later key wins).

    Raises
    ------
    InputError
        If an item has no ``=`` or an empty key.
    """
    out: dict[str, str] = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key or not value.strip():
            raise InputError(f"expected key=value (e.g. driveline.final_drive=12), "
                             f"got {item!r}", "--set")
        out[key] = value.strip()
    return out


def finite_number(text: str) -> float:
    """Argparse type: a finite float."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def positive_number(text: str) -> float:
    """Argparse type: a finite float > 0."""
    v = finite_number(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return v


def nonneg_number(text: str) -> float:
    """Argparse type: a finite float >= 0."""
    v = finite_number(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


def whole_number(lo: int, hi: int | None = None,
                 what: str = "a whole number") -> Callable[[str], int]:
    """Return an argparse type for a whole number in ``[lo, hi]`` (``what`` names it)."""
    def conv(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if v < lo or (hi is not None and v > hi):
            rng = f"from {lo} to {hi}" if hi is not None else f">= {lo}"
            raise argparse.ArgumentTypeError(f"expected {what} {rng}, got {v}")
        return v
    return conv


def jsonable(value: Any) -> Any:
    """Return ``value`` with numpy scalars made plain and non-finite floats as None."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if hasattr(value, "item") and callable(value.item):  # numpy scalar
        value = value.item()
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, int):
        return int(value)
    try:
        f = float(value)
    except (TypeError, ValueError):
        return str(value)
    return f if math.isfinite(f) else None



def finite_or_none(x: Any) -> float | None:
    """Return ``x`` as a finite float, or None (not a number, NaN or infinite).

    Parameters
    ----------
    x : object
        A number or anything else.
    """
    try:
        f = float(x)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None

#: files that mark a folder as holding an earlier run (qss/ocp ``--out``, a study, a batch)
RUN_FILES = ("summary.json", "run.json", "channels.csv", "reference.csv", "speed.png",
             "track_map.png", "torque_split.png", "report.md", "journal.sqlite")


#: files that mark an earlier run of a study in its --out folder
STUDY_RUN_FILES = ("run.json", "report.md")


def prepare_out(path: str | Path, force: bool = False,
                files: Sequence[str] = RUN_FILES, create: bool = True) -> Path:
    """Make ``path`` ready for a run's outputs, refusing to overwrite an earlier run.

    Parameters
    ----------
    path : str or Path
        The ``--out`` folder (created, with its parents, if absent).
    force : bool
        Overwrite: remove the earlier run's ``files`` first (nothing else in the folder
        is touched), so that no stale file is left beside the new ones.
    files : sequence of str
        File names that mark an earlier run (default :data:`RUN_FILES`; a study passes
        its own list).
    create : bool
        Create the folder now (False: only check, and remove with ``force``; the run makes
        the folder when it writes, so that bad input later on leaves nothing behind).

    Returns
    -------
    Path
        The folder.

    Raises
    ------
    InputError
        (``--out``) if the folder holds an earlier run and ``force`` is False, if
        ``path`` is a file, or if the folder cannot be made.
    """
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise InputError("exists and is not a folder", str(out), "--out")
    found = [name for name in files if (out / name).exists()]
    if found and not force:
        raise InputError(f"holds an earlier run ({', '.join(found[:3])}"
                         f"{', ...' if len(found) > 3 else ''}); pass --force to overwrite "
                         "it or choose another --out", str(out), "--out")
    try:
        for name in found:
            (out / name).unlink()
        if create:
            out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot write output: {exc.strerror or exc}", str(out),
                         "--out") from None
    return out


def add_force(parser: argparse.ArgumentParser) -> None:
    """Add ``--force`` (overwrite an earlier run in ``--out``) to ``parser``."""
    parser.add_argument("--force", action="store_true",
                        help="overwrite an earlier run in --out (its files are removed "
                             "first); without it, --out into such a folder is refused")


_UsageError = UsageError
_Parser = Parser


# ------------------------------------------------------------------ shared option groups
def add_car_options(p: argparse.ArgumentParser, *, required: bool = True,
                    default: str | None = None) -> None:
    """Add ``--vehicle`` and ``--set`` (the car and its overrides) to ``p``.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The parser (or argument group) to extend.
    required : bool
        Whether ``--vehicle`` must be given.
    default : str, optional
        The vehicle when ``--vehicle`` is not given (``required=False``).
    """
    p.add_argument("--vehicle", required=required, default=default, metavar="NAME|PATH",
                   help="bundled vehicle name (see 'hybridlap vehicle list') or TOML file"
                        + (f" (default {default})" if default else ""))
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a vehicle parameter by dotted path, in file units "
                        "(e.g. driveline.final_drive=12, engine.rev_limit_rpm=10500); "
                        "repeatable")


def add_track_options(p: argparse.ArgumentParser, *, required: bool = True,
                      ds_help: str = "resample the track to this spacing (m)") -> None:
    """Add ``--track``, ``--ds`` and ``--smoothing`` (the circuit as loaded) to ``p``.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The parser (or argument group) to extend.
    required : bool
        Whether ``--track`` must be given.
    ds_help : str
        Help text of ``--ds``.
    """
    from .smoothing import OPTION_HELP

    p.add_argument("--track", required=required, metavar="NAME|PATH",
                   help="bundled circuit name (see 'hybridlap track list') or track file")
    p.add_argument("--ds", type=positive_number, default=None, metavar="M", help=ds_help)
    p.add_argument("--smoothing", default=None, metavar="M|auto", help=OPTION_HELP)


def add_output_options(p: argparse.ArgumentParser, *, out_help: str) -> None:
    """Add ``--json`` and ``--out`` (what a one-lap command prints and writes) to ``p``.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The parser (or argument group) to extend.
    out_help : str
        Help text of ``--out`` (what is written there).
    """
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, metavar="DIR", help=out_help)
