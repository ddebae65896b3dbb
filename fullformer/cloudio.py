"""THE point-cloud loader: one cloud (N, 3) from a file, or a set of clouds (B, P, 3) from one array file.

One cloud (:func:`load_cloud`):

==============  =================================================================================================
suffix          content
==============  =================================================================================================
``.ply``        vertices of a PLY *without faces* (a PLY with faces is a mesh: :func:`is_cloud_file` says no)
``.xyz/.txt``   one point per line, >= 3 numbers separated by spaces, tabs or commas (extra columns such as
                normals or colours are ignored); blank lines and lines starting with ``#`` / ``//`` skipped;
                UTF-8 with or without a byte-order mark, any line ending; NUL bytes refused before reading
``.npy``        an array (N, 3)
``.npz``        key ``points`` (else ``points_2048``, else the only array), shape (N, 3)
==============  =================================================================================================

A set of clouds (:func:`load_cloud_array`), as other methods write their samples: ``.npy`` (B, P, 3)
(PointFlow, DPM's ``out.npy``), ``.npz`` (key ``clouds``/``points``/``samples``, else the only array) or
``.h5``/``.hdf5`` (a dataset path such as ``02958343/test`` as DPM's ShapeNet file holds them; the only
dataset when there is one).

Coordinates are returned as they are stored (float32); no frame is applied here: the caller decides
(:mod:`fullformer.frame`, :mod:`fullformer.metrics.frames`). Every problem raises
:class:`fullformer.meshio.MeshError` naming the file and the problem.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .meshio import MeshError, check_text_file, read_text_checked

CLOUD_SUFFIXES = (".ply", ".xyz", ".txt", ".npy", ".npz")
ARRAY_SUFFIXES = (".npy", ".npz", ".h5", ".hdf5")
_NPZ_CLOUD_KEYS = ("points", "points_2048")
_NPZ_SET_KEYS = ("clouds", "points", "samples", "pointclouds")


def _ply_face_count(path: Path) -> int:
    """Number of faces a PLY header declares (0 when it declares none)."""
    with open(path, "rb") as fh:
        head = fh.read(65536)
    if not head.startswith(b"ply"):
        raise MeshError(path, "not a PLY file (no 'ply' magic)")
    end = head.find(b"end_header")
    if end < 0:
        raise MeshError(path, "PLY header has no end_header in its first 64 KiB")
    for line in head[:end].decode("ascii", "replace").splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] == "element" and parts[1] == "face":
            try:
                return int(parts[2])
            except ValueError:
                raise MeshError(path, f"PLY header: bad face count {parts[2]!r}") from None
    return 0


def is_cloud_file(path) -> bool:
    """True when ``path`` is read as a point cloud rather than a mesh: .xyz/.txt/.npy, an .npz that is not a
    cache entry, or a .ply whose header declares no faces. Raises MeshError for an unreadable PLY header."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in (".xyz", ".txt", ".npy"):
        return True
    if suffix == ".npz":
        try:
            with np.load(path) as data:
                return "voxels_packed" not in data.files  # a preprocessing cache entry is not a cloud
        except Exception as exc:
            raise MeshError(path, f"cannot read npz ({type(exc).__name__}: {exc})") from exc
    if suffix == ".ply":
        return _ply_face_count(path) == 0
    return False


def _check_cloud(path: Path, pts: np.ndarray) -> np.ndarray:
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise MeshError(path, f"expected an (N, 3) point cloud, got shape {tuple(pts.shape)}")
    if len(pts) == 0:
        raise MeshError(path, "empty point cloud (0 points)")
    if not np.all(np.isfinite(pts)):
        raise MeshError(path, f"point cloud has {int((~np.isfinite(pts)).any(axis=1).sum())} points with NaN or "
                              "infinite coordinates")
    return np.ascontiguousarray(pts, dtype=np.float32)


def _read_text(path: Path) -> np.ndarray:
    # Checked by content first (NUL bytes, UTF-16, size against memory) and read in bounded blocks, so a
    # padded or binary file is refused before a multi-gigabyte "line" is read.
    size = check_text_file(path, path.suffix[1:].upper())
    text = read_text_checked(path, size, path.suffix[1:].upper())
    rows = []
    for lineno, line in enumerate(text.split("\n"), 1):
        s = line.strip()
        if not s or s.startswith("#") or s.startswith("//"):
            continue
        fields = s.replace(",", " ").split()
        if len(fields) < 3:
            raise MeshError(path, f"line {lineno}: expected at least 3 numbers, got {len(fields)}: {s[:60]!r}")
        try:
            rows.append((float(fields[0]), float(fields[1]), float(fields[2])))
        except ValueError:
            raise MeshError(path, f"line {lineno}: not a number in {s[:60]!r}") from None
    return np.asarray(rows, dtype=np.float64).reshape(-1, 3)


def _only_or_key(path: Path, data, keys) -> np.ndarray:
    for k in keys:
        if k in data.files:
            return np.asarray(data[k])
    if len(data.files) == 1:
        return np.asarray(data[data.files[0]])
    raise MeshError(path, f"npz has none of the keys {list(keys)} and {len(data.files)} arrays "
                          f"({sorted(data.files)}); cannot tell which one holds the points")


def load_cloud(path) -> np.ndarray:
    """Read one point cloud file (see the module table) -> (N, 3) float32, coordinates as stored."""
    path = Path(path)
    if not path.is_file():
        raise MeshError(path, "no such point-cloud file" if not path.exists() else "not a regular file")
    suffix = path.suffix.lower()
    if suffix not in CLOUD_SUFFIXES:
        raise MeshError(path, f"unsupported point-cloud suffix {suffix!r} (use one of {', '.join(CLOUD_SUFFIXES)})")
    try:
        if suffix in (".xyz", ".txt"):
            pts = _read_text(path)
        elif suffix == ".npy":
            pts = np.load(path, allow_pickle=False)
        elif suffix == ".npz":
            with np.load(path, allow_pickle=False) as data:
                if "voxels_packed" in data.files:
                    raise MeshError(path, "this .npz is a preprocessing cache entry, not a point cloud")
                pts = _only_or_key(path, data, _NPZ_CLOUD_KEYS)
        else:
            faces = _ply_face_count(path)
            if faces:
                raise MeshError(path, f"PLY has {faces} faces: it is a mesh, not a point cloud")
            import trimesh

            loaded = trimesh.load(str(path), process=False)
            pts = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    except MeshError:
        raise
    except UnicodeDecodeError:
        raise MeshError(path, "not a text file (binary bytes in a .xyz/.txt)") from None
    except Exception as exc:
        raise MeshError(path, f"cannot read point cloud ({type(exc).__name__}: {exc})") from exc
    return _check_cloud(path, np.asarray(pts))


def _h5_datasets(h5file) -> list[str]:
    import h5py

    names = []
    h5file.visititems(lambda name, obj: names.append(name) if isinstance(obj, h5py.Dataset) else None)
    return sorted(names)


def load_cloud_array(path, key: str | None = None) -> np.ndarray:
    """Read a set of clouds from one array file -> (B, P, 3) float32, coordinates as stored.

    key: npz array name or HDF5 dataset path (e.g. ``02958343/test``); default: the usual names, else the
    only array / dataset in the file.
    """
    path = Path(path)
    if not path.is_file():
        raise MeshError(path, "no such array file" if not path.exists() else "not a regular file")
    suffix = path.suffix.lower()
    if suffix not in ARRAY_SUFFIXES:
        raise MeshError(path, f"unsupported array suffix {suffix!r} (use one of {', '.join(ARRAY_SUFFIXES)})")
    try:
        if suffix == ".npy":
            arr = np.load(path, allow_pickle=False)
        elif suffix == ".npz":
            with np.load(path, allow_pickle=False) as data:
                if key is not None:
                    if key not in data.files:
                        raise MeshError(path, f"npz has no array {key!r} (has {sorted(data.files)})")
                    arr = np.asarray(data[key])
                else:
                    arr = _only_or_key(path, data, _NPZ_SET_KEYS)
        else:
            import h5py

            with h5py.File(path, "r") as f:
                names = _h5_datasets(f)
                if key is None:
                    if len(names) != 1:
                        raise MeshError(path, f"HDF5 holds {len(names)} datasets ({names[:8]}); name one "
                                              "(e.g. 02958343/test)")
                    key = names[0]
                if key not in f or not hasattr(f[key], "shape"):
                    raise MeshError(path, f"HDF5 has no dataset {key!r} (has {names[:8]})")
                arr = np.asarray(f[key][()])
    except MeshError:
        raise
    except Exception as exc:
        raise MeshError(path, f"cannot read cloud array ({type(exc).__name__}: {exc})") from exc
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise MeshError(path, f"expected an array of clouds (N, P, 3), got shape {tuple(arr.shape)}")
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise MeshError(path, f"empty cloud array, shape {tuple(arr.shape)}")
    bad = ~np.isfinite(arr).all(axis=(1, 2))
    if bad.any():
        raise MeshError(path, f"{int(bad.sum())} of {len(arr)} clouds have NaN or infinite coordinates "
                              f"(first: index {int(np.argmax(bad))})")
    return np.ascontiguousarray(arr, dtype=np.float32)


# --- a cloud as the encoder's input ----------------------------------------------------------------------

CLOUD_FRAMES = ("bbox", "toolkit")


def cloud_to_entry(points, prep_cfg, seed: int = 0, frame: str = "bbox", source: str = "cloud"):
    """A point cloud (N, 3) -> a :class:`fullformer.data.cache.CacheEntry` voxelized like the training input.

    frame: "bbox" (the cloud's own bbox is centred and scaled to longest side 1, as a mesh's bbox is in
    preprocessing; right for a complete scan in any units) or "toolkit" (the cloud is already in the toolkit
    frame, e.g. a partial cloud placed where the full shape would be: its own bbox would stretch it).
    The training input is ``prep_cfg.n_input_points`` surface samples snapped to the nearest of R^3 nodes; a
    cloud with more points is subsampled to that count (seeded, without replacement) so its grid is as dense
    as the training grids; a cloud with fewer is used as it is (repeating points would add no node).
    What was done is in ``entry.meta["cloud_input"]``. The entry has no UDF samples (S = 0); its
    ``surface_points`` are the cloud in the frame (the reference for the reconstruction's Chamfer distance).
    """
    from .data.cache import CacheEntry, pack_voxels
    from .frame import FrameTransform, frame_transform_for
    from .geometry.voxel import voxelize_points

    if frame not in CLOUD_FRAMES:
        raise ValueError(f"unknown cloud frame {frame!r}; choose one of {CLOUD_FRAMES}")
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    transform = frame_transform_for(pts) if frame == "bbox" else FrameTransform.identity()
    pts_frame = transform.to_frame(pts).astype(np.float32)
    outside = int((np.abs(pts_frame) > 0.5 + 1e-6).any(axis=1).sum())
    n_in = int(prep_cfg.n_input_points)
    if len(pts_frame) > n_in:
        used = pts_frame[np.sort(np.random.default_rng(seed).choice(len(pts_frame), n_in, replace=False))]
        how = f"subsampled {len(pts_frame)} -> {n_in} (seeded, without replacement), as dense as training"
    else:
        used = pts_frame
        how = f"used as is ({len(pts_frame)} <= {n_in} training input points)"
    occupancy = voxelize_points(used, prep_cfg.voxel_resolution)
    info = {"source": source, "frame": frame, "n_cloud_points": int(len(pts)), "n_input_points": int(len(used)),
            "resampled": len(pts_frame) > n_in, "resampling": how, "voxel_resolution": int(prep_cfg.voxel_resolution),
            "occupied_nodes": int(occupancy.sum()), "points_outside_frame": outside}
    return CacheEntry(
        model_id=Path(source).stem, synset="", preset="cloud", seed=int(seed), source_sha256="",
        frame_center=np.asarray(transform.center, dtype=np.float64), frame_scale=float(transform.scale),
        input_points=used, voxel_resolution=int(prep_cfg.voxel_resolution), voxels_packed=pack_voxels(occupancy),
        sigmas=np.zeros((0,), np.float32), boundary_points=np.zeros((0, 0, 3), np.float32),
        boundary_udf=np.zeros((0, 0), np.float32), surface_points=pts_frame, surface_fps=pts_frame[:0],
        meta={"cloud_input": info})
