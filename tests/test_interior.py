"""THE interior definition (fullformer/geometry/interior.py), its Blender twin and both scoring backends.

Truth comes from construction: every test shape is built here with trimesh from parts whose role
(interior / exterior) is known, and a sample's truth is its face's part. Targets: per-point
accuracy >= 0.97, |interior_ratio - truth| <= 0.03, hull-only shapes <= 0.03, twin agreement >= 99.5%;
for dense point clouds of the same shapes (the definition on a disk splat): accuracy >= 0.95, hull-only
shapes <= 0.02.
"""
from __future__ import annotations

import ast
import inspect
import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import trimesh

from fullformer.geometry import interior as gi
from fullformer.geometry.interior import (
    InteriorParams,
    classify_points,
    interior_face_mask,
    sample_surface_seeded,
)
from fullformer.metrics.interior import RELIABLE_POINTS
from fullformer.synth.variants import (
    HULL_ONLY,
    VARIANTS,
    box,
    build_variant,
    grid_box_shell,
    join_parts,
    write_interior_variants,
)

N = 6000


# ----------------------------------------------------------------------------- shapes with known truth
# The variants (fullformer/synth/variants.py) are trimesh parts whose role is known by construction.


def _score(v, f, truth_faces, params=None, n=N, seed=0):
    pts, face = sample_surface_seeded(v, f, n, seed)
    pred = classify_points(v, f, pts, params)
    truth = truth_faces[face]
    return float(np.mean(pred == truth)), float(pred.mean()), float(truth.mean())


def _check(v, f, truth_faces, params=None, acc_min=0.97, ratio_tol=0.03):
    acc, ratio, true_ratio = _score(v, f, truth_faces, params)
    assert acc >= acc_min and abs(ratio - true_ratio) <= ratio_tol, (acc, ratio, true_ratio)
    return ratio


@pytest.fixture(scope="module")
def variant_files(tmp_path_factory):
    root = tmp_path_factory.mktemp("variants")
    return root, write_interior_variants(root)


# ----------------------------------------------------------------------------- the definition
@pytest.mark.parametrize("name", VARIANTS)
def test_variant_accuracy_from_written_files_and_truth(variant_files, name):
    """Every variant, read back from its OBJ + truth file: per-point accuracy >= 0.97 and
    |ratio - truth| <= 0.03 (hull-only variants: ratio <= 0.03)."""
    from fullformer.meshio import load_mesh
    from fullformer.synth.writer import read_face_truth

    root, rows = variant_files
    row = next(r for r in rows if r["variant"] == name)
    obj = root / row["synset"] / row["id"] / "models" / "model_normalized.obj"
    mesh = load_mesh(obj, merge_vertices=False)
    truth = read_face_truth(obj)
    assert len(truth) == len(mesh.faces) and (truth.any() == (name not in HULL_ONLY))
    ratio = _check(np.asarray(mesh.vertices), np.asarray(mesh.faces), truth)
    if name in HULL_ONLY:
        assert ratio <= 0.03


def test_variants_construction_is_what_it_claims():

    v, f, t = join_parts(build_variant("skin_skeleton"))
    areas = trimesh.triangles.area(v[f])
    assert areas[t].sum() / areas.sum() > 0.4  # thin parts are > 40% of the surface
    v, f, t = join_parts(build_variant("rods"))
    areas = trimesh.triangles.area(v[f])
    assert 0.3 < areas[t].sum() / areas.sum() < 0.4  # a thin-rods-in-a-box case (true ratio ~0.34)
    holed = grid_box_shell((2.0, 1.0, 1.0), 0.02, holes=[((0.0, 0.5, 0.0), 0.012)])
    assert len(holed.faces) < len(grid_box_shell((2.0, 1.0, 1.0), 0.02).faces)  # the holes are there
    with pytest.raises(ValueError, match="unknown interior variant"):
        build_variant("nope")


@pytest.mark.slow
def test_cabins_rank_above_every_hull():
    """AUC 1.0 between the variants with and without interiors (the benchmark reports it too)."""
    ratios = {}
    for name in ("cabin", "cabin_tight", "floating", "hull_arches", "hull_touching"):
        v, f, t = join_parts(build_variant(name))
        ratios[name] = _score(v, f, t, n=3000)[1]
    assert min(ratios[n] for n in ("cabin", "cabin_tight", "floating")) > max(ratios[n] for n in HULL_ONLY), ratios


def _room(size, cell, windows):
    """A closed box shell of ~``cell`` triangles (trimesh's box, subdivided) minus the faces whose centroid lies
    in one of ``windows`` ((centre (3,), half extents (3,)) boxes): a room with glass-less windows."""
    room = trimesh.creation.box(size)
    while room.edges_unique_length.max() > cell:
        room = room.subdivide()
    c = room.triangles_center
    keep = np.ones(len(room.faces), dtype=bool)
    for centre, half in windows:
        keep &= ~np.all(np.abs(c - np.asarray(centre)) <= np.asarray(half), axis=1)
    return trimesh.Trimesh(room.vertices, room.faces[keep], process=False)


@pytest.mark.parametrize("openings", ["side_windows", "roof_hatch"])
def test_room_behind_glassless_windows_is_interior(openings):
    """Built here with trimesh: a 4 x 1.8 x 1.2 room with window holes 0.4 tall (4% of the diagonal: narrower
    than twice the window ball) and a seat and a table inside: they are interior, the room's shell is not."""
    if openings == "side_windows":
        wins = [((sx * 2.0, 0.2, z), (0.05, 0.2, 0.5)) for sx in (-1, 1) for z in (-0.5, 0.7)]
    else:
        wins = [((0.3, 0.6, 0.0), (0.5, 0.05, 0.3))]
    room = _room((4.0, 1.2, 1.8), 0.06, wins)
    seat = trimesh.creation.box((0.5, 0.4, 0.5))
    seat.apply_translation((-1.0, -0.35, 0.3))
    table = trimesh.creation.box((0.8, 0.05, 0.6))
    table.apply_translation((0.8, -0.1, -0.2))
    v, f, t = join_parts([(room, False), (seat, True), (table, True)])
    acc, ratio, true_ratio = _score(v, f, t, n=4000)
    assert acc >= 0.97 and abs(ratio - true_ratio) <= 0.03, (acc, ratio, true_ratio)
    acc_off, ratio_off, _ = _score(v, f, t, InteriorParams(window_radius=0.0), n=4000)
    assert ratio_off <= 0.01 < true_ratio  # without step 4b the balls come in through the windows


def test_open_bottom_slab_and_wide_opening_are_not_cabins():
    """Built here: a closed body on four legs (the free slab under it is open below, like a car's underbody)
    is hull-only; a crate open on a whole side (wider than twice the window ball) holds no interior."""
    body = trimesh.creation.box((4.0, 0.6, 1.8))
    body.apply_translation((0.0, 0.7, 0.0))
    legs = []
    for x in (-1.6, 1.6):
        for z in (-0.7, 0.7):
            leg = trimesh.creation.cylinder(radius=0.2, height=0.4 + 1e-3, sections=24)
            leg.apply_translation((x, 0.2, z))  # touching the body's floor from below
            legs.append((leg, False))
    v, f, t = join_parts([(body, False)] + legs)
    assert _score(v, f, t, n=3000)[1] <= 0.03
    crate = _room((2.0, 1.0, 1.0), 0.06, [((0.0, 0.5, 0.0), (0.95, 0.05, 0.45))])  # the top is gone
    inner = trimesh.creation.box((0.5, 0.3, 0.3))
    inner.apply_translation((0.0, -0.3, 0.0))
    v, f, _ = join_parts([(crate, False), (inner, False)])
    pts, _ = sample_surface_seeded(v, f, 3000, 0)
    assert classify_points(v, f, pts).mean() <= 0.03  # in plain view from above: not inside anything


def test_face_mask_params_record_and_bad_input():
    v, f, t = join_parts([(box((2.0, 1.0, 1.0)), False), (box((0.5, 0.3, 0.3)), True)])
    mask = interior_face_mask(v, f)
    assert mask.shape == (len(f),) and np.array_equal(mask, t)
    rec = InteriorParams().record()
    assert rec == {"method": "closing", "resolution": 192, "closing_radius": 0.02, "min_cavity_radius": 0.03,
                   "pocket_depth": 0.03, "margin": 1.75, "window_radius": 0.08, "min_enclosed_lines": 13}
    with pytest.raises(ValueError, match="window_radius"):
        InteriorParams(window_radius=0.01)  # must exceed closing_radius (or be 0: off)
    with pytest.raises(ValueError, match="resolution"):
        InteriorParams(resolution=8)
    with pytest.raises(ValueError, match="closing_radius"):
        InteriorParams(closing_radius=0.0)
    with pytest.raises(ValueError, match="no faces"):
        classify_points(v, np.zeros((0, 3), int), v[:3])
    with pytest.raises(ValueError, match="out of range"):
        classify_points(v, f + len(v), v[:3])
    bad = v.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        classify_points(bad, f, v[:3])


def test_squared_distance_truncated_is_exact_within_k():
    from scipy import ndimage

    rng = np.random.default_rng(0)
    feat = rng.random((30, 25, 20)) < 0.002
    exact = np.rint(ndimage.distance_transform_edt(~feat) ** 2)
    for k in (3, 7, 8, 12):  # uint8 up to k = 7, uint16 above
        got = gi.squared_distance_truncated(feat, k).astype(float)
        near = exact <= k * k
        assert np.array_equal(got[near], exact[near]) and np.all(got[~near] > k * k), k


# ----------------------------------------------------------------------------- real meshes (hull-only)
@pytest.mark.parametrize("name", ["bunny.obj", "cow.obj", "airplane.obj", "bone.ply"])
def test_pymeshlab_real_meshes_are_hull_only(pymeshlab_meshes, name):
    """Real meshes nobody here wrote, all of them without interiors: each scores <= 0.03 (measured at
    10k points, seed 0: bunny 0.000, cow 0.000, airplane 0.000-0.01, bone 0.000; benchmarks/interior.py)."""
    from fullformer.meshio import load_mesh

    mesh = load_mesh(pymeshlab_meshes / name, merge_vertices=False)
    pts, _ = sample_surface_seeded(mesh.vertices, mesh.faces, N, 0)
    assert classify_points(mesh.vertices, mesh.faces, pts).mean() <= 0.03


@pytest.mark.slow
def test_pymeshlab_bunny_with_inner_copy(pymeshlab_meshes):
    from fullformer.meshio import load_mesh

    bunny = load_mesh(pymeshlab_meshes / "bunny.obj", merge_vertices=False)
    inner = bunny.copy()
    inner.apply_translation(-bunny.centroid)
    inner.apply_scale(0.3)
    inner.apply_translation(bunny.centroid)
    v, f, t = join_parts([(bunny, False), (inner, True)])
    _check(v, f, t)


# ----------------------------------------------------------------------------- the Blender twin
TWIN_FUNCTIONS = gi.TWIN_FUNCTIONS


def _function_sources(path: Path) -> dict[str, str]:
    src = path.read_text()
    lines = src.splitlines(keepends=True)
    return {n.name: "".join(lines[n.lineno - 1:n.end_lineno]) for n in ast.parse(src).body
            if isinstance(n, ast.FunctionDef)}


def test_twin_is_a_verbatim_copy_and_imports_nothing_from_the_project():
    import blender_scripts.score_interior as twin

    ours = _function_sources(Path(inspect.getsourcefile(gi)))
    theirs = _function_sources(Path(inspect.getsourcefile(twin)))
    for name in TWIN_FUNCTIONS:
        assert theirs[name] == ours[name], f"{name} differs between the module and its Blender twin"
    assert twin.SPLAT_SPACING == gi.SPLAT_SPACING
    assert twin.DEFAULTS == {"n_points": 10000, "seed": 0, **{k: v for k, v in InteriorParams().record().items()
                                                              if k != "method"}}
    tree = ast.parse(Path(inspect.getsourcefile(twin)).read_text())
    imported = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert not imported & {"fullformer", "curation", "blender_scripts", "trimesh", "open3d"}, imported


@pytest.mark.slow
def test_twin_numpy_path_agrees_point_by_point():
    import blender_scripts.score_interior as twin

    cases = [join_parts(build_variant("cabin")), join_parts(build_variant("holed_shell"))]
    for v, f, _ in cases:
        pts, _ = sample_surface_seeded(v, f, 3000, 0)
        ref = classify_points(v, f, pts)
        name, fill = twin.choose_fill("numpy")
        assert name == "numpy"
        got = twin.classify_points(v, f, pts, {}, fill)
        assert np.mean(got == ref) >= 0.995 and ref.any()
        surface = gi.splat_triangles(v, f, *gi.grid_frame(v, 64, 0.01)[:3])  # the BFS fill = scipy's labelling
        seeds = gi.border_mask(surface.shape) | (np.random.default_rng(0).random(surface.shape) < 1e-4)
        assert np.array_equal(twin.fill_numpy(~surface, seeds), gi.connected_to(~surface, seeds))


# ----------------------------------------------------------------------------- both backends
def _write_obj(path: Path, v, f) -> Path:
    lines = [f"v {x:.7f} {y:.7f} {z:.7f}" for x, y, z in v] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.slow
def test_blender_and_open3d_backends_agree_on_the_same_points(tmp_path, pymeshlab_meshes):
    from curation.blender import run_script_batch
    from curation.interior_open3d import score_model_open3d
    from fullformer.meshio import load_mesh

    cabin = join_parts(build_variant("cabin"))
    hull = join_parts(build_variant("hull_arches"))
    models = [{"id": "cabin", "path": str(_write_obj(tmp_path / "cabin.obj", *cabin[:2]))},
              {"id": "hull", "path": str(_write_obj(tmp_path / "hull.obj", *hull[:2]))},
              {"id": "cow", "path": str(pymeshlab_meshes / "cow.obj")}]
    params = {"n_points": 3000, "seed": 0, "points_dir": str(tmp_path / "pts"), **{
        k: v for k, v in InteriorParams().record().items() if k != "method"}}
    rows = {r["id"]: r for r in run_script_batch(models, params, timeout_s=120)}
    agree = total = 0
    for m in models:
        row = rows[m["id"]]
        assert row["error"] is None and row["method"] == "closing" and row["blender_version"], row
        ours = score_model_open3d(m, 3000, 0)
        assert ours["error"] is None
        dump = np.load(tmp_path / "pts" / f"{m['id']}.npz")
        mesh = load_mesh(m["path"], merge_vertices=False)
        same = classify_points(mesh.vertices, mesh.faces, dump["points"].astype(np.float64))
        agree += int((same == dump["interior"]).sum())
        total += len(same)
        assert abs(row["interior_ratio"] - ours["interior_ratio"]) <= 0.005, (row, ours)
    assert agree / total >= 0.995, agree / total
    assert rows["hull"]["interior_ratio"] <= 0.03 and rows["cow"]["interior_ratio"] <= 0.03
    assert rows["cabin"]["interior_ratio"] >= 0.1
    json.dumps(rows)  # rows are plain JSON


# ----------------------------------------------------------------------------- point clouds
# The same definition on clouds: each point splatted as a disk (CloudSplat). Clouds are area-weighted samples
# with their face ids, so each point's truth is its face's part.
CLOUD_N = 32768  # points over a shape: half the density the rule is measured right at (docs/metrics.md)


def _cloud_score(v, f, truth_faces, n=CLOUD_N, seed=0, splat=None):
    pts, face = sample_surface_seeded(v, f, n, seed)
    pred = gi.classify_cloud_points(pts, splat=splat)
    truth = truth_faces[face]
    return float(np.mean(pred == truth)), float(pred.mean()), float(truth.mean())


def test_sampled_plane_splats_without_a_hole():
    """Disks of a random sample of a square close it at voxel level: a 6-connected fill from one side of the
    square never reaches the other side (points alone leave holes everywhere)."""
    rng = np.random.default_rng(0)
    pts = np.c_[rng.random((6000, 2)), np.full(6000, 0.5)]  # the plane z = 0.5 inside the unit cube
    pts = np.r_[pts, [[0, 0, 0], [1, 1, 1]]]  # bbox corners: a cube grid
    origin, h, shape, _ = gi.grid_frame(pts, 96, 0.02)
    disks = gi.splat_disks(pts[:-2], *gi.surfel_disks(pts[:-2], gi.CloudSplat()), origin, h, shape)
    dots = np.zeros(shape, dtype=bool)
    idx = np.floor((pts[:-2] - origin) / h).astype(int)
    dots[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    inside = np.zeros(shape, dtype=bool)  # the column over the square, away from its edges
    lo, hi = np.floor((np.array([0.05, 0.05, 0.0]) - origin) / h).astype(int), \
        np.floor((np.array([0.95, 0.95, 1.0]) - origin) / h).astype(int)
    inside[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = True
    top, bottom = inside.copy(), inside.copy()
    top[:, :, :hi[2] - 1], bottom[:, :, lo[2] + 1:] = False, False
    for splat, leaks in ((disks, False), (dots, True)):
        reached = gi.connected_to(inside & ~splat, top)
        assert bool((reached & bottom).any()) == leaks
    assert disks.sum() < 3 * (shape[0] * shape[1])  # about one voxel thick, not a slab


def test_cloud_of_closed_box_with_plate_inside():
    """Built here with trimesh: a closed 2 x 1 x 1 box with a thin plate floating inside; the plate is interior,
    the box exterior (and the cloud rule agrees with the mesh rule on the same points)."""
    shell = trimesh.creation.box((2.0, 1.0, 1.0))
    plate = trimesh.creation.box((1.2, 0.02, 0.6))
    plate.apply_translation((0.1, -0.15, 0.05))
    v, f, t = join_parts([(shell, False), (plate, True)])
    pts, face = sample_surface_seeded(v, f, CLOUD_N, 0)
    pred = gi.classify_cloud_points(pts)
    truth = t[face]
    # the shell's misreads sit within ~2 % of the box's edges (disks there are tilted): 1.4 % at 20k points
    assert pred[truth].mean() >= 0.97 and pred[~truth].mean() <= 0.01, (pred[truth].mean(), pred[~truth].mean())
    assert np.mean(pred == classify_points(v, f, pts)) >= 0.98


def test_cloud_of_open_shell_holds_no_interior():
    """Built here: a bare box shell missing one side (a crate on its side) reads as exterior, like the mesh
    rule says."""
    side = _room((2.0, 1.0, 1.0), 0.06, [((1.0, 0.0, 0.0), (0.05, 0.45, 0.45))])
    v, f, _ = join_parts([(side, False)])
    assert _cloud_score(v, f, np.zeros(len(f), bool))[1] <= 0.02


@pytest.mark.xfail(strict=True, reason="known limit of the cloud rule (docs/interior.md, 'Limits'): about half "
                   "of a box standing in an open crate reads interior (0.54 of its points; the mesh rule: 0.006)")
def test_cloud_of_box_in_open_crate_holds_no_interior():
    """Built here: a crate open on its whole top with a box on its floor, in plain view: nothing is inside
    anything (the mesh rule reads 0.006 of the points interior)."""
    crate = _room((2.0, 1.0, 1.0), 0.06, [((0.0, 0.5, 0.0), (0.95, 0.05, 0.45))])
    inner = trimesh.creation.box((0.5, 0.3, 0.3))
    inner.apply_translation((0.0, -0.3, 0.0))
    v, f, _ = join_parts([(crate, False), (inner, False)])
    pts, _ = sample_surface_seeded(v, f, CLOUD_N, 0)
    pred = gi.classify_cloud_points(pts)
    assert pred.mean() <= 0.03 and np.mean(pred == classify_points(v, f, pts)) >= 0.97, pred.mean()


@pytest.mark.parametrize("name", ["cabin", "open_windows", "floating", "hull_arches", "hull_touching"])
def test_cloud_variants_dense(name):
    """Variants as dense clouds (65536 points, where the rule is measured right on every variant): per-point
    accuracy >= 0.95 against truth, hull-only <= 0.02."""
    v, f, t = join_parts(build_variant(name))
    acc, ratio, true_ratio = _cloud_score(v, f, t, n=RELIABLE_POINTS)
    assert acc >= 0.95, (acc, ratio, true_ratio)
    if name in HULL_ONLY:
        assert ratio <= 0.02, ratio


@pytest.mark.parametrize("name", ["bunny.obj", "cow.obj"])
def test_pymeshlab_real_meshes_as_clouds_are_hull_only(pymeshlab_meshes, name):
    from fullformer.meshio import load_mesh

    mesh = load_mesh(pymeshlab_meshes / name, merge_vertices=False)
    assert _cloud_score(mesh.vertices, mesh.faces, np.zeros(len(mesh.faces), bool), n=20000)[1] <= 0.02


def test_cloud_splat_settings_and_bad_input():
    assert asdict(gi.CloudSplat()) == {"neighbours": 5, "radius_scale": 1.0, "max_radius_ratio": 3.0,
                                       "extra_margin": 0.5}
    with pytest.raises(ValueError, match="neighbours"):
        gi.CloudSplat(neighbours=2)
    with pytest.raises(ValueError, match="radius_scale"):
        gi.CloudSplat(radius_scale=0.0)
    pts = np.random.default_rng(0).random((50, 3))
    with pytest.raises(ValueError, match="too small to splat"):
        gi.classify_cloud_points(pts[:5])
    pts[4, 2] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        gi.classify_cloud_points(pts)
    with pytest.raises(ValueError, match="degenerate bbox"):
        gi.classify_cloud_points(np.ones((20, 3)))
