"""Procedural airplanes (ShapeNet synset 02691156).

Build frame (metres): y up, fuselage along z with the nose at +z (turned to -z by ``finalize``), span
along x. Parts: ``fuselage`` (capped loft of elliptical sections: ogive nose, cylindrical body, upswept
tail cone), ``wing_left/right`` and ``stabilizer_left/right`` (lofted symmetric NACA-00xx sections with
taper, sweep and dihedral, closed tips), ``fin`` (1 or 2 vertical fins), and for airliners 2 or 4
``engine_*`` nacelles (open tubes, like ShapeNet's intakes) on ``pylon_*`` boxes. Parts intersect each
other like real ShapeNet models. Variants: ``airliner``, ``prop`` (straight wing, high or low), ``fighter``
(delta wing, 1-2 fins).
"""
from __future__ import annotations

import numpy as np

from .model import PartBuilder, SynthModel, finish_simple_model, parse_simple_overrides
from .primitives import box, loft, mirror_x, orient_outward, revolve

VARIANTS = ("airliner", "prop", "fighter")


def _airfoil(n: int, thickness: float) -> np.ndarray:
    """(2n-2, 2) closed symmetric NACA-00xx loop in unit-chord (chord c in [0, 1], thickness t) coords,
    trailing edge first, over the upper surface to the leading edge and back along the lower one."""
    beta = np.linspace(0.0, np.pi, n)
    c = 0.5 * (1 - np.cos(beta))  # cosine spacing
    yt = 5 * thickness * (0.2969 * np.sqrt(c) - 0.1260 * c - 0.3516 * c ** 2 + 0.2843 * c ** 3 - 0.1036 * c ** 4)
    yt = np.maximum(yt, 0.0)
    upper = np.stack([c[::-1], yt[::-1]], axis=1)  # TE -> LE
    lower = np.stack([c[1:-1], -yt[1:-1]], axis=1)  # LE -> TE (exclusive)
    return np.concatenate([upper, lower])


def _lifting_surface(root, span: float, chord_root: float, taper: float, sweep: float, dihedral: float,
                     thickness: float, n_chord: int, n_span: int, vertical: bool = False):
    """Right half of a wing (or a vertical fin when ``vertical``): sections along +x (or +y for a fin).

    ``root`` (3,) leading-edge root point; ``span`` half-span (metres); sweep/dihedral in radians.
    Chord runs towards -z (nose is +z). Returns a closed, outward-wound mesh.
    """
    foil = _airfoil(n_chord, thickness)
    s = np.linspace(0.0, 1.0, n_span)
    loops = np.empty((n_span, len(foil), 3))
    for i, si in enumerate(s):
        ch = chord_root * (1 - (1 - taper) * si)
        le_z = root[2] - si * span * np.tan(sweep)
        z = le_z - foil[:, 0] * ch
        t = foil[:, 1] * ch
        if vertical:
            loops[i, :, 0] = root[0] + t
            loops[i, :, 1] = root[1] + si * span
        else:
            loops[i, :, 0] = root[0] + si * span
            loops[i, :, 1] = root[1] + si * span * np.tan(dihedral) + t
        loops[i, :, 2] = z
    return orient_outward(loft(loops))


def make_airplane(rng: np.random.Generator, target_faces: int | None = None, **overrides) -> SynthModel:
    """Generate one airplane (finalised). ``target_faces`` default: log-uniform in [4k, 14k].

    Overrides: ``variant`` (airliner/prop/fighter), ``soup`` (bool), ``defects`` (bool, default True).
    """
    variant, soup, defects, target_faces = parse_simple_overrides(
        "airplane", overrides, VARIANTS, (0.5, 0.25, 0.25), rng, target_faces, (4000, 14000))
    T = float(target_faces)
    n_ring = int(np.clip(round(np.sqrt(0.45 * T / 2 / 2.5)), 16, 160))  # fuselage: rows ~ 2.5 x ring
    n_rows = int(round(2.5 * n_ring))
    n_chord = int(np.clip(round(np.sqrt(0.35 * T / 8)), 8, 120))
    n_span = max(4, n_chord // 2)

    L = rng.uniform(12, 60) if variant == "airliner" else rng.uniform(8, 18)
    R0 = L * (rng.uniform(0.045, 0.065) if variant != "fighter" else rng.uniform(0.04, 0.055))
    Ln = L * rng.uniform(0.08, 0.16)
    Lt = L * rng.uniform(0.25, 0.35)
    pb = PartBuilder()
    # ---- fuselage (z from 0 = tail to L = nose)
    zs = L * (1 - np.cos(np.linspace(0, np.pi, n_rows))) / 2
    r = np.full_like(zs, R0)
    nose = zs > L - Ln
    r[nose] = R0 * np.sqrt(np.maximum(1 - ((zs[nose] - (L - Ln)) / Ln) ** 2, 0.0004))
    tail = zs < Lt
    tt = zs[tail] / Lt
    r_tip = rng.uniform(0.08, 0.2)
    r[tail] = R0 * (r_tip + (1 - r_tip) * (3 * tt ** 2 - 2 * tt ** 3) ** 0.7)
    r = np.maximum(r, 0.02 * R0)
    lift = np.zeros_like(zs)
    lift[tail] = R0 * rng.uniform(0.3, 0.7) * (1 - tt) ** 2  # upswept tail
    ry = rng.uniform(1.0, 1.12)
    v, f = revolve(r, zs, n_ring, ry_scale=ry)
    v[:-2, 1] += np.repeat(lift, n_ring)
    v[-2:, 1] += lift[[0, -1]]
    pb.add("fuselage", orient_outward((v, f)), "body")

    # ---- wings
    if variant == "airliner":
        span, cr, taper = L * rng.uniform(0.4, 0.55), L * rng.uniform(0.14, 0.2), rng.uniform(0.25, 0.4)
        sweep, dih, thick = np.deg2rad(rng.uniform(22, 35)), np.deg2rad(rng.uniform(3, 7)), rng.uniform(0.1, 0.14)
        wy = -0.55 * R0
    elif variant == "prop":
        span, cr, taper = L * rng.uniform(0.5, 0.7), L * rng.uniform(0.12, 0.17), rng.uniform(0.6, 1.0)
        sweep, dih, thick = np.deg2rad(rng.uniform(0, 5)), np.deg2rad(rng.uniform(1, 5)), rng.uniform(0.12, 0.16)
        wy = (0.7 if rng.random() < 0.5 else -0.6) * R0
    else:
        span, cr, taper = L * rng.uniform(0.22, 0.32), L * rng.uniform(0.35, 0.5), rng.uniform(0.05, 0.2)
        sweep, dih, thick = np.deg2rad(rng.uniform(40, 60)), np.deg2rad(rng.uniform(-3, 2)), rng.uniform(0.04, 0.07)
        wy = -0.2 * R0
    wz = L * (rng.uniform(0.5, 0.62) if variant != "fighter" else rng.uniform(0.45, 0.55))
    wing = _lifting_surface(np.array([0.3 * R0, wy, wz]), span, cr, taper, sweep, dih, thick, n_chord, n_span)
    pb.add("wing_right", wing, "body")
    pb.add("wing_left", mirror_x(wing), "body")

    # ---- tail
    ty = float(lift[0] + 0.3 * R0)
    tz = L * rng.uniform(0.1, 0.16)
    if variant != "fighter" or rng.random() < 0.5:
        hs = _lifting_surface(np.array([0.2 * R0, ty, tz]), span * rng.uniform(0.3, 0.4), cr * rng.uniform(0.45, 0.6),
                              rng.uniform(0.35, 0.6), sweep * 1.1, np.deg2rad(rng.uniform(0, 8)), 0.1,
                              max(6, n_chord // 2), max(3, n_span // 2))
        pb.add("stabilizer_right", hs, "body")
        pb.add("stabilizer_left", mirror_x(hs), "body")
    fin_h = R0 * rng.uniform(1.8, 3.0)
    fin_c = cr * rng.uniform(0.6, 0.9) if variant != "fighter" else cr * 0.35
    n_fins = 2 if variant == "fighter" and rng.random() < 0.5 else 1
    for j in range(n_fins):
        x = 0.0 if n_fins == 1 else (0.6 * R0 if j == 0 else -0.6 * R0)
        fin = _lifting_surface(np.array([x, ty - 0.2 * R0, tz + 0.15 * fin_c]), fin_h, fin_c, rng.uniform(0.3, 0.6),
                               np.deg2rad(rng.uniform(30, 50)), 0.0, 0.1, max(6, n_chord // 2), max(3, n_span // 2),
                               vertical=True)
        pb.add("fin" if n_fins == 1 else f"fin_{j + 1}", fin, "body")

    # ---- engines
    materials = {"body": {"Kd": (0.85, 0.86, 0.88), "d": 1.0}, "engine": {"Kd": (0.4, 0.4, 0.45), "d": 1.0}}
    if variant == "airliner":
        n_eng = 2 if rng.random() < 0.7 else 4
        rn, ln = R0 * rng.uniform(0.35, 0.5), cr * rng.uniform(0.6, 0.8)
        fracs = [0.35] if n_eng == 2 else [0.3, 0.6]
        zz = np.linspace(0, ln, max(6, n_chord // 2))
        prof = rn * (0.85 + 0.15 * np.sin(np.pi * zz / ln))
        for fr in fracs:
            x = 0.3 * R0 + fr * span
            y = wy + fr * span * np.tan(dih) - 1.4 * rn
            z = wz - fr * span * np.tan(sweep) - 0.3 * ln
            eng = revolve(prof, zz, max(16, n_ring // 2), center=(x, y, z), cap_start=False, cap_end=False)
            for side, nm in ((1, "right"), (-1, "left")):
                ev, ef = eng if side > 0 else mirror_x(eng)
                k = fracs.index(fr) + 1
                pb.add(f"engine_{nm}_{k}", (ev, ef), "engine")
                pyl = box([side * x, y + 0.9 * rn, z + 0.6 * ln], [0.15 * rn, 1.0 * rn, 0.6 * ln], 2)
                pb.add(f"pylon_{nm}_{k}", pyl, "engine")

    return finish_simple_model(pb, materials, "airplane", variant, soup, defects, L, rng)
