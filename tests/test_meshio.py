"""The one mesh loader: real meshes, formats, and a corpus of broken files."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from fullformer.meshio import MeshError, file_sha256, load_mesh, read_points, write_ply_points
from corrupt import GOOD_OBJ, write_corrupt_corpus


@pytest.mark.parametrize("name", ["airplane.obj", "bunny.obj", "cow.obj", "bone.ply", "colored_airplane.ply",
                                  "bunny10k_textured.obj", "cube.obj"])
def test_loads_pymeshlab_sample_meshes(pymeshlab_meshes, name):
    path = pymeshlab_meshes / name
    mesh = load_mesh(path)
    reference = trimesh.load(str(path), force="mesh")
    assert len(mesh.faces) == len(reference.faces)
    assert np.allclose(mesh.bounds, reference.bounds, atol=1e-6)
    assert mesh.area == pytest.approx(reference.area, rel=1e-6)
    assert mesh.metadata["source_path"] == str(path)


def test_other_formats_roundtrip(tmp_path, pymeshlab_meshes):
    src = load_mesh(pymeshlab_meshes / "cow.obj")
    for ext in ("off", "ply", "stl", "glb"):
        out = tmp_path / f"cow.{ext}"
        src.export(str(out))
        mesh = load_mesh(out)
        assert len(mesh.faces) == len(src.faces), ext
        assert mesh.area == pytest.approx(src.area, rel=1e-5), ext


def test_obj_groups_polygons_negative_indices_and_missing_mtl(tmp_path):
    text = ("mtllib missing.mtl\no body\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n" + "vt 0 0\nvn 0 0 1\n" * 4
            + "usemtl red\nf 1/1/1 2/2/2 3/3/3 4/4/4\n"
            "o seat\nv 0 0 1\nv 1 0 1\nv 0 1 1\nf -3 -2 -1\n")
    path = tmp_path / "model.obj"
    path.write_text(text)
    mesh = load_mesh(path)
    assert len(mesh.faces) == 3  # quad -> 2 triangles, plus one
    assert mesh.metadata["parts"] == 2
    assert mesh.area == pytest.approx(1.0 + 0.5)


def test_duplicated_vertices_are_merged(tmp_path):
    soup = trimesh.creation.box().copy()
    soup = trimesh.Trimesh(soup.triangles.reshape(-1, 3), np.arange(36).reshape(-1, 3), process=False)
    path = tmp_path / "soup.obj"
    soup.export(str(path))
    mesh = load_mesh(path)
    assert len(mesh.vertices) == 8 and len(mesh.faces) == 12
    assert len(load_mesh(path, merge_vertices=False).vertices) == 36


@pytest.mark.parametrize("kind", ["truncated", "random_bytes", "nan_vertex", "index_out_of_range", "empty",
                                  "zero_area", "directory"])
def test_corrupt_corpus_raises_mesh_error_naming_the_file(tmp_path, kind):
    path = write_corrupt_corpus(tmp_path)[kind]
    with pytest.raises(MeshError) as info:
        load_mesh(path)
    assert str(path) in str(info.value)
    assert info.value.problem


def test_missing_file_and_bad_suffix(tmp_path):
    with pytest.raises(MeshError, match="no such file"):
        load_mesh(tmp_path / "nope.obj")
    bad = tmp_path / "x.xyz"
    bad.write_text("1 2 3\n")
    with pytest.raises(MeshError, match="unsupported format"):
        load_mesh(bad)
    broken_glb = tmp_path / "broken.glb"
    broken_glb.write_bytes(b"glTF" + bytes(40))
    with pytest.raises(MeshError, match=str(broken_glb)):
        load_mesh(broken_glb)


def test_point_cloud_io_and_sha(tmp_path):
    pts = np.random.default_rng(0).normal(size=(100, 3)).astype(np.float32)
    write_ply_points(tmp_path / "a.ply", pts)
    assert np.allclose(read_points(tmp_path / "a.ply"), pts)
    np.savez(tmp_path / "b.npz", points=pts)
    assert np.allclose(read_points(tmp_path / "b.npz"), pts)
    np.savez(tmp_path / "c.npz", other=pts)
    with pytest.raises(MeshError, match="no 'points' key"):
        read_points(tmp_path / "c.npz")
    (tmp_path / "g.obj").write_text(GOOD_OBJ)
    assert len(file_sha256(tmp_path / "g.obj")) == 64


@pytest.mark.parametrize("name", ["bunny.obj", "airplane.obj", "cow.obj"])
def test_fast_obj_path_equals_strict_path(pymeshlab_meshes, name, monkeypatch):
    from fullformer import meshio

    path = pymeshlab_meshes / name
    fast = meshio._read_obj_fast(path.read_text())
    assert fast is not None, "plain triangle OBJ should take the fast path"
    monkeypatch.setattr(meshio, "_read_obj_fast", lambda text: None)
    strict = meshio._read_obj(path)
    assert np.array_equal(fast[0], strict[0]) and np.array_equal(fast[1], strict[1]) and fast[2] == strict[2]


# --- issue 17: legal OBJ syntax accepted, invalid OBJ refused, one verdict for odd coordinates -------------

TETRA_AREA = load_mesh.__globals__["trimesh"].Trimesh(
    [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]).area


@pytest.mark.parametrize("text", [
    "  v 0 0 0\n  v 1 0 0\n  v 0 1 0\n  v 0 0 1\n  f 1 2 3\n\tf 1 2 4\n f 1 3 4\n f 2 3 4\n",  # indentation
    GOOD_OBJ.replace("v 1 0 0\n", "v 1 0 0 # the x corner\n").replace("f 1 2 3\n", "f 1 2 3   # base\n"),
    GOOD_OBJ.replace("v 1 0 0\n", "v 1 \\\n 0 0\n").replace("f 1 2 3\n", "f 1 \\\n2 3\n"),  # continuations
    "# header\n" + GOOD_OBJ.replace("\n", "\r\n"),  # CRLF line ends
], ids=["indented", "inline-comments", "continuations", "crlf"])
def test_legal_obj_syntax_is_accepted(tmp_path, text):
    path = tmp_path / "legal.obj"
    path.write_bytes(text.encode())
    mesh = load_mesh(path)
    assert len(mesh.faces) == 4
    assert mesh.area == pytest.approx(TETRA_AREA)


def test_one_indented_vertex_in_a_real_mesh_changes_nothing(tmp_path, pymeshlab_meshes):
    src = (pymeshlab_meshes / "cow.obj").read_text()
    first_v = src.index("\nv ") + 1
    path = tmp_path / "cow.obj"
    path.write_text(src[:first_v] + "   " + src[first_v:])
    assert load_mesh(path).area == pytest.approx(load_mesh(pymeshlab_meshes / "cow.obj").area)


@pytest.mark.parametrize("text, problem", [
    (GOOD_OBJ + "f\n", "face with fewer than 3 vertices"),                  # bare f: a file cut after 'f'
    (GOOD_OBJ[:GOOD_OBJ.index("f 2 3 4") + 1], "face with fewer than 3 vertices"),
    ("f 1 2 3\nv 0 0 0\nv 1 0 0\nv 0 1 0\n", "faces before vertices"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/2 3/1\n", "vt index 2 out of range"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//4\n", "vn index 4 out of range"),
    ("v 0 0 0\nv 1 0 0\nv\nf 1 2 3\n", "malformed vertex line"),
])
def test_invalid_obj_is_refused_with_the_line(tmp_path, text, problem):
    path = tmp_path / "bad.obj"
    path.write_text(text)
    with pytest.raises(MeshError, match=problem) as info:
        load_mesh(path)
    assert str(path) in str(info.value)


def test_fast_path_refuses_what_the_general_path_refuses(tmp_path):
    """Plain triangle files take the fast path; its reference checks must give the general path's verdict."""
    from fullformer import meshio

    for text in ("f 1 2 3\nv 0 0 0\nv 1 0 0\nv 0 1 0\n", "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/2 3/1\n"):
        assert meshio._read_obj_fast(text) is None
    assert meshio._read_obj_fast("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nf 1/1 2/2 3/1\n") is not None


def _cube_obj(path, scale=1.0, outlier=None):
    cube = trimesh.creation.box()
    vertices = cube.vertices * scale
    if outlier is not None:
        vertices[0] = outlier
    # written by hand: trimesh's exporter rounds to fixed decimals (1e-30 would become 0)
    path.write_text("".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in vertices.tolist())
                    + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in cube.faces.tolist()))
    return path


@pytest.mark.parametrize("scale, outlier, problem", [
    (1e-30, None, "float underflow"),
    (1.0, [1e30, 0, 0], "float overflow"),
    (1e200, None, "float overflow"),
])
def test_tiny_and_huge_coordinates_are_named_honestly(tmp_path, scale, outlier, problem):
    from fullformer.meshio import validate_mesh_file

    path = _cube_obj(tmp_path / "cube.obj", scale, outlier)
    with pytest.raises(MeshError, match=problem):
        validate_mesh_file(path)
    assert "degenerate" not in str(pytest.raises(MeshError, load_mesh, path).value)


def test_overflowing_literal_and_nan_say_non_finite(tmp_path):
    for token in ("1e400", "nan", "-inf"):
        path = tmp_path / f"{token}.obj"
        path.write_text(GOOD_OBJ.replace("v 1 0 0", f"v {token} 0 0"))
        with pytest.raises(MeshError, match="non-finite"):
            load_mesh(path)


def test_small_and_large_real_scales_are_accepted(tmp_path):
    """Millimetre CAD and micro-scale parts are far inside the bounds."""
    from fullformer.meshio import validate_mesh_file

    for scale in (1e-6, 1e4, 1e9):
        assert validate_mesh_file(_cube_obj(tmp_path / f"c{scale:g}.obj", scale)) is None


def test_pipe_where_a_mesh_should_be_is_refused_without_blocking(tmp_path):
    import os

    fifo = tmp_path / "model.obj"
    os.mkfifo(fifo)
    with pytest.raises(MeshError, match="not a regular file"):
        load_mesh(fifo)
