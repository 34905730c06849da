"""hybridlap.errors.read_input: the one guarded reader of user files."""

from __future__ import annotations

from pathlib import Path

import pytest

from hybridlap.errors import InputError, read_input


def test_reads_utf8_and_drops_the_bom(tmp_path: Path) -> None:
    p = tmp_path / "a.txt"
    p.write_bytes("\ufeffname = \"caf\u00e9\"\r\nx = 1\n".encode())
    assert read_input(p, "job file") == "name = \"caf\u00e9\"\r\nx = 1\n"


@pytest.mark.parametrize("data, where, needle", [
    ("abc\n".encode("utf-32"), None, "is UTF-32 (little-endian) text"),
    ("abc\n".encode("utf-16-be"), "line 1", "is binary (a NUL byte at column 1)"),
    (b"line one\nline \xff two\n", "line 2", "byte 0xff at column 6 is not UTF-8"),
    (b"\n \t\n", None, "is empty"),
])
def test_bad_bytes_name_the_line(tmp_path: Path, data: bytes, where, needle: str) -> None:
    p = tmp_path / "job.toml"
    p.write_bytes(data)
    with pytest.raises(InputError) as info:
        read_input(p, "job file")
    err = info.value
    assert err.source == str(p) and err.where == where
    assert needle in str(err) and "expected a job file" in str(err)


def test_size_limit_and_label(tmp_path: Path) -> None:
    p = tmp_path / "big.csv"
    p.write_text("x" * 2048)
    with pytest.raises(InputError, match=r"^track: is 2,048 bytes; expected a track file of "
                                         r"at most 1,024 bytes"):
        read_input(p, "track file", label="track", max_bytes=1024)
    assert len(read_input(p, max_bytes=4096)) == 2048


def test_missing_and_directory(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file; expected a vehicle file"):
        read_input(tmp_path / "nope.toml", "vehicle file")
    with pytest.raises(InputError, match="is a directory"):
        read_input(tmp_path)
    with pytest.raises(InputError, match="not a regular file"):
        read_input("/dev/null")
