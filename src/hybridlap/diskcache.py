"""The disk cache of derived data (engine tables, fitted tracks).

Files live under ``$HYBRIDLAP_CACHE_DIR`` (default ``$XDG_CACHE_HOME/hybridlap`` or
``~/.cache/hybridlap``; ``""`` switches the cache off). Each entry is one ``.npz`` named by
a SHA-256 of everything that determines it, so an entry is never stale: a changed input,
source file or library version is a new name. Writes are atomic (parallel processes never
read half a file); an unreadable entry is a miss and is rebuilt, an unwritable cache is
skipped (the data is then rebuilt every time).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np


def root() -> Path | None:
    """Return the cache folder, or None if ``HYBRIDLAP_CACHE_DIR`` is set to ``""``."""
    env = os.environ.get("HYBRIDLAP_CACHE_DIR")
    if env == "":
        return None
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "hybridlap"


def entry(kind: str, *parts: bytes | str) -> Path | None:
    """Return the file of one entry: ``<root>/<kind>/<sha256 of parts>.npz`` (None if off)."""
    base = root()
    if base is None:
        return None
    h = hashlib.sha256()
    for p in parts:
        b = p.encode() if isinstance(p, str) else p
        h.update(len(b).to_bytes(8, "little"))  # a part cannot run into the next
        h.update(b)
    return base / kind / f"{h.hexdigest()[:32]}.npz"


def load(path: Path | None) -> dict[str, np.ndarray] | None:
    """Return the arrays of an entry, or None if it is off, absent or unreadable."""
    if path is None:
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, KeyError, EOFError):
        return None


def save(path: Path | None, arrays: dict[str, Any]) -> None:
    """Write an entry atomically; skipped if the cache is off or cannot be written."""
    if path is None:
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **arrays)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError:
        pass  # a read-only home: rebuild every time
