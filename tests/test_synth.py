"""Tests for the procedural ShapeNet-style generator (fullformer.synth)."""
from __future__ import annotations

import csv
import functools
import json
import re
from pathlib import Path

import numpy as np
import pytest

from fullformer.synth import (
    SYNSETS,
    car_schedule,
    make_airplane,
    make_car,
    make_chair,
    write_synthetic_shapenet,
)
from fullformer.synth import primitives as P

INTERIOR_RE = re.compile(r"^(seat|dashboard|steering)")


@functools.lru_cache(maxsize=64)
def parse_obj(path: Path):
    """Minimal OBJ reader -> (vertices (V,3), faces (F,3) 0-based, group name per face, mtllib, usemtl set)."""
    lines = Path(path).read_text().splitlines()
    vl = [ln[2:] for ln in lines if ln.startswith("v ")]
    verts = np.array(" ".join(vl).split(), dtype=np.float64).reshape(-1, 3)
    fl, groups, mats = [], [], set()
    mtllib, group = None, None
    for ln in lines:
        if ln.startswith("f "):
            fl.append(ln[2:])
            groups.append(group)
        elif ln.startswith(("o ", "g ")):
            group = ln.split(maxsplit=1)[1]
        elif ln.startswith("mtllib "):
            mtllib = ln.split(maxsplit=1)[1]
        elif ln.startswith("usemtl "):
            mats.add(ln.split(maxsplit=1)[1])
    faces = np.array(" ".join(fl).split(), dtype=np.int64).reshape(-1, 3) - 1
    return verts, faces, np.array(groups), mtllib, frozenset(mats)


def interior_mask(groups: np.ndarray, family: str) -> np.ndarray:
    """Faces of interior groups (cars only: seat* / dashboard / steering*)."""
    if family != "car":
        return np.zeros(len(groups), dtype=bool)
    return np.array([bool(INTERIOR_RE.match(g)) for g in groups])


def obj_path(root: Path, row: dict) -> Path:
    return root / row["synset"] / row["id"] / "models" / "model_normalized.obj"


def all_files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def ray_hits(origins, dirs, V, F) -> np.ndarray:
    """(n,) bool: does ray i (t > 1e-9) hit any triangle (Moeller-Trumbore, both sides)."""
    tri = V[F]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    out = []
    for o, d in zip(origins, dirs):
        p = np.cross(d, e2)
        det = np.einsum("ij,ij->i", e1, p)
        ok = np.abs(det) > 1e-14
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = o - tri[:, 0]
        u = np.einsum("ij,ij->i", s, p) * inv
        q = np.cross(s, e1)
        v = (q @ d) * inv
        t = np.einsum("ij,ij->i", e2, q) * inv
        out.append(bool(np.any(ok & (u >= -1e-12) & (v >= -1e-12) & (u + v <= 1 + 1e-12) & (t > 1e-9))))
    return np.array(out)


# ----------------------------------------------------------------------------------------- primitives
@pytest.mark.parametrize("mesh", [
    P.box([0.1, 0.2, 0.3], [1, 2, 3], 3),
    P.box([0, 0, 0], [1, 0.5, 0.2], 2, P.rotation_matrix([1, 1, 0], 0.4)),
    P.cylinder([1, 0, 0], [0, 1, 1], 0.5, 2.0, 20, True, 3),
    P.torus([0, 0, 0], [1, 0, 0], 1.0, 0.3, 24, 10, 0.2),
    P.extrude_polygon(np.array([[0, 0], [1, 0], [1, 1], [0, 1.5]]), -0.5, 0.5),
])
def test_primitives_closed_and_outward(mesh):
    import trimesh

    v, f = mesh
    assert v.dtype == np.float64 and f.dtype == np.int64 and f.shape[1] == 3
    t = trimesh.Trimesh(v, f, process=False)
    assert t.is_watertight and t.is_winding_consistent
    assert P.signed_volume(v, f) > 0


# ----------------------------------------------------------------------------------------- determinism
def test_same_seed_identical_bytes_different_seed_differs(tmp_path):
    kw = dict(n_cars=3, n_planes=1, n_chairs=1, progress=False)
    s1 = write_synthetic_shapenet(tmp_path / "a", seed=3, **kw)
    write_synthetic_shapenet(tmp_path / "b", seed=3, **kw)
    write_synthetic_shapenet(tmp_path / "c", seed=4, **kw)
    a, b, c = (all_files(tmp_path / x) for x in "abc")
    assert s1["cars"] == 3 and s1["planes"] == 1 and s1["chairs"] == 1 and s1["seconds"] >= 0
    assert Path(s1["labels_csv"]) == tmp_path / "a" / "synth_labels.csv"
    assert len(a) == 4 * 5 + 1  # obj + mtl + json + truth.json per model, + csv
    assert a == b
    objs_a = sorted(v for k, v in a.items() if k.endswith(".obj"))
    objs_c = sorted(v for k, v in c.items() if k.endswith(".obj"))
    assert set(a) != set(c)  # ids differ
    assert not set(objs_a) & set(objs_c)
    assert not any(k.split("/")[-1].startswith(".") for k in a)  # no temp files left behind


def test_prefix_stable_across_counts(tmp_path):
    write_synthetic_shapenet(tmp_path / "small", n_cars=2, seed=5, progress=False)
    write_synthetic_shapenet(tmp_path / "big", n_cars=3, seed=5, progress=False)
    small, big = all_files(tmp_path / "small"), all_files(tmp_path / "big")

    def model_files(files):
        return {k: v for k, v in files.items() if k.endswith((".obj", ".json", ".mtl"))}

    small_models, big_models = model_files(small), model_files(big)
    # obj, mtl, json and truth.json per car: a run that wrote nothing (or fewer cars) fails here
    assert len(small_models) == 2 * 4 and len(big_models) == 3 * 4
    # the first two cars of the bigger run are the smaller run's, byte for byte
    assert {k: big_models.get(k) for k in small_models} == small_models


# ----------------------------------------------------------------------------------------- layout
def test_layout_ids_json_and_mtl(synth_root, synth_labels):
    fams = {r["family"] for r in synth_labels}
    assert fams == {"car", "airplane", "chair"}
    for row in synth_labels:
        assert SYNSETS[row["family"]] == row["synset"]
        assert re.fullmatch(r"[0-9a-f]{32}", row["id"])
        d = synth_root / row["synset"] / row["id"] / "models"
        V, F, groups, mtllib, mats = parse_obj(d / "model_normalized.obj")
        assert mtllib == "model_normalized.mtl"
        mtl = (d / "model_normalized.mtl").read_text()
        defined = set(re.findall(r"^newmtl (\S+)$", mtl, flags=re.M))
        assert mats and mats <= defined
        meta = json.loads((d / "model_normalized.json").read_text())
        assert meta["id"] == row["id"] and meta["numVertices"] == len(V)
        np.testing.assert_array_equal(meta["min"], V.min(0))
        np.testing.assert_array_equal(meta["max"], V.max(0))
        np.testing.assert_allclose(meta["centroid"], V.mean(0), atol=1e-8)
        assert int(row["n_faces"]) == len(F) and int(row["n_vertices"]) == len(V)
        assert F.min() >= 0 and F.max() < len(V)
        # ShapeNet v2 normalisation: centred bbox, unit diagonal
        np.testing.assert_allclose(V.min(0) + V.max(0), 0.0, atol=2e-6)
        assert abs(np.linalg.norm(V.max(0) - V.min(0)) - 1.0) < 1e-5
        if row["family"] == "car":
            ext = V.max(0) - V.min(0)
            assert ext[2] > ext[0] and ext[2] > ext[1]  # length along z


def test_cars_load_with_trimesh(synth_root, synth_labels):
    import trimesh

    for row in synth_labels:
        if row["family"] != "car":
            continue
        m = trimesh.load(obj_path(synth_root, row), force="mesh", process=False)
        assert isinstance(m, trimesh.Trimesh)
        assert len(m.faces) == int(row["n_faces"])


def test_interior_groups_match_labels_and_lie_inside(synth_root, synth_labels):
    cars = [r for r in synth_labels if r["family"] == "car"]
    assert {r["has_interior"] for r in cars} == {"0", "1"}
    for row in cars:
        V, F, groups, _, _ = parse_obj(obj_path(synth_root, row))
        interior = interior_mask(groups, "car")
        names = set(groups[interior])
        if row["has_interior"] == "1":
            assert "dashboard" in names and any(n.startswith("steering") for n in names)
            rows = {int(re.match(r"seat_r(\d)_", n).group(1)) for n in names if n.startswith("seat")}
            assert len(rows) == int(row["seat_rows"]) >= 1
            hull = np.array([g == "body" or g.startswith("glass") for g in groups])
            hv, iv = V[np.unique(F[hull])], V[np.unique(F[interior])]
            lo, hi = hv.min(0), hv.max(0)
            assert np.all(iv > lo + 1e-3) and np.all(iv < hi - 1e-3)
        else:
            assert not names and row["seat_rows"] == "0"


def test_interior_area_fraction_matches_file(synth_root, synth_labels):
    for row in synth_labels:
        V, F, groups, _, _ = parse_obj(obj_path(synth_root, row))
        a = P.triangle_areas(V, F)
        interior = interior_mask(groups, row["family"])
        frac = a[interior].sum() / a.sum()
        assert abs(frac - float(row["interior_area_fraction"])) < 1e-8
        assert (frac > 0) == (row["has_interior"] == "1")


def test_csv_columns(synth_root):
    with open(synth_root / "synth_labels.csv") as fh:
        header = next(csv.reader(fh))
    assert header[:9] == ["synset", "id", "family", "variant", "has_interior", "seat_rows",
                          "interior_area_fraction", "windows", "n_faces"]


# ----------------------------------------------------------------------------------------- variety
def test_twenty_cars_cover_all_classes():
    labels = []
    for i in range(20):
        m = make_car(np.random.default_rng([0, 1, i]), target_faces=3000, **car_schedule(0, i))
        labels.append(m.labels)
    assert {lab["windows"] for lab in labels} == {"glazed", "open"}
    assert {lab["has_interior"] for lab in labels} == {0, 1}
    assert sum(lab["variant"] == "soup" for lab in labels) >= 1
    assert {lab["seat_rows"] for lab in labels if lab["has_interior"]} >= {1, 2}
    assert len({lab["body_style"] for lab in labels}) == 4
    for i in range(2):  # both classes from n_cars = 2 on
        assert car_schedule(7, 0)["has_interior"] != car_schedule(7, 1)["has_interior"]


def test_soup_has_no_shared_vertices():
    m = make_car(np.random.default_rng(1), target_faces=3000, soup=True)
    assert m.labels["variant"] == "soup"
    assert len(np.unique(m.faces)) == m.faces.size == len(m.vertices)


def test_defects_are_applied_and_counted():
    m = make_car(np.random.default_rng(2), target_faces=4000, n_drop=10, dup_fraction=0.02, flip_fraction=0.01,
                 soup=False)
    lab = m.labels
    assert lab["dropped_faces"] == 10 and lab["duplicated_faces"] > 0 and lab["flipped_faces"] > 0
    f = np.sort(m.faces, axis=1)
    assert len(np.unique(f, axis=0)) < len(f)  # duplicated triangles present


# ----------------------------------------------------------------------------------------- geometry
@pytest.mark.parametrize("windows", ["open", "glazed"])
def test_rays_through_windows(windows):
    m = make_car(np.random.default_rng(11), target_faces=5000, windows=windows, has_interior=True,
                 body_style="sedan", defects=False, soup=False)
    pts = m.meta["points"]
    names = [k[len("window_"):] for k in pts if k.startswith("window_") and not k.startswith("window_origin")]
    assert "windscreen" in names and any(n.startswith("side") for n in names)
    hull_parts = [i for i, n in enumerate(m.part_names) if not m.is_interior_part[i]]
    glass = [i for i, n in enumerate(m.part_names) if n.startswith("glass")]
    assert (len(glass) > 0) == (windows == "glazed")
    hull_f = m.faces[np.isin(m.face_part, hull_parts)]
    o = np.concatenate([pts[f"window_origin_{n}"] for n in names])
    d = np.concatenate([pts[f"window_{n}"] for n in names]) - o
    hits = ray_hits(o, d, m.vertices, hull_f)
    if windows == "open":
        assert not hits.any()  # genuinely open: rays escape
    else:
        assert hits.all()
        glass_f = m.faces[np.isin(m.face_part, glass)]
        assert ray_hits(o, d, m.vertices, glass_f).all()


def test_interior_clear_of_hull_surface():
    import trimesh

    for seed in (3, 4):
        m = make_car(np.random.default_rng(seed), target_faces=6000, has_interior=True, seat_rows=3,
                     body_style="van", defects=False, soup=False)
        assert m.labels["has_interior"] == 1 and m.labels["seat_rows"] >= 2
        inter = m.interior_face_mask()
        hull = np.isin(m.face_part, [i for i, n in enumerate(m.part_names) if n == "body" or n.startswith("glass")])
        pts = m.vertices[np.unique(m.faces[inter])]
        hm = trimesh.Trimesh(m.vertices, m.faces[hull], process=False)
        _, dist, _ = trimesh.proximity.closest_point(hm, pts[:: max(1, len(pts) // 400)])
        assert dist.min() > 1e-3


def test_target_faces_scales():
    m = make_car(np.random.default_rng(5), target_faces=50_000, has_interior=True, defects=False)
    assert 35_000 <= m.n_faces <= 65_000
    assert m.vertices.dtype == np.float64 and m.faces.dtype == np.int64
    assert m.face_part.shape == (m.n_faces,) and len(m.is_interior_part) == len(m.part_names)


def test_planes_and_chairs():
    for make, fam in ((make_airplane, "airplane"), (make_chair, "chair")):
        for i in range(3):
            m = make(np.random.default_rng([9, i]))
            assert m.labels["family"] == fam and m.labels["has_interior"] == 0
            assert m.n_faces > 200 and not any(m.is_interior_part)
    names = make_chair(np.random.default_rng(0), variant="armchair").part_names
    assert "chair_seat" in names and sum(n.startswith("leg_") for n in names) == 4 and "arm_left" in names
    names = make_airplane(np.random.default_rng(0), variant="airliner").part_names
    assert {"fuselage", "wing_left", "wing_right"} <= set(names)


def test_truth_file_matches_the_obj_groups(synth_root, synth_labels):
    """model_normalized.truth.json: per face of the OBJ, in file order, interior by construction."""
    from fullformer.synth.writer import read_face_truth

    for row in synth_labels:
        V, F, groups, _, _ = parse_obj(obj_path(synth_root, row))
        truth = read_face_truth(obj_path(synth_root, row))
        assert len(truth) == len(F)
        assert np.array_equal(truth, interior_mask(groups, row["family"]))
    with pytest.raises(FileNotFoundError, match="truth"):
        read_face_truth(synth_root / "nope" / "model_normalized.obj")
