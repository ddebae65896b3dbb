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


# --- legal OBJ syntax accepted, invalid OBJ refused, one verdict for odd coordinates -------------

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


# --- encodings and line ends read as the plain file; content checked before a file is read whole ----------

def _triangles(mesh) -> np.ndarray:
    """The mesh's triangles as sorted rows of 9 coordinates (independent of vertex order and numbering)."""
    tri = np.round(np.asarray(mesh.vertices)[np.asarray(mesh.faces)], 9)
    corners = np.array([np.lexsort(t.T[::-1]) for t in tri])  # each triangle's corners in a fixed order
    tri = np.take_along_axis(tri, corners[:, :, None], axis=1).reshape(len(tri), 9)
    return tri[np.lexsort(tri.T[::-1])]


@pytest.mark.parametrize("name", ["bunny.obj", "cow.obj", "airplane.obj"])
@pytest.mark.parametrize("variant", ["bom", "crlf", "cr_only", "bom_cr_only", "bom_inside"])
def test_real_meshes_read_the_same_with_a_bom_and_any_line_end(tmp_path, pymeshlab_meshes, name, variant):
    text = (pymeshlab_meshes / name).read_bytes().decode()
    plain = tmp_path / "plain.obj"
    plain.write_bytes(text.replace("\r\n", "\n").encode())
    edit = {"bom": lambda t: "\ufeff" + t, "crlf": lambda t: t.replace("\n", "\r\n"),
            "cr_only": lambda t: t.replace("\n", "\r"), "bom_cr_only": lambda t: "\ufeff" + t.replace("\n", "\r"),
            "bom_inside": lambda t: t + "\ufeff# a second file appended\n"}[variant]
    odd = tmp_path / "odd.obj"
    odd.write_bytes(edit(text.replace("\r\n", "\n")).encode())
    a, b = load_mesh(plain), load_mesh(odd)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)


def test_quads_with_mixed_vt_vn_corners_read_as_their_plain_twin(tmp_path):
    # A torus of 12 x 8 quads built here (known truth): its fan triangulation, as a trimesh, is the answer.
    m, n, big, small = 12, 8, 1.0, 0.3
    u, v = np.meshgrid(2 * np.pi * np.arange(m) / m, 2 * np.pi * np.arange(n) / n, indexing="ij")
    verts = np.stack([(big + small * np.cos(v)) * np.cos(u), small * np.sin(v),
                      (big + small * np.cos(v)) * np.sin(u)], -1).reshape(-1, 3)
    idx = lambda i, j: (i % m) * n + (j % n)  # noqa: E731
    quads = [(idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)) for i in range(m) for j in range(n)]
    truth = trimesh.Trimesh(verts, [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))], process=False)
    forms = ("{v}", "{v}/{t}", "{v}//{n}", "{v}/{t}/{n}")
    head = "".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in verts) + "vt 0 0\nvt 1 0\nvt 1 1\nvn 0 0 1\n"
    plain = head + "".join("f " + " ".join(str(i + 1) for i in q) + "\n" for q in quads)
    mixed = head + "".join("f " + " ".join(forms[(k + j) % 4].format(v=i + 1, t=1 + j % 3, n=1)
                                           for j, i in enumerate(q)) + "\n" for k, q in enumerate(quads))
    (tmp_path / "plain.obj").write_text(plain)
    a = load_mesh(tmp_path / "plain.obj")
    assert np.array_equal(_triangles(a), _triangles(truth)) and a.area == pytest.approx(truth.area)
    for eol in ("\n", "\r\n", "\r"):
        (tmp_path / "mixed.obj").write_bytes(mixed.replace("\n", eol).encode())
        assert np.array_equal(_triangles(load_mesh(tmp_path / "mixed.obj")), _triangles(truth)), repr(eol)


@pytest.mark.parametrize("corner, kind", [("100000000000000000000", "vertex"), ("-100000000000000000000", "vertex"),
                                          ("1/100000000000000000000", "vt"), ("1//18446744073709551617", "vn")])
def test_indices_beyond_64_bits_are_a_mesh_error_with_the_line(tmp_path, corner, kind):
    path = tmp_path / "big.obj"
    path.write_text(GOOD_OBJ + "vt 0 0\nvn 0 0 1\n" + f"f 1 2 {corner}\n")
    with pytest.raises(MeshError, match=rf"line 11: {kind} index .* out of range \(beyond 64 bits\)"):
        load_mesh(path)


def test_text_mesh_padded_with_gigabytes_of_nul_is_refused_fast_at_bounded_memory(tmp_path):
    import time
    import tracemalloc

    cases = {}
    path = tmp_path / "padded.obj"  # a valid cube, then 2 GiB of zeros (a sparse file: no disk used)
    with open(path, "wb") as fh:
        fh.write(GOOD_OBJ.encode())
        fh.truncate(2 << 30)
    cases["tail"] = path
    inside = tmp_path / "inside.obj"  # zeros between 1 MiB of text and more text: past the head / tail checks
    with open(inside, "wb") as fh:
        fh.write((GOOD_OBJ + "# c\n" * 300_000).encode())
        start = fh.tell()
        fh.seek(start + (256 << 20))
        fh.write(b"# tail\n" * 20_000)
    cases["inside"] = inside
    for where, p in cases.items():
        tracemalloc.start()
        t0 = time.perf_counter()
        with pytest.raises(MeshError, match="binary data in a text OBJ file: a NUL byte at byte") as info:
            load_mesh(p)
        seconds, peak = time.perf_counter() - t0, tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert seconds < 5 and peak < 8 << 20, (where, seconds, peak)
        assert (f"{len(GOOD_OBJ):,}" if where == "tail" else f"{start:,}") in info.value.problem


def test_a_file_whose_parse_needs_more_memory_than_available_is_refused_before_parsing(tmp_path):
    from fullformer.meshio import PARSE_BYTES_PER_FILE_BYTE, check_mesh_content

    path = tmp_path / "big.obj"
    path.write_text(GOOD_OBJ * 5000)
    size = path.stat().st_size
    assert check_mesh_content(path, ".obj", size, available=size * PARSE_BYTES_PER_FILE_BYTE) is True
    with pytest.raises(MeshError, match="file too large to read here") as info:
        check_mesh_content(path, ".obj", size, available=size * PARSE_BYTES_PER_FILE_BYTE - 1)
    assert str(path) in str(info.value) and "available" in str(info.value)


def test_binary_files_whose_size_disagrees_with_their_header_are_refused(tmp_path, pymeshlab_meshes):
    cow = load_mesh(pymeshlab_meshes / "cow.obj")
    for ext, cut, needle in (("stl", -25, "truncated or padded"), ("ply", -25, "truncated binary PLY"),
                             ("glb", -25, "truncated")):
        data = cow.export(file_type=ext)
        good = tmp_path / f"cow.{ext}"
        good.write_bytes(data)
        assert len(load_mesh(good).faces) == len(cow.faces)
        bad = tmp_path / f"cut.{ext}"
        bad.write_bytes(data[:cut])
        with pytest.raises(MeshError, match=needle):
            load_mesh(bad)
    padded = tmp_path / "padded.stl"
    padded.write_bytes(cow.export(file_type="stl") + bytes(4096))
    with pytest.raises(MeshError, match="truncated or padded"):
        load_mesh(padded)
