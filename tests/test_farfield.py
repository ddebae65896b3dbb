"""The far field: uniform queries with exact UDF in the cache, the false-surface metric, the
extraction guard, and NDF's exact extraction. Shapes with known truth are built here with trimesh; one real
mesh (pymeshlab's bunny) checks the cache against trimesh's own closest-point search."""
from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest
import torch
import trimesh

from fullformer.data.cache import (
    CacheError,
    entry_path,
    entry_status,
    load_entry,
    save_entry,
)
from fullformer.data.preprocess import PrepConfig, preprocess_mesh
from fullformer.extract import ExtractionGuard, dense_point_cloud
from fullformer.farfield import evaluate_far_field, far_field_stats

SMALL = {"n_input_points": 500, "voxel_resolution": 16, "n_boundary_per_sigma": 50, "n_surface_points": 200,
         "n_fps": 64}


def _box_udf(p: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Exact unsigned distance to the surface of the axis-aligned box [-half, half] (inside and outside)."""
    q = np.abs(p) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(-q.max(axis=1), np.inf)
    return np.where(q.max(axis=1) > 0, outside, inside)


def test_cache_holds_uniform_queries_with_exact_udf(tmp_path):
    # a box with longest side 1, centred: the toolkit frame leaves it as it is, so the truth is analytic
    extents = np.array([1.0, 0.6, 0.4])
    path = tmp_path / "box.obj"
    trimesh.creation.box(extents=extents).export(path)
    entry = preprocess_mesh(path, PrepConfig(n_uniform=3000, **SMALL), seed=3, model_id="box")
    assert entry.uniform_points.shape == (3000, 3) and entry.uniform_udf.shape == (3000,)
    assert entry.uniform_points.dtype == np.float32 and np.abs(entry.uniform_points).max() <= 0.5
    # uniform over the box: every octant, and queries beyond the shape (|y| > 0.3) where NDF has few
    assert len({tuple(s) for s in (entry.uniform_points > 0).astype(int)}) == 8
    assert np.mean(np.abs(entry.uniform_points[:, 1]) > 0.3) > 0.3
    truth = _box_udf(entry.uniform_points.astype(np.float64), extents / 2)
    assert np.abs(entry.uniform_udf - truth).max() < 1e-5
    # round trip through the one schema
    save_entry(entry_path(tmp_path, "box"), entry)
    back = load_entry(entry_path(tmp_path, "box"))
    assert np.array_equal(back.uniform_points, entry.uniform_points)
    assert np.array_equal(back.uniform_udf, entry.uniform_udf)


def test_cache_uniform_udf_on_a_real_mesh_matches_trimesh(tmp_path, pymeshlab_meshes):
    from fullformer.frame import normalize_mesh
    from fullformer.meshio import load_mesh

    path = pymeshlab_meshes / "bunny.obj"
    entry = preprocess_mesh(path, PrepConfig(n_uniform=300, **SMALL), seed=0, model_id="bunny")
    mesh, _ = normalize_mesh(load_mesh(path))
    _, dist, _ = trimesh.proximity.closest_point(mesh, entry.uniform_points.astype(np.float64))
    assert np.abs(entry.uniform_udf - dist).max() < 1e-5
    assert entry.uniform_udf.max() > 0.1  # uniform queries reach far from the surface


def test_schema_v1_entry_is_stale_not_a_crash(tmp_path):
    path = tmp_path / "box.obj"
    trimesh.creation.box(extents=[1.0, 0.5, 0.5]).export(path)
    entry = preprocess_mesh(path, PrepConfig(n_uniform=100, **SMALL), seed=0, model_id="old")
    target = entry_path(tmp_path, "old")
    save_entry(target, entry)
    # rewrite as a v1 entry: no uniform arrays, schema_version 1
    with np.load(target) as data:
        arrays = {k: data[k] for k in data.files if not k.startswith("uniform")}
    arrays["schema_version"] = np.array(1, dtype=np.int32)
    np.savez(target, **arrays)
    with pytest.raises(CacheError, match="old.npz.*missing keys.*uniform"):
        load_entry(target)
    status = entry_status(target, entry.source_sha256, entry.preset, 0)
    assert status.startswith("stale:") and "uniform" in status
    assert zipfile.is_zipfile(target)


def _sphere_udf(x):
    return (x.norm(dim=-1) - 0.3).abs()


def test_far_field_metric_on_a_sphere_with_a_planted_false_surface():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.5, 0.5, size=(40000, 3)).astype(np.float32)
    true = np.abs(np.linalg.norm(pts, axis=1) - 0.3)
    slab = pts[:, 2] < -0.42                 # all of it > 0.05 from the sphere (|p| >= 0.42)

    def planted(x):
        f = _sphere_udf(x)
        return torch.where(x[:, 2] < -0.42, torch.full_like(f, 0.004), f)

    stats = evaluate_far_field(planted, pts, true, batch_size=7000)
    n_far = int((true > 0.05).sum())
    n_shell = int((true < 0.009).sum())
    assert stats["n_far"] == n_far and stats["n_false"] == int(slab.sum()) > 0
    assert stats["far_false_rate"] == pytest.approx(slab.sum() / n_far)
    assert stats["far_false_share"] == pytest.approx(slab.sum() / (slab.sum() + n_shell))
    clean = evaluate_far_field(_sphere_udf, pts, true)
    assert clean["far_false_rate"] == 0.0 and clean["far_false_share"] == 0.0 and clean["n_surface"] == n_shell
    # a field predicting 0 everywhere: every far query is false surface
    zero = far_field_stats(np.zeros_like(true), true)
    assert zero["far_false_rate"] == 1.0 and zero["far_false_share"] == pytest.approx(n_far / len(true))


def _near_sphere(points, tol=0.009):
    return np.abs(np.linalg.norm(points, axis=1) - 0.3) < tol


def test_guard_drops_a_flat_false_plateau_and_keeps_the_sphere():
    def plateau(x):  # a smooth low valley in a corner: small positive distances, gentle slope (a false far field)
        valley = 0.004 + 0.1 * (0.35 - x).clamp(min=0).norm(dim=-1)
        return torch.minimum(_sphere_udf(x), valley)

    # the resample procedure keeps what reaches f < 0.009 (the even one seeds only within 0.003 of the
    # field's surface level, below the valley's 0.004, so it never meets this plateau)
    unguarded = dense_point_cloud(plateau, n_points=4000, batch_size=8192, seed=0, guard=None, method="resample")
    assert (~_near_sphere(unguarded)).sum() > 0          # without the guard the false surface is kept
    stats = {}
    pts = dense_point_cloud(plateau, n_points=4000, batch_size=8192, seed=0, stats=stats, method="resample",
                            guard=ExtractionGuard(min_slope=0.3))  # the opt-in slope check
    assert pts.shape == (4000, 3) and _near_sphere(pts).all()
    assert stats["dropped"]["flat"] > 0 and stats["dropped"]["outside_occupancy"] == 0


def test_occupancy_guard_drops_a_false_sheet_far_from_the_input():
    from fullformer.geometry.voxel import voxelize_points

    def sheet(x):  # a V-shaped false sheet at z = -0.42: locally a perfect UDF, only the input says it is false
        return torch.minimum(_sphere_udf(x), (x[:, 2] + 0.42).abs())

    rng = np.random.default_rng(1)
    d = rng.normal(size=(3000, 3))
    occupancy = voxelize_points(0.3 * d / np.linalg.norm(d, axis=1, keepdims=True), 32)
    unguarded = dense_point_cloud(sheet, n_points=4000, batch_size=8192, seed=0)
    assert (np.abs(unguarded[:, 2] + 0.42) < 0.009).sum() > 100   # a perfect UDF there: nothing else can tell
    stats = {}
    pts = dense_point_cloud(sheet, n_points=4000, batch_size=8192, seed=0, stats=stats,
                            guard=ExtractionGuard(occupancy=occupancy))
    assert pts.shape == (4000, 3) and _near_sphere(pts).all()
    assert stats["dropped"]["outside_occupancy"] > 0
    json.dumps(stats)  # goes into reconstruct's JSON


def test_ndf_exact_extraction_on_a_sphere():
    stats = {}
    # n_seeds reduced from NDF's 200000 to keep the test fast; the procedure is the same
    pts = dense_point_cloud(_sphere_udf, n_points=3000, n_seeds=20000, seed=2, method="ndf", stats=stats)
    assert pts.shape == (3000, 3) and _near_sphere(pts).all()
    assert stats["method"] == "ndf" and stats["rounds"] >= 2        # NDF discards the first round
    assert np.array_equal(pts, dense_point_cloud(_sphere_udf, n_points=3000, n_seeds=20000, seed=2, method="ndf"))
    with pytest.raises(ValueError, match="extraction method"):
        dense_point_cloud(_sphere_udf, n_points=10, method="marching")
