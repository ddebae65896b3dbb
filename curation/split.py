"""Seeded train/val/test split of selected ids: val = int(0.2 n), test = int(0.1 n), train = the rest.

That is the authors' rule (1602 Full Cars ids -> 1122 / 320 / 160). The ids are sorted before the seeded
shuffle, so the split depends only on the set of ids and the seed, never on the order of the input lines.
Fewer than 10 ids leave the test split empty (fewer than 5: also val): :func:`run_split` warns (and returns
the warnings), because `fullformer evaluate --split test` then has no reference set.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from fullformer.fileio import check_writable_space, write_json_atomic, write_text_atomic
from fullformer.limits import check_seed

logger = logging.getLogger(__name__)

SPLITS = ("train", "val", "test")
VAL_FRACTION, TEST_FRACTION = 0.2, 0.1


def split_ids(ids, seed: int = 0) -> dict[str, list[str]]:
    """{"train", "val", "test"}: disjoint sorted id lists covering the unique ``ids``. seed: in [0, 2^32)."""
    check_seed(seed, "seed")
    ids = [str(i) for i in ids]
    unique = sorted(set(ids))
    if len(unique) != len(ids):
        logger.warning("split: %d duplicate ids dropped", len(ids) - len(unique))
    n = len(unique)
    n_val, n_test = int(VAL_FRACTION * n), int(TEST_FRACTION * n)
    order = np.random.default_rng(seed).permutation(n)
    shuffled = [unique[i] for i in order]
    return {"train": sorted(shuffled[n_val + n_test:]), "val": sorted(shuffled[:n_val]),
            "test": sorted(shuffled[n_val:n_val + n_test])}


def read_id_list(path) -> list[str]:
    """Ids of a one-id-per-line text file (blank lines and surrounding spaces ignored)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such id list")
    return [line.strip() for line in path.read_text().splitlines() if line.strip()]


def write_id_list(path, ids) -> None:
    write_text_atomic(path, "".join(f"{i}\n" for i in ids))


def run_split(selected_txt, out_dir, seed: int = 0) -> dict:
    """Split the ids of ``selected_txt`` into ``out_dir/{train,val,test}.txt`` (+ ``split.json``: seed, counts).

    Returns {"train": n, "val": n, "test": n, "seed": seed, "warnings": [one sentence per empty split],
    "paths": {...}}.
    """
    check_seed(seed, "seed")
    ids = read_id_list(selected_txt)
    splits = split_ids(ids, seed)
    warnings = empty_split_warnings(splits, len(set(ids)))
    for w in warnings:
        logger.warning("%s", w)
    out_dir = Path(out_dir)
    check_writable_space(out_dir)
    paths = {}
    for name in SPLITS:
        paths[name] = str(out_dir / f"{name}.txt")
        write_id_list(paths[name], splits[name])
    summary = {**{name: len(splits[name]) for name in SPLITS}, "seed": int(seed),
               "rule": f"seeded shuffle of sorted ids; val=int({VAL_FRACTION} n), test=int({TEST_FRACTION} n)",
               "selected": str(selected_txt)}
    summary["warnings"] = warnings
    write_json_atomic(out_dir / "split.json", summary)
    logger.info("split %d ids -> train %d / val %d / test %d (seed %d)", len(ids), summary["train"],
                summary["val"], summary["test"], seed)
    return {**summary, "paths": paths}


def empty_split_warnings(splits: dict, n: int) -> list[str]:
    """One sentence per empty split of ``splits`` (from ``n`` ids), saying why and what it breaks."""
    out = []
    for name, fraction in (("val", VAL_FRACTION), ("test", TEST_FRACTION), ("train", None)):
        if splits[name]:
            continue
        if fraction is None:
            out.append(f"the train split is empty ({n} ids); training needs at least one")
            continue
        need = int(round(1 / fraction))
        use = {"val": "training runs without validation", "test": f"`fullformer evaluate --split {name}` will "
               "have no reference clouds"}[name]
        out.append(f"the {name} split is empty: {n} ids give int({fraction} x {n}) = 0 {name} ids ({need} or more "
                   f"ids give at least one); {use}")
    return out
