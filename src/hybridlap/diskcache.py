"""The disk cache of derived data (engine tables, fitted tracks).

Files live under ``$HYBRIDLAP_CACHE_DIR`` (default ``$XDG_CACHE_HOME/hybridlap`` or
``~/.cache/hybridlap``; ``""`` switches the cache off). Each entry is one ``.npz`` named by
a SHA-256 of everything that determines it, so an entry is never stale: a changed input,
source file or library version is a new name. Writes are atomic (parallel processes never
read half a file); an unreadable entry is a miss and is rebuilt, an unwritable cache is
skipped (the data is then rebuilt every time).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

#: the kinds of entry (one folder each); only files in these are ever removed
KINDS = ("engine_tables", "tracks")


def root() -> Path | None:
    """Return the cache folder, or None if ``HYBRIDLAP_CACHE_DIR`` is set to ``""``."""
    env = os.environ.get("HYBRIDLAP_CACHE_DIR")
    if env == "":
        return None
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "hybridlap"


@functools.lru_cache(maxsize=1)
def code_key() -> bytes:
    """Return the package's source and numpy's and scipy's versions, for an entry's key.

    What the cached data is computed by: any change of hybridlap's model code or of those
    libraries names new entries.
    """
    files = sorted(Path(__file__).resolve().parent.glob("*.py"))
    parts = [p.read_bytes() for p in files] + [np.__version__.encode()]
    spec = importlib.util.find_spec("scipy")  # its version file, without importing scipy
    if spec is not None and spec.origin:
        ver = Path(spec.origin).parent / "version.py"
        parts.append(ver.read_bytes() if ver.is_file() else spec.origin.encode())
    return b"\0".join(parts)


def entry(kind: str, *parts: bytes | str) -> Path | None:
    """Return the file of one entry: ``<root>/<kind>/<sha256 of parts>.npz`` (None if off)."""
    if kind not in KINDS:
        raise ValueError(f"unknown cache kind {kind!r}; expected one of {KINDS}")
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
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix="tmp", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **arrays)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError:
        pass  # a read-only home: rebuild every time


def _entries(base: Path) -> list[Path]:
    """Return the cache's own files: ``<kind>/<32 hex>.npz`` and unfinished ``tmp*.tmp``."""
    out = []
    for kind in KINDS:
        for p in sorted((base / kind).glob("*")):
            hexname = len(p.stem) == 32 and all(ch in "0123456789abcdef" for ch in p.stem)
            ours = (p.suffix == ".npz" and hexname) or \
                (p.suffix == ".tmp" and p.name.startswith("tmp"))
            if ours and p.is_file():
                out.append(p)
    return out


def usage() -> dict[str, tuple[int, int]]:
    """Return the files and bytes of each kind of entry (``{}`` if the cache is off)."""
    base = root()
    if base is None or not base.is_dir():
        return {}
    out: dict[str, tuple[int, int]] = {}
    for p in _entries(base):
        n, size = out.get(p.parent.name, (0, 0))
        out[p.parent.name] = (n + 1, size + p.stat().st_size)
    return out


def clear() -> tuple[int, int]:
    """Remove every entry (only the cache's own files); return the files and bytes removed."""
    base = root()
    if base is None or not base.is_dir():
        return 0, 0
    n = size = 0
    for p in _entries(base):
        try:
            s = p.stat().st_size
            p.unlink()
        except OSError:
            continue  # removed meanwhile by another process
        n, size = n + 1, size + s
    return n, size
