"""The even extraction (fullformer.extract, method "even"), on shapes built here with known area shares.

Exact UDFs of meshes made with trimesh in the test (fullformer.geometry.udf.mesh_udf_fn) and of pymeshlab's
real bunny: every part gets its area's share of the points (within sampling error), points do not pile up
on edges (the earlier "resample" procedure, kept for comparison, piles them there)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from fullformer.extract import candidate_cells, dense_point_cloud, thin_evenly
from fullformer.geometry.udf import MeshDistance, mesh_udf_fn

N = 4000


def _box_with_plate():
    """A closed box (1 x 0.6 x 0.4) with a thin closed plate (0.6 x 0.3 x 0.004) floating inside: the plate is
    an 'interior part' with an exactly known share of the area."""
    box = trimesh.creation.box(extents=(1.0, 0.6, 0.4))
    plate = trimesh.creation.box(extents=(0.6, 0.3, 0.004))
    plate.apply_translation((0.05, 0.0, -0.05))
    mesh = trimesh.util.concatenate([box, plate])
    part = np.r_[np.zeros(len(box.faces), bool), np.ones(len(plate.faces), bool)]
    return np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64), part, plate.area / mesh.area


def _share(points, vertices, faces, part):
    """Share of ``points`` whose nearest face belongs to the part, and the largest distance to the mesh."""
    md = MeshDistance(vertices, faces, n_threads=1)
    return float(part[md.closest_triangle(points)].mean()), float(md.distance(points).max())


def _binomial_tolerance(p, n, sigmas=4.0):
    return sigmas * np.sqrt(p * (1 - p) / n)


def test_a_plate_inside_a_box_gets_its_area_share():
    v, f, part, area_share = _box_with_plate()
    udf = mesh_udf_fn(v, f, n_threads=1)
    stats = {}
    pts = dense_point_cloud(udf, n_points=N, seed=0, stats=stats)
    share, worst = _share(pts, v, f, part)
    assert pts.shape == (N, 3) and worst < 1e-6 and stats["method"] == "even"
    assert abs(share - area_share) < _binomial_tolerance(area_share, N), (share, area_share)


def test_points_do_not_pile_up_on_the_edges_of_a_cube():
    cube = trimesh.creation.box(extents=(0.8, 0.8, 0.8))
    v, f = np.asarray(cube.vertices, np.float64), np.asarray(cube.faces, np.int64)
    udf = mesh_udf_fn(v, f, n_threads=1)

    def on_edge(points, tol=1e-4):  # within tol of two faces' planes at once
        near = np.abs(np.abs(points) - 0.4) < tol
        return float((near.sum(axis=1) >= 2).mean())

    even = dense_point_cloud(udf, n_points=N, seed=1)
    resample = dense_point_cloud(udf, n_points=N, seed=1, method="resample", max_rounds=20)
    # area-uniform points lie within 1e-4 of an edge with probability ~ 8 tol / 0.8 = 0.1%
    assert on_edge(even) < 0.01 < on_edge(resample), (on_edge(even), on_edge(resample))
    # and each of the 6 faces gets its sixth
    face = np.argmax(np.abs(even), axis=1) * 2 + (even[np.arange(N), np.argmax(np.abs(even), axis=1)] > 0)
    counts = np.bincount(face, minlength=6) / N
    assert np.all(np.abs(counts - 1 / 6) < _binomial_tolerance(1 / 6, N)), counts


def _bunny(meshes: Path):
    """pymeshlab's bunny (a real scan) in the toolkit frame -> (vertices (V, 3), faces (F, 3))."""
    from fullformer.frame import normalize_mesh
    from fullformer.meshio import load_mesh

    mesh, _ = normalize_mesh(load_mesh(meshes / "bunny.obj"))
    return np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)


def test_a_real_mesh_is_covered_evenly(pymeshlab_meshes):
    """pymeshlab's bunny (a real scan): the even cloud sits on the surface and its spread matches area-uniform
    samples (mean nearest-neighbour spacing within 10%)."""
    from scipy.spatial import cKDTree

    from fullformer.geometry.sampling import SurfaceSampler

    v, f = _bunny(pymeshlab_meshes)
    pts = dense_point_cloud(mesh_udf_fn(v, f, n_threads=1), n_points=N, seed=2)
    uniform = SurfaceSampler(v, f).sample(N, np.random.default_rng(3))
    assert MeshDistance(v, f, n_threads=1).distance(pts).max() < 1e-6
    spacing = [cKDTree(c).query(c, k=2)[0][:, 1].mean() for c in (pts, uniform)]
    assert abs(spacing[0] / spacing[1] - 1) < 0.1, spacing


def test_a_trained_looking_field_with_a_raised_floor_is_still_found():
    """A decoder's minima sit a little above 0: a sphere whose field bottoms out at 0.004 is measured and
    found (a fixed band f < 0.003 would find nothing)."""
    def soft_sphere(x):
        return (x.norm(dim=-1) - 0.3).abs() + 0.004

    stats = {}
    pts = dense_point_cloud(soft_sphere, n_points=2000, seed=0, stats=stats)
    assert pts.shape == (2000, 3) and np.allclose(np.linalg.norm(pts, axis=1), 0.3, atol=0.01)
    assert 0.003 < stats["surface_level"] < 0.006


def test_rounds_that_cannot_fill_the_cloud_are_topped_up_by_resampling():
    """When the band seeds are too rare for the rounds (an undertrained decoder's surface is a few shallow
    dips; here: a band of 1e-5 on a sphere whose field bottoms out at 0.002), the resample procedure fills
    the cloud, on the surface, and the stats say how many points it made; a healthy field needs none."""
    def soft_sphere(x):
        return (x.norm(dim=-1) - 0.3).abs() + 0.002

    stats = {}
    pts = dense_point_cloud(soft_sphere, n_points=2000, seed=0, band=1e-5, max_rounds=4, stats=stats)
    assert pts.shape == (2000, 3) and 0 < stats["topped_up_by_resample"] < 2000, stats
    assert np.abs(np.linalg.norm(pts, axis=1) - 0.3).max() < 0.003       # the top-up is on the surface too
    healthy = {}
    dense_point_cloud(soft_sphere, n_points=2000, seed=0, stats=healthy)
    assert healthy["kept"] == 2000 and healthy["topped_up_by_resample"] == 0


def test_even_extraction_is_seeded_and_empty_fields_return_nothing():
    def sphere(x):
        return (x.norm(dim=-1) - 0.25).abs()

    a = dense_point_cloud(sphere, n_points=1500, seed=4)
    assert np.array_equal(a, dense_point_cloud(sphere, n_points=1500, seed=4))
    assert not np.array_equal(a, dense_point_cloud(sphere, n_points=1500, seed=5))
    with pytest.warns(RuntimeWarning, match="no point"):
        empty = dense_point_cloud(lambda x: x[:, 0] * 0 + 0.5, n_points=100)
    assert empty.shape == (0, 3)


def test_candidate_cells_keep_every_cell_the_surface_crosses():
    """Refinement never drops a cell that holds surface: every point of a sphere lies in a kept cell."""
    def sphere(x):
        return (x.norm(dim=-1) - 0.3).abs()

    cells = candidate_cells(sphere, (8, 16, 32), band=0.003)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(5000, 3))
    surface = 0.3 * d / np.linalg.norm(d, axis=1, keepdims=True)
    idx = np.floor((surface + 0.5) * 32).astype(int)
    kept = {tuple(c) for c in cells.tolist()}
    assert all(tuple(i) in kept for i in idx)
    assert len(cells) < 0.2 * 32 ** 3          # and it does prune: the sphere's shell, not the box


def test_thinning_removes_a_clump_and_keeps_spread_points():
    rng = np.random.default_rng(0)
    spread = rng.uniform(-0.5, 0.5, (2000, 2))
    clump = rng.normal(0, 1e-4, (500, 2)) + 0.1
    pts = np.c_[np.r_[spread, clump], np.zeros(2500)].astype(np.float32)
    keep = thin_evenly(pts, 2000, np.random.default_rng(1))
    assert len(keep) == 2000 == len(set(keep.tolist()))
    assert (keep >= 2000).sum() < 100                 # of the 500 clumped points, few survive


def _square_udf(x, z0, half=0.3):
    """Exact UDF of the square [-half, half]^2 at height z0 (a zero-thickness sheet), torch (M, 3) -> (M,)."""
    dx, dy = (x[:, 0].abs() - half).clamp(min=0), (x[:, 1].abs() - half).clamp(min=0)
    return torch.sqrt(dx ** 2 + dy ** 2 + (x[:, 2] - z0) ** 2)


def test_decoded_field_thinning_moves_a_double_layer_toward_its_panels_share():
    """A trained field decodes a thin panel as two close layers (docs/extraction.md, "Decoded fields"): here
    two equal squares, one a single sheet, the other two sheets 0.004 apart. Seeds uniform in the band over-
    sample the double one (its band is thicker); a decoded field's thinning (decode.DECODED_FIELD_OPTIONS)
    reads the double density and moves the share toward the panels' 0.5, and keeps two single sheets equal."""
    from fullformer.decode import DECODED_FIELD_OPTIONS, decoded_field_options

    def double(x):
        return torch.minimum(_square_udf(x, -0.2), torch.minimum(_square_udf(x, 0.198), _square_udf(x, 0.202)))

    def single(x):
        return torch.minimum(_square_udf(x, -0.2), _square_udf(x, 0.2))

    def upper_share(fn, **options):
        pts = dense_point_cloud(fn, n_points=N, seed=0, floor=0.0, **options)
        return float((pts[:, 2] > 0).mean())

    plain, thinned = upper_share(double), upper_share(double, **DECODED_FIELD_OPTIONS)
    assert plain > 0.6 and thinned < plain - 0.04, (plain, thinned)
    assert abs(upper_share(single, **DECODED_FIELD_OPTIONS) - 0.5) < _binomial_tolerance(0.5, N)
    # decoded fields only: the caller's options win, and other methods get none of them
    assert decoded_field_options("even", {"oversample": 1.0})["oversample"] == 1.0
    assert decoded_field_options("resample", {}) == {}


def _softened(udf_fn, width=0.02, floor=0.002):
    """A trained-looking field with the minima of ``udf_fn`` (frame units): sqrt(u^2 + width^2) - width + floor
    bottoms out at ``floor`` on the surface and rises with slope u / sqrt(u^2 + width^2) (0.24 at 0.005 from
    it, where a true UDF has 1): a decoder's soft minimum, docs/extraction.md "Decoded fields"."""
    return lambda x: torch.sqrt(udf_fn(x) ** 2 + width ** 2) - width + floor


@pytest.mark.parametrize("shape", ["box_with_plate", "bunny"])
def test_the_valley_projection_gathers_a_soft_fields_slab_onto_its_minimum(shape, pymeshlab_meshes):
    """A soft field around a mesh built here (a box with a floating plate, pymeshlab's real bunny): one unit-
    slope step leaves the points spread across a slab around the true surface; the valley projection
    (``project="valley"``) moves them to the minimum of their descent line, the surface itself, and a fraction
    of the way thins the slab by about that fraction. The plate keeps its share of the points either way."""
    v, f, part = _box_with_plate()[:3] if shape == "box_with_plate" else (*_bunny(pymeshlab_meshes), None)
    field, md = _softened(mesh_udf_fn(v, f, n_threads=1)), MeshDistance(v, f, n_threads=1)

    def spread(**options):
        pts = dense_point_cloud(field, n_points=N, seed=0, **options)
        assert len(pts) == N
        return pts, float(np.median(md.distance(pts)))

    (step_pts, step), (valley_pts, valley) = spread(), spread(project="valley")
    _, half = spread(project="valley", valley_fraction=0.5)
    assert step > 0.002 and valley < 0.15 * step, (step, valley)
    assert valley < half < 0.75 * step, (step, half, valley)
    if part is not None:
        share = [_share(p, v, f, part)[0] for p in (step_pts, valley_pts)]
        assert abs(share[1] - share[0]) < _binomial_tolerance(share[0], N), share


def test_the_valley_projection_stops_at_the_first_minimum_of_its_line():
    """Two parallel sheets 0.02 apart: a soft one (slope 0.1, minimum 0.004) above a sharp one (a true UDF).
    The descent lines from the soft sheet's slab reach past it to the sharp sheet, whose f is lower; its
    points stay on their own sheet (the first minimum along the line: the upper sheet keeps about the share the
    unit-slope step gives it, 0.69 -> 0.66 here, where a search for the lowest value reads 0.48), each sheet's
    points gathered onto it."""
    def two_sheets(x):
        return torch.minimum(0.1 * _square_udf(x, 0.0) + 0.004, _square_udf(x, -0.02))

    pts = dense_point_cloud(two_sheets, n_points=N, seed=0, floor=0.004, project="valley")
    upper = pts[:, 2] > -0.01
    step_upper = (dense_point_cloud(two_sheets, n_points=N, seed=0, floor=0.004)[:, 2] > -0.01).mean()
    assert upper.mean() > step_upper - 0.08 and (~upper).mean() > 0.05, (upper.mean(), step_upper)
    for off in (np.abs(pts[upper, 2]), np.abs(pts[~upper, 2] + 0.02)):
        assert np.median(off) < 1e-3 and np.quantile(off, 0.95) < 2.5e-3, np.quantile(off, [0.5, 0.95])


def test_the_valley_projection_keeps_the_step_where_the_field_is_softest():
    """A box with a floating plate (built here), its field sharp-ish on the box (slope 0.5) and very soft on the
    plate (slope 0.07, a decoded thin part): with ``valley_slopes=(0.1, 0.25)`` (the decoded-field default) the
    box's points go to the valley, as with the plain valley projection, and the plate's keep the unit-slope
    step's spread, slope by slope; the share of the plate is the same for all three."""
    v, f, part, _ = _box_with_plate()
    box_udf, plate_udf = mesh_udf_fn(v, f[~part], n_threads=1), mesh_udf_fn(v, f[part], n_threads=1)

    def field(x):
        return torch.minimum(0.5 * box_udf(x), 0.07 * plate_udf(x)) + 0.002

    md = MeshDistance(v, f, n_threads=1)
    med, shares = {}, []
    for name, options in (("step", {}), ("valley", {"project": "valley"}),
                          ("ramp", {"project": "valley", "valley_slopes": (0.1, 0.25)})):
        pts = dense_point_cloud(field, n_points=N, seed=0, **options)
        on_plate, dist = part[md.closest_triangle(pts)], md.distance(pts)
        med[name] = (float(np.median(dist[on_plate])), float(np.median(dist[~on_plate])))
        shares.append(on_plate.mean())
    (plate_step, box_step), (plate_valley, box_valley), (plate_ramp, box_ramp) = med.values()
    assert box_ramp < 0.2 * box_step and box_ramp < 1.5 * box_valley + 1e-4, med
    assert plate_ramp > 0.8 * plate_step and plate_ramp > 5 * plate_valley, med
    assert max(shares) - min(shares) < _binomial_tolerance(shares[0], N), shares


def test_valley_options_are_checked():
    for bad in ({"valley_fraction": 0.0}, {"valley_samples": 2}, {"valley_slopes": (0.3, 0.1)}):
        with pytest.raises(ValueError, match="valley"):
            dense_point_cloud(lambda x: _square_udf(x, 0.0), n_points=100, project="valley", **bad)
    with pytest.raises(ValueError, match="project"):
        dense_point_cloud(lambda x: _square_udf(x, 0.0), n_points=100, project="nearest")


@pytest.mark.parametrize("method", ["even", "resample"])
def test_guard_counts_drops_for_both_toolkit_procedures(method):
    from fullformer.extract import ExtractionGuard
    from fullformer.geometry.voxel import voxelize_points

    def two_spheres(x):  # the second sphere has no input voxel near it
        return torch.minimum((x.norm(dim=-1) - 0.2).abs(), ((x - 0.35).norm(dim=-1) - 0.08).abs())

    rng = np.random.default_rng(1)
    d = rng.normal(size=(3000, 3))
    occupancy = voxelize_points(0.2 * d / np.linalg.norm(d, axis=1, keepdims=True), 32)
    stats = {}
    pts = dense_point_cloud(two_spheres, n_points=2000, seed=0, method=method, stats=stats, max_rounds=20,
                            guard=ExtractionGuard(occupancy=occupancy))
    assert np.allclose(np.linalg.norm(pts, axis=1), 0.2, atol=0.01) and stats["dropped"]["outside_occupancy"] > 0
