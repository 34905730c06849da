"""Progress reports for long work: a bar on a terminal, a plain line now and then otherwise.

Layer: model (no solver imports). One small class that every long loop uses, so progress
looks the same in ``hybridlap batch`` and the studies::

    with Progress(total=420, desc="gear grid") as bar:
        for lap in laps:
            ...
            bar.update(1)

On a terminal (``stream.isatty()``) this is a tqdm bar. Anywhere else (a log file, a pipe,
CI) it writes one plain line every ``interval`` seconds, ``desc: done/total (pct), rate,
ETA``, and a last line when it closes (with the whole run's rate and time), so a log shows
the work advancing without the bar's carriage returns. The rate and ETA of the timed lines
count from the first update, so a slow start (spawning workers, compiling) does not make
the first ETA absurd. ``enabled=False`` (``--quiet``) writes nothing.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import Any, TextIO

#: default seconds between plain progress lines
DEFAULT_INTERVAL = 5.0


def _duration(sec: float) -> str:
    """Return a short duration: ``42 s``, ``3 min 05 s``, ``2 h 04 min``."""
    if sec != sec or sec < 0:  # NaN
        return "?"
    sec = int(round(sec))
    if sec < 60:
        return f"{sec} s"
    m, s = divmod(sec, 60)
    if m < 60:
        return f"{m} min {s:02d} s"
    h, m = divmod(m, 60)
    return f"{h} h {m:02d} min"


class Progress:
    """Report the progress of ``total`` units of work on ``stream``.

    Parameters
    ----------
    total : int, optional
        Units of work in all (``None``: unknown, then no percentage and no ETA).
    desc : str
        What is being done, at the start of each line.
    stream : text stream, optional
        Where to write (default ``sys.stderr``, looked up when the object is made).
    interval : float
        Seconds between plain lines when ``stream`` is not a terminal (s, > 0).
    enabled : bool
        False writes nothing at all (``--quiet``).
    unit : str
        Name of one unit of work (``"task"``, ``"lap"``).
    initial : int
        Units already done before this run (e.g. skipped on resume); the rate and ETA
        count only the work done here.
    clock : callable, optional
        Monotonic clock in seconds (tests pass a fake one).

    Notes
    -----
    Use it as a context manager, or call :meth:`close`. :meth:`write` prints a message
    without breaking the bar.
    """

    def __init__(self, total: int | None, desc: str = "", stream: TextIO | None = None,
                 interval: float = DEFAULT_INTERVAL, enabled: bool = True, unit: str = "it",
                 initial: int = 0, clock: Callable[[], float] | None = None):
        if not interval > 0:
            raise ValueError(f"interval must be > 0 s, got {interval!r}")
        self.total = total
        self.desc = desc
        self.stream = sys.stderr if stream is None else stream
        self.interval = float(interval)
        self.enabled = bool(enabled)
        self.unit = unit
        self.initial = int(initial)
        self.n = int(initial)
        self.postfix = ""
        self.lines = 0  #: plain lines written so far
        self._clock = clock or time.monotonic
        self._t0 = self._clock()
        self._last = self._t0
        self._first: tuple[float, int] | None = None  # (time, count) at the first update
        self._closed = False
        self._bar: Any = None
        if self.enabled and _isatty(self.stream):
            from tqdm import tqdm

            self._bar = tqdm(total=total, initial=initial, desc=desc or None, unit=unit,
                             file=self.stream, dynamic_ncols=True, mininterval=0.5,
                             smoothing=0.1)

    @property
    def mode(self) -> str:
        """``"bar"`` (a terminal), ``"lines"`` (plain lines) or ``"off"``."""
        if not self.enabled:
            return "off"
        return "bar" if self._bar is not None else "lines"

    # ------------------------------------------------------------------ context manager
    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ reporting
    def update(self, n: int = 1) -> None:
        """Count ``n`` more units done (a plain line if ``interval`` has passed)."""
        self.n += n
        if self._bar is not None:
            self._bar.update(n)
        elif self.enabled:
            now = self._clock()
            if self._first is None:
                self._first = (now, self.n)
            if now - self._last >= self.interval:
                self._last = now
                self._line(now)

    def set_postfix(self, text: str) -> None:
        """Show ``text`` after the counts (e.g. ``ok=12 failed=1``)."""
        self.postfix = text
        if self._bar is not None:
            self._bar.set_postfix_str(text, refresh=False)

    def write(self, text: str) -> None:
        """Print a message on its own line, without breaking the bar."""
        if self._bar is not None:
            self._bar.write(text, file=self.stream)
        else:
            print(text, file=self.stream, flush=True)

    def line(self) -> str:
        """Return the plain progress line for now (done/total, rate, ETA)."""
        return self._format(self._clock())

    def close(self) -> None:
        """End the report: close the bar, or write a last line if any was written."""
        if self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        elif self.enabled and self.lines:
            self._line(self._clock(), final=True)

    # ------------------------------------------------------------------ internals
    def _line(self, now: float, final: bool = False) -> None:
        print(self._format(now, final), file=self.stream, flush=True)
        self.lines += 1

    def _format(self, now: float, final: bool = False) -> str:
        el = max(now - self._t0, 0.0)
        if final or self._first is None:  # over the whole run
            done, span = self.n - self.initial, el
        else:  # since the first update: start-up (worker spawn, JIT) is not work
            done, span = self.n - self._first[1], now - self._first[0]
        rate = done / span if span > 0 and done > 0 else 0.0
        head = f"{self.desc}: " if self.desc else ""
        if self.total:
            pct = 100.0 * self.n / self.total
            counts = f"{self.n}/{self.total} {self.unit}s ({pct:.0f} %)"
        else:
            counts = f"{self.n} {self.unit}s"
        parts = [counts, f"{rate:.3g} {self.unit}/s" if rate > 0 else f"? {self.unit}/s"]
        if final:
            parts.append(f"{_duration(el)} elapsed")
        elif self.total:
            left = self.total - self.n
            parts.append(f"ETA {_duration(left / rate)}" if rate > 0 else "ETA ?")
        if self.postfix:
            parts.append(self.postfix)
        return head + ", ".join(parts)


def _isatty(stream: Any) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed file
        return False
