"""fullformer.decode (the files of one shape, the resume test, dense clouds kept in a box) and the reference
lines' exact truth (fullformer.synth.truth, fullformer.lines)."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from fullformer.decode import dense_cloud, extract_seed, read_record, shape_done, write_shape


def _sphere(x):
    return (x.norm(dim=-1) - 0.3).abs()


def test_a_shape_is_done_only_when_its_record_was_written_last(tmp_path):
    pts = np.random.default_rng(0).normal(size=(3000, 3)).astype(np.float32) * 0.1
    rec = write_shape(tmp_path, "shape_000", pts, arrays={"index": np.int64(0)}, record={"index": 0, "seconds": 1.5})
    assert rec["n_points"] == 3000 and shape_done(tmp_path, "shape_000")
    with np.load(tmp_path / "shape_000.npz") as d:
        assert d["points"].shape == (3000, 3) and d["points_2048"].shape == (2048, 3) and int(d["index"]) == 0
    assert read_record(tmp_path, "shape_000")["seconds"] == 1.5
    (tmp_path / "shape_000.json").write_text('{"name": "shape_000", "n_po')   # torn by a kill
    assert read_record(tmp_path, "shape_000") is None and not shape_done(tmp_path, "shape_000")
    (tmp_path / "shape_000.json").unlink()                                     # killed before the record
    assert not shape_done(tmp_path, "shape_000")
    write_shape(tmp_path, "shape_000", pts, record={"index": 0})
    (tmp_path / "shape_000.ply").unlink()                                      # a file lost afterwards
    assert not shape_done(tmp_path, "shape_000")
    # asked for a mesh: done only with the mesh, unless the record says there was no surface to mesh
    write_shape(tmp_path, "shape_001", pts, record={"index": 1})
    assert shape_done(tmp_path, "shape_001") and not shape_done(tmp_path, "shape_001", mesh=True)
    rec = json.loads((tmp_path / "shape_001.json").read_text())
    (tmp_path / "shape_001.json").write_text(json.dumps({**rec, "mesh_error": "no surface"}))
    assert shape_done(tmp_path, "shape_001", mesh=True)


def test_dense_cloud_keeps_points_in_the_box_and_tops_them_up():
    """A sphere sticking out of the box it must stay in: everything outside is dropped and replaced, and the
    same (seed, index) gives the same cloud."""
    def inside(p):
        return np.asarray(p)[:, 0] < 0.1

    a = dense_cloud(_sphere, 2000, seed=3, index=7, inside=inside)
    assert a.points.shape == (2000, 3) and inside(a.points).all() and a.dropped_outside > 0
    assert np.allclose(np.linalg.norm(a.points, axis=1), 0.3, atol=0.005) and a.stats["method"] == "even"
    assert np.array_equal(a.points, dense_cloud(_sphere, 2000, seed=3, index=7, inside=inside).points)
    assert not np.array_equal(a.points, dense_cloud(_sphere, 2000, seed=3, index=8, inside=inside).points)
    assert extract_seed(3, 7) != extract_seed(3, 7, attempt=1)
    none = dense_cloud(lambda x: x[:, 0] * 0 + 0.5, 100)
    assert none.points.shape == (0, 3)


@pytest.fixture(scope="module")
def cabin_car(tmp_path_factory):
    """One synthetic car with a cabin, written the ShapeNet way, with its cache-style frame."""
    from fullformer.frame import frame_transform_for
    from fullformer.synth import write_synthetic_shapenet
    from fullformer.synth.truth import read_synth_obj, synth_obj_path

    root = tmp_path_factory.mktemp("synth")
    write_synthetic_shapenet(root, n_cars=6, seed=3, progress=False)
    labels = [r for r in (root / "synth_labels.csv").read_text().splitlines()[1:]]
    model_id = next(r.split(",")[1] for r in labels if r.split(",")[4] == "1")
    obj = synth_obj_path(root, "02958343", model_id)
    return obj, frame_transform_for(read_synth_obj(obj)[0])


def test_exact_truth_samples_label_interior_by_face(cabin_car):
    from fullformer.synth.truth import SynthTruth

    obj, transform = cabin_car
    truth = SynthTruth(obj, transform)
    pts, interior = truth.sample(20000, seed=0)
    assert np.all(np.abs(pts) <= 0.5 + 1e-6)                      # the cache's frame
    assert abs(interior.mean() - truth.interior_area_fraction) < 0.01
    assert 0.05 < interior.mean() < 0.5
    # nearest-face labels agree with the sampled faces' labels (exact on the surface, up to shared edges)
    assert (truth.nearest_face_interior(pts) == interior).mean() > 0.99


def test_score_cloud_of_the_truth_itself_and_of_a_hull_only_cloud(cabin_car):
    from fullformer.lines import score_cloud
    from fullformer.synth.truth import SynthTruth

    truth = SynthTruth(*cabin_car)
    pts, interior = truth.sample(20000, seed=5)
    perfect = score_cloud(pts, truth)
    assert perfect["f_score"] > 0.95 and perfect["interior_recall"] > 0.95 and perfect["chamfer"] < 1e-3
    assert abs(perfect["interior_fraction"] - interior.mean()) < 0.01
    hull_only = score_cloud(pts[~interior], truth)             # the same cloud without its cabin
    assert hull_only["interior_recall"] < 0.3 and hull_only["interior_fraction"] < 0.02
    empty = score_cloud(np.zeros((0, 3), np.float32), truth)
    assert empty["f_score"] == 0.0 and np.isnan(empty["chamfer"])


def test_extraction_line_of_a_synthetic_car_keeps_the_cabin_share(cabin_car):
    """The extraction line (the mesh's exact UDF through the toolkit's extraction) gives the cabin its
    area's share, as the uniform line does."""
    from fullformer.lines import extraction_cloud, uniform_cloud
    from fullformer.synth.truth import SynthTruth

    truth = SynthTruth(*cabin_car)
    n = 4096
    ext = truth.nearest_face_interior(extraction_cloud(truth, n, seed=0, index=0).points).mean()
    uni = truth.nearest_face_interior(uniform_cloud(truth, n, index=0).points).mean()
    assert abs(ext - uni) < 4 * np.sqrt(uni * (1 - uni) / n) + 0.01, (ext, uni)


def test_udf_of_codes_decodes_a_sequence_like_the_grid():
    from fullformer.config import load_config
    from fullformer.data.tokens import sequence_to_grid
    from fullformer.decode import udf_of_codes
    from fullformer.models.vqudf import VQUDF
    from fullformer.runs import VQUDFConfig

    torch.manual_seed(0)
    model = VQUDF(load_config(VQUDFConfig, "cpu-small").model).eval()
    codes = torch.randint(0, model.codebook_size, (model.grid_size ** 3,))
    x = torch.rand(100, 3) - 0.5
    a = udf_of_codes(model, codes.numpy())(x)
    b = udf_of_codes(model, sequence_to_grid(codes[None], model.grid_size)[0])(x)
    assert a.shape == (100,) and torch.equal(a, b)
