"""What made an output: package versions, git commit, host, time. Every output records this."""
from __future__ import annotations

import datetime as _dt
import platform
import subprocess
from functools import lru_cache
from importlib import metadata
from pathlib import Path

TRACKED_PACKAGES = ("fullformer", "numpy", "torch", "trimesh", "open3d", "pymeshlab", "bpy", "scipy", "joblib")


@lru_cache(maxsize=1)
def versions() -> dict:
    """{package: version or None} for the packages that shape results, plus python and the git commit."""
    out = {"python": platform.python_version()}
    for name in TRACKED_PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    out["git_commit"] = _git_commit()
    return out


def _git_commit() -> str | None:
    try:
        root = Path(__file__).resolve().parent.parent
        res = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=5)
        return res.stdout.strip() or None if res.returncode == 0 else None
    except Exception:
        return None


def provenance(config: dict | None = None, **extra) -> dict:
    """A dict to store next to (or inside) an output: versions, UTC time, host, the config, extra fields."""
    record = {
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "host": platform.node(),
        "versions": versions(),
    }
    if config is not None:
        record["config"] = config
    record.update(extra)
    return record
