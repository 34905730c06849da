"""Errors raised for bad user input.

Every loader raises :class:`InputError` with the file, the line or field, and what
was expected, so that the CLI can print one line and exit non-zero.
"""

from __future__ import annotations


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
