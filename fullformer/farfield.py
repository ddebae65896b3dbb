"""The far-field check: does a UDF invent surface where the true shape is far away?

Extraction (:mod:`fullformer.extract`) seeds points uniformly in the whole box and keeps those whose
predicted distance falls below ``keep_below`` (NDF: 0.009). NDF's training queries (three sigmas around the
surface) leave most of the box without a single training query, so a decoder can predict small distances
there and extraction keeps them as a false surface. This module measures that on uniform queries in the box
whose exact UDF the preprocessing cache holds (``uniform_points`` / ``uniform_udf``, ``data/cache.py``):

- ``far_false_rate``: among queries whose true distance is > ``far`` (0.05 frame units), the fraction the
  model predicts below ``threshold`` (the extraction threshold) -- false surface per far query;
- ``far_false_share``: among the queries the model predicts below ``threshold``, the fraction whose true
  distance is > ``far`` -- how much of what extraction would call "surface" is false (0 when none is
  predicted).

All distances are frame units (:mod:`fullformer.frame`). Validation (``train/vqudf_task.py``) logs both
(columns ``far_false_rate``, ``far_false_share``) and ``reconstruct`` writes them to its JSON.
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

FAR_DISTANCE = 0.05        # frame units: a query this far from the true surface is "far"
KEEP_BELOW = 0.009         # frame units: NDF's extraction threshold (== fullformer.extract.NDF_KEEP_BELOW)
FAR_KEYS = ("far_false_rate", "far_false_share")


def far_field_counts(pred, true, threshold: float = KEEP_BELOW, far: float = FAR_DISTANCE) -> dict:
    """Counts behind the rates. pred, true: (..., N) arrays or tensors of distances (frame units).

    -> dict(n_far: true > far, n_surface: pred < threshold, n_false: both), plain ints summed over all axes.
    """
    pred = torch.as_tensor(pred).detach().float()
    true = torch.as_tensor(true).detach().float()
    if pred.shape != true.shape:
        raise ValueError(f"far_field_counts: pred {tuple(pred.shape)} and true {tuple(true.shape)} differ")
    is_far = true > far
    is_surface = pred < threshold
    return {"n_far": int(is_far.sum()), "n_surface": int(is_surface.sum()),
            "n_false": int((is_far & is_surface).sum())}


def rates_from_counts(counts: dict) -> dict:
    """{n_far, n_surface, n_false} -> {far_false_rate, far_false_share} (0 where the denominator is 0)."""
    n_false = counts["n_false"]
    return {"far_false_rate": n_false / counts["n_far"] if counts["n_far"] else 0.0,
            "far_false_share": n_false / counts["n_surface"] if counts["n_surface"] else 0.0}


def far_field_stats(pred, true, threshold: float = KEEP_BELOW, far: float = FAR_DISTANCE) -> dict:
    """pred, true (N,) distances (frame units) -> dict(far_false_rate, far_false_share, n_far, n_surface,
    n_false, threshold, far)."""
    counts = far_field_counts(pred, true, threshold, far)
    return {**rates_from_counts(counts), **counts, "threshold": float(threshold), "far": float(far)}


def evaluate_far_field(udf_fn: Callable[[torch.Tensor], torch.Tensor], points, true_udf,
                       threshold: float = KEEP_BELOW, far: float = FAR_DISTANCE, batch_size: int = 50_000,
                       device="cpu") -> dict:
    """The far-field stats of a UDF callable ((M, 3) frame units -> (M,)) on ``points`` (N, 3) with exact
    distances ``true_udf`` (N,), evaluated in chunks of ``batch_size`` without gradients."""
    pts = torch.as_tensor(np.asarray(points, dtype=np.float32), device=device)
    true = np.asarray(true_udf, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(true) != len(pts):
        raise ValueError(f"evaluate_far_field: points {tuple(pts.shape)} / true_udf {true.shape} do not match")
    preds = []
    with torch.no_grad():
        for i in range(0, len(pts), batch_size):
            preds.append(udf_fn(pts[i:i + batch_size]).float().cpu())
    pred = torch.cat(preds) if preds else torch.zeros(0)
    return far_field_stats(pred, torch.from_numpy(true), threshold, far)
