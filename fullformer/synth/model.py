"""The in-memory result of a generator (:class:`SynthModel`), the part builder, ShapeNet-style defects and
the final normalisation.

Pipeline used by every family (``make_car`` / ``make_airplane`` / ``make_chair``)::

    PartBuilder.add(...) per part (metres, build frame: y up, front towards +z)
      -> build() -> SynthModel
      -> apply_defects()   (dropped / duplicated / flipped triangles, optional triangle soup)
      -> finalize()        (rotate front to -z, centre the bbox, unit bbox diagonal, round to 1e-6,
                            compute labels that depend on the written geometry)
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .primitives import Mesh, triangle_areas

#: decimals written to the OBJ; :func:`finalize` rounds to exactly these so areas/bboxes match the file.
DECIMALS = 6


@dataclass
class SynthModel:
    """A generated mesh with per-face part labels.

    Attributes:
        vertices: (V, 3) float64 positions. After :func:`finalize`: ShapeNet v2 frame (y up, front
            towards -z, bbox centred at the origin, bbox diagonal 1, rounded to 1e-6).
        faces: (F, 3) int64 vertex indices (0-based).
        part_names: unique part (OBJ group) names, length P.
        face_part: (F,) int64 index into ``part_names`` for each face.
        is_interior_part: length-P bools; True for interior parts (seats, dashboard, steering wheel).
        part_materials: length-P material names (keys of ``materials``).
        materials: material name -> {"Kd": (r, g, b), "d": opacity}.
        labels: family / variant / has_interior / seat_rows / windows / ... (see ``writer.LABEL_COLUMNS``).
        meta: extra geometry for tests and debugging, e.g. ``meta["points"]`` name -> (k, 3) points that
            are transformed together with the vertices (window centres, ray origins inside the cabin).
    """

    vertices: np.ndarray
    faces: np.ndarray
    part_names: list[str]
    face_part: np.ndarray
    is_interior_part: list[bool]
    part_materials: list[str]
    materials: dict[str, dict]
    labels: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    @property
    def n_faces(self) -> int:
        return int(len(self.faces))

    def face_areas(self) -> np.ndarray:
        """(F,) triangle areas in current units^2."""
        return triangle_areas(self.vertices, self.faces)

    def interior_face_mask(self) -> np.ndarray:
        """(F,) bool: faces that belong to interior parts."""
        return np.asarray(self.is_interior_part, dtype=bool)[self.face_part] if len(self.part_names) else \
            np.zeros(0, dtype=bool)

    def interior_area_fraction(self) -> float:
        """Fraction of the total triangle area (duplicates counted as written) on interior parts."""
        a = self.face_areas()
        tot = float(a.sum())
        return float(a[self.interior_face_mask()].sum() / tot) if tot > 0 else 0.0

    def part_mesh(self, name: str) -> Mesh:
        """(vertices, faces) of one part, re-indexed to its own vertices."""
        pid = self.part_names.index(name)
        f = self.faces[self.face_part == pid]
        used, inv = np.unique(f, return_inverse=True)
        return self.vertices[used], inv.reshape(-1, 3).astype(np.int64)


class PartBuilder:
    """Collects named parts; :meth:`build` concatenates them into a :class:`SynthModel`."""

    def __init__(self):
        self._parts: list[tuple[str, np.ndarray, np.ndarray, str, bool]] = []
        self._names: set[str] = set()

    def add(self, name: str, mesh: Mesh, material: str, interior: bool = False) -> str:
        """Add a part (vertices in metres). Returns the (made unique) part name."""
        v, f = mesh
        if len(f) == 0:
            return name
        base, k = name, 2
        while name in self._names:
            name = f"{base}_{k}"
            k += 1
        self._names.add(name)
        self._parts.append((name, np.asarray(v, np.float64), np.asarray(f, np.int64), material, bool(interior)))
        return name

    def remove(self, name: str) -> None:
        self._parts = [p for p in self._parts if p[0] != name]
        self._names.discard(name)

    def names(self) -> list[str]:
        return [p[0] for p in self._parts]

    def get(self, name: str) -> Mesh:
        for p in self._parts:
            if p[0] == name:
                return p[1], p[2]
        raise KeyError(name)

    def replace(self, name: str, mesh: Mesh) -> None:
        for i, p in enumerate(self._parts):
            if p[0] == name:
                self._parts[i] = (name, np.asarray(mesh[0], np.float64), np.asarray(mesh[1], np.int64), p[3], p[4])
                return
        raise KeyError(name)

    def build(self, materials: dict, labels: dict | None = None, meta: dict | None = None) -> SynthModel:
        vs, fs, fp, off = [], [], [], 0
        for pid, (_, v, f, _, _) in enumerate(self._parts):
            vs.append(v)
            fs.append(f + off)
            fp.append(np.full(len(f), pid, dtype=np.int64))
            off += len(v)
        return SynthModel(
            vertices=np.concatenate(vs),
            faces=np.concatenate(fs),
            part_names=[p[0] for p in self._parts],
            face_part=np.concatenate(fp),
            is_interior_part=[p[4] for p in self._parts],
            part_materials=[p[3] for p in self._parts],
            materials=materials,
            labels=dict(labels or {}),
            meta=dict(meta or {}),
        )


# ----------------------------------------------------------------------------------------- defects
def apply_defects(model: SynthModel, rng: np.random.Generator, *, drop_parts: tuple[str, ...] = (),
                  n_drop: int = 0, dup_fraction: float = 0.0, flip_fraction: float = 0.0,
                  flip_part: bool = False, soup: bool = False) -> SynthModel:
    """ShapeNet-like mesh defects, in place order: drop, duplicate, flip, soup.

    * ``n_drop`` random faces removed from parts whose name starts with one of ``drop_parts``;
    * ``dup_fraction`` of all faces appended again (same vertex indices, same part) -- duplicated triangles;
    * ``flip_fraction`` of all faces get reversed winding; ``flip_part`` flips one whole random part;
    * ``soup``: every triangle gets its own three vertices (no shared vertices at all).

    Counts are stored in ``model.labels`` (dropped_faces, duplicated_faces, flipped_faces).
    """
    F, fp = model.faces, model.face_part
    n_dropped = 0
    if n_drop > 0 and drop_parts:
        pids = [i for i, n in enumerate(model.part_names) if n.startswith(drop_parts)]
        cand = np.flatnonzero(np.isin(fp, pids))
        if len(cand):
            k = min(int(n_drop), max(0, len(cand) // 50))
            drop = rng.choice(cand, size=k, replace=False)
            keep = np.ones(len(F), dtype=bool)
            keep[drop] = False
            F, fp = F[keep], fp[keep]
            n_dropped = int(k)
    n_dup = int(round(dup_fraction * len(F)))
    if n_dup > 0:
        idx = np.sort(rng.choice(len(F), size=n_dup, replace=False))
        F = np.concatenate([F, F[idx]])
        fp = np.concatenate([fp, fp[idx]])
        order = np.argsort(fp, kind="stable")  # keep faces grouped by part
        F, fp = F[order], fp[order]
    n_flip = int(round(flip_fraction * len(F)))
    F = F.copy()
    if n_flip > 0:
        idx = rng.choice(len(F), size=n_flip, replace=False)
        F[idx] = F[idx][:, ::-1]
    if flip_part and len(model.part_names) > 1:
        pid = int(rng.integers(len(model.part_names)))
        m = fp == pid
        F[m] = F[m][:, ::-1]
        n_flip += int(m.sum())
    V = model.vertices
    if soup:
        V = V[F].reshape(-1, 3)
        F = np.arange(len(V), dtype=np.int64).reshape(-1, 3)
    else:  # drop vertices no face uses any more (keeps numVertices honest)
        used, inv = np.unique(F, return_inverse=True)
        if len(used) < len(V):
            V = V[used]
            F = inv.reshape(-1, 3).astype(np.int64)
    model.vertices, model.faces, model.face_part = V, F, fp
    model.labels.update(dropped_faces=n_dropped, duplicated_faces=n_dup, flipped_faces=n_flip)
    return model


# ----------------------------------------------------------------------------------------- normalisation
def finalize(model: SynthModel) -> SynthModel:
    """Rotate the build frame (front +z) to ShapeNet v2's (front -z; 180 degrees about y), centre the
    bbox at the origin, scale to unit bbox diagonal, round to ``DECIMALS``, and fill the geometry
    labels (n_faces, n_vertices, n_parts, interior_area_fraction, scale_m = metres per output unit)."""
    rot = np.array([-1.0, 1.0, -1.0])
    V = model.vertices * rot
    lo, hi = V.min(axis=0), V.max(axis=0)
    c = 0.5 * (lo + hi)
    s = 1.0 / float(np.linalg.norm(hi - lo))
    V = np.round((V - c) * s, DECIMALS) + 0.0  # + 0.0 turns -0.0 into 0.0
    model.vertices = V
    pts = model.meta.get("points", {})
    for k, p in pts.items():
        pts[k] = (np.asarray(p, np.float64) * rot - c) * s
    model.labels.update(
        n_faces=model.n_faces,
        n_vertices=int(len(V)),
        n_parts=len(model.part_names),
        interior_area_fraction=model.interior_area_fraction(),
        scale_m=1.0 / s,
    )
    return model


def parse_simple_overrides(family: str, overrides: dict, variants: tuple, probs: tuple, rng: np.random.Generator,
                           target_faces: int | None, faces_range: tuple[int, int]):
    """Shared override handling of the plane and chair generators.

    Returns (variant, soup, defects, target_faces); target_faces defaults to log-uniform in ``faces_range``.
    Raises ValueError for an unknown variant and TypeError for unknown override keys.
    """
    o = dict(overrides)
    variant = o.pop("variant", None) or str(rng.choice(variants, p=probs))
    if variant not in variants:
        raise ValueError(f"unknown {family} variant {variant!r}")
    soup = bool(o.pop("soup", False))
    defects = bool(o.pop("defects", True))
    if o:
        raise TypeError(f"unknown overrides: {sorted(o)}")
    if target_faces is None:
        lo, hi = faces_range
        target_faces = int(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    return variant, soup, defects, target_faces


def finish_simple_model(pb: "PartBuilder", materials, family: str, variant: str, soup: bool, defects: bool,
                        length_m: float, rng: np.random.Generator) -> SynthModel:
    """Labels, ShapeNet-like defects (a few duplicated / flipped triangles) and finalisation for the plane
    and chair generators (no interior parts)."""
    labels = dict(family=family, variant="soup" if soup else variant, body_style=variant, has_interior=0,
                  seat_rows=0, windows="none", length_m=float(length_m))
    model = pb.build(materials, labels)
    if defects:
        apply_defects(model, rng, dup_fraction=rng.uniform(0.0, 0.01) if rng.random() < 0.3 else 0.0,
                      flip_fraction=rng.uniform(0.0, 0.01) if rng.random() < 0.3 else 0.0, soup=soup)
    else:
        apply_defects(model, rng, soup=soup)
    return finalize(model)

