"""Atomic file writing (temp file in the same folder + ``os.replace``) and small JSON/JSONL helpers.

A killed job never leaves a half-written output under the final name: readers see the old file or the new
one, nothing in between.
"""
from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import sys
import tempfile
import time
from pathlib import Path


_UMASK = os.umask(0)
os.umask(_UMASK)


class OutputError(OSError, ValueError):
    """An output cannot be written where it was asked for (read-only folder, full disk, ...). The message
    names the file, its folder and the cause; ``errno`` is the system's. A ValueError too, so every
    command that reports bad input cleanly reports this cleanly."""

    def __str__(self):
        return str(self.strerror)


# errno -> what it means for someone writing outputs; these are the user's to fix, not the toolkit's bugs.
OUTPUT_ERRNOS = {
    errno.EACCES: "permission denied: this user may not write there",
    errno.EPERM: "operation not permitted: this user may not write there",
    errno.EROFS: "the file system is read-only",
    errno.ENOSPC: "no space left on the device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EFBIG: "file too large (a file-size limit of the file system or of this process)",
    errno.ENAMETOOLONG: "file name too long",
    errno.ENOTDIR: "a path component is a file, not a folder",
    errno.EEXIST: "a file is in the way of a folder",
}


def output_error(path, exc: OSError) -> OSError:
    """``exc`` (raised while writing ``path``) as an :class:`OutputError` naming the file, its folder and
    the cause, when it is a user-fixable cause (:data:`OUTPUT_ERRNOS`); otherwise ``exc`` unchanged."""
    if isinstance(exc, OutputError) or getattr(exc, "errno", None) not in OUTPUT_ERRNOS:
        return exc
    path = Path(path) if path is not None else Path(exc.filename or "?")
    cause = OUTPUT_ERRNOS[exc.errno]
    hint = {errno.ENOSPC: "; free some space or choose an output folder on another disk",
            errno.EDQUOT: "; free some space or choose an output folder on another disk",
            errno.EROFS: "; choose an output folder on a writable disk"}.get(exc.errno,
                                                                               "; choose another output folder")
    err = OutputError(exc.errno, f"cannot write {path} (folder {path.parent}): {cause}{hint}")
    err.filename = str(path)
    return err


# Below this many free bytes a file system counts as full: no output of the toolkit fits.
FULL_DISK_BYTES = 1 << 20


def free_bytes(folder) -> int:
    """Bytes an unprivileged writer may still put on the file system holding ``folder`` (the nearest
    existing ancestor is asked); a very large number when the system cannot say."""
    folder = Path(folder)
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    try:
        st = os.statvfs(folder)
    except (OSError, AttributeError):
        return 1 << 62
    return st.f_bavail * st.f_frsize


def check_writable_space(folder) -> None:
    """Raise :class:`OutputError` when the file system holding ``folder`` is full (before a job starts
    writing there, so it fails at once with the reason instead of midway)."""
    free = free_bytes(folder)
    if free < FULL_DISK_BYTES:
        err = OutputError(errno.ENOSPC, f"cannot write outputs to {folder}: no space left on the device ({free} "
                                        "bytes free); free some space or choose an output folder on another disk")
        err.filename = str(folder)
        raise err


def _reraise(path, exc: OSError):
    clear = output_error(path, exc)
    if clear is exc:
        raise exc
    raise clear from exc


def _make_parent(path: Path) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        _reraise(path, exc)


# Checks run right before an atomic rename; one that raises cancels the write (the temp file is removed).
# A batch worker registers one that refuses to write once its parent process is gone
# (:func:`stop_with_parent`), so no output appears after the parent's death.
_COMMIT_GUARDS: list = []


class ParentGone(RuntimeError):
    """Raised in a worker process whose parent (the batch that started it) has died."""


def stop_with_parent(parent_pid: int, poll_s: float = 0.2) -> bool:
    """Make this worker process end when ``parent_pid`` (its parent) dies; idempotent. Returns True if armed.

    Only arms in a direct child of ``parent_pid`` (a local joblib/loky worker; remote Dask/Ray workers and
    the in-process sequential backend are left alone). On Linux the kernel kills the worker at the parent's
    death (``prctl(PR_SET_PDEATHSIG, SIGKILL)``, immediate even inside C code); elsewhere a daemon thread
    polls ``os.getppid()``. Either way every atomic write checks the parent first.
    """
    global _GUARDED_PARENT
    if parent_pid == os.getpid() or os.getppid() != parent_pid:
        return False
    if _GUARDED_PARENT == parent_pid:
        return True
    _GUARDED_PARENT = parent_pid

    def parent_alive() -> None:
        if os.getppid() != parent_pid:
            raise ParentGone(f"parent process {parent_pid} is gone; not writing")

    _COMMIT_GUARDS.append(parent_alive)
    armed = False
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            import signal

            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(1, int(signal.SIGKILL), 0, 0, 0) == 0  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            armed = False
    if not armed:
        import threading

        def watch():
            while os.getppid() == parent_pid:
                time.sleep(poll_s)
            os._exit(1)

        threading.Thread(target=watch, name="stop-with-parent", daemon=True).start()
    if os.getppid() != parent_pid:  # died while arming
        os._exit(1)
    return True


_GUARDED_PARENT: int | None = None


@contextlib.contextmanager
def atomic_path(path, suffix: str | None = None):
    """Yield a temporary path next to ``path``; on success it is renamed onto ``path``, on error removed.

    ``suffix`` keeps the extension tools infer formats from (e.g. ``np.savez`` appends ``.npz``).
    """
    path = Path(path)
    _make_parent(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or path.suffix, dir=path.parent)
    except OSError as exc:
        _reraise(path, exc)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600 files; outputs get the usual permissions
        for guard in _COMMIT_GUARDS:
            guard()
        os.replace(tmp, path)
    except OSError as exc:  # a full disk mid-write, a folder made read-only meanwhile: the old file stays
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        # Only errors of this write are about the output (not, say, an input read inside the block).
        if exc.filename is None or Path(exc.filename).parent == path.parent:
            _reraise(path, exc)
        raise
    except Exception as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        # Writers that wrap the OS error (torch.save says "file write failed" in a RuntimeError): a full
        # disk is still a full disk.
        if free_bytes(path.parent) < FULL_DISK_BYTES:
            raise output_error(path, OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))) from exc
        raise
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_text_atomic(path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json_atomic(path, obj, indent: int = 2) -> None:
    write_text_atomic(path, json.dumps(obj, indent=indent, sort_keys=False, default=_json_default) + "\n")


def file_sha256(path, chunk_bytes: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes (read in chunks: bounded memory for any size)."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(chunk_bytes), b""):
            digest.update(block)
    return digest.hexdigest()


def append_jsonl(path, obj) -> None:
    """Append one JSON object as a line and flush it to disk (a crash loses at most the line being written)."""
    path = Path(path)
    _make_parent(path)
    line = json.dumps(obj, default=_json_default) + "\n"
    try:
        with open(path, "a") as fh:
            fh.write(line)
            fh.flush()
            os.fsync(fh.fileno())
    except OSError as exc:
        _reraise(path, exc)


def read_jsonl(path) -> list[dict]:
    """Read a JSONL file; a torn last line (from a crash) is ignored, other bad lines raise ValueError."""
    path = Path(path)
    if not path.exists():
        return []
    rows = []
    lines = path.read_text().splitlines()
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError as exc:
            if i == len(lines) - 1:
                break
            raise ValueError(f"{path}: line {i + 1} is not JSON ({exc})") from exc
    return rows


def _json_default(obj):
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
