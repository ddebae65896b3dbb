"""Inputs beyond ShapeNet: the point-cloud loader, clouds voxelized like training input, any folder of meshes
(ids, map file, dangling symlinks, empty synsets), and other methods' cloud arrays in `fullformer evaluate`."""
from __future__ import annotations

import json
import logging

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from fullformer.cloudio import cloud_to_entry, is_cloud_file, load_cloud, load_cloud_array
from fullformer.meshio import MeshError, write_ply_points


def _blob(n, seed):
    rng = np.random.default_rng(seed)
    return (rng.normal(size=(n, 3)) * [0.3, 0.1, 0.15]).astype(np.float32)


# --- one cloud -------------------------------------------------------------------------------------------

def test_every_cloud_format_reads_back_the_same_points(tmp_path):
    pts = _blob(500, 0)
    write_ply_points(tmp_path / "a.ply", pts)
    np.savetxt(tmp_path / "b.xyz", np.hstack([pts, np.ones((500, 3))]), header="x y z nx ny nz")  # normals ignored
    np.savetxt(tmp_path / "c.txt", pts, delimiter=",")
    np.save(tmp_path / "d.npy", pts)
    np.savez(tmp_path / "e.npz", points=pts)
    np.savez(tmp_path / "f.npz", whatever=pts)  # the only array
    for name in ("a.ply", "b.xyz", "c.txt", "d.npy", "e.npz", "f.npz"):
        assert is_cloud_file(tmp_path / name), name
        np.testing.assert_allclose(load_cloud(tmp_path / name), pts, rtol=1e-6, atol=1e-7, err_msg=name)


def test_a_ply_with_faces_is_a_mesh_not_a_cloud(tmp_path, pymeshlab_meshes):
    trimesh.creation.box().export(tmp_path / "box.ply")
    assert not is_cloud_file(tmp_path / "box.ply")
    with pytest.raises(MeshError, match="box.ply.*12 faces: it is a mesh"):
        load_cloud(tmp_path / "box.ply")
    assert not is_cloud_file(pymeshlab_meshes / "bone.ply")  # a real mesh PLY
    assert not is_cloud_file(pymeshlab_meshes / "bunny.obj")


@pytest.mark.parametrize("name,content,problem", [
    ("short.xyz", "0 0 0\n1 2\n", "line 2: expected at least 3 numbers"),
    ("word.txt", "0 0 0\n1 x 2\n", "line 2: not a number"),
    ("empty.xyz", "# nothing\n\n", "empty point cloud"),
    ("nan.xyz", "0 0 0\nnan 1 1\n", "1 points with NaN"),
    ("bin.xyz", b"\xff\xfe\x00\x81garbage", "binary data in a text XYZ file"),
])
def test_bad_text_clouds_name_file_and_problem(tmp_path, name, content, problem):
    p = tmp_path / name
    p.write_bytes(content if isinstance(content, bytes) else content.encode())
    with pytest.raises(MeshError, match=name) as info:
        load_cloud(p)
    assert problem in str(info.value)


def test_bad_array_clouds_name_file_and_problem(tmp_path):
    np.save(tmp_path / "flat.npy", np.zeros((10, 2)))
    np.savez(tmp_path / "two.npz", a=np.zeros((3, 3)), b=np.zeros((3, 3)))
    (tmp_path / "trunc.npy").write_bytes(b"\x93NUMPY\x01")
    for name, problem in (("flat.npy", "expected an (N, 3) point cloud, got shape (10, 2)"),
                          ("two.npz", "cannot tell which one"), ("trunc.npy", "cannot read point cloud"),
                          ("missing.xyz", "no such point-cloud file"), ("x.obj", "unsupported point-cloud suffix")):
        if name == "x.obj":
            (tmp_path / name).write_text("v 0 0 0\n")
        with pytest.raises(MeshError, match=name) as info:
            load_cloud(tmp_path / name)
        assert problem in str(info.value), (name, str(info.value))


# --- a cloud as encoder input ----------------------------------------------------------------------------

def test_cloud_in_toolkit_frame_voxelizes_exactly_like_the_training_input(tmp_path):
    """The training input of a mesh, given back as a cloud, gives the training grid bit for bit."""
    from fullformer.data.preprocess import load_prep_config, preprocess_mesh

    mesh = trimesh.creation.box(extents=(2.0, 0.6, 1.0))
    mesh.export(tmp_path / "box.obj")
    cfg = load_prep_config("cpu-small", overrides=["n_boundary_per_sigma=50", "n_surface_points=200", "n_fps=50",
                                                         "n_uniform=50"])
    entry = preprocess_mesh(tmp_path / "box.obj", cfg, seed=0)
    as_cloud = cloud_to_entry(entry.input_points, cfg, frame="toolkit")
    np.testing.assert_array_equal(as_cloud.voxels(), entry.voxels())
    info = as_cloud.meta["cloud_input"]
    assert info["resampled"] is False and info["n_input_points"] == cfg.n_input_points
    # The same points in source units (a scan in metres): the bbox frame puts them back.
    source = entry.transform.to_source(entry.input_points)
    bbox = cloud_to_entry(source, cfg, frame="bbox")
    assert np.abs(bbox.surface_points).max() <= 0.5 + 1e-6
    overlap = (bbox.voxels() & entry.voxels()).sum() / entry.voxels().sum()
    assert overlap > 0.95  # the samples' bbox is a hair inside the mesh's
    # A dense cloud is subsampled to the training count, so its grid is as sparse as training grids.
    dense = cloud_to_entry(np.repeat(entry.input_points, 5, axis=0) + 1e-4, cfg, frame="toolkit", seed=3)
    assert dense.meta["cloud_input"]["resampled"] is True
    assert len(dense.input_points) == cfg.n_input_points


def test_cloud_frame_must_be_known():
    from fullformer.data.preprocess import load_prep_config

    with pytest.raises(ValueError, match="unknown cloud frame"):
        cloud_to_entry(_blob(10, 1), load_prep_config("cpu-small"), frame="world")


# --- any folder of meshes --------------------------------------------------------------------------------

def _mesh_tree(root, pymeshlab_meshes):
    (root / "sedans" / "deep").mkdir(parents=True)
    (root / ".hidden").mkdir()
    trimesh.creation.box(extents=(2, 0.6, 1)).export(root / "sedans" / "Box 1.obj")
    trimesh.creation.box(extents=(2, 0.7, 1)).export(root / "sedans" / "Box_1.obj")  # same safe id
    trimesh.creation.cylinder(radius=0.3, height=1).export(root / "sedans" / "deep" / "can.stl")
    (root / "cow.obj").write_bytes((pymeshlab_meshes / "cow.obj").read_bytes())
    (root / "notes.txt").write_text("not a mesh")
    (root / ".hidden" / "x.obj").write_text("v 0 0 0\n")
    (root / "gone.obj").symlink_to(root / "does_not_exist.obj")  # dangling: must become an error row


def test_input_dir_discovery_ids_are_safe_unique_and_stable(tmp_path, pymeshlab_meshes):
    from curation.shapenet import discover_input_dir, model_source, safe_id

    _mesh_tree(tmp_path, pymeshlab_meshes)
    refs = discover_input_dir(tmp_path)
    by_rel = {r.relpath: r.id for r in refs}
    assert set(by_rel) == {"sedans/Box 1.obj", "sedans/Box_1.obj", "sedans/deep/can.stl", "cow.obj", "gone.obj"}
    assert by_rel["sedans/Box 1.obj"] == "sedans__Box_1"
    assert by_rel["sedans/Box_1.obj"].startswith("sedans__Box_1-") and len(by_rel["sedans/Box_1.obj"]) == 22
    assert by_rel["sedans/deep/can.stl"] == "sedans__deep__can"
    assert len(set(by_rel.values())) == len(by_rel)
    assert [r.id for r in refs] == sorted(r.id for r in refs)
    assert discover_input_dir(tmp_path) == refs  # same tree, same ids
    assert safe_id("sedans/.b c+d.obj") == "sedans__b_c_d"  # no leading dot, only [A-Za-z0-9._-]
    with pytest.raises(ValueError, match="exactly one"):
        model_source(tmp_path, tmp_path)
    with pytest.raises(FileNotFoundError, match="no such input folder"):
        discover_input_dir(tmp_path / "nope")


def test_empty_synset_warns_and_dangling_symlink_model_is_kept(tmp_path, caplog):
    from curation.shapenet import CAR_SYNSET, discover_models

    (tmp_path / CAR_SYNSET).mkdir()
    with caplog.at_level(logging.WARNING, logger="curation.shapenet"):
        assert discover_models(tmp_path, CAR_SYNSET) == []
    assert "no models" in caplog.text and CAR_SYNSET in caplog.text
    (tmp_path / CAR_SYNSET / "aaa" / "models").mkdir(parents=True)
    (tmp_path / CAR_SYNSET / "aaa" / "models" / "model_normalized.obj").symlink_to(tmp_path / "missing.obj")
    (tmp_path / CAR_SYNSET / "bbb").symlink_to(tmp_path / "missing_dir")
    assert [m.id for m in discover_models(tmp_path, CAR_SYNSET)] == ["aaa", "bbb"]


def test_filter_takes_an_input_dir(tmp_path, pymeshlab_meshes):
    from curation.cli import curate

    tree = tmp_path / "meshes"
    (tree / "sedans" / "deep").mkdir(parents=True)
    trimesh.creation.box(extents=(2, 0.6, 1)).export(tree / "sedans" / "Box 1.obj")
    trimesh.creation.cylinder(radius=0.3, height=1).export(tree / "sedans" / "deep" / "can.stl")
    (tree / "gone.obj").symlink_to(tree / "does_not_exist.obj")
    runner = CliRunner()
    res = runner.invoke(curate, ["filter", "--input-dir", str(tree), "--out", str(tmp_path / "cur"),
                                 "--backend", "open3d", "--points", "500", "--min-interior-ratio", "0.0"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.output[res.output.index("{"):])
    assert summary["source"]["kind"] == "input_dir" and summary["n_models"] == 3
    rows = {json.loads(line)["id"]: json.loads(line) for line in (tmp_path / "cur" / "scores.jsonl").open()}
    assert rows["gone"]["error"] and "gone.obj" in rows["gone"]["error"]
    assert rows["sedans__Box_1"]["error"] is None and rows["sedans__Box_1"]["interior_ratio"] == 0.0
    id_map = json.loads((tmp_path / "cur" / "input_ids.json").read_text())
    assert id_map["ids"]["sedans__deep__can"] == "sedans/deep/can.stl"
    curation = json.loads((tmp_path / "cur" / "curation.json").read_text())
    assert curation["source"]["kind"] == "input_dir"


def test_sample_udf_takes_an_input_dir(tmp_path, pymeshlab_meshes):
    from curation.cli import prep

    tree = tmp_path / "meshes"
    tree.mkdir()
    _mesh_tree(tree, pymeshlab_meshes)
    runner = CliRunner()
    res = runner.invoke(prep, ["sample-udf", "--input-dir", str(tree), "--out", str(tmp_path / "cache"),
                               "--preset", "cpu-small", "--no-progress", "--set", "n_boundary_per_sigma=200", "--set", "n_uniform=100",
                               "--set", "n_surface_points=500", "--set", "n_fps=64"])
    assert res.exit_code == 0, res.output
    prep_summary = json.loads((tmp_path / "cache" / "prep_summary.json").read_text())
    assert prep_summary["source"]["kind"] == "input_dir" and prep_summary["failed"] == 1
    assert (tmp_path / "cache" / "sedans__deep__can.npz").is_file()
    errors = (tmp_path / "cache" / "errors.jsonl").read_text()
    assert "gone.obj" in errors
    both = runner.invoke(prep, ["sample-udf", "--input-dir", str(tree), "--shapenet-dir", str(tree),
                                "--out", str(tmp_path / "c2")])
    assert both.exit_code != 0 and "exactly one" in both.output


# --- another method's clouds in evaluate -----------------------------------------------------------------

def _sets(n, p, seed):
    rng = np.random.default_rng(seed)
    scales = rng.uniform(0.3, 1.0, (n, 1, 3)) * 0.4
    return (rng.normal(size=(n, p, 3)) * scales * 0.5).astype(np.float32)


def test_evaluate_scores_array_files_and_asks_for_the_frame(tmp_path):
    import h5py

    from fullformer.metrics.evaluate import evaluate

    ref = _sets(5, 256, 0)
    np.save(tmp_path / "ref.npy", ref)
    np.savez(tmp_path / "gen.npz", samples=ref)
    with h5py.File(tmp_path / "dpm.h5", "w") as f:
        f.create_dataset("02958343/test", data=ref * 2.0)  # DPM's [-1, 1] frame: 2x ours
        f.create_dataset("02958343/train", data=ref[:2])
    with pytest.raises(ValueError, match="choose --frame"):
        evaluate(tmp_path / "gen.npz", tmp_path / "ref.npy", tmp_path / "r0", frame=None, n_points=256,
                 interior=False, progress=False)
    res = evaluate(tmp_path / "gen.npz", tmp_path / "ref.npy", tmp_path / "r1", frame="none", n_points=256,
                   interior=False, progress=False, device="cpu")
    assert res["metrics"]["MMD-CD"] == pytest.approx(0.0, abs=1e-7) and res["generated"]["kind"] == "array"
    # The DPM-frame set: 4x the MMD in the frame as given, 0 once both sets are normalised per cloud.
    res_raw = evaluate(tmp_path / "dpm.h5", tmp_path / "ref.npy", tmp_path / "r2", frame="none", n_points=256,
                       interior=False, progress=False, generated_key="02958343/test", device="cpu")
    assert res_raw["metrics"]["MMD-CD"] > 1e-3
    res_norm = evaluate(tmp_path / "dpm.h5", tmp_path / "ref.npy", tmp_path / "r3", frame="bbox_unit",
                        n_points=256, interior=False, progress=False, generated_key="02958343/test", device="cpu")
    assert res_norm["metrics"]["MMD-CD"] == pytest.approx(0.0, abs=1e-7)
    assert res_norm["generated"]["source"].endswith("dpm.h5:02958343/test")
    with pytest.raises(MeshError, match="dpm.h5.*2 datasets"):
        load_cloud_array(tmp_path / "dpm.h5")
    np.save(tmp_path / "bad.npy", np.zeros((4, 3)))
    with pytest.raises(MeshError, match=r"bad.npy.*\(N, P, 3\)"):
        load_cloud_array(tmp_path / "bad.npy")


def test_cli_evaluate_array_needs_frame(tmp_path):
    from fullformer.cli import main

    np.save(tmp_path / "gen.npy", _sets(4, 128, 1))
    np.save(tmp_path / "ref.npy", _sets(4, 128, 2))
    runner = CliRunner()
    base = ["evaluate", "-g", str(tmp_path / "gen.npy"), "-r", str(tmp_path / "ref.npy"), "--out",
            str(tmp_path / "rep"), "--points", "128", "--no-interior", "--device", "cpu"]
    res = runner.invoke(main, base)
    assert res.exit_code != 0 and "--frame" in res.output
    res = runner.invoke(main, base + ["--frame", "bbox_pm1"])
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "rep" / "metrics.json").read_text())["frame"] == "bbox_pm1"


# --- reconstruct from a cloud (a real, 1-step VQUDF run) -------------------------------------------------

@pytest.mark.slow
def test_reconstruct_takes_a_cloud_and_says_how_it_was_voxelized(tmp_path):
    from fullformer.data.cache import entry_path, save_entry, write_splits
    from fullformer.data.preprocess import load_prep_config, preprocess_mesh
    from fullformer.reconstruct import reconstruct
    from fullformer.train.vqudf_task import train_vqudf

    cfg = load_prep_config("cpu-small", overrides=["n_boundary_per_sigma=500", "n_surface_points=500", "n_fps=64",
                                                    "n_uniform=100"])
    ids = []
    for i, ext in enumerate([(2, 0.6, 1), (1, 1, 1)]):
        trimesh.creation.box(extents=ext).export(tmp_path / f"b{i}.obj")
        entry = preprocess_mesh(tmp_path / f"b{i}.obj", cfg, seed=0, model_id=f"b{i}")
        save_entry(entry_path(tmp_path / "cache", entry.model_id), entry)
        ids.append(entry.model_id)
    write_splits(tmp_path / "cache", {"train": ids, "val": ids[:1]})
    train_vqudf("cpu-small", tmp_path / "cache", tmp_path / "run", max_steps=1,
                overrides=["train.progress=false", "train.val_every=0", "data.n_points=128", "train.batch_size=2"])
    scan = trimesh.creation.box(extents=(4.0, 1.2, 2.0)).sample(5000, seed=np.random.default_rng(0)) + 10.0
    np.savetxt(tmp_path / "scan.xyz", scan)
    res = reconstruct(tmp_path / "run", tmp_path / "scan.xyz", tmp_path / "rec.ply", n_points=200, max_rounds=2)
    info = res["cloud_input"]
    assert info["n_cloud_points"] == 5000 and info["resampled"] is True
    assert info["n_input_points"] == cfg.n_input_points and info["frame"] == "bbox"
    assert res["frame"] == "source" and res["transform"]["scale"] == pytest.approx(0.25, rel=1e-3)
    sidecar = json.loads((tmp_path / "rec.ply.json").read_text())
    assert sidecar["reconstruct"]["cloud_input"]["resampling"].startswith("subsampled 5000 -> ")
    assert (tmp_path / "rec.ply").is_file()
    res_cache = reconstruct(tmp_path / "run", entry_path(tmp_path / "cache", "b0"), tmp_path / "c.ply", n_points=200,
                            max_rounds=2)
    assert res_cache["cloud_input"] is None and res_cache["frame"] == "toolkit"  # a cache entry is not a cloud
