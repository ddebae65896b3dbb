"""Atomic file writing (temp file in the same folder + ``os.replace``) and small JSON/JSONL helpers.

A killed job never leaves a half-written output under the final name: readers see the old file or the new
one, nothing in between.
"""
from __future__ import annotations

import contextlib
import json
import os
import sys
import tempfile
import time
from pathlib import Path


_UMASK = os.umask(0)
os.umask(_UMASK)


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
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600 files; outputs get the usual permissions
        for guard in _COMMIT_GUARDS:
            guard()
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_text_atomic(path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json_atomic(path, obj, indent: int = 2) -> None:
    write_text_atomic(path, json.dumps(obj, indent=indent, sort_keys=False, default=_json_default) + "\n")


def append_jsonl(path, obj) -> None:
    """Append one JSON object as a line and flush it to disk (a crash loses at most the line being written)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    line = json.dumps(obj, default=_json_default) + "\n"
    with open(path, "a") as fh:
        fh.write(line)
        fh.flush()
        os.fsync(fh.fileno())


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
