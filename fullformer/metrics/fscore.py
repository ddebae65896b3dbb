"""F-score of a reconstructed cloud against ground-truth surface samples, and recall of the interior parts.

``f_score(pred, gt, tau)``: precision = share of predicted points within ``tau`` of the ground truth, recall =
share of ground-truth points within ``tau`` of the prediction, F = their harmonic mean (Tatarchenko et al.'s
definition). ``tau`` in the clouds' units (the benchmarks use 1% of the ground truth's bbox diagonal).
Interior recall: the recall of the ground-truth points that are interior (exact per-face truth where the
shapes are synthetic), i.e. how much of the cabin the prediction covers.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

F_SCORE_FRACTION = 0.01  # the benchmarks' threshold: 1% of the ground truth's bbox diagonal


def f_score(pred: np.ndarray, gt: np.ndarray, tau: float) -> tuple[float, float, float]:
    """pred (N, 3), gt (M, 3), tau -> (F, precision, recall); all 0 for an empty prediction."""
    if len(pred) == 0 or len(gt) == 0:
        return 0.0, 0.0, 0.0
    precision = float((cKDTree(gt).query(pred)[0] <= tau).mean())
    recall = float((cKDTree(pred).query(gt)[0] <= tau).mean())
    f = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
    return f, precision, recall


def diagonal_tau(gt: np.ndarray, fraction: float = F_SCORE_FRACTION) -> float:
    """``fraction`` of the bbox diagonal of ``gt`` (N, 3)."""
    return float(fraction * np.linalg.norm(gt.max(0) - gt.min(0)))


def surface_scores(pred: np.ndarray, gt: np.ndarray, gt_interior: np.ndarray | None = None,
                   fraction: float = F_SCORE_FRACTION) -> dict:
    """{f_score, precision, recall, interior_recall (NaN without interior truth)} of ``pred`` against ``gt``
    (N, 3) at ``fraction`` of its diagonal; gt_interior: (N,) bool interior truth of ``gt``."""
    tau = diagonal_tau(gt, fraction)
    f, precision, recall = f_score(pred, gt, tau)
    interior_recall = float("nan")
    if gt_interior is not None and np.any(gt_interior):
        interior_recall = f_score(pred, gt[np.asarray(gt_interior, bool)], tau)[2]
    return {"f_score": f, "precision": precision, "recall": recall, "interior_recall": interior_recall, "tau": tau}
