"""Evaluation metrics for generated point clouds (PointFlow-compatible semantics, REFERENCE.md section 5).

chamfer     CD (squared distances, sum of the two means); chunked torch pairwise matrices (CPU / CUDA)
emd         EMD: exact assignment, and an approximate (Sinkhorn, upper bound) batched version
generation  MMD, COV, 1-NNA (+ per-set accuracies) from distance matrices
jsd         JSD on the 28^3 grid inside the radius-0.5 sphere (base 2)
frames      normalisation frames none / bbox_unit / bbox_pm1
interior    exterior / interior split of a cloud (visibility on a voxel splat)
evaluate    `fullformer evaluate`: folders or caches in, metrics.json + metrics.md out
paper       the paper's published table
"""
from .chamfer import CD_VARIANT, chamfer_distance, pairwise_chamfer, self_pairwise_chamfer
from .generation import coverage, generation_metrics, mmd, one_nna
from .jsd import jsd_between_sets
from .paper import paper_table

__all__ = ["CD_VARIANT", "chamfer_distance", "pairwise_chamfer", "self_pairwise_chamfer", "mmd", "coverage",
           "one_nna", "generation_metrics", "jsd_between_sets", "paper_table"]
