"""The release weights shipped in weights/: they load by name on a fresh clone and draw their reference sample.

``weights/synthetic-cars`` was exported by ``benchmarks/quality.py --release synthetic-cars`` together with a
fixed-seed sample (``reference_sample.npz``); drawing that sample again through the CLI must give the same
cloud (the same tokens, and a Chamfer to the stored points far below that between two different cars).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from fullformer.cli import main
from fullformer.checkpoint import CheckpointError
from fullformer.fileio import file_sha256
from fullformer.meshio import read_points
from fullformer.metrics.chamfer import chamfer_distance
from fullformer.runs import load_run
from fullformer.weights import RELEASE_FILE, WEIGHTS_DIR, release_names

ROOT = Path(__file__).resolve().parent.parent
RELEASE = "synthetic-cars"
FOLDER = WEIGHTS_DIR / RELEASE


def test_the_release_is_complete_and_records_what_made_it():
    assert RELEASE in release_names()
    rec = json.loads((FOLDER / RELEASE_FILE).read_text())
    assert set(rec["files"]) == {"vqudf", "gpt"}
    for kind, f in rec["files"].items():
        path = FOLDER / f["file"]
        assert file_sha256(path) == f["sha256"], f"{path}: changed since the release was made"
        assert path.stat().st_size < 8_000_000, f"{path}: a release file should be a few MB"
        assert f["config"] and f["step"] > 0
    assert rec["commit"] and rec["licence"].startswith("MIT")
    # the data manifest it was trained on ships with the repository
    manifest = ROOT / rec["manifest"]
    assert manifest.is_file() and file_sha256(manifest) == rec["manifest_sha256"]
    vq, gpt = load_run(RELEASE, "vqudf"), load_run(RELEASE, "gpt")
    assert gpt.task_state.get("vqudf_sha256") == vq.trained_sha256  # the pair was trained together


def test_a_fresh_clone_samples_the_reference_cloud_by_name(tmp_path):
    with np.load(FOLDER / "reference_sample.npz") as z:
        ref, ref_tokens = z["points"], z["tokens"]
        seed, n_points = int(z["seed"]), int(z["n_points"])
    res = CliRunner().invoke(main, ["sample", "--vqudf", RELEASE, "--transformer", RELEASE, "--n", "1",
                                    "--seed", str(seed), "--points", str(n_points), "--out", str(tmp_path / "s"),
                                    "--preview-engine", "none", "--device", "cpu"])
    assert res.exit_code == 0, res.output
    with np.load(tmp_path / "s" / "sample_000.npz") as z:
        points, tokens = z["points"], z["tokens"]
    assert np.array_equal(tokens, ref_tokens)
    assert points.shape == ref.shape
    # The same tokens decode to the same field: extracted again it reads 0 on this machine. A CPU with other
    # float kernels may flip a few threshold decisions (a few points differ: < 1e-5); two independent 2048-point
    # samplings of one car read ~2e-4, and the nearest other car ~5e-4 (the quality run's MMD-CD 6.3e-4).
    assert chamfer_distance(points, ref) < 1e-5


def test_a_fresh_clone_reconstructs_a_mesh_with_the_release(tmp_path):
    # a closed box with a smaller box inside: made here, not by the code under test
    outer = trimesh.creation.box(extents=(2.0, 0.8, 0.7))
    inner = trimesh.creation.box(extents=(0.5, 0.3, 0.3))
    mesh = trimesh.util.concatenate([outer, inner])
    path = tmp_path / "box_in_box.obj"
    mesh.export(path)
    res = CliRunner().invoke(main, ["reconstruct", "--run", RELEASE, "--input", str(path), "--out",
                                    str(tmp_path / "out.ply"), "--points", "4000", "--device", "cpu"])
    assert res.exit_code == 0, res.output
    cloud = read_points(tmp_path / "out.ply")
    assert len(cloud) == 4000 and np.isfinite(cloud).all()


def test_a_kind_the_release_lacks_is_a_clear_error():
    with pytest.raises(CheckpointError, match="no completion weights"):
        load_run(RELEASE, "completion")
