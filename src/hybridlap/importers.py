"""Track file loaders, picked by content or extension (placeholder: filled in next)."""

from __future__ import annotations

from pathlib import Path

from .errors import InputError
from .track import Track

CIRCUIT_DIR = Path(__file__).resolve().parent.parent.parent / "circuits"


def bundled_tracks() -> dict[str, Path]:
    """Return the bundled circuit files by name."""
    from importlib import resources

    try:
        root = Path(str(resources.files("hybridlap.circuits")))
    except ModuleNotFoundError:  # pragma: no cover
        root = CIRCUIT_DIR
    return {p.stem: p for p in sorted(root.iterdir())
            if p.suffix in (".csv", ".txt", ".gpx") and not p.name.startswith("_")}


def load_track(name_or_path: str | Path, ds: float | None = None) -> Track:
    """Load a track by bundled name or path (placeholder)."""
    raise InputError("not implemented yet", str(name_or_path))
