"""Curation: interior scoring (Blender and open3d backends), filter/resume/errors, split, publish/verify."""
from __future__ import annotations

import json
import random
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from corrupt import GOOD_OBJ, write_corrupt_corpus

from curation.filter import run_filter, select_ids
from curation.manifest import load_manifest, manifest_split_ids, publish, verify
from curation.split import run_split, split_ids
from fullformer.fileio import read_jsonl
from fullformer.geometry.interior import InteriorParams

CARS = "02958343"
# Tests of the filter's bookkeeping (errors, resume, publish) score tiny boxes: a coarse grid keeps them fast
# (the definition's cost is its grid, ~1-2 CPU s at the default 256); accuracy is tested at the defaults.
FAST = InteriorParams(resolution=64)


def _auc(pos, neg) -> float:
    pairs = [(1.0 if p > n else 0.5 if p == n else 0.0) for p in pos for n in neg]
    return float(np.mean(pairs))


def _scores(out_dir) -> dict[str, dict]:
    return {r["id"]: r for r in read_jsonl(Path(out_dir) / "scores.jsonl")}


def _labels_by_id(synth_labels):
    return {r["id"]: r for r in synth_labels if r["synset"] == CARS}


def _check_separation(rows, labels):
    """Glazed cars: AUC 1.0 between cabins and hulls, every hull <= 0.03. Open-window cars (whole panes
    missing, openings far wider than 2 x closing radius) show their cabin to the outside, which the
    definition calls exterior: they score like hulls (data_manifests/README.md says so)."""
    glazed = {i: lab for i, lab in labels.items() if lab["windows"] == "glazed"}
    pos = [rows[i]["interior_ratio"] for i, lab in glazed.items() if lab["has_interior"] == "1"]
    neg = [rows[i]["interior_ratio"] for i, lab in labels.items() if lab["has_interior"] == "0"]
    assert pos and neg
    assert _auc(pos, neg) == 1.0, (sorted(pos), sorted(neg))
    assert max(neg) <= 0.03 and min(pos) >= 0.05, (neg, pos)
    exposed = [rows[i]["interior_ratio"] for i, lab in labels.items()
               if lab["windows"] == "open" and lab["has_interior"] == "1"]
    assert all(r <= 0.03 for r in exposed), exposed


# ----------------------------------------------------------------------------- scoring quality
@pytest.mark.slow  # 16 cars at the default resolution: ~40-60 s on 2 idle cores
def test_open3d_interior_ratio_separates_and_matches_true_fraction(synth_root, synth_labels, tmp_path):
    labels = _labels_by_id(synth_labels)
    summary = run_filter(synth_root, tmp_path / "fast", backend="open3d", n_points=4000, workers=2,
                         progress=False)
    assert summary["n_models"] == len(labels) and summary["n_errors"] == 0
    rows = _scores(tmp_path / "fast")
    _check_separation(rows, labels)
    selected = (tmp_path / "fast" / "selected.txt").read_text().split()
    assert sorted(selected) == sorted(i for i, lab in labels.items()
                                      if lab["has_interior"] == "1" and lab["windows"] == "glazed")
    glazed = [(rows[i]["interior_ratio"], float(lab["interior_area_fraction"])) for i, lab in labels.items()
              if lab["has_interior"] == "1" and lab["windows"] == "glazed"]
    assert glazed
    assert max(abs(r - t) for r, t in glazed) <= 0.03, glazed
    row = next(iter(rows.values()))
    assert row["method"] == "closing" and row["interior_params"]["closing_radius"] == 0.02


@pytest.mark.slow  # 16 cars at the default resolution: ~40-60 s on 2 idle cores
def test_blender_backend_separates_and_agrees_with_open3d_on_same_points(synth_root, synth_labels, tmp_path):
    from fullformer.geometry.interior import classify_points
    from fullformer.meshio import load_mesh

    labels = _labels_by_id(synth_labels)
    points_dir = tmp_path / "points"
    summary = run_filter(synth_root, tmp_path / "bl", backend="blender", n_points=3000, workers=2,
                         progress=False, points_dir=points_dir)
    assert summary["n_errors"] == 0 and summary["n_scored"] == len(labels)
    rows = _scores(tmp_path / "bl")
    assert all(r["backend"] == "blender" and r["blender_version"] for r in rows.values())
    _check_separation(rows, labels)

    agree, total = 0, 0
    for model_id in labels:
        dump = np.load(points_dir / f"{model_id}.npz")
        mesh = load_mesh(synth_root / CARS / model_id / "models" / "model_normalized.obj", merge_vertices=False)
        # same points, same definition -> the in-process backend's verdict
        interior = classify_points(mesh.vertices, mesh.faces, dump["points"].astype(np.float64))
        agree += int((interior == dump["interior"]).sum())
        total += len(interior)
        assert dump["interior"].sum() == rows[model_id]["n_interior"]
    assert agree / total >= 0.995, agree / total


# The pymeshlab real meshes (hull-only, and the bunny with an inner copy) are scored by both backends in
# tests/test_interior.py (test_pymeshlab_*, test_blender_and_open3d_backends_agree_on_the_same_points).


# ----------------------------------------------------------------------------- failures and resume
def _shapenet_with(tmp_path, files: dict[str, Path | str]) -> Path:
    """A ShapeNet-style folder DIR/02958343/<id>/models/model_normalized.obj from files or OBJ text."""
    root = tmp_path / "shapenet"
    for model_id, src in files.items():
        dst = root / CARS / model_id / "models" / "model_normalized.obj"
        dst.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(src, Path) and src.is_dir():
            dst.mkdir()
        elif isinstance(src, Path):
            shutil.copyfile(src, dst)
        else:
            dst.write_text(src)
    return root


def _box_obj(inner: bool) -> str:
    """A closed box hull, optionally with a small closed box inside (an 'interior')."""
    import trimesh

    meshes = [trimesh.creation.box((2, 1, 1))]
    if inner:
        meshes.append(trimesh.creation.box((0.6, 0.3, 0.3)))
    mesh = trimesh.util.concatenate(meshes)
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in mesh.vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.faces]
    return "\n".join(lines) + "\n"


def test_corrupt_files_blender_crash_and_timeout_become_error_rows(tmp_path):
    corpus = write_corrupt_corpus(tmp_path / "corpus")
    files = {f"bad_{kind}": path for kind, path in corpus.items()}
    files.update(good_inner=_box_obj(True), good_hull=_box_obj(False), tetra=GOOD_OBJ,
                 crashes=_box_obj(True), hangs=_box_obj(False))
    root = _shapenet_with(tmp_path, files)
    summary = run_filter(root, tmp_path / "out", backend="blender", n_points=500, workers=2, timeout_s=10,
                         progress=False, batch_size=4, interior=FAST,
                         fault_injection={"crash": ["crashes"], "hang": ["hangs"]})
    rows = _scores(tmp_path / "out")
    assert sorted(rows) == sorted(files)  # every model has exactly one row: nothing lost, run finished
    for kind in corpus:
        err = rows[f"bad_{kind}"]["error"]
        assert err and "model_normalized.obj" in err, (kind, err)
    assert "crashed" in rows["crashes"]["error"]
    assert "timed out" in rows["hangs"]["error"]
    for ok in ("good_inner", "good_hull", "tetra"):
        assert rows[ok]["error"] is None, rows[ok]
    assert rows["good_inner"]["interior_ratio"] > 0.05 and rows["good_hull"]["interior_ratio"] == 0.0
    assert summary["n_errors"] == len(corpus) + 2
    assert (tmp_path / "out" / "selected.txt").read_text().split() == ["good_inner"]


def test_resume_scores_only_missing_models_and_checks_parameters(tmp_path):
    root = _shapenet_with(tmp_path, {f"m{i}": _box_obj(i % 2 == 0) for i in range(4)})
    out = tmp_path / "out"
    first = run_filter(root, out, backend="open3d", n_points=300, progress=False, interior=FAST)
    assert first["n_scored"] == 4
    # drop one finished line and add two new models
    lines = (out / "scores.jsonl").read_text().splitlines()
    dropped = json.loads(lines[1])["id"]
    # ... and leave a torn line, as a run killed in mid-write would
    (out / "scores.jsonl").write_text("\n".join(lines[:1] + lines[2:]) + "\n" + '{"id": "m9", "interior')
    _shapenet_with(tmp_path, {"m4": _box_obj(True), "m5": _box_obj(False)})
    second = run_filter(root, out, backend="open3d", n_points=300, progress=False, interior=FAST)
    assert second["n_scored"] == 3 and second["n_skipped"] == 3
    new_ids = [json.loads(line)["id"] for line in (out / "scores.jsonl").read_text().splitlines()[3:]]
    assert sorted(new_ids) == sorted([dropped, "m4", "m5"])
    third = run_filter(root, out, backend="open3d", n_points=300, progress=False, target_count=2, interior=FAST)
    assert third["n_scored"] == 0 and third["n_selected"] == 2
    with pytest.raises(ValueError, match="n_points"):
        run_filter(root, out, backend="open3d", n_points=400, progress=False, interior=FAST)
    with pytest.raises(ValueError, match="closing_radius"):
        run_filter(root, out, backend="open3d", n_points=300, progress=False,
                   interior=InteriorParams(resolution=64, closing_radius=0.03))
    # a folder scored by the old ray rule (no method recorded) is never resumed with the new one
    meta = json.loads((out / "curation.json").read_text())
    meta["scoring"] = {k: v for k, v in meta["scoring"].items() if k not in ("method", "resolution")}
    meta["scoring"].update(directions=6, min_hit_fraction=1.0, min_cavity=0.04)
    (out / "curation.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="method"):
        run_filter(root, out, backend="open3d", n_points=300, progress=False, interior=FAST)


def test_selection_threshold_and_top_n_ties_by_id():
    rows = [{"id": "c", "interior_ratio": 0.2, "error": None}, {"id": "a", "interior_ratio": 0.2, "error": None},
            {"id": "b", "interior_ratio": 0.5, "error": None}, {"id": "d", "interior_ratio": 0.01, "error": None},
            {"id": "e", "interior_ratio": None, "error": "broken"}]
    assert select_ids(rows, target_count=2)[0] == ["a", "b"]  # tie at 0.2: 'a' before 'c'
    assert select_ids(rows, min_interior_ratio=0.2)[0] == ["a", "b", "c"]
    assert select_ids(rows)[0] == ["a", "b", "c"]  # default threshold 0.03
    with pytest.raises(ValueError):
        select_ids(rows, min_interior_ratio=0.1, target_count=1)


# ----------------------------------------------------------------------------- split
def test_split_counts_seeded_and_order_independent(tmp_path):
    ids = [f"{i:032x}" for i in range(1602)]
    split = split_ids(ids, seed=0)
    assert [len(split[s]) for s in ("train", "val", "test")] == [1122, 320, 160]
    assert sorted(split["train"] + split["val"] + split["test"]) == sorted(ids)
    shuffled = ids[:]
    random.Random(3).shuffle(shuffled)
    assert split_ids(shuffled, seed=0) == split
    assert split_ids(ids, seed=1) != split
    (tmp_path / "selected.txt").write_text("\n".join(shuffled) + "\n")
    summary = run_split(tmp_path / "selected.txt", tmp_path, seed=0)
    assert (summary["train"], summary["val"], summary["test"]) == (1122, 320, 160)
    assert (tmp_path / "val.txt").read_text().split() == split["val"]


# ----------------------------------------------------------------------------- publish / verify
def test_publish_manifest_and_verify_cli(tmp_path):
    from curation.cli import curate

    root = _shapenet_with(tmp_path, {f"m{i:02d}": _box_obj(i % 3 != 0) for i in range(12)})
    cur = tmp_path / "cur"
    run_filter(root, cur, backend="open3d", n_points=300, progress=False, interior=FAST)
    runner = CliRunner()
    res = runner.invoke(curate, ["split", "--selected", str(cur / "selected.txt"), "--out", str(cur)])
    assert res.exit_code == 0, res.output
    manifest_path = publish(cur, root, "demo", manifests_root=tmp_path / "manifests")
    m = load_manifest(manifest_path)
    assert m["schema_version"] == 1 and m["name"] == "demo" and m["source"]["synset"] == CARS
    assert m["curation"]["scoring"]["backend"] == "open3d" and m["counts"]["selected"] == 8
    assert {k for k in m["models"][0]} >= {"id", "split", "interior_ratio", "n_points", "faces", "sha256"}
    folder = manifest_path.parent
    for name in ("train.txt", "val.txt", "test.txt", "DATASHEET.md", "interior_ratio_hist.png"):
        assert (folder / name).is_file(), name
    assert (folder / "interior_ratio_hist.png").read_bytes()[:4] == b"\x89PNG"
    assert manifest_split_ids(manifest_path, "val") == (cur / "val.txt").read_text().split()
    assert len(manifest_split_ids(manifest_path, "all")) == 8

    res = runner.invoke(curate, ["verify", "--manifest", str(manifest_path), "--shapenet-dir", str(root)])
    assert res.exit_code == 0, res.output
    assert verify(manifest_path, root)["ok"]
    changed_id, missing_id = m["models"][0]["id"], m["models"][1]["id"]
    with open(root / CARS / changed_id / "models" / "model_normalized.obj", "a") as fh:
        fh.write("# edited\n")
    shutil.rmtree(root / CARS / missing_id)
    res = runner.invoke(curate, ["verify", "--manifest", str(manifest_path), "--shapenet-dir", str(root)])
    assert res.exit_code == 1
    assert f"CHANGED {changed_id}" in res.output and f"MISSING {missing_id}" in res.output
