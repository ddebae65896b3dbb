"""Preprocessing: sampling, exact UDF, voxel input, cache entries, the resumable batch job, UDFDataset."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from corrupt import write_corrupt_corpus
from fullformer.data.cache import (CACHE_KEYS, CacheError, entry_path, entry_status, list_entries, load_entry,
                                   read_splits, save_entry)
from fullformer.data.preprocess import load_prep_config, preprocess_mesh, preset_tag
from fullformer.frame import nearest_node_index, normalize_mesh
from fullformer.geometry.sampling import farthest_point_sample, sample_surface
from fullformer.geometry.udf import point_triangle_distance, unsigned_distance
from fullformer.geometry.voxel import occupied_node_indices, voxelize_points
from fullformer.meshio import load_mesh

CAR = "02958343"
# Small but complete parameters so the batch tests stay within the time budget.
SMALL = ["n_input_points=1000", "voxel_resolution=16", "n_boundary_per_sigma=1500", "n_surface_points=3000",
         "n_fps=128"]
REPO = Path(__file__).resolve().parents[1]


def _car_paths(root, n=None):
    paths = sorted((Path(root) / CAR).glob("*/models/model_normalized.obj"))
    return paths[:n] if n else paths


def _exact_reference(mesh, queries, upper):
    """Independent exact distances: trimesh's own point-triangle routine on every triangle whose bbox is
    within ``upper`` (an upper bound of the true distance) of the query."""
    tris = mesh.triangles
    lo, hi = tris.min(axis=1), tris.max(axis=1)
    out = np.empty(len(queries))
    for i, (q, r) in enumerate(zip(queries, upper)):
        gap = np.maximum(np.maximum(lo - q, q - hi), 0.0)
        cand = np.flatnonzero(np.einsum("ij,ij->i", gap, gap) <= (r + 1e-9) ** 2)
        cp = trimesh.triangles.closest_point(tris[cand], np.repeat(q[None], len(cand), axis=0))
        out[i] = np.linalg.norm(cp - q, axis=1).min()
    return out


# ----------------------------------------------------------------------------- geometry
@pytest.mark.parametrize("name", ["bunny.obj", "cow.obj", "airplane.obj", "synth_car_0", "synth_car_1"])
def test_udf_matches_exact_closest_point_distances(name, pymeshlab_meshes, synth_root):
    path = _car_paths(synth_root)[int(name[-1])] if name.startswith("synth") else pymeshlab_meshes / name
    mesh, _ = normalize_mesh(load_mesh(path))
    rng = np.random.default_rng(1)
    queries = np.concatenate([sample_surface(mesh.vertices, mesh.faces, 80, rng) + rng.normal(0, s, (80, 3))
                              for s in (0.08, 0.02, 0.003)])
    ours = unsigned_distance(mesh.vertices, mesh.faces, queries)
    _, trimesh_dist, _ = trimesh.proximity.closest_point(mesh, queries)
    exact = _exact_reference(mesh, queries, trimesh_dist)
    assert np.abs(ours - exact).max() <= 1e-5, np.abs(ours - exact).max()
    # trimesh.proximity returns the distance to a real surface point, so it can only be >= the true one;
    # where it disagrees with us by more than 1e-5 it missed the closest triangle (seen on airplane.obj).
    assert np.all(ours <= trimesh_dist + 1e-7), (ours - trimesh_dist).max()
    agree = np.abs(ours - trimesh_dist) <= 1e-5
    assert np.all(agree | (trimesh_dist - exact > 1e-5))
    assert agree.mean() > 0.9


def test_point_triangle_distance_all_regions_and_degenerate():
    rng = np.random.default_rng(0)
    tris = rng.normal(size=(4000, 3, 3))
    tris[:50, 2] = tris[:50, 1]  # degenerate: two equal vertices
    tris[50:100] = tris[50:100, :1]  # degenerate: a point
    pts = rng.normal(size=(4000, 3)) * 2
    cp = trimesh.triangles.closest_point(tris[100:], pts[100:])
    d = point_triangle_distance(pts, tris)
    np.testing.assert_allclose(d[100:], np.linalg.norm(cp - pts[100:], axis=1), atol=1e-9)
    np.testing.assert_allclose(d[50:100], np.linalg.norm(pts[50:100] - tris[50:100, 0], axis=1), atol=1e-9)
    seg = tris[:50]
    t = np.clip(np.einsum("ij,ij->i", pts[:50] - seg[:, 0], seg[:, 1] - seg[:, 0])
                / np.einsum("ij,ij->i", seg[:, 1] - seg[:, 0], seg[:, 1] - seg[:, 0]), 0, 1)
    expect = np.linalg.norm(pts[:50] - (seg[:, 0] + t[:, None] * (seg[:, 1] - seg[:, 0])), axis=1)
    np.testing.assert_allclose(d[:50], expect, atol=1e-9)


def test_sample_surface_is_on_mesh_area_weighted_and_seeded():
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [3, 0, 1], [0, 3, 1]], float)
    faces = np.array([[0, 1, 2], [3, 4, 5]])  # areas 0.5 and 4.5
    pts, face = sample_surface(vertices, faces, 20000, np.random.default_rng(3), return_faces=True)
    assert abs((face == 1).mean() - 0.9) < 0.01
    assert np.allclose(pts[face == 0, 2], 0) and np.allclose(pts[face == 1, 2], 1)
    assert np.all(pts[:, :2] >= -1e-12) and np.all(pts[face == 0, :2].sum(1) <= 1 + 1e-12)
    again = sample_surface(vertices, faces, 20000, np.random.default_rng(3))
    assert np.array_equal(pts, again)


def test_farthest_point_sample_is_exact_greedy():
    pts = np.random.default_rng(0).random((3000, 3)).astype(np.float32)
    got = farthest_point_sample(pts, 300, start_index=7, points_per_block=64)
    # Reference: the textbook O(N k) loop.
    ref = [7]
    d = ((pts - pts[7]) ** 2).sum(1)
    for _ in range(299):
        ref.append(int(np.argmax(d)))
        d = np.minimum(d, ((pts - pts[ref[-1]]) ** 2).sum(1))
    assert got.tolist() == ref
    assert len(set(farthest_point_sample(pts[:10], 50).tolist())) == 10


def test_voxelize_sets_exactly_the_nearest_nodes():
    pts = np.random.default_rng(0).uniform(-0.6, 0.6, (500, 3))
    grid = voxelize_points(pts, 8)
    expect = np.unique(nearest_node_index(pts, 8), axis=0)
    assert np.array_equal(occupied_node_indices(grid), expect)


# ----------------------------------------------------------------------------- one shape -> cache entry
def test_preprocess_entry_round_trip_voxels_and_udf(synth_root, tmp_path):
    cfg = load_prep_config("cpu_small", overrides=SMALL)
    path = _car_paths(synth_root)[0]
    entry = preprocess_mesh(path, cfg, seed=5)
    assert entry.model_id == path.parents[1].name and entry.synset == CAR
    assert entry.boundary_points.shape == (3, 1500, 3) and entry.boundary_udf.shape == (3, 1500)
    assert entry.surface_points.shape == (3000, 3) and entry.surface_fps.shape == (128, 3)
    assert np.abs(entry.surface_points).max() <= 0.5 + 1e-6
    # Occupied voxels are exactly the nearest grid nodes of the stored input points.
    assert np.array_equal(occupied_node_indices(entry.voxels()),
                          np.unique(nearest_node_index(entry.input_points, cfg.voxel_resolution), axis=0))
    # Stored distances are the distances of the stored points; noise scales follow the sigmas.
    mesh, _ = normalize_mesh(load_mesh(path))
    again = unsigned_distance(mesh.vertices, mesh.faces, entry.boundary_points.reshape(-1, 3).astype(float))
    assert np.abs(again - entry.boundary_udf.ravel()).max() < 1e-6
    med = np.median(entry.boundary_udf, axis=1)
    assert med[0] > med[1] > med[2] > 0
    # The fps subset is made of surface points.
    assert (entry.surface_fps[:, None] == entry.surface_points[None]).all(-1).any(1).all()

    target = entry_path(tmp_path, entry.model_id)
    save_entry(target, entry)
    back = load_entry(target)
    for key in CACHE_KEYS:
        if key == "meta_json":
            assert back.meta == json.loads(json.dumps(entry.meta))
        else:
            a, b = getattr(back, key), getattr(entry, key)
            assert np.array_equal(np.asarray(a), np.asarray(b)), key
    assert back.meta["seconds"]["total"] > 0 and back.meta["provenance"]["versions"]["open3d"]
    # Same seed -> same entry; another seed -> other samples.
    assert np.array_equal(preprocess_mesh(path, cfg, seed=5).boundary_points, entry.boundary_points)
    assert not np.array_equal(preprocess_mesh(path, cfg, seed=6).input_points, entry.input_points)


def test_changed_source_or_preset_is_stale(synth_root, tmp_path):
    from curation.prep import run_sample_udf

    src = tmp_path / "shapenet" / CAR / "abc" / "models" / "model_normalized.obj"
    src.parent.mkdir(parents=True)
    src.write_bytes(_car_paths(synth_root)[1].read_bytes())
    out = tmp_path / "cache"
    first = run_sample_udf(tmp_path / "shapenet", out, preset="cpu_small", overrides=SMALL, progress=False)
    assert (first["done"], first["failed"]) == (1, 0)
    cfg = load_prep_config("cpu_small", overrides=SMALL)
    from fullformer.meshio import file_sha256

    entry = entry_path(out, "abc")
    assert entry_status(entry, file_sha256(src), preset_tag(cfg), 0) == "valid"
    other = load_prep_config("cpu_small", overrides=SMALL + ["n_fps=64"])
    assert entry_status(entry, file_sha256(src), preset_tag(other), 0).startswith("stale: preset")
    assert run_sample_udf(tmp_path / "shapenet", out, preset="cpu_small", overrides=SMALL,
                          progress=False)["skipped"] == 1
    with open(src, "a") as fh:
        fh.write("# touched\n")
    assert entry_status(entry, file_sha256(src), preset_tag(cfg), 0) == "stale: source mesh changed"
    again = run_sample_udf(tmp_path / "shapenet", out, preset="cpu_small", overrides=SMALL, progress=False)
    assert (again["done"], again["skipped"]) == (1, 0)
    redo = run_sample_udf(tmp_path / "shapenet", out, preset="cpu_small", overrides=SMALL + ["n_fps=64"],
                          progress=False)
    assert redo["done"] == 1 and load_entry(entry).surface_fps.shape == (64, 3)


# ----------------------------------------------------------------------------- the batch job
def test_killed_run_resumes_without_redoing_finished_models(synth_root, tmp_path):
    from curation.prep import run_sample_udf

    out = tmp_path / "cache"
    n_total = len(_car_paths(synth_root))
    cmd = [sys.executable, "-c", "from curation.cli import prep; prep()", "sample-udf",
           "--shapenet-dir", str(synth_root), "--out", str(out), "--preset", "cpu_small", "--no-progress"]
    for item in SMALL:
        cmd += ["--set", item]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    try:
        while len(list_entries(out)) < 3 and proc.poll() is None and time.time() < deadline:
            time.sleep(0.02)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finished = {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in list_entries(out)}  # not temp files
    assert 3 <= len(finished) < n_total, f"kill came too late or too early: {len(finished)} of {n_total}"

    # The rerun also exercises the parallel (joblib processes) path.
    summary = run_sample_udf(synth_root, out, preset="cpu_small", overrides=SMALL, progress=False, workers=2)
    assert summary["skipped"] == len(finished)
    assert summary["done"] == n_total - len(finished) and summary["failed"] == 0
    for name, stamp in finished.items():
        p = out / name
        assert (p.stat().st_ino, p.stat().st_mtime_ns) == stamp, f"{name} was redone"
    assert len(list_entries(out)) == n_total
    assert not list(out.glob(".*"))  # no temp files left under the final names' folder after the rerun
    assert len(read_splits(out)["train"]) == n_total


def test_corrupt_corpus_goes_to_error_log_and_batch_continues(synth_root, tmp_path):
    from curation.prep import run_sample_udf

    corpus = write_corrupt_corpus(tmp_path / "corpus")
    good = tmp_path / "corpus" / "good" / "model_normalized.obj"
    good.parent.mkdir()
    good.write_bytes(_car_paths(synth_root)[2].read_bytes())
    paths = [*corpus.values(), good]
    out = tmp_path / "cache"
    summary = run_sample_udf(None, out, preset="cpu_small", overrides=SMALL, model_paths=paths, progress=False)
    assert (summary["done"], summary["failed"]) == (1, len(corpus))
    rows = [json.loads(line) for line in (out / "errors.jsonl").read_text().splitlines()]
    assert sorted(r["model_id"] for r in rows) == sorted(corpus)
    for r in rows:
        assert r["path"] == str(corpus[r["model_id"]]) and str(corpus[r["model_id"]]) in r["error"]
    assert [p.stem for p in out.glob("*.npz")] == ["good"]


def _write_manifest(path, splits: dict, root) -> Path:
    from fullformer.meshio import file_sha256

    models = [{"id": i, "split": s, "interior_ratio": 0.5, "n_points": 1, "n_interior": 1, "faces": 1,
               "sha256": file_sha256(root / CAR / i / "models" / "model_normalized.obj")}
              for s, ids in splits.items() for i in ids]
    counts = {"selected": len(models), **{s: len(ids) for s, ids in splits.items()}}
    path.write_text(json.dumps({"schema_version": 1, "name": "t", "source": {"synset": CAR}, "curation": {},
                                "counts": counts, "models": models}))
    return path


def test_manifest_splits_are_merged_across_runs(synth_root, tmp_path):
    from curation.prep import run_sample_udf

    ids = [p.parents[1].name for p in _car_paths(synth_root, 4)]
    manifest = _write_manifest(tmp_path / "manifest.json", {"train": ids[:2], "val": ids[2:3], "test": ids[3:]},
                               synth_root)
    out = tmp_path / "cache"
    s1 = run_sample_udf(synth_root, out, preset="cpu_small", overrides=SMALL, manifest=manifest, split="train",
                        progress=False)
    assert s1["done"] == 2
    s2 = run_sample_udf(synth_root, out, preset="cpu_small", overrides=SMALL, manifest=manifest, split="val",
                        progress=False)
    assert s2["done"] == 1
    assert read_splits(out) == {"train": sorted(ids[:2]), "val": [ids[2]], "test": []}
    assert json.loads((out / "splits.json").read_text())["train"] == sorted(ids[:2])


def test_cli_sample_udf(synth_root, tmp_path):
    from click.testing import CliRunner

    from curation.cli import prep

    root = tmp_path / "shapenet"
    for p in _car_paths(synth_root, 2):
        dst = root / CAR / p.parents[1].name / "models" / p.name
        dst.parent.mkdir(parents=True)
        dst.write_bytes(p.read_bytes())
    args = ["sample-udf", "--shapenet-dir", str(root), "--out", str(tmp_path / "c"), "--preset", "cpu_small",
            "--points-per-sigma", "1000", "--no-progress"] + [a for s in SMALL[:2] for a in ("--set", s)]
    result = CliRunner().invoke(prep, args)
    assert result.exit_code == 0, result.output
    assert "2 done, 0 skipped, 0 failed" in result.output
    entry = load_entry(next((tmp_path / "c").glob("*.npz")))
    assert entry.boundary_points.shape == (3, 1000, 3) and entry.voxel_resolution == 16
    bad = CliRunner().invoke(prep, args[:-4] + ["--preset", "no_such_preset"])
    assert bad.exit_code != 0 and "unknown preset" in bad.output


# ----------------------------------------------------------------------------- training loader
@pytest.fixture(scope="module")
def small_cache(synth_root, tmp_path_factory):
    from curation.prep import run_sample_udf

    out = tmp_path_factory.mktemp("udfcache")
    run_sample_udf(None, out, preset="cpu_small", overrides=SMALL, model_paths=_car_paths(synth_root, 3),
                   progress=False)
    return out


def test_udf_dataset_shapes_mix_and_reproducibility(small_cache):
    from fullformer.data.udf_dataset import UDFDataset

    ds = UDFDataset(small_cache, split="train", n_points=1000, seed=0)
    assert len(ds) == 3 and ds.voxel_resolution == 16
    item = ds[1]
    assert item["voxels"].shape == (16, 16, 16) and item["points"].shape == (1000, 3) and item["udf"].shape == (1000,)
    assert item["voxels"].dtype == item["points"].dtype == item["udf"].dtype == __import__("torch").float32
    entry = load_entry(entry_path(small_cache, item["model_id"]))
    assert np.array_equal(item["voxels"].numpy().astype(bool), entry.voxels())
    pts, udf = item["points"].numpy(), item["udf"].numpy()
    start = 0
    for s, k in enumerate((10, 490, 500)):  # NDF's 1% / 49% / 50%
        block = pts[start:start + k]
        match = (block[:, None] == entry.boundary_points[s][None]).all(-1)
        assert match.any(1).all(), f"points of block {s} are not sigma-{s} samples"
        assert np.array_equal(udf[start:start + k], entry.boundary_udf[s][match.argmax(1)])
        start += k
    assert np.array_equal(ds[1]["points"], item["points"])
    ds.set_epoch(1)
    assert not np.array_equal(ds[1]["points"], item["points"])
    other = UDFDataset(small_cache, n_points=50, sigma_fractions=(0, 0, 1))
    assert np.isin(other[0]["udf"].numpy(), load_entry(entry_path(small_cache, other.ids[0])).boundary_udf[2]).all()
    # the far field: a share of uniform queries in the box, and fixed far-field queries for validation
    mixed = UDFDataset(small_cache, split="train", n_points=1000, seed=0, uniform_fraction=0.25, n_far_points=100)
    assert mixed.counts.tolist() == [8, 367, 375, 250]
    it = mixed[1]
    uni = it["points"].numpy()[750:]
    match = (uni[:, None] == entry.uniform_points[None]).all(-1)
    assert match.any(1).all() and np.array_equal(it["udf"].numpy()[750:], entry.uniform_udf[match.argmax(1)])
    assert np.array_equal(it["far_points"].numpy(), entry.uniform_points[:100])
    assert np.array_equal(it["far_udf"].numpy(), entry.uniform_udf[:100])


def test_udf_dataset_rejects_bad_entries_at_construction(small_cache, tmp_path):
    import shutil

    from fullformer.data.udf_dataset import UDFDataset

    cache = tmp_path / "c"
    shutil.copytree(small_cache, cache)
    with pytest.raises(CacheError, match="sigma_fractions"):
        UDFDataset(cache, sigma_fractions=(0.5, 0.5))
    victim = sorted(cache.glob("*.npz"))[1]
    victim.write_bytes(victim.read_bytes()[:1000])
    with pytest.raises(CacheError, match=victim.name):
        UDFDataset(cache)
    data = dict(np.load(sorted(cache.glob("*.npz"))[0]))
    del data["boundary_udf"]
    np.savez(victim, **data)
    with pytest.raises(CacheError, match=rf"{victim.name}.*missing keys"):
        UDFDataset(cache)
    with pytest.raises(CacheError, match="no cache entries"):
        UDFDataset(cache, split="test")


def test_temp_files_of_a_killed_writer_are_never_entries(tmp_path):
    from fullformer.data.cache import remove_stale_temp_files

    cache = tmp_path / "cache"
    cache.mkdir()
    (cache / "0123.npz").write_bytes(b"x")
    (cache / ".0123.npz.k2j3.npz").write_bytes(b"half written")  # what atomic_path leaves after SIGKILL
    assert [p.name for p in list_entries(cache)] == ["0123.npz"]
    assert read_splits(cache)["train"] == ["0123"]
    assert remove_stale_temp_files(cache) == 1 and not list(cache.glob(".*"))
