"""Errors raised for bad user input, and the one guarded reader of user files.

Every loader raises :class:`InputError` with the file, the line or field, and what
was expected, so that the CLI can print one line and exit non-zero. Every text file a
user names (vehicle TOML, track file, job file) is read by :func:`read_input`, which
turns a directory, a missing, special, binary, empty, oversized or non-UTF-8 file into
an :class:`InputError` instead of an ``OSError`` or ``UnicodeDecodeError``.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

MAX_INPUT_BYTES = 128 * 1024 * 1024  #: bytes, largest input file read (128 MiB)

_BOMS = (
    (b"\xff\xfe\x00\x00", "UTF-32 (little-endian)"),
    (b"\x00\x00\xfe\xff", "UTF-32 (big-endian)"),
    (b"\xff\xfe", "UTF-16 (little-endian)"),
    (b"\xfe\xff", "UTF-16 (big-endian)"),
)


class InputError(ValueError):
    """Bad user input: a vehicle file, track file, option or job file.

    Parameters
    ----------
    message : str
        What was wrong and what was expected (with units).
    source : str, optional
        The file (or ``"--set"`` / ``"argument"``) the input came from.
    where : str, optional
        The line (``"line 12"``) or field (``"[engine] rev_limit_rpm"``).
    """

    def __init__(self, message: str, source: str | None = None, where: str | None = None):
        self.source = source
        self.where = where
        self.detail = message
        parts = [p for p in (source, where) if p]
        prefix = ": ".join(parts)
        super().__init__(f"{prefix}: {message}" if prefix else message)


def read_input(path: str | os.PathLike[str], what: str = "text file", *,
               label: str | None = None, max_bytes: int = MAX_INPUT_BYTES) -> str:
    """Read a user-given text file as UTF-8, or raise one clear :class:`InputError`.

    A UTF-8 byte-order mark is dropped and line ends are kept as in the file.

    Parameters
    ----------
    path : str or path-like
        The file.
    what : str
        What the file should be, for the message (``"vehicle TOML file"``).
    label : str, optional
        How the file is named in errors (default: ``str(path)``).
    max_bytes : int
        Largest size read (bytes); larger files are refused before reading.

    Returns
    -------
    str
        The file's text.

    Raises
    ------
    InputError
        If the path is missing, a directory or not a regular file (a FIFO or device,
        which could block or never end), unreadable, larger than ``max_bytes``, empty,
        UTF-16/UTF-32, binary (a NUL byte) or not valid UTF-8. The message names the
        file and, for bad bytes, the line and column.
    """
    label = str(path) if label is None else label
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise InputError(f"no such file; expected a {what}", label) from None
    except OSError as exc:
        raise InputError(f"cannot read the file ({exc.strerror or exc}); expected a {what}",
                         label) from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(f"is a directory; expected a {what}", label)
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"is not a regular file (a device, pipe or socket); expected a "
                         f"{what}", label)
    if st.st_size > max_bytes:
        raise InputError(f"is {_size(st.st_size)}; expected a {what} of at most "
                         f"{_size(max_bytes)}", label)
    try:
        with open(p, "rb") as fh:  # in chunks: a huge limit allocates nothing up front
            chunks, size = [], 0
            while size <= max_bytes:
                chunk = fh.read(min(1 << 20, max_bytes + 1 - size))
                if not chunk:
                    break
                chunks.append(chunk)
                size += len(chunk)
            data = b"".join(chunks)
    except OSError as exc:
        raise InputError(f"cannot read the file ({exc.strerror or exc}); expected a {what}",
                         label) from None
    if len(data) > max_bytes:  # grew while reading
        raise InputError(f"is larger than {_size(max_bytes)}; expected a {what}", label)
    if not data.strip():
        raise InputError(f"is empty; expected a {what}", label)
    for bom, name in _BOMS:
        if data.startswith(bom):
            raise InputError(f"is {name} text; expected a {what} in UTF-8 (save it as "
                             "UTF-8)", label)
    nul = data.find(b"\x00")
    if nul >= 0:
        line, col = _line_col(data, nul)
        raise InputError(f"is binary (a NUL byte at column {col}), or UTF-16 without a "
                         f"byte-order mark; expected a {what} in UTF-8", label, f"line {line}")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line, col = _line_col(data, exc.start)
        raise InputError(f"byte 0x{data[exc.start]:02x} at column {col} is not UTF-8; "
                         f"expected a {what} in UTF-8 (save it as UTF-8)", label,
                         f"line {line}") from None
    return text


def _size(n: int) -> str:
    return f"{n / 2**20:.1f} MiB" if n >= 2**20 else f"{n:,} bytes"


def _line_col(data: bytes, offset: int) -> tuple[int, int]:
    """1-based line and column (in bytes) of a byte offset."""
    line = data.count(b"\n", 0, offset) + 1
    col = offset - (data.rfind(b"\n", 0, offset) + 1) + 1
    return line, col
