"""Meshes from UDFs (fullformer.mesh): exact UDFs of shapes built here with known truth, a pymeshlab sample
mesh, a synthetic car with interior; "no surface" errors; the cloud baselines; the CLI.

Tolerances (frame units^2, Chamfer-L2 = squared, sum of means, sample-to-surface; fullformer.metrics.mesh_quality)
are set from measured values with ~3-5x headroom; the cell size h = 1 / (R - 1) sets the scale (a
marching-cubes vertex lies on a cell edge, so errors are a fraction of h).
"""
from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from fullformer.frame import normalize_mesh
from fullformer.geometry.udf import mesh_udf_fn
from fullformer.mesh import NoSurfaceError, mesh_from_cloud, mesh_from_udf, mesh_to_file
from fullformer.metrics.mesh_quality import mesh_quality

N_SAMPLES = 20_000


def _open_cylinder(radius=0.3, height=0.6):
    cyl = trimesh.creation.cylinder(radius=radius, height=height, sections=64)
    cyl.update_faces(np.abs(cyl.face_normals[:, 2]) < 0.5)  # drop both caps: a tube with two boundary loops
    cyl.remove_unreferenced_vertices()
    return cyl


def test_sphere_exact_udf_gives_a_closed_accurate_mesh():
    sphere = trimesh.creation.icosphere(4, radius=0.35)
    mesh, stats = mesh_from_udf(mesh_udf_fn(sphere.vertices, sphere.faces), 48, return_stats=True)
    q = mesh_quality(mesh, sphere, N_SAMPLES)
    # measured 2.6e-6 at 48^3 (h = 0.021)
    assert q["chamfer_l2"] < 1e-5, q
    assert q["normal_consistency"] > 0.99 and q["fscore@0.01"] > 0.99, q
    assert mesh.is_watertight and q["non_manifold_edges"] == 0 and q["components"] == 1, q
    # coarse-to-fine visits a fraction of the grid
    assert stats["nodes_fine"] + stats["centres_evaluated"] < 0.5 * stats["nodes_full_grid"], stats


def test_open_cylinder_stays_open_with_boundaries():
    tube = _open_cylinder()
    mesh = mesh_from_udf(mesh_udf_fn(tube.vertices, tube.faces), 48)
    q = mesh_quality(mesh, tube, N_SAMPLES)
    assert q["chamfer_l2"] < 2e-5 and q["fscore@0.01"] > 0.98, q
    assert q["boundary_edges"] > 0 and not mesh.is_watertight, q  # the two rims stay open
    # no cap invented: the cap centres are far from the mesh (the rims are 0.3 away)
    d = trimesh.proximity.ProximityQuery(mesh).signed_distance(np.array([[0, 0, 0.3], [0, 0, -0.3]]))
    assert np.all(np.abs(d) > 0.25), d
    # and the surface is one open sheet, not the double wall an |f| = eps iso-surface would give
    assert q["components"] == 1, q


def test_synthetic_car_keeps_its_interior(tmp_path):
    from fullformer.synth import make_car

    model = make_car(np.random.default_rng(0), has_interior=True, soup=False, defects=False, target_faces=8000)
    car, _ = normalize_mesh(trimesh.Trimesh(model.vertices, model.faces, process=False))
    mesh = mesh_from_udf(mesh_udf_fn(car.vertices, car.faces), 96)
    q = mesh_quality(mesh, car, N_SAMPLES, gt_face_labels=model.interior_face_mask())
    # measured at 96^3: CD 4e-6, F@1% 0.999, interior recall 0.99
    assert q["chamfer_l2"] < 2e-5 and q["fscore@0.01"] > 0.98, q
    assert q["labelled_recall"] > 0.9, q


def test_pymeshlab_bunny(pymeshlab_meshes):
    from fullformer.meshio import load_mesh

    bunny, _ = normalize_mesh(load_mesh(pymeshlab_meshes / "bunny.obj"))
    mesh = mesh_from_udf(mesh_udf_fn(bunny.vertices, bunny.faces), 64)
    q = mesh_quality(mesh, bunny, N_SAMPLES)
    assert q["chamfer_l2"] < 2e-5 and q["normal_consistency"] > 0.9 and q["fscore@0.01"] > 0.97, q


def test_no_zero_crossing_is_a_clear_error_and_writes_nothing(tmp_path):
    far = lambda x: torch.linalg.norm(x - 10.0, dim=1)  # noqa: E731  a UDF whose surface is outside the box
    with pytest.raises(NoSurfaceError, match="no surface found"):
        mesh_from_udf(far, 32)
    floor = lambda x: 0.05 + 0.0 * x[:, 0]  # noqa: E731  flat, never near zero, no gradient to flip
    out = tmp_path / "x.mesh.ply"
    with pytest.raises(NoSurfaceError, match="no surface found"):
        mesh_to_file(out, "udf", udf_fn=floor, resolution=32)
    assert not out.exists() and not out.with_suffix(".png").exists()
    # a UDF that touches zero nowhere but flips its gradient (the medial plane between two sheets): the
    # pseudo-sign sees a "crossing", the centroid filter removes it -> still an error, not an empty mesh
    gap = lambda x: 0.2 - torch.abs(x[:, 2])  # noqa: E731  distance to the planes z = +-0.2, inside the slab
    with pytest.raises(NoSurfaceError, match="no surface found"):
        mesh_from_udf(lambda x: torch.clamp(gap(x), min=0.02) + 0.1, 32)


def test_cloud_baselines_and_written_file(tmp_path):
    from fullformer.geometry.sampling import sample_surface
    from fullformer.meshio import load_mesh

    sphere = trimesh.creation.icosphere(3, radius=0.35)
    pts = sample_surface(sphere.vertices, sphere.faces, 3_000, np.random.default_rng(0))
    q = mesh_quality(mesh_from_cloud(pts, "bpa"), sphere, 10_000)
    assert q["chamfer_l2"] < 5e-5 and q["fscore@0.01"] > 0.95, q
    with pytest.raises(ValueError, match="method"):
        mesh_from_cloud(pts, "marching")
    out = tmp_path / "s.mesh.ply"
    rec = mesh_to_file(out, "udf", udf_fn=mesh_udf_fn(sphere.vertices, sphere.faces), resolution=32)
    back = load_mesh(out)
    assert len(back.faces) == rec["faces"] > 0 and out.with_suffix(".png").stat().st_size > 0


@pytest.mark.slow
def test_poisson_baseline_is_closed():
    # slow: pymeshlab's screened Poisson took minutes on a loaded 2-core machine even for 3k points
    from fullformer.geometry.sampling import sample_surface

    sphere = trimesh.creation.icosphere(3, radius=0.35)
    pts = sample_surface(sphere.vertices, sphere.faces, 3_000, np.random.default_rng(0))
    mesh = mesh_from_cloud(pts, "poisson", poisson_depth=5)
    q = mesh_quality(mesh, sphere, 10_000)
    assert q["chamfer_l2"] < 5e-5 and q["fscore@0.01"] > 0.95 and q["boundary_edges"] == 0, q


@pytest.mark.slow
def test_reconstruct_cli_writes_the_mesh_next_to_the_cloud(synth_root, synth_labels, tmp_path):
    """A cpu-small VQUDF trained briefly on one car; `fullformer reconstruct --mesh udf|bpa` writes
    <out stem>.mesh.ply (+ .mesh.png) in the input's frame."""
    from click.testing import CliRunner

    from fullformer.cli import main
    from fullformer.data.cache import entry_path, save_entry, write_splits
    from fullformer.data.preprocess import load_prep_config, preprocess_mesh
    from fullformer.meshio import load_mesh
    from fullformer.train.vqudf_task import train_vqudf

    row = next(r for r in synth_labels if r["family"] == "car" and r["has_interior"] == "1")
    obj = synth_root / row["synset"] / row["id"] / "models" / "model_normalized.obj"
    cache = tmp_path / "cache"
    entry = preprocess_mesh(obj, load_prep_config("cpu_small"), seed=0)
    save_entry(entry_path(cache, entry.model_id), entry)
    write_splits(cache, {"train": [entry.model_id], "val": [entry.model_id]})
    run = tmp_path / "run"
    train_vqudf("cpu-small", cache, run, max_steps=MESH_CLI_STEPS,
                overrides=["train.progress=false", "train.val_every=0", "train.log_every=50"])
    src = load_mesh(obj)
    for method in ("udf", "bpa"):
        out = tmp_path / f"rec_{method}.ply"
        res = CliRunner().invoke(main, ["reconstruct", "--run", str(run), "--input", str(obj), "--out", str(out),
                                        "--points", "20000", "--mesh", method, "--mesh-resolution", "64"])
        assert res.exit_code == 0, res.output
        mesh_file = tmp_path / f"rec_{method}.mesh.ply"
        assert mesh_file.is_file() and (tmp_path / f"rec_{method}.mesh.png").is_file(), res.output
        mesh = load_mesh(mesh_file)
        assert len(mesh.faces) > 1000, (method, len(mesh.faces))
        # written in the input's (source) frame, like the cloud: its bbox matches the source mesh's (vertex
        # percentiles are not used: marching-cubes / ball-pivoting vertex density is far from uniform)
        np.testing.assert_allclose(mesh.bounds, src.bounds, atol=0.06)


# one car: at 120 steps the field may still sit above 0.009 everywhere (no surface to extract); at 250 it has one
MESH_CLI_STEPS = 250
