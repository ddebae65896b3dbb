"""The one load-validate-wrap step of the toolkit's ``.npz`` formats (cache entries, token sets).

:func:`read_npz` opens a file, checks that the members a valid file has are all there, reads the wanted
ones and turns every failure -- no such file, a torn or non-zip file, missing members -- into the format's
own error class, with a message that starts with the file's path and says what is wrong. What each format
then checks in the arrays (shapes, ranges, versions) stays with the format (:mod:`.cache`, :mod:`.tokens`).
:func:`write_npz` is the matching atomic write.
"""
from __future__ import annotations

import struct
import zipfile
import zlib
from pathlib import Path

import numpy as np

from ..fileio import atomic_path

# What np.load and reading a member raise for a file that is not a (complete) npz archive (a torn or
# corrupted header can also claim an unsupported zip version or compression: NotImplementedError, zlib.error).
NPZ_READ_ERRORS = (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError, NotImplementedError, zlib.error,
                   struct.error)


def write_npz(path, arrays: dict) -> None:
    """Write ``arrays`` (name -> array) to ``path`` atomically (temp file + rename).

    The same archive as ``np.savez`` (stored members ``<name>.npy``, zip64), but the archive is closed even
    when a write fails (a full disk): ``np.savez`` leaves it open, and its later garbage collection prints an
    "Exception ignored" traceback."""
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh, zipfile.ZipFile(fh, mode="w", compression=zipfile.ZIP_STORED,
                                                    allowZip64=True) as archive:
            for name, value in arrays.items():
                with archive.open(f"{name}.npy", "w", force_zip64=True) as member:
                    np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)


def read_npz(path, required, error: type[ValueError], what: str, *, keys=None, optional=(), not_found: str = "",
             missing: str = "", check=None) -> dict:
    """Read members of the npz file ``path`` -> {name: array}, every problem raised as ``error(message)``.

    required: members every valid file has (else "not a <what>: missing keys [...]" + ``missing``).
    keys: the members to read (default: ``required`` and those of ``optional`` the file has); one the file
    lacks is "<what> has no [...]". check(data): called on the open file before anything is read (e.g. a
    version check that raises ``error``). not_found: appended to "<what> not found" (a hint what to run).
    """
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: {what} not found{not_found}")
    try:
        with np.load(path, allow_pickle=False) as data:
            absent = [k for k in required if k not in data.files]
            if absent:
                raise error(f"{path}: not a {what}: missing keys {absent}{missing}")
            if check is not None:
                check(data)
            if keys is None:
                wanted = tuple(required) + tuple(k for k in optional if k in data.files)
            else:
                wanted = tuple(keys)
            absent = [k for k in wanted if k not in data.files]
            if absent:
                raise error(f"{path}: {what} has no {absent}")
            return {k: data[k] for k in wanted}
    except error:
        raise
    except NPZ_READ_ERRORS as exc:
        raise error(f"{path}: unreadable {what} ({type(exc).__name__}: {exc})") from exc
