"""One writer per output folder: an exclusive lock on ``FOLDER/.lock`` held while a job writes the folder.

``with run_lock(out_dir, "fullformer train vqudf"):`` takes the lock or raises :class:`RunLockedError`
(a RuntimeError whose message names the folder and the process holding it). The lock is an
``fcntl.flock`` on the lock file, so the operating system releases it when the holder exits in any way,
SIGKILL included: a lock left by a crashed job is stale and the next job simply takes it. While held, the
file says who holds it (JSON: pid, host, command, argv, started_utc); on a normal exit it is removed.

Under ``torchrun`` only rank 0 writes, so only rank 0 locks: the caller passes ``enabled=dist.is_main``.
A process that already holds a folder's lock may enter it again (nested calls of one job are not two
writers). ``flock`` works across processes of one machine and, on Linux, over NFS (emulated with POSIX
locks); two machines writing one folder on a file system without lock support are not detected.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import fcntl
import json
import os
import socket
import sys
import time
from pathlib import Path

from .fileio import check_writable_space, output_error

LOCK_NAME = ".lock"

# Locks this process holds: resolved folder -> [fd, depth]. Lets one job re-enter its own lock.
_HELD: dict[str, list] = {}


class RunLockedError(RuntimeError):
    """Another process holds the folder's lock. ``folder``: the folder; ``holder``: what its lock file
    says (pid, host, command, started_utc; empty when it could not be read)."""

    def __init__(self, folder, holder_info: dict | None):
        self.folder = str(folder)
        self.holder = dict(holder_info or {})
        super().__init__(f"{self.folder} is in use: {describe_holder(self.holder)} is writing it (lock file "
                         f"{Path(self.folder) / LOCK_NAME}); wait until it ends, stop it, or choose another "
                         "output folder")


def describe_holder(info: dict) -> str:
    """'pid 123 on host (`fullformer train vqudf`, since 2025-01-01T10:00:00+00:00)' from lock-file info."""
    if not info.get("pid"):
        return "another process (its details could not be read)"
    return (f"pid {info.get('pid')} on {info.get('host', '?')} (`{info.get('command', '?')}`, since "
            f"{info.get('started_utc', '?')})")


def read_holder(folder) -> dict:
    """What ``FOLDER/.lock`` says about its holder ({} when there is no lock file or it is empty/torn)."""
    path = Path(folder) / LOCK_NAME
    for _ in range(5):  # the holder may be between truncating and writing its record
        try:
            text = path.read_text()
        except OSError:
            return {}
        if text.strip():
            try:
                info = json.loads(text)
                return info if isinstance(info, dict) else {}
            except json.JSONDecodeError:
                pass
        time.sleep(0.02)
    return {}


def is_locked(folder) -> bool:
    """Whether some process (this one included) holds ``folder``'s lock right now."""
    path = Path(folder) / LOCK_NAME
    if str(Path(folder).resolve()) in _HELD:
        return True
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)
    return False


@contextlib.contextmanager
def run_lock(folder, command: str, enabled: bool = True):
    """Hold the exclusive lock of ``folder`` (created when missing) for the ``with`` block.

    command: what is writing (e.g. "fullformer encode"), recorded for the message another process gets.
    enabled: False does nothing (the non-zero ranks of a torchrun job). Yields the holder record written
    into the lock file (None when disabled). Raises :class:`RunLockedError` when another process holds it.
    """
    if not enabled:
        yield None
        return
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise output_error(folder / LOCK_NAME, exc) from exc
    key = str(folder.resolve())
    if key in _HELD:  # this process already writes the folder
        _HELD[key][1] += 1
        try:
            yield _HELD[key][2]
        finally:
            _HELD[key][1] -= 1
        return
    check_writable_space(folder)  # a full disk fails now, with the reason, not at the first checkpoint
    path = folder / LOCK_NAME
    fd = _acquire(path, folder)
    info = {"pid": os.getpid(), "host": socket.gethostname(), "command": str(command),
            "argv": list(sys.argv),
            "started_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
    except OSError:
        pass  # the lock itself holds; only the holder's description is missing
    _HELD[key] = [fd, 1, info]
    try:
        yield info
    finally:
        del _HELD[key]
        # Unlink while still holding the lock: a process that opened the old file meanwhile finds it gone
        # from the folder after locking it, and retries on a fresh file (see _acquire).
        with contextlib.suppress(OSError):
            os.unlink(path)
        os.close(fd)  # releases the flock


def _acquire(path: Path, folder: Path) -> int:
    """Open + exclusively flock ``path``; retry when the file was replaced between open and lock."""
    for _ in range(100):
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as exc:
            raise _folder_error(folder, exc) from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise RunLockedError(folder, read_holder(folder)) from None
            raise _folder_error(folder, exc) from exc
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)  # the holder released and removed it just now: lock the current file instead
    raise RuntimeError(f"{path}: could not take the lock (the lock file keeps being replaced)")


def _folder_error(folder: Path, exc: OSError) -> OSError:
    return output_error(folder / LOCK_NAME, exc)
