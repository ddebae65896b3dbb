"""`fullformer-prep export`: PointFlow and DPM layouts of a real preprocessing cache, read back as their loaders
read them, and scored by `fullformer evaluate` against the cache (round trip: MMD 0)."""
from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner


@pytest.fixture(scope="module")
def small_cache(tmp_path_factory):
    """A cache of 5 trimesh shapes (boxes, a cylinder, a sphere), split 3 train / 1 val / 1 test."""
    from fullformer.data.cache import entry_path, save_entry, write_splits
    from fullformer.data.preprocess import load_prep_config, preprocess_mesh

    root = tmp_path_factory.mktemp("export")
    shapes = {"box_a": trimesh.creation.box(extents=(2, 0.6, 1)), "box_b": trimesh.creation.box(extents=(1, 1, 1)),
              "can": trimesh.creation.cylinder(radius=0.3, height=1.2), "ball": trimesh.creation.icosphere(2),
              "slab": trimesh.creation.box(extents=(3, 0.2, 1))}
    cfg = load_prep_config("cpu-small", overrides=["n_boundary_per_sigma=100", "n_surface_points=3000", "n_fps=256",
                                                         "n_uniform=100"])
    cache = root / "cache"
    for name, mesh in shapes.items():
        mesh.export(root / f"{name}.obj")
        save_entry(entry_path(cache, name), preprocess_mesh(root / f"{name}.obj", cfg, seed=0, model_id=name,
                                                            synset="02958343"))
    write_splits(cache, {"train": ["box_a", "box_b", "can"], "val": ["ball"], "test": ["slab"]})
    return cache


def test_pointflow_layout_holds_surface_points_per_split(small_cache, tmp_path):
    from curation.export import export_cache
    from fullformer.data.cache import load_entry

    out = tmp_path / "pf"
    summary = export_cache(small_cache, "pointflow", out, n_points=1000)
    for split, ids in {"train": ["box_a", "box_b", "can"], "val": ["ball"], "test": ["slab"]}.items():
        files = sorted(p.stem for p in (out / "02958343" / split).glob("*.npy"))
        assert files == sorted(ids)
    pts = np.load(out / "02958343" / "train" / "box_a.npy")
    surface = load_entry(small_cache / "box_a.npz").surface_points
    assert pts.shape == (1000, 3) and pts.dtype == np.float32
    # A subsample of the cached surface points (toolkit frame, no re-normalisation).
    from scipy.spatial import cKDTree

    assert cKDTree(surface).query(pts)[0].max() == 0.0
    assert np.abs(pts).max() <= 0.5 + 1e-6
    assert summary["subsampled"] == 5 and summary["topped_up_with_replacement"] == 0
    assert "normalize_per_shape" in (out / "NORMALISATION.md").read_text()
    # The default 15000 points: 3000 cached ones are topped up, and that is recorded.
    full = export_cache(small_cache, "pointflow", tmp_path / "pf15k")
    assert np.load(tmp_path / "pf15k" / "02958343" / "test" / "slab.npy").shape == (15000, 3)
    assert full["topped_up_with_replacement"] == 5


def test_dpm_hdf5_round_trips_through_evaluate(small_cache, tmp_path):
    import h5py

    from fullformer.data.cache import load_entry
    from fullformer.metrics.evaluate import evaluate

    res = CliRunner().invoke(__import__("curation.cli", fromlist=["prep"]).prep,
                             ["export", "--cache", str(small_cache), "--format", "dpm", "--out", str(tmp_path / "dpm"),
                              "--points", "256"])
    assert res.exit_code == 0, res.output
    with h5py.File(tmp_path / "dpm" / "shapenet.hdf5", "r") as f:
        assert sorted(f["02958343"].keys()) == ["test", "train", "val"]
        train = f["02958343/train"][()]
    assert train.shape == (3, 256, 3) and train.dtype == np.float32
    np.testing.assert_array_equal(train[0], load_entry(small_cache / "box_a.npz").surface_fps)  # sorted ids
    meta = json.loads((tmp_path / "dpm" / "export.json").read_text())
    assert meta["ids"]["02958343"]["train"] == ["box_a", "box_b", "can"]
    # Another method's file scored against the cache split it came from: identical sets.
    result = evaluate(tmp_path / "dpm" / "shapenet.hdf5", small_cache, tmp_path / "rep", frame="none",
                      n_points=256, split="train", generated_key="02958343/train", interior=False,
                      progress=False, device="cpu")
    assert result["metrics"]["MMD-CD"] == pytest.approx(0.0, abs=1e-7) and result["metrics"]["COV-CD"] == 1.0
    # (the CPU backend is float32 faiss: identical clouds read ~1e-9, not 0; distinct car clouds read ~1e-3)


def test_export_errors_are_clear(small_cache, tmp_path):
    from curation.export import export_cache

    with pytest.raises(ValueError, match="unknown export format"):
        export_cache(small_cache, "lion", tmp_path / "x")
    with pytest.raises(ValueError, match="no cache entries in splits"):
        export_cache(small_cache, "dpm", tmp_path / "x", splits=("nosuch",))
    with pytest.raises(ValueError, match="no such cache folder"):
        export_cache(tmp_path / "missing", "dpm", tmp_path / "x")
