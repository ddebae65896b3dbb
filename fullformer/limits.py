"""Bounds on user-given sizes, seeds, worker counts and rates, checked before any work starts.

Each function takes the value and the ``option`` it came from (``"--points"``, ``"train.lr"``, ...), returns
the value (as an ``int`` / ``float``) when it is usable and otherwise raises ``ValueError`` whose message
names the option, the value and the limit, e.g. ``--points=10000000000 is too large: ...``. They are pure
(no imports beyond the standard library) so CLI callbacks, config checks and batch jobs all share them.

Sizes are bounded by the memory this process can get (:func:`available_memory_bytes`: ``MemAvailable`` of
``/proc/meminfo``, or ``os.sysconf`` where there is none, capped by a cgroup memory limit when one is set)
and a per-item cost model (bytes per point or per grid node). The models are deliberately rough upper
bounds of what the toolkit's code allocates: a request they refuse cannot fit; one they accept may still be
slow.
"""
from __future__ import annotations

import math
import numbers
import os
from pathlib import Path

# Cost models (bytes per item). Dense extraction keeps, per final point, the point and its
# candidates over a few refinement rounds, the UDF values and gradients of each batch and the output
# arrays: about 200 B. A grid of R^3 nodes (meshing, interior voxels) holds a few float32 / bool arrays
# per node: 16 B.
BYTES_PER_EXTRACTED_POINT = 200
BYTES_PER_GRID_NODE = 16
# Preprocessing and interior scoring, per surface sample or UDF query: float64 samples, float32 copies, the
# exact distance and the distance query's own buffers (~130 B); per voxel of the interior grid: bool grids,
# distance transforms and labels (~40 B).
BYTES_PER_PREP_SAMPLE = 128
BYTES_PER_INTERIOR_VOXEL = 40
SEED_LIMIT = 2 ** 32          # numpy's legacy seeding and most tools take 32-bit seeds
WORKERS_PER_CORE = 4          # more processes than this per core only thrash


def available_memory_bytes() -> int | None:
    """Bytes of memory this process can still allocate, or None when the system does not say.

    ``MemAvailable`` from ``/proc/meminfo`` (Linux), else ``SC_AVPHYS_PAGES x SC_PAGE_SIZE``; capped by the
    cgroup (v2 ``memory.max - memory.current`` or v1 ``limit - usage``) when a limit is set.
    """
    candidates = []
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                candidates.append(int(line.split()[1]) * 1024)
                break
    except (OSError, ValueError, IndexError):
        pass
    if not candidates:
        try:
            candidates.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (ValueError, OSError, AttributeError):
            pass
    cgroup = _cgroup_headroom()
    if cgroup is not None:
        candidates.append(cgroup)
    positive = [c for c in candidates if c > 0]
    return min(positive) if positive else None


def _cgroup_headroom() -> int | None:
    pairs = ((Path("/sys/fs/cgroup/memory.max"), Path("/sys/fs/cgroup/memory.current")),
             (Path("/sys/fs/cgroup/memory/memory.limit_in_bytes"), Path("/sys/fs/cgroup/memory/memory.usage_in_bytes")))
    for limit_file, usage_file in pairs:
        try:
            raw = limit_file.read_text().strip()
            if raw == "max":
                return None
            limit = int(raw)
            if limit >= 1 << 60:  # v1 writes a huge number for "no limit"
                return None
            return max(0, limit - int(usage_file.read_text().strip()))
        except (OSError, ValueError):
            continue
    return None


def format_bytes(n: float) -> str:
    """``1536`` -> ``'1.5 KiB'`` (binary units, 3 significant digits)."""
    n = float(n)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} PiB"  # pragma: no cover


def _integer(value, option: str, allowed: str) -> int:
    """``value`` as an int when it is one (an int, or an integral float such as 1e4 is NOT accepted: a
    size typed as 1e10 is a typo more often than a wish), else ValueError naming the option."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{option}={value!r} is not an integer (allowed: {allowed})")
    return int(value)


def check_memory(option: str, value, need_bytes: float, what: str, available: int | None = None) -> None:
    """Raise ValueError when ``need_bytes`` (what ``option=value`` would allocate) exceeds the available
    memory. ``what`` says how the need was estimated (e.g. "200 B per point"). ``available``: bytes (tests);
    default :func:`available_memory_bytes`; None there: no bound is applied."""
    available = available_memory_bytes() if available is None else available
    if available is None or need_bytes <= available:
        return
    raise ValueError(f"{option}={value!r} is too large: it needs about {format_bytes(need_bytes)} of memory "
                     f"({what}), but only {format_bytes(available)} is available on this machine")


def check_count(n, option: str, bytes_each: float, what: str = "items", minimum: int = 1,
                available: int | None = None) -> int:
    """``n`` items of ``bytes_each`` bytes: an integer >= ``minimum`` whose total fits in memory."""
    n = _integer(n, option, f"an integer >= {minimum}")
    if n < minimum:
        raise ValueError(f"{option}={n} is out of range (allowed: an integer >= {minimum})")
    avail = available_memory_bytes() if available is None else available
    limit = f"; at most {int(avail // bytes_each):,} {what} fit" if avail else ""
    try:
        check_memory(option, n, n * bytes_each, f"{bytes_each:g} B per {what.rstrip('s')}", avail)
    except ValueError as exc:
        raise ValueError(f"{exc}{limit}") from None
    return n


def check_point_count(n, option: str = "--points", bytes_per_point: float = BYTES_PER_EXTRACTED_POINT,
                      available: int | None = None) -> int:
    """A dense cloud size (points, >= 1) whose extraction fits in memory (``bytes_per_point`` each)."""
    return check_count(n, option, bytes_per_point, "points", minimum=1, available=available)


def check_grid_resolution(r, option: str = "--mesh-resolution", bytes_per_node: float = BYTES_PER_GRID_NODE,
                          minimum: int = 2, available: int | None = None) -> int:
    """Grid nodes per axis (>= ``minimum``) whose R^3 grid fits in memory (``bytes_per_node`` each)."""
    r = _integer(r, option, f"an integer >= {minimum}")
    if r < minimum:
        raise ValueError(f"{option}={r} is out of range (allowed: an integer >= {minimum} grid nodes per axis)")
    avail = available_memory_bytes() if available is None else available
    limit = f"; at most {int((avail / bytes_per_node) ** (1 / 3)):,} nodes per axis fit" if avail else ""
    try:
        check_memory(option, r, float(r) ** 3 * bytes_per_node, f"{r}^3 grid nodes x {bytes_per_node:g} B", avail)
    except ValueError as exc:
        raise ValueError(f"{exc}{limit}") from None
    return r


def check_seed(seed, option: str = "--seed") -> int:
    """A seed: an integer in [0, 2^32)."""
    seed = _integer(seed, option, "an integer in [0, 2^32)")
    if not 0 <= seed < SEED_LIMIT:
        raise ValueError(f"{option}={seed} is out of range (allowed: an integer in [0, {SEED_LIMIT - 1}])")
    return seed


def max_workers() -> int:
    """The largest ``--workers`` accepted: :data:`WORKERS_PER_CORE` x the CPU cores."""
    return WORKERS_PER_CORE * (os.cpu_count() or 1)


def check_workers(n, option: str = "--workers") -> int:
    """Worker processes: 1 .. 4 x the CPU cores, or -1 for one per core."""
    top = max_workers()
    allowed = f"1 .. {top} ({WORKERS_PER_CORE} x {os.cpu_count() or 1} CPU cores), or -1 for one per core"
    n = _integer(n, option, allowed)
    if not (n == -1 or 1 <= n <= top):
        raise ValueError(f"{option}={n} is out of range (allowed: {allowed})")
    return n


def _real(x, option: str, allowed: str) -> float:
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        raise ValueError(f"{option}={x!r} is not a number (allowed: {allowed})")
    return float(x)


def check_finite_positive(x, option: str) -> float:
    """A real number, finite and > 0 (learning rates, time budgets, radii)."""
    x = _real(x, option, "a finite number > 0")
    if not math.isfinite(x) or x <= 0:
        raise ValueError(f"{option}={x!r} is out of range (allowed: a finite number > 0)")
    return x


def check_finite(x, option: str) -> float:
    """A real number that is finite (no NaN, no inf)."""
    x = _real(x, option, "a finite number")
    if not math.isfinite(x):
        raise ValueError(f"{option}={x!r} is not finite (allowed: a finite number)")
    return x
