"""Shapes with interiors known by construction, for measuring an interior definition.

Each builder returns a list of ``(trimesh.Trimesh, is_interior)`` parts in metres-like units (y up, length
along z); :func:`join_parts` turns them into (vertices, faces, per-face truth), and
:func:`write_interior_variants` writes them in ShapeNet's layout with a truth file per model
(:mod:`fullformer.synth.writer`). The variants, all deterministic per seed:

========================  ===================================================================================
``rods``                  closed box, 200 thin closed rods (radius 0.4% of the diagonal) packed inside
``holed_shell``           box shell of 2 cm quads with 1%-of-diagonal holes (missing faces), two solids inside
``slit_shell``            the same with a 2%-wide missing square in the top
``double_wall``           double-walled box: the inner wall (1.5% of the diagonal in) and a seat are interior
``bulky_near_walls``      closed box, four bulky solids 1-3% of the diagonal from a wall
``cabin``                 car-like body with wheel-arch tunnels, tyres 4 cm under the arch roofs, closed-solid
                          seats, dashboard, an engine block under the bonnet, thin rods (steering column,
                          pedals, gear stick) and a cluttered bay of small solids
``cabin_tight``           the cabin car with every interior part within 1% of the diagonal of the shell
``hull_arches``           the cabin car's body and wheels only (hull-only: wheels in deep arches)
``hull_touching``         a plain closed body with wheels touching its floor from below (hull-only)
``open_windows``          box body of 5 cm quads with six glass-less windows (30 cm tall, 3.3% of the
                          diagonal), the cabin parts inside and wheels touching the floor from below
``open_sunroof``          the same body closed but for an open sunroof (50 x 70 cm) in the roof
``floating``              closed body with interior parts floating free (no support), far from the walls
``skin_skeleton``         the non-car: closed capsule skin with 250 thin closed rods packed inside (>40% area)
========================  ===================================================================================

Interior by construction: seats, dashboard, engine, rods, inner walls and any part strictly inside a
closed body; exterior: the body (outer skin), wheels, the outer wall.
"""
from __future__ import annotations

import zlib

import numpy as np
import trimesh

from .model import PartBuilder, finalize
from .writer import label_row, write_labels_csv, write_model

__all__ = [
    "VARIANTS",
    "arch_body",
    "box",
    "build_variant",
    "grid_box_shell",
    "join_parts",
    "rod",
    "wheels",
    "write_interior_variants",
]

ARCHES = ((0.6, 1.4), (2.6, 3.4))


def join_parts(parts):
    """[(mesh, is_interior)] -> (vertices (V, 3) float64, faces (F, 3) int64, per-face truth (F,) bool)."""
    vs, fs, truth, off = [], [], [], 0
    for mesh, inside in parts:
        vs.append(np.asarray(mesh.vertices, dtype=np.float64))
        fs.append(np.asarray(mesh.faces, dtype=np.int64) + off)
        truth.append(np.full(len(mesh.faces), bool(inside)))
        off += len(mesh.vertices)
    return np.concatenate(vs), np.concatenate(fs), np.concatenate(truth)


def box(extents, centre=(0, 0, 0)):
    m = trimesh.creation.box(extents)
    m.apply_translation(centre)
    return m


def rod(p0, p1, radius, sections=10):
    """Closed cylinder from p0 to p1."""
    return trimesh.creation.cylinder(radius=radius, segment=np.array([p0, p1], dtype=float), sections=sections)


def grid_box_shell(size, cell, holes=()):
    """Closed axis-aligned box surface of quads with edge ~``cell``, minus the quads whose centres fall in
    ``holes`` (a list of (centre (3,), half-width) squares or (centre, half extents (3,)) boxes): a shell
    with holes of known width."""
    size = np.asarray(size, dtype=float)
    verts, faces = [], []
    for axis in range(3):
        u_ax, v_ax = [a for a in range(3) if a != axis]
        nu, nv = int(round(size[u_ax] / cell)), int(round(size[v_ax] / cell))
        us = np.linspace(-size[u_ax] / 2, size[u_ax] / 2, nu + 1)
        vs = np.linspace(-size[v_ax] / 2, size[v_ax] / 2, nv + 1)
        for side in (-1, 1):
            for i in range(nu):
                for j in range(nv):
                    q = np.zeros((4, 3))
                    q[:, axis] = side * size[axis] / 2
                    q[:, u_ax] = [us[i], us[i + 1], us[i + 1], us[i]]
                    q[:, v_ax] = [vs[j], vs[j], vs[j + 1], vs[j + 1]]
                    c = q.mean(axis=0)
                    if any(np.all(np.abs(c - np.asarray(hc)) <= np.asarray(hw)) for hc, hw in holes):
                        continue
                    k = len(verts) * 4
                    verts.append(q)
                    faces += [[k, k + 1, k + 2], [k, k + 2, k + 3]]
    return trimesh.Trimesh(np.concatenate(verts), np.asarray(faces), process=False)


def arch_body(length=4.0, width=1.8, y0=0.3, y1=1.2, arches=ARCHES, arch_top=0.7):
    """A closed car-like body (side profile extruded along x) with rectangular wheel-arch tunnels cut from
    below; the caps are triangulated as one rectangle per z band."""
    prof = [(0.0, y0)]
    for a, b in arches:
        prof += [(a, y0), (a, arch_top), (b, arch_top), (b, y0)]
    prof += [(length, y0), (length, y1), (0.0, y1)]
    prof = np.asarray(prof)
    hx = width / 2
    verts, faces = [], []

    def quad(q):
        k = len(verts)
        verts.extend(q)
        faces.extend([[k, k + 1, k + 2], [k, k + 2, k + 3]])

    for (z0, ya), (z1, yb) in zip(prof, np.roll(prof, -1, axis=0)):  # side walls
        quad([(-hx, ya, z0), (hx, ya, z0), (hx, yb, z1), (-hx, yb, z1)])
    cuts = sorted({0.0, length, *[c for ab in arches for c in ab]})
    for za, zb in zip(cuts[:-1], cuts[1:]):  # caps
        lo = arch_top if any(a <= za and zb <= b for a, b in arches) else y0
        for x in (-hx, hx):
            quad([(x, lo, za), (x, lo, zb), (x, y1, zb), (x, y1, za)])
    return trimesh.Trimesh(np.asarray(verts, dtype=float), np.asarray(faces), process=False)


def wheels(arches, radius, y_centre, x_centre, width=0.25):
    """Four closed cylinders (axis x) centred under the arches."""
    out = []
    for a, b in arches:
        zc = 0.5 * (a + b)
        for sx in (-1, 1):
            out.append(rod((sx * (x_centre - width / 2), y_centre, zc), (sx * (x_centre + width / 2), y_centre, zc),
                           radius, sections=32))
    return out


def _cabin_parts(rng, tight=False, n_rods=12):
    """Seats (closed boxes), dashboard, engine block + bay clutter and thin rods inside arch_body()."""
    parts = []
    for sx in (-1, 1):  # seats clear the arch roofs (y 0.7) and the roof (y 1.2) by 5 cm
        for z in (1.8, 2.9):
            parts.append(box((0.5, 0.1, 0.5), (sx * 0.45, 0.8, z)))  # cushion
            parts.append(box((0.5, 0.3, 0.08), (sx * 0.45, 1.0, z + 0.29)))  # back
    parts.append(box((1.6, 0.15, 0.3), (0.0, 0.95, 1.55)))  # dashboard
    parts.append(box((0.8, 0.3, 0.35), (0.0, 0.9, 0.375)))  # engine block under the bonnet (z < 0.6)
    for _ in range(8):  # a cluttered engine bay: small solids around the block, clear of every wall
        size = rng.uniform(0.04, 0.12, 3)
        c = rng.uniform((-0.7, 0.45, 0.12) + size / 2, (0.7, 1.1, 0.55) - size / 2)
        parts.append(box(size, c))
    for _ in range(n_rods):  # steering column, pedals, gear stick, wiring
        p0 = rng.uniform((-0.7, 0.8, 0.9), (0.7, 1.1, 3.3))
        d = rng.normal(size=3)
        p1 = np.clip(p0 + 0.3 * d / np.linalg.norm(d), (-0.8, 0.76, 0.5), (0.8, 1.15, 3.5))
        parts.append(rod(p0, p1, 0.012, sections=8))
    if tight:  # panels within 1% of the diagonal (4.5 cm) of the roof and the side walls: 4 cm gap
        parts.append(box((1.6, 0.02, 2.6), (0.0, 1.2 - 0.04 - 0.01, 2.0)))
        for sx in (-1, 1):
            parts.append(box((0.02, 0.35, 2.6), (sx * (0.9 - 0.04 - 0.01), 0.95, 2.0)))
    return parts


def _rods(rng):
    parts = [(box((2.0, 1.0, 1.0)), False)]
    lim = np.array([1.0, 0.5, 0.5]) - 0.04  # every rod clears the walls by >= 1.6% of the diagonal
    while len(parts) < 201:
        p0 = rng.uniform(-lim, lim)
        d = rng.normal(size=3)
        p1 = p0 + 0.4 * d / np.linalg.norm(d)
        if np.all(np.abs(p1) <= lim):
            parts.append((rod(p0, p1, 0.01, sections=8), True))
    return parts


def _skin_skeleton(rng):
    skin = trimesh.creation.capsule(height=2.0, radius=0.5, count=[24, 24])
    skin.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0)))
    parts = [(skin, False)]
    while len(parts) < 251:
        x = rng.uniform(-1.2, 1.2)
        ang, rad = rng.uniform(0, 2 * np.pi), rng.uniform(0, 0.4)
        p0 = np.array([x, rad * np.cos(ang), rad * np.sin(ang)])
        d = rng.normal(size=3)
        p1 = p0 + 0.3 * d / np.linalg.norm(d)
        if np.hypot(p1[1], p1[2]) <= 0.42 and abs(p1[0]) <= 1.2:  # >= 0.06 clear of the skin
            parts.append((rod(p0, p1, 0.015, sections=8), True))
    return parts


def build_variant(name: str, seed: int = 0):
    """Parts [(trimesh.Trimesh, is_interior)] of one variant (see the module docstring)."""
    rng = np.random.default_rng([int(seed), zlib.crc32(name.encode())])
    diag = float(np.linalg.norm((2.0, 1.0, 1.0)))
    if name == "rods":
        return _rods(rng)
    if name in ("holed_shell", "slit_shell"):
        if name == "holed_shell":
            holes = [((x, 0.5, 0.0), 0.005 * diag) for x in (-0.6, 0.0, 0.6)] + [((0.3, -0.5, 0.2), 0.005 * diag)]
        else:
            holes = [((-0.5, 0.0, 0.5), 0.01 * diag)]
        inner = [(box((0.6, 0.4, 0.4), (sx * 0.5, 0.0, 0.0)), True) for sx in (-1, 1)]
        return [(grid_box_shell((2.0, 1.0, 1.0), 0.02, holes=holes), False)] + inner
    if name == "double_wall":
        gap = 0.015 * diag
        return [(box((2.0, 1.0, 1.0)), False), (box((2.0 - 2 * gap, 1.0 - 2 * gap, 1.0 - 2 * gap)), True),
                (box((0.5, 0.3, 0.3), (0.3, -0.1, 0.0)), True)]
    if name == "bulky_near_walls":
        parts = [(box((2.0, 1.0, 1.0)), False)]
        for k, gap in enumerate((0.01, 0.015, 0.02, 0.03)):
            parts.append((box((0.3, 0.3, 0.3), (-0.75 + 0.5 * k, 0.5 - gap * diag - 0.15, 0.0)), True))
        return parts
    if name in ("cabin", "cabin_tight", "hull_arches"):
        body = [(arch_body(), False)] + [(w, False) for w in wheels(ARCHES, 0.33, 0.33, 0.75)]
        if name == "hull_arches":
            return body
        return body + [(p, True) for p in _cabin_parts(rng, tight=name == "cabin_tight")]
    if name in ("open_windows", "open_sunroof"):
        if name == "open_windows":  # (centre, half extents) of each hole, in the body's own frame
            holes = [((sx * 0.9, 0.25, z), (0.01, 0.15, 0.4)) for sx in (-1, 1) for z in (-0.1, 0.9)]
            holes += [((0.0, 0.25, 2.0), (0.6, 0.15, 0.01)), ((0.0, 0.25, -2.0), (0.6, 0.15, 0.01))]
        else:
            holes = [((0.0, 0.45, 0.3), (0.25, 0.01, 0.35))]
        shell = grid_box_shell((1.8, 0.9, 4.0), 0.05, holes=holes)
        shell.apply_translation((0.0, 0.75, 2.0))  # the arch body's frame: y 0.3-1.2, z 0-4
        return ([(shell, False)] + [(w, False) for w in wheels(ARCHES, 0.3, 0.0, 0.75)]
                + [(p, True) for p in _cabin_parts(rng)])
    if name == "hull_touching":
        return [(arch_body(arches=()), False)] + [(w, False) for w in wheels(ARCHES, 0.3, 0.0, 0.75)]
    if name == "floating":
        parts = [(arch_body(arches=()), False)]
        for _ in range(10):
            c = rng.uniform((-0.5, 0.6, 0.8), (0.5, 0.9, 3.2))
            parts.append((box(rng.uniform(0.1, 0.3, 3), c), True))
        return parts
    if name == "skin_skeleton":
        return _skin_skeleton(rng)
    raise ValueError(f"unknown interior variant {name!r}; expected one of {VARIANTS}")


VARIANTS = ("rods", "holed_shell", "slit_shell", "double_wall", "bulky_near_walls", "cabin", "cabin_tight",
            "open_windows", "open_sunroof", "hull_arches", "hull_touching", "floating", "skin_skeleton")
HULL_ONLY = ("hull_arches", "hull_touching")


def write_interior_variants(out_dir, seed: int = 0, names=VARIANTS, synset: str = "02958343") -> list[dict]:
    """Write the variants as ``out_dir/<synset>/<id>/models/model_normalized.obj`` (+ .truth.json, the
    per-face truth in OBJ face order) and ``out_dir/variant_labels.csv``; returns the label rows."""
    rows = []
    for name in names:
        pb = PartBuilder()
        for k, (mesh, inside) in enumerate(build_variant(name, seed)):
            pb.add(f"{'inner' if inside else 'shell'}_{k:03d}", (mesh.vertices, mesh.faces),
                   "interior" if inside else "shell", interior=inside)
        model = pb.build({"interior": {"Kd": (0.8, 0.3, 0.2)}, "shell": {"Kd": (0.6, 0.6, 0.62)}},
                         dict(family="variant", variant=name, body_style=name,
                              has_interior=int(name not in HULL_ONLY), seat_rows=0, windows="none"))
        model = finalize(model)
        model_id = np.random.default_rng([int(seed), 0x1D, zlib.crc32(name.encode())]).bytes(16).hex()
        write_model(out_dir, synset, model_id, model)
        rows.append(label_row(synset, model_id, model))
    write_labels_csv(f"{out_dir}/variant_labels.csv", rows)
    return rows
