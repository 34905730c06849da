"""An exclusive lock on a batch output folder, so two runs never share one journal.

The lock is ``fcntl.flock(LOCK_EX | LOCK_NB)`` on ``DIR/batch.lock``. The kernel drops a
flock when its holder exits, however it exits (``kill -9`` included), so a lock left by a
dead run is never a stale lock: the next run simply gets it. The file also holds the
holder's pid, host and start time (JSON), only to name the holder in the refusal message
and to say when a run takes over from one that died.

The file is never deleted: unlinking it while another process waits on the old inode
would let two runs lock two different files under one name.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import time
from pathlib import Path
from typing import Any

from hybridlap import InputError

from .journal import pid_alive

LOCK_NAME = "batch.lock"


class FolderLocked(InputError):
    """Another live run holds the output folder's lock."""


class OutputLock:
    """The exclusive lock of a batch output folder (a context manager).

    Parameters
    ----------
    out_dir : str or Path
        The output folder (created if absent).
    """

    def __init__(self, out_dir: str | Path):
        self.dir = Path(out_dir)
        self.path = self.dir / LOCK_NAME
        self.fd: int | None = None
        #: the previous holder's record when it had died without releasing (else None)
        self.took_over: dict[str, Any] | None = None

    def acquire(self) -> OutputLock:
        """Take the lock, or raise :class:`FolderLocked` naming the holder's pid and host.

        Raises
        ------
        FolderLocked
            Another process holds the lock.
        OSError
            The folder or the lock file cannot be created (read-only, full, ...).
        """
        self.dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
        try:
            _flock_retry(fd)
        except BlockingIOError:
            holder = _read(fd)
            os.close(fd)
            raise FolderLocked(f"another batch run ({_who(holder)}) is using this output "
                               "folder; wait for it to finish, or choose another --out",
                               str(self.dir), "--out") from None
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.EINVAL):
                raise InputError(f"this folder's file system cannot lock files "
                                 f"({exc.strerror}); choose an --out on a local disk",
                                 str(self.dir), "--out") from None
            raise
        except BaseException:
            os.close(fd)
            raise
        prev = _read(fd)
        if prev.get("pid") and prev.get("state") == "held":
            # the kernel released its flock, so it has exited (or lost its host)
            self.took_over = prev
        try:
            _write(fd, {"pid": os.getpid(), "host": socket.gethostname(),
                        "started_at": time.time(), "state": "held"})
        except BaseException:
            os.close(fd)
            raise
        self.fd = fd
        return self

    def release(self) -> None:
        """Mark the lock released and drop it (idempotent)."""
        if self.fd is None:
            return
        fd, self.fd = self.fd, None
        try:
            _write(fd, {"pid": os.getpid(), "host": socket.gethostname(),
                        "released_at": time.time(), "state": "released"})
        except OSError:  # a full disk: the flock below is what matters
            pass
        finally:
            try:
                fcntl.flock(fd, fcntl.LOCK_UN)
            finally:
                os.close(fd)

    def took_over_note(self) -> str | None:
        """One line about the dead run whose lock was taken over, or None."""
        if self.took_over is None:
            return None
        return (f"note: took over the lock of a run that ended without releasing it "
                f"({_who(self.took_over)}); its finished tasks are kept")

    def __enter__(self) -> OutputLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


#: how long acquire() retries a lock that is busy, for ``batch status``'s probe (s)
PROBE_WAIT_S = 1.0


def _flock_retry(fd: int) -> None:
    """Take the exclusive lock, retrying for PROBE_WAIT_S; BlockingIOError if still busy."""
    deadline = time.monotonic() + PROBE_WAIT_S
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return
        except BlockingIOError:
            if time.monotonic() >= deadline:
                raise
            time.sleep(0.01)


def is_held(out_dir: str | Path) -> bool:
    """Whether a live process holds the lock of the batch folder ``out_dir`` (no change).

    Parameters
    ----------
    out_dir : str or Path
        The output folder.
    """
    # the kernel's word (a dead holder's flock is gone, whatever its record says): a
    # shared probe, held for microseconds; acquire() retries past it (PROBE_WAIT_S)
    path = Path(out_dir) / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return True
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


def _read(fd: int) -> dict[str, Any]:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        data = os.read(fd, 4096)
        rec = json.loads(data.decode("utf-8")) if data.strip() else {}
        return rec if isinstance(rec, dict) else {}
    except (OSError, ValueError):
        return {}


def _write(fd: int, rec: dict[str, Any]) -> None:
    data = json.dumps(rec).encode() + b"\n"
    os.lseek(fd, 0, os.SEEK_SET)
    os.write(fd, data)
    os.ftruncate(fd, len(data))
    os.fsync(fd)


def _who(rec: dict[str, Any]) -> str:
    """Describe a lock holder: ``pid 123 on host h, started 2026-12-17 06:10:00 UTC``."""
    if not rec.get("pid"):
        return "pid unknown"
    host = rec.get("host", "?")
    text = f"pid {rec['pid']} on host {host}"
    t = rec.get("started_at")
    if isinstance(t, int | float):
        text += f", started {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime(t))}"
    if host == socket.gethostname() and isinstance(rec["pid"], int) \
            and not pid_alive(rec["pid"]):
        text += ", no longer running"
    return text
