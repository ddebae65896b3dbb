"""Procedural ShapeNetCore-v2-style data: cars (with / without interiors), airplanes and chairs.

Public API::

    write_synthetic_shapenet(out_dir, n_cars=10, n_planes=0, n_chairs=0, seed=0, progress=True) -> dict
    make_car(rng, target_faces=None, **overrides) -> SynthModel
    make_airplane(rng, target_faces=None, **overrides) -> SynthModel
    make_chair(rng, target_faces=None, **overrides) -> SynthModel
    SYNSETS = {"car": "02958343", "airplane": "02691156", "chair": "03001627"}

Output layout: ``DIR/<synset>/<model_id>/models/model_normalized.{obj,mtl,json}`` and
``DIR/synth_labels.csv`` (columns in :data:`fullformer.synth.writer.LABEL_COLUMNS`). The i-th model of a
family depends only on (seed, family, i), so ``n_cars=10`` yields the first 10 cars of ``n_cars=200``.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from ..limits import check_seed
from .airplane import make_airplane
from .car import BODY_STYLES, make_car
from .chair import make_chair
from .model import SynthModel
from .writer import LABEL_COLUMNS, label_row, write_labels_csv, write_model

__all__ = [
    "SYNSETS", "BODY_STYLES", "LABEL_COLUMNS", "SynthModel", "make_car", "make_airplane", "make_chair",
    "model_id", "car_schedule", "write_synthetic_shapenet",
]

SYNSETS = {"car": "02958343", "airplane": "02691156", "chair": "03001627"}
_FAMILY_CODE = {"car": 1, "airplane": 2, "chair": 3}
_BLOCK = 10


def model_id(seed: int, family: str, index: int) -> str:
    """32 lowercase hex digits, a deterministic function of (seed, family, index)."""
    return np.random.default_rng([int(seed), _FAMILY_CODE[family], int(index), 0x1D]).bytes(16).hex()


def car_schedule(seed: int, index: int) -> dict:
    """Stratified per-car choices, in blocks of 10 cars: 5 with / 5 without interior, 7 glazed / 3 open,
    1 triangle soup, body styles 3 sedan / 3 hatchback / 2 pickup / 2 van. In the first block, car 0 is
    (interior, glazed) and car 1 (no interior, open), so both classes appear from n_cars = 2."""
    b, j = divmod(int(index), _BLOCK)
    rng = np.random.default_rng([int(seed), 7, b])
    if b == 0:
        interior = [1, 0] + list(rng.permutation([1] * 4 + [0] * 4))
        windows = ["glazed", "open"] + list(rng.permutation(["glazed"] * 6 + ["open"] * 2))
        soup = int(rng.integers(2, _BLOCK))
    else:
        interior = list(rng.permutation([1] * 5 + [0] * 5))
        windows = list(rng.permutation(["glazed"] * 7 + ["open"] * 3))
        soup = int(rng.integers(0, _BLOCK))
    styles = list(rng.permutation(["sedan"] * 3 + ["hatchback"] * 3 + ["pickup"] * 2 + ["van"] * 2))
    return dict(has_interior=bool(interior[j]), windows=str(windows[j]), soup=(j == soup),
                body_style=str(styles[j]))


def _progress(total: int, enabled: bool):
    if not enabled:
        return None
    try:
        from tqdm import tqdm

        return tqdm(total=total, desc="synth", unit="model", file=sys.stderr)
    except ImportError:  # pragma: no cover
        return None


def write_synthetic_shapenet(out_dir, n_cars: int = 10, n_planes: int = 0, n_chairs: int = 0, seed: int = 0,
                             progress: bool = True, car_target_faces: int | None = None) -> dict:
    """Generate ``n_cars`` cars, ``n_planes`` airplanes and ``n_chairs`` chairs under ``out_dir``.

    Same arguments -> byte-identical files; seed in [0, 2^32), counts >= 0 (ValueError otherwise, before
    anything is written). ``car_target_faces`` (e.g. 50_000) overrides the default
    per-car face budget (log-uniform 5.5k-18k). Returns
    ``{"cars": n, "planes": n, "chairs": n, "seconds": s, "labels_csv": path}``.
    """
    check_seed(seed, "seed")  # numpy refuses negative seeds deep inside; say so before any folder is made
    for name, n in (("n_cars", n_cars), ("n_planes", n_planes), ("n_chairs", n_chairs)):
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ValueError(f"{name}={n!r} is out of range (allowed: an integer >= 0)")
    t0 = time.perf_counter()
    root = Path(out_dir)
    root.mkdir(parents=True, exist_ok=True)
    rows = []
    bar = _progress(n_cars + n_planes + n_chairs, progress)
    jobs = [("car", i) for i in range(n_cars)] + [("airplane", i) for i in range(n_planes)] + \
        [("chair", i) for i in range(n_chairs)]
    for family, i in jobs:
        rng = np.random.default_rng([int(seed), _FAMILY_CODE[family], i])
        if family == "car":
            model = make_car(rng, target_faces=car_target_faces, **car_schedule(seed, i))
        elif family == "airplane":
            model = make_airplane(rng)
        else:
            model = make_chair(rng)
        mid = model_id(seed, family, i)
        write_model(root, SYNSETS[family], mid, model)
        rows.append(label_row(SYNSETS[family], mid, model))
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    csv_path = write_labels_csv(root / "synth_labels.csv", rows)
    return {"cars": int(n_cars), "planes": int(n_planes), "chairs": int(n_chairs),
            "seconds": round(time.perf_counter() - t0, 3), "labels_csv": str(csv_path)}
