"""The toolkit's one mesh loader: OBJ, OFF, PLY, STL, GLB/GLTF -> a validated ``trimesh.Trimesh``.

Real ShapeNet files are messy (multi-group OBJ, missing ``.mtl``, polygons, duplicated vertices, broken
files). Everything that is wrong with a file raises :class:`MeshError`, whose message names the file and the
problem, so batch jobs can record it and go on.

OBJ is parsed by a strict, vectorised reader of our own (about as fast as trimesh's, but it detects
truncation, bad indices and non-numeric coordinates instead of silently dropping or mis-reading them, and
it keeps every group); it ignores materials, so a missing ``.mtl`` never matters. Other formats go through trimesh, with scenes merged into
one mesh.
"""
from __future__ import annotations

import hashlib
import os
import re
import warnings
from pathlib import Path

import numpy as np
import trimesh

SUPPORTED_SUFFIXES = (".obj", ".off", ".ply", ".stl", ".glb", ".gltf")


class MeshError(Exception):
    """A mesh file cannot be used. ``path`` is the file, ``problem`` says what is wrong."""

    def __init__(self, path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


def file_sha256(path, chunk_bytes: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(chunk_bytes), b""):
            digest.update(block)
    return digest.hexdigest()


def load_mesh(path, merge_vertices: bool = True) -> trimesh.Trimesh:
    """Load and validate a mesh file.

    Returns a ``trimesh.Trimesh`` in the file's own coordinates (source units), all parts merged, duplicated
    vertices merged when ``merge_vertices``. ``mesh.metadata`` holds ``source_path`` and ``parts`` (number of
    OBJ objects/groups or scene geometries).

    Raises MeshError for: a missing path, a directory, an empty or unreadable file, a truncated or
    malformed file, NaN/inf coordinates, face indices out of range, no faces, zero total area.
    """
    path = Path(path)
    if not path.exists():
        raise MeshError(path, "no such file")
    if path.is_dir():
        raise MeshError(path, "is a directory, expected a mesh file")
    suffix = path.suffix.lower()
    if suffix not in SUPPORTED_SUFFIXES:
        raise MeshError(path, f"unsupported format {suffix!r} (supported: {', '.join(SUPPORTED_SUFFIXES)})")
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise MeshError(path, f"cannot stat file ({exc})") from exc
    if size == 0:
        raise MeshError(path, "empty file")

    if suffix == ".obj":
        vertices, faces, parts = _read_obj(path)
    else:
        vertices, faces, parts = _read_with_trimesh(path, suffix)
    _validate_arrays(path, vertices, faces)

    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False, validate=False)
    if merge_vertices:
        mesh.merge_vertices()
    area = float(mesh.area)
    if not np.isfinite(area) or area <= 0.0:
        raise MeshError(path, f"zero total surface area ({len(mesh.faces)} faces, all degenerate)")
    mesh.metadata["source_path"] = str(path)
    mesh.metadata["parts"] = int(parts)
    return mesh


def _validate_arrays(path, vertices: np.ndarray, faces: np.ndarray) -> None:
    if len(vertices) == 0:
        raise MeshError(path, "no vertices")
    if len(faces) == 0:
        raise MeshError(path, "no faces")
    if not np.all(np.isfinite(vertices)):
        bad = int((~np.isfinite(vertices)).any(axis=1).sum())
        raise MeshError(path, f"{bad} vertices have NaN or infinite coordinates")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshError(path, f"face index out of range (indices {faces.min()}..{faces.max()}, "
                              f"{len(vertices)} vertices)")


def _read_obj(path: Path):
    """Strict OBJ reader: returns vertices (V, 3) float64, triangles (F, 3) int64, number of parts.

    Vectorised: lines are classified in one pass, numbers converted in bulk, polygons fan-triangulated per
    polygon size. Any malformed line raises MeshError with its line number.
    """
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise MeshError(path, f"cannot read file ({exc})") from exc
    if b"\x00" in raw[:4096]:
        raise MeshError(path, "binary data in an OBJ file (not a text mesh)")
    text = raw.decode("utf-8", errors="replace")
    fast = _read_obj_fast(text)
    if fast is not None:
        return fast
    # General path: one regex pass per line kind; exact errors with line numbers.
    vertex_rows = _OBJ_V.findall(text)
    face_rows = _OBJ_F.findall(text)
    if not vertex_rows and not face_rows:
        raise MeshError(path, "not an OBJ mesh (no 'v' or 'f' lines)")
    groups = set(_OBJ_GROUP.findall(text))
    vertices = _parse_obj_vertices(path, vertex_rows)
    faces = _parse_obj_faces(path, text, face_rows)
    return vertices, faces, max(1, len(groups))


def _read_obj_fast(text: str):
    """Fast path for the common case (every ``v`` line has exactly 3 numbers, every ``f`` line is a triangle
    of positive indices, with optional ``/vt/vn``): C-speed regex + ``np.fromstring``. Returns None whenever
    anything is unusual, and the strict general path then parses (and reports errors exactly)."""
    n_v = text.count("\nv ") + text.startswith("v ")
    n_f = text.count("\nf ") + text.startswith("f ")
    if n_v == 0 or n_f == 0 or "\t" in text:
        return None
    v_rows = _OBJ_V3.findall(text)
    f_rows = _OBJ_F3.findall(text)
    if len(v_rows) != n_v or len(f_rows) != n_f:
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        vertices = np.fromstring(" ".join(v_rows), sep=" ")
        faces = np.fromstring(" ".join([i for row in f_rows for i in row]), sep=" ", dtype=np.int64)
    if vertices.size != 3 * n_v or faces.size != 3 * n_f or faces.min() < 1:
        return None
    groups = set(_OBJ_GROUP.findall(text))
    return vertices.reshape(-1, 3), faces.reshape(-1, 3) - 1, max(1, len(groups))


_NUM = r"[-+0-9.eE]+"
_OBJ_V3 = re.compile(rf"^v +({_NUM} +{_NUM} +{_NUM}) *\r?$", re.M)
_OBJ_F3 = re.compile(r"^f +(\d+)[/\d]* +(\d+)[/\d]* +(\d+)[/\d]* *\r?$", re.M)  # vertex index of v/vt/vn
_OBJ_V = re.compile(r"^v[ \t]+(.*)$", re.M)
_OBJ_F = re.compile(r"^f[ \t]+(.*)$", re.M)
_OBJ_GROUP = re.compile(r"^[og][ \t]+(.*)$", re.M)
_OBJ_SLASH = re.compile(r"/\S*")


def _parse_obj_vertices(path: Path, rows: list[str]) -> np.ndarray:
    split = [r.split() for r in rows]
    lengths = np.fromiter(map(len, split), dtype=np.int64, count=len(split))
    if len(split) and lengths.min() < 3:
        bad = rows[int(np.argmax(lengths < 3))]
        raise MeshError(path, f"malformed vertex line 'v {bad}' (truncated file?)")
    # x y z [w | r g b]: keep the first three numbers
    flat = [t for s in split for t in s[:3]]
    try:
        return np.array(flat, dtype=np.float64).reshape(-1, 3)
    except ValueError:
        for r, s in zip(rows, split):
            try:
                [float(t) for t in s[:3]]
            except ValueError:
                raise MeshError(path, f"malformed vertex line 'v {r}'") from None
        raise


def _parse_obj_faces(path: Path, text: str, rows: list[str]) -> np.ndarray:
    if not rows:
        return np.zeros((0, 3), dtype=np.int64)

    def lineno(i):  # only for error messages
        match = next(m for k, m in enumerate(_OBJ_F.finditer(text)) if k == i)
        return text.count("\n", 0, match.start()) + 1

    split = [r.split() for r in _OBJ_SLASH.sub("", "\n".join(rows)).split("\n")]  # "v/vt/vn" -> "v"
    lengths = np.fromiter(map(len, split), dtype=np.int64, count=len(split))
    if lengths.min() < 3:
        i = int(np.argmax(lengths < 3))
        raise MeshError(path, f"line {lineno(i)}: face with fewer than 3 vertices 'f {rows[i]}' (truncated file?)")
    try:
        flat = np.array([t for s in split for t in s], dtype=np.int64)
    except ValueError:
        for i, s in enumerate(split):
            try:
                [int(t) for t in s]
            except ValueError:
                raise MeshError(path, f"line {lineno(i)}: malformed face 'f {rows[i]}'") from None
        raise
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    row_of = np.repeat(np.arange(len(rows)), lengths)
    if np.any(flat == 0):
        i = int(row_of[np.argmax(flat == 0)])
        raise MeshError(path, f"line {lineno(i)}: face index 0 (OBJ indices start at 1)")
    if np.any(flat < 0):
        # Negative indices count back from the vertices defined so far (rare; worth a second pass).
        v_starts = np.array([m.start() for m in _OBJ_V.finditer(text)], dtype=np.int64)
        f_starts = np.array([m.start() for m in _OBJ_F.finditer(text)], dtype=np.int64)
        n_before = np.searchsorted(v_starts, f_starts)
        flat = np.where(flat > 0, flat, n_before[row_of] + flat + 1)
    flat = flat - 1  # OBJ indices are 1-based
    if len(np.unique(lengths)) == 1 and lengths[0] == 3:
        return flat.reshape(-1, 3)
    triangles, owners = [], []
    for n in np.unique(lengths):  # fan-triangulate polygons of each size at once
        rows_n = np.flatnonzero(lengths == n)
        poly = flat[starts[rows_n][:, None] + np.arange(n)]
        for j in range(1, n - 1):
            triangles.append(np.stack([poly[:, 0], poly[:, j], poly[:, j + 1]], axis=1))
            owners.append(rows_n * 1000 + j)  # keep file order: by row, then fan position
    order = np.argsort(np.concatenate(owners), kind="stable")
    return np.concatenate(triangles)[order]


def _read_with_trimesh(path: Path, suffix: str):
    try:
        loaded = trimesh.load(str(path), file_type=suffix[1:], force=None, process=False)
    except Exception as exc:  # trimesh raises many types for broken files
        raise MeshError(path, f"cannot parse {suffix[1:].upper()} file ({type(exc).__name__}: {exc})") from exc
    if isinstance(loaded, trimesh.Scene):
        geoms = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)] if loaded.geometry else []
        if not geoms:
            raise MeshError(path, "scene contains no triangle meshes")
        parts = len(geoms)
        mesh = trimesh.util.concatenate(geoms)
    elif isinstance(loaded, trimesh.Trimesh):
        parts, mesh = 1, loaded
    else:
        raise MeshError(path, f"no triangle mesh in file (got {type(loaded).__name__})")
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    return vertices, faces, parts


def write_ply_points(path, points: np.ndarray, colors: np.ndarray | None = None) -> None:
    """Write an (N, 3) point cloud (N may be 0) as binary little-endian PLY, atomically.

    colors: optional (N, 3) uint8 RGB.
    """
    from .fileio import atomic_path

    points = np.asarray(points, dtype="<f4").reshape(-1, 3)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    rows = np.empty(len(points), dtype=fields)
    rows["x"], rows["y"], rows["z"] = points.T
    if colors is not None:
        colors = np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
        rows["red"], rows["green"], rows["blue"] = colors.T
    names = {"<f4": "float", "u1": "uchar"}
    header = "ply\nformat binary_little_endian 1.0\n" f"element vertex {len(points)}\n"
    header += "".join(f"property {names[t]} {n}\n" for n, t in fields) + "end_header\n"
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(header.encode("ascii"))
            fh.write(rows.tobytes())


def read_points(path) -> np.ndarray:
    """Read an (N, 3) float32 point cloud from ``.ply`` (vertices) or ``.npz`` (key ``points``)."""
    path = Path(path)
    if not path.is_file():
        raise MeshError(path, "no such point-cloud file")
    try:
        if path.suffix.lower() == ".npz":
            with np.load(path) as data:
                if "points" not in data:
                    raise MeshError(path, f"npz has no 'points' key (keys: {sorted(data.keys())})")
                pts = np.asarray(data["points"], dtype=np.float32)
        else:
            loaded = trimesh.load(str(path), process=False)
            if isinstance(loaded, trimesh.Scene) and not loaded.geometry:
                raise MeshError(path, "empty point cloud (0 points)")
            pts = np.asarray(loaded.vertices, dtype=np.float32)
    except MeshError:
        raise
    except Exception as exc:
        raise MeshError(path, f"cannot read point cloud ({type(exc).__name__}: {exc})") from exc
    if pts.ndim == 2 and pts.shape[1] == 3 and len(pts) == 0:
        raise MeshError(path, "empty point cloud (0 points)")
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise MeshError(path, f"expected an (N, 3) point cloud, got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise MeshError(path, "point cloud has NaN or infinite coordinates")
    return pts
