"""How a result was made: ``run.json`` in every results folder hybridlap writes.

``run.json`` holds the resolved arguments, every vehicle as loaded (in file units, the same
shape as its TOML file), the package version, the git commit of the source where it is a
checkout (with a flag for uncommitted changes), the date and the machine, so that any
figure or table can be traced back to the code and the inputs that made it.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import platform
import subprocess
import sys
from collections.abc import Mapping
from importlib import metadata
from pathlib import Path
from typing import Any

from .sysinfo import cpu_model

RUN_FILE = "run.json"
#: the packages whose versions are recorded
PACKAGES = ("numpy", "scipy", "casadi", "numba", "pandas", "matplotlib")


def git_commit(path: str | Path | None = None) -> dict[str, Any] | None:
    """Return the git commit of the checkout holding ``path`` (default: this package).

    Parameters
    ----------
    path : str or Path, optional
        A file or folder inside the checkout; default the folder of this module.

    Returns
    -------
    dict or None
        ``{"commit": sha, "dirty": bool}``, or None where the source is not tracked by a
        git checkout (an installed wheel, also one inside another project's checkout) or
        git is not available. ``dirty``: a tracked file changed, or an untracked ``.py``
        file in the checkout.
    """
    where = Path(path) if path is not None else Path(__file__).resolve().parent
    if where.is_file():
        where = where.parent

    def git(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(["git", "-C", str(where), *args], capture_output=True,
                              text=True, timeout=10)

    try:
        sha = git("rev-parse", "HEAD")
        # the source itself must be in that checkout's index: a package installed into a
        # venv inside some other repository is not that repository's code
        if sha.returncode != 0 or git("ls-files", "--error-unmatch", "--", ".").returncode:
            return None
        st = git("status", "--porcelain", "--untracked-files=no")
        new = git("ls-files", "--others", "--exclude-standard", "--full-name", ":/*.py")
        tracked = git("ls-files", "--full-name", ":/*.py")
    except (OSError, subprocess.SubprocessError):
        return None
    # an untracked module in a folder of tracked ones (a venv's files are not)
    dirs = {os.path.dirname(p) for p in tracked.stdout.splitlines()}
    added = [p for p in new.stdout.splitlines() if os.path.dirname(p) in dirs]
    return {"commit": sha.stdout.strip(), "dirty": bool(st.stdout.strip() or added)}


def machine() -> dict[str, Any]:
    """Return the machine facts recorded with a run (processor, cores, OS, Python)."""
    try:
        load = list(os.getloadavg())
    except OSError:  # pragma: no cover - not on every platform
        load = None
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "platform": platform.platform(),
            "python": sys.version.split()[0], "hostname": platform.node(),
            "load_average": load}


def _versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def _plain(value: Any) -> Any:
    """Return ``value`` as JSON-ready data (paths and numpy scalars made plain)."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple | set | frozenset):
        return [_plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "tolist") and callable(value.tolist):  # numpy arrays and scalars
        return _plain(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return str(value)


def run_record(command: str, arguments: Mapping[str, Any] | Any,
               vehicles: Mapping[str, Any] | None = None,
               extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Return the record of one run, ready for ``json.dump``.

    Parameters
    ----------
    command : str
        What ran, e.g. ``"hybridlap qss"`` or ``"studies.gear_opt"``.
    arguments : mapping or argparse.Namespace
        The resolved arguments (defaults filled in).
    vehicles : mapping, optional
        ``{label: Vehicle}``: each is recorded as loaded (``Vehicle.to_dict()``, file units).
    extra : mapping, optional
        Anything else worth keeping (e.g. the tracks and their spacing).

    Returns
    -------
    dict
        Keys ``command``, ``arguments``, ``vehicles``, ``hybridlap_version``, ``git``,
        ``packages``, ``date`` (UTC, ISO 8601), ``machine`` and ``extra``.
    """
    from . import __version__

    args = vars(arguments) if hasattr(arguments, "__dict__") and not isinstance(
        arguments, Mapping) else dict(arguments)
    args = {k: v for k, v in args.items() if not callable(v)}
    vehs = {label: (v.to_dict() if hasattr(v, "to_dict") else v)
            for label, v in (vehicles or {}).items()}
    return _plain({
        "command": command,
        "arguments": args,
        "vehicles": vehs,
        "hybridlap_version": __version__,
        "git": git_commit(),
        "packages": _versions(),
        "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "machine": machine(),
        "extra": dict(extra or {}),
    })


def write_run_json(out: str | Path, command: str, arguments: Mapping[str, Any] | Any,
                   vehicles: Mapping[str, Any] | None = None,
                   extra: Mapping[str, Any] | None = None) -> Path:
    """Write ``run.json`` (see :func:`run_record`) into the folder ``out``.

    Parameters
    ----------
    out : str or Path
        The results folder (created if missing).
    command, arguments, vehicles, extra
        As :func:`run_record`.

    Returns
    -------
    Path
        The file written.
    """
    return write_record(Path(out) / RUN_FILE, run_record(command, arguments, vehicles, extra))


def write_record(path: str | Path, rec: Mapping[str, Any]) -> Path:
    """Write a record of :func:`run_record` to the file ``path`` (its folder created).

    Parameters
    ----------
    path : str or Path
        The file, e.g. ``DIR/run.json``.
    rec : mapping
        The record.

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rec, indent=2, sort_keys=False) + "\n", encoding="utf-8")
    return path
