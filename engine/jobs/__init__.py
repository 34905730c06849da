"""Bundled job files, addressable by name: ``hybridlap batch paper_gear_grid``."""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def bundled_jobs() -> dict[str, Path]:
    """Return the bundled job files by name (the file name without ``.toml``).

    Returns
    -------
    dict
        ``{name: path}``, sorted by name.
    """
    root = resources.files(__name__)
    return {Path(str(p)).stem: Path(str(p))
            for p in sorted(root.iterdir(), key=lambda p: p.name)
            if p.name.endswith(".toml")}


def resolve_job(name_or_path: str) -> str:
    """Return the path of a job given by file path or by bundled name.

    Parameters
    ----------
    name_or_path : str
        A path to a TOML job file, or the name of a bundled job (``paper_gear_grid``).

    Returns
    -------
    str
        ``name_or_path`` itself if it names an existing path (or is not a bundled name),
        else the bundled file's path.
    """
    if Path(name_or_path).exists():
        return name_or_path
    return str(bundled_jobs().get(name_or_path, name_or_path))
