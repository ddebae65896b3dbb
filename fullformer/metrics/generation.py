"""Generation metrics from distance matrices: MMD, COV and 1-NNA (PointFlow-compatible semantics).

Orientation (the classic trap): ``d_gr`` is always (G, R) with rows = generated clouds, columns = reference.

* MMD = mean over REFERENCE clouds j of min_i d_gr[i, j] (how well each reference shape is matched).
* COV = fraction of REFERENCE clouds that are the nearest reference of at least one GENERATED cloud
  (|{argmin_j d_gr[i, j] : i}| / R).
* 1-NNA = leave-one-out 1-nearest-neighbour classification accuracy over the union gen + ref, each cloud
  labelled by its set; 0.5 is ideal, 1.0 means the sets are perfectly separable, and values below 0.5 mean
  generated clouds sit closer to reference clouds than to each other (copies). Reported with its two per-set
  accuracies: ``acc_generated`` (fraction of generated clouds whose nearest other cloud is generated) and
  ``acc_reference`` (likewise for reference); PointFlow's ``acc_f`` and ``acc_t``.

Tie-breaking (documented so that known answers hold): the cloud itself is excluded; when several clouds are
at the same smallest distance and they come from both sets, the nearest neighbour is taken from the OTHER set
(the classification counts as wrong). So gen == ref (each cloud has a twin at distance 0 in the other set)
gives 1-NNA = 0, exactly PointFlow's answer for this case. Ties in COV's argmin go to the lowest index.
"""
from __future__ import annotations

import numpy as np


def _check(d: np.ndarray, name: str, shape=None) -> np.ndarray:
    d = np.asarray(d, dtype=np.float64)
    if d.ndim != 2 or (shape is not None and d.shape != shape):
        raise ValueError(f"{name} must be a 2-D matrix of shape {shape}, got {d.shape}")
    if d.size and np.isnan(d).any():
        raise ValueError(f"{name} contains NaN")
    return d


def mmd(d_gr: np.ndarray) -> float:
    """Minimum matching distance: mean over reference clouds (columns) of the min over generated (rows)."""
    d_gr = _check(d_gr, "d_gr")
    if d_gr.shape[0] == 0 or d_gr.shape[1] == 0:
        return float("nan")
    return float(d_gr.min(axis=0).mean())


def coverage(d_gr: np.ndarray) -> float:
    """Fraction in [0, 1] of reference clouds that are the nearest reference of some generated cloud."""
    d_gr = _check(d_gr, "d_gr")
    if d_gr.shape[1] == 0:
        return float("nan")
    if d_gr.shape[0] == 0:
        return 0.0
    return float(len(np.unique(d_gr.argmin(axis=1))) / d_gr.shape[1])


def one_nna(d_gg: np.ndarray, d_rr: np.ndarray, d_gr: np.ndarray) -> dict:
    """Leave-one-out 1-NN accuracy over gen + ref.

    d_gg (G, G), d_rr (R, R), d_gr (G, R). Returns {"accuracy", "acc_generated", "acc_reference"} in [0, 1].
    """
    d_gr = _check(d_gr, "d_gr")
    G, R = d_gr.shape
    d_gg = _check(d_gg, "d_gg", (G, G)).copy()
    d_rr = _check(d_rr, "d_rr", (R, R)).copy()
    if G < 2 or R < 2:
        raise ValueError(f"1-NNA needs at least 2 clouds per set (got G={G}, R={R})")
    np.fill_diagonal(d_gg, np.inf)  # leave one out
    np.fill_diagonal(d_rr, np.inf)
    # A generated cloud is classified right when its nearest generated cloud is strictly closer than its
    # nearest reference cloud (ties -> other set -> wrong); likewise for reference clouds.
    gen_right = d_gg.min(axis=1) < d_gr.min(axis=1)
    ref_right = d_rr.min(axis=1) < d_gr.min(axis=0)
    return {
        "accuracy": float((gen_right.sum() + ref_right.sum()) / (G + R)),
        "acc_generated": float(gen_right.mean()),
        "acc_reference": float(ref_right.mean()),
    }


def generation_metrics(d_gr: np.ndarray, d_gg: np.ndarray | None = None, d_rr: np.ndarray | None = None) -> dict:
    """MMD, COV (and 1-NNA with its per-set accuracies when d_gg and d_rr are given) from distances."""
    out = {"MMD": mmd(d_gr), "COV": coverage(d_gr)}
    if d_gg is not None and d_rr is not None:
        nna = one_nna(d_gg, d_rr, d_gr)
        out.update({"1-NNA": nna["accuracy"], "1-NNA_acc_generated": nna["acc_generated"],
                    "1-NNA_acc_reference": nna["acc_reference"]})
    return out
