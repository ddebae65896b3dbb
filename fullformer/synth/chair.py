"""Procedural chairs (ShapeNet synset 03001627).

Build frame (metres): y up, floor at y = 0, the sitter faces +z (turned to -z by ``finalize``). Parts:
``chair_seat`` (box), ``back`` (tilted panel; ``slat`` variant: ``back_rail`` + ``back_slat_*``), ``leg_1..4``
(boxes or cylinders, optionally splayed) and for ``armchair`` ``arm_left/right`` + ``arm_support_*``.
Parts are separate closed meshes that touch / intersect each other, as in ShapeNet.
"""
from __future__ import annotations

import numpy as np

from .model import PartBuilder, SynthModel, finish_simple_model, parse_simple_overrides
from .primitives import box, cylinder, rotation_matrix

VARIANTS = ("side", "slat", "armchair")
_WOODS = [(0.55, 0.35, 0.2), (0.35, 0.2, 0.1), (0.8, 0.65, 0.45), (0.15, 0.15, 0.15), (0.75, 0.75, 0.75)]


def make_chair(rng: np.random.Generator, target_faces: int | None = None, **overrides) -> SynthModel:
    """Generate one chair (finalised). ``target_faces`` default: log-uniform in [1k, 6k].

    Overrides: ``variant`` (side/slat/armchair), ``soup`` (bool), ``defects`` (bool, default True).
    """
    variant, soup, defects, target_faces = parse_simple_overrides("chair", overrides, VARIANTS, (0.4, 0.3, 0.3), rng,
                                                                  target_faces, (1000, 6000))
    s = int(np.clip(round(np.sqrt(target_faces / (12 * 8))), 1, 24))  # box subdivision
    n_seg = int(np.clip(round(target_faces / 60), 12, 96))

    sh = rng.uniform(0.42, 0.5)  # seat top height
    sw, sd, st = rng.uniform(0.4, 0.55), rng.uniform(0.4, 0.52), rng.uniform(0.03, 0.08)
    pb = PartBuilder()
    wood = _WOODS[int(rng.integers(len(_WOODS)))]
    fabric = tuple(float(x) for x in rng.uniform(0.1, 0.8, 3))
    materials = {"frame": {"Kd": wood, "d": 1.0}, "cushion": {"Kd": fabric, "d": 1.0}}
    pb.add("chair_seat", box([0, sh - st / 2, 0], [sw, st, sd], s), "cushion")
    # legs
    round_legs = rng.random() < 0.4
    lt = rng.uniform(0.025, 0.05)
    splay = np.deg2rad(rng.uniform(0, 6))
    inset = rng.uniform(0.0, 0.04)
    lh = sh - st
    k = 1
    for sx in (1, -1):
        for sz in (1, -1):
            top = np.array([sx * (sw / 2 - inset - lt / 2), lh, sz * (sd / 2 - inset - lt / 2)])
            d = np.array([sx * np.sin(splay), -np.cos(splay), sz * np.sin(splay)])
            d /= np.linalg.norm(d)
            length = lh / -d[1]
            c = top + d * length / 2
            if round_legs:
                leg = cylinder(c, d, lt / 2, length, n_seg, n_len=max(1, s // 2))
            else:
                rot = rotation_matrix(np.cross([0, -1.0, 0], d), np.arccos(np.clip(-d[1], -1, 1))) if splay > 1e-6 \
                    else None
                leg = box(c, [lt, length, lt], s, rot)
            pb.add(f"leg_{k}", leg, "frame")
            k += 1
    # back
    bh, bt = rng.uniform(0.35, 0.6), rng.uniform(0.02, 0.05)
    tilt = np.deg2rad(rng.uniform(0, 14))
    rot = rotation_matrix((1, 0, 0), -tilt)  # top leans backwards (-z)
    up = rot @ np.array([0.0, 1.0, 0.0])
    base = np.array([0.0, sh - st, -sd / 2 + bt / 2])
    if variant == "slat":
        rail_h = rng.uniform(0.06, 0.12)
        pb.add("back_rail", box(base + up * (bh - rail_h / 2), [sw, rail_h, bt], s, rot), "frame")
        n_sl = int(rng.integers(3, 7))
        sl_w = sw / (2 * n_sl + 1)
        for j in range(n_sl):
            x = -sw / 2 + sl_w * (2 * j + 1.5)
            pb.add(f"back_slat_{j + 1}", box(base + up * (bh - rail_h) / 2 + [x, 0, 0], [sl_w, bh - rail_h, bt * 0.8],
                                             max(1, s // 2), rot), "frame")
        for sx in (1, -1):  # back posts
            pb.add("back_post", box(base + up * bh / 2 + [sx * (sw / 2 - lt / 2), 0, 0], [lt, bh, bt], s, rot), "frame")
    else:
        pb.add("back", box(base + up * bh / 2, [sw, bh, bt], s, rot), "cushion")
    # arms
    if variant == "armchair":
        ah, aw = rng.uniform(0.18, 0.26), rng.uniform(0.04, 0.08)
        for sx, nm in ((1, "left"), (-1, "right")):
            x = sx * (sw / 2 + aw / 2 * rng.uniform(-0.5, 1.0))
            pb.add(f"arm_{nm}", box([x, sh + ah, 0.0], [aw, 0.04, sd * 0.95], s), "frame")
            pb.add(f"arm_support_{nm}", box([x, sh + ah / 2, sd * 0.4], [aw * 0.6, ah, aw * 0.6], max(1, s // 2)),
                   "frame")
    return finish_simple_model(pb, materials, "chair", variant, soup, defects, sd, rng)
