"""hybridlap.progress: a bar on a terminal, plain lines elsewhere, nothing when quiet."""

from __future__ import annotations

import io
import re

import pytest

from hybridlap.progress import Progress, _duration


class TTY(io.StringIO):
    """A text stream that says it is a terminal."""

    def isatty(self) -> bool:
        return True


class Clock:
    """A fake monotonic clock, advanced by hand."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_plain_lines_every_interval_with_rate_and_eta():
    out, clk = io.StringIO(), Clock()
    with Progress(100, desc="grid", stream=out, interval=5.0, unit="lap", clock=clk) as p:
        assert p.mode == "lines"
        for _ in range(10):  # 10 laps in 4 s: under the interval, nothing written
            clk.t += 0.4
            p.update()
        assert out.getvalue() == ""
        clk.t += 1.0  # 5 s since the start, 11 laps done
        p.update()
        p.set_postfix("ok=11 failed=0")
        for _ in range(9):  # 4.5 s more: no second line yet
            clk.t += 0.5
            p.update()
        clk.t += 0.5  # 10 s, 21 laps
        p.update()
    lines = out.getvalue().splitlines()
    assert len(lines) == 3  # two timed lines and the closing one
    # the rate counts from the first update (t = 0.4 s, 1 lap): 10 laps in 4.6 s
    assert lines[0] == "grid: 11/100 laps (11 %), 2.17 lap/s, ETA 41 s"
    # 20 laps in 9.6 s: 2.08 lap/s, 79 left: 37.9 s
    assert lines[1] == "grid: 21/100 laps (21 %), 2.08 lap/s, ETA 38 s, ok=11 failed=0"
    # the closing line: the whole run, 21 laps in 10 s
    assert lines[2].startswith("grid: 21/100 laps (21 %), 2.1 lap/s, 10 s elapsed")
    assert "\r" not in out.getvalue() and "\x1b" not in out.getvalue()


def test_initial_units_do_not_count_in_the_rate():
    out, clk = io.StringIO(), Clock()
    p = Progress(1000, desc="resume", stream=out, interval=1.5, unit="task", initial=900,
                 clock=clk)
    clk.t += 1.0
    p.update(25)
    clk.t += 1.0
    p.update(25)
    p.close()
    first, last = out.getvalue().splitlines()
    # 25 done in 1 s since the first update (not 950): 25 task/s, 50 left: 2 s
    assert first == "resume: 950/1000 tasks (95 %), 25 task/s, ETA 2 s"
    assert last == "resume: 950/1000 tasks (95 %), 25 task/s, 2 s elapsed"


def test_unknown_total_has_no_percentage_nor_eta():
    out, clk = io.StringIO(), Clock()
    p = Progress(None, desc="energy", stream=out, interval=2.0, unit="lap", clock=clk)
    clk.t += 1.5
    p.update(3)
    clk.t += 1.5
    p.update(3)
    p.close()
    first = out.getvalue().splitlines()[0]
    assert first == "energy: 6 laps, 2 lap/s"


def test_slow_start_gives_no_absurd_eta():
    """Workers that take 12 s to start, then 8 laps/s: the first line has no rate yet,
    the next one the real rate (the whole run's rate would say 0.08 lap/s)."""
    out, clk = io.StringIO(), Clock()
    p = Progress(300, desc="p", stream=out, interval=5.0, unit="lap", clock=clk)
    clk.t += 12.0
    p.update()
    for _ in range(60):
        clk.t += 0.125
        p.update()
    lines = out.getvalue().splitlines()
    assert lines[0] == "p: 1/300 laps (0 %), ? lap/s, ETA ?"
    assert lines[1] == "p: 41/300 laps (14 %), 8 lap/s, ETA 32 s"


def test_short_work_writes_nothing_and_close_is_idempotent():
    out = io.StringIO()
    p = Progress(5, stream=out, interval=60.0)
    p.update(5)
    p.close()
    p.close()
    assert out.getvalue() == ""


def test_terminal_gets_a_tqdm_bar():
    out = TTY()
    with Progress(4, desc="batch", stream=out, unit="task") as p:
        assert p.mode == "bar"
        p.write("a message")
        for _ in range(4):
            p.update()
    text = out.getvalue()
    assert "\r" in text  # the bar redraws in place
    assert "a message" in text
    assert re.search(r"batch: 100%.*4/4", text)


def test_quiet_writes_nothing_on_a_terminal_or_a_file():
    for stream in (TTY(), io.StringIO()):
        clk = Clock()
        p = Progress(10, desc="x", stream=stream, enabled=False, interval=0.1, clock=clk)
        assert p.mode == "off"
        for _ in range(10):
            clk.t += 1.0
            p.update()
        p.close()
        assert stream.getvalue() == ""


def test_default_stream_is_stderr_without_a_terminal(capsys):
    p = Progress(2, desc="d", interval=1e-9)
    p.update()
    p.close()
    err = capsys.readouterr().err
    assert err.startswith("d: 1/2 its (50 %)")


def test_bad_interval_is_refused():
    with pytest.raises(ValueError, match="interval"):
        Progress(1, interval=0)


@pytest.mark.parametrize("sec,text", [(0.4, "0 s"), (42, "42 s"), (185, "3 min 05 s"),
                                      (7440, "2 h 04 min"), (float("nan"), "?")])
def test_duration(sec, text):
    assert _duration(sec) == text
