"""`fullformer render`: the cut-away geometry (known truth on trimesh shapes), Blender renders of a cloud and a
real mesh at a small size (real bpy child process), and the matplotlib fallback."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner
from PIL import Image

from fullformer.render_blender import cutaway_geometry, render_blender, render_views

SMALL = dict(resolution=(96, 72), samples=2, threads=2)


def _car_like(seed=0):
    """A hollow box (shell) with a block inside: the block only shows in the cut-away."""
    shell = trimesh.creation.box(extents=(1.0, 0.4, 0.5))
    seat = trimesh.creation.box(extents=(0.2, 0.15, 0.2))
    rng = np.random.default_rng(seed)
    return np.concatenate([shell.sample(4000, seed=rng), seat.sample(1000, seed=rng)]).astype(np.float32)


def test_cutaway_removes_the_near_half_of_clouds_and_cuts_meshes_exactly():
    pts = _car_like()
    cut, direction = cutaway_geometry({"points": pts})
    # z (0.5) is shorter than x (1.0): the cut is across z at its mid-plane, the + half goes.
    assert cut["points"][:, 2].max() <= 0.0 + 1e-6 and len(cut["points"]) < len(pts)
    assert direction[2] == 1.0 and direction[1] > 0  # camera on the removed side, from above
    box = trimesh.creation.box(extents=(0.6, 0.4, 1.0))  # x shorter than z: cut across x
    cut_mesh, direction = cutaway_geometry({"vertices": np.asarray(box.vertices), "faces": np.asarray(box.faces)})
    v = cut_mesh["vertices"]
    assert v[:, 0].max() == pytest.approx(0.0, abs=1e-9) and v[:, 0].min() == pytest.approx(-0.3)
    area = trimesh.Trimesh(v, cut_mesh["faces"]).area
    assert area == pytest.approx(box.area / 2, rel=1e-6)  # half of every face crossing the plane, no cap
    assert direction[0] == 1.0


def test_blender_renders_a_cloud_with_cutaway_and_a_real_mesh(tmp_path, pymeshlab_meshes):
    import importlib.util

    # Only look for bpy: importing it here, after pymeshlab in the same process, breaks it (docs/reference.md,
    # "Software facts"); the render runs in a child process anyway.
    if importlib.util.find_spec("bpy") is None:
        pytest.skip("bpy is not installed")
    out = tmp_path / "cloud.png"
    res = render_blender(_car_like(), out, views=("iso", "cutaway"), **SMALL)
    img = np.asarray(Image.open(out).convert("RGB"), dtype=np.float64)
    assert img.shape == (72, 192, 3) and res["renderer"] == "blender" and res["engine"] == "CYCLES"
    # The shape (orange) is in both panels; the background is light grey.
    orange = (img[..., 0] - img[..., 2]) > 60
    assert orange[:, :96].mean() > 0.02 and orange[:, 96:].mean() > 0.02, (orange[:, :96].mean(), res)
    assert img[0, 0].mean() > 180
    mesh_out = tmp_path / "cow.png"
    res = render_views(pymeshlab_meshes / "cow.obj", mesh_out, views=("side",), engine="blender", **SMALL)
    cow = np.asarray(Image.open(mesh_out).convert("RGB"), dtype=np.float64)
    assert res["n_faces"] > 1000 and ((cow[..., 0] - cow[..., 2]) > 60).mean() > 0.02


def test_render_falls_back_to_matplotlib_when_blender_is_missing(tmp_path):
    res = render_views(_car_like(), tmp_path / "fb.png", views=("iso", "cutaway"), engine="auto",
                       prefer="binary", **SMALL)  # no `blender` binary on PATH here
    assert res["renderer"] == "matplotlib" and "BlenderNotFound" in res["fallback_reason"]
    assert Image.open(tmp_path / "fb.png").size[0] > 100
    with pytest.raises(ValueError, match="unknown view"):
        render_blender(_car_like(), tmp_path / "x.png", views=("sideways",))


def test_cli_render_matplotlib_and_bad_input(tmp_path):
    from fullformer.cli import main

    np.save(tmp_path / "car.npy", _car_like())
    runner = CliRunner()
    res = runner.invoke(main, ["render", "--input", str(tmp_path / "car.npy"), "--out", str(tmp_path / "c.png"),
                               "--engine", "matplotlib", "--cutaway"])
    assert res.exit_code == 0, res.output
    assert '"renderer": "matplotlib"' in res.output and (tmp_path / "c.png").is_file()
    (tmp_path / "bad.xyz").write_text("1 2\n")
    res = runner.invoke(main, ["render", "--input", str(tmp_path / "bad.xyz"), "--out", str(tmp_path / "b.png")])
    assert res.exit_code != 0 and "bad.xyz" in res.output and "line 1" in res.output
    res = runner.invoke(main, ["render", "--input", str(tmp_path / "car.npy"), "--out", str(tmp_path / "b.png"),
                               "--views", "iso,diagonal"])
    assert res.exit_code != 0 and "diagonal" in res.output


def _preview_folder(tmp_path):
    """What `fullformer sample` leaves before its previews: two clouds (one empty), their records, one mesh."""
    from fullformer.decode import write_shape

    out = tmp_path / "samples"
    out.mkdir()
    pts = _car_like() * np.float32(0.9)
    for i, cloud in enumerate((pts, np.zeros((0, 3), np.float32))):
        write_shape(out, f"sample_{i:03d}", cloud, record={"index": i})
    shell = trimesh.creation.box(extents=(0.9, 0.35, 0.45))
    seat = trimesh.creation.box(extents=(0.2, 0.15, 0.2))
    trimesh.util.concatenate([shell, seat]).export(out / "sample_000.mesh.ply")
    return out


def _assert_real_image(png, size):
    img = np.asarray(Image.open(png).convert("RGB"), dtype=np.float64)
    assert (img.shape[1], img.shape[0]) == size, img.shape
    assert img.std() > 10, img.std()  # not blank: a shape on a background
    return img


@pytest.mark.slow
def test_sample_previews_render_with_blender_in_one_batch(tmp_path):
    """The preview pass `fullformer sample` runs (decode.make_previews): one Blender process for every preview,
    each of the requested size and not blank, the renderer recorded per sample; an empty cloud -> matplotlib."""
    import importlib.util
    import time

    from fullformer.decode import make_previews, read_record
    from fullformer.render_blender import PREVIEW_VIEWS

    if importlib.util.find_spec("bpy") is None:
        pytest.skip("bpy is not installed")
    out = _preview_folder(tmp_path)
    names = ["sample_000", "sample_001"]
    t0 = time.perf_counter()
    summary = make_previews(out, names, "blender", (160, 120))
    per_sample = [read_record(out, name) for name in names]
    seconds = time.perf_counter() - t0
    print(f"blender preview batch (2 shapes x {len(PREVIEW_VIEWS)} views, 160x120): {seconds:.1f} s")
    for name in ("sample_000.png", "sample_000.mesh.png"):
        img = _assert_real_image(out / name, (160 * len(PREVIEW_VIEWS), 120))
        assert ((img[..., 0] - img[..., 2]) > 60).mean() > 0.02  # the orange shape, in Blender's colours
    assert per_sample[0]["preview"] == {"file": "sample_000.png", "renderer": "blender"}
    assert per_sample[0]["mesh_preview"] == {"file": "sample_000.mesh.png", "renderer": "blender"}
    assert per_sample[1]["preview"]["renderer"] == "matplotlib"  # nothing to frame: a blank matplotlib panel
    assert (out / "sample_001.png").stat().st_size > 1000
    assert summary["engine"] == "blender" and summary["n"] == 3 and summary["renderers"] == ["blender", "matplotlib"]
    assert make_previews(out, names, "blender", (160, 120)) is None  # resume: nothing missing, nothing made


def test_previews_fall_back_to_matplotlib_when_blender_is_switched_off(tmp_path, monkeypatch):
    from fullformer.render_blender import (BLENDER_ENV, BlenderNotFound, blender_available, find_blender,
                                           render_previews)
    from fullformer.decode import make_previews, read_record

    monkeypatch.setenv(BLENDER_ENV, "none")
    assert not blender_available()
    out = _preview_folder(tmp_path)
    summary = make_previews(out, ["sample_000", "sample_001"], "auto", (160, 120))
    per_sample = [read_record(out, "sample_000")]
    assert summary["renderers"] == ["matplotlib"]
    for key in ("preview", "mesh_preview"):
        assert per_sample[0][key]["renderer"] == "matplotlib" and BLENDER_ENV in per_sample[0][key]["fallback_reason"]
    for name in ("sample_000.png", "sample_000.mesh.png", "sample_001.png"):
        assert Image.open(out / name).size[0] > 100
    _assert_real_image(out / "sample_000.mesh.png", Image.open(out / "sample_000.mesh.png").size)
    with pytest.raises(BlenderNotFound, match=BLENDER_ENV):
        render_previews([{"geometry": _car_like(), "out_png": tmp_path / "x.png"}], engine="blender")
    assert render_previews([{"geometry": _car_like(), "out_png": tmp_path / "y.png"}], engine="none") == [
        {"out_png": None, "renderer": None}] and not (tmp_path / "y.png").exists()
    with pytest.raises(ValueError, match="unknown render engine"):
        render_previews([], engine="mitsuba")
    monkeypatch.setenv(BLENDER_ENV, str(tmp_path / "no-such-blender"))
    with pytest.raises(BlenderNotFound, match="not an executable"):
        find_blender()
