"""Evaluation metrics for generated point clouds (PointFlow-compatible semantics: docs/reference.md,
"Generation metrics").

chamfer     CD (squared distances, sum of the two means); pairwise matrices by faiss (CPU) or torch (CUDA)
emd         EMD: exact (POT's network simplex), and an approximate (Sinkhorn, upper bound) batched version
generation  MMD, COV, 1-NNA (+ per-set accuracies) from distance matrices
jsd         JSD on the 28^3 grid inside the radius-0.5 sphere (base 2)
frames      normalisation frames none / bbox_unit / bbox_pm1
interior    exterior / interior split of a cloud by THE interior definition (disk splat of the cloud)
evaluate    `fullformer evaluate`: its settings (EvaluateConfig) and the job; loading the two sets in
            cloudsets, computing in scores, the Markdown table in report
paper       the paper's published table

The names below are imported on first use, so that importing a light submodule (the CLI reads
``evaluate.EvaluateConfig`` and ``frames.FRAMES`` at start-up) does not import torch.
"""
from importlib import import_module

_EXPORTS = {
    "CD_VARIANT": "chamfer", "chamfer_distance": "chamfer", "pairwise_chamfer": "chamfer",
    "self_pairwise_chamfer": "chamfer", "coverage": "generation", "generation_metrics": "generation",
    "mmd": "generation", "one_nna": "generation", "jsd_between_sets": "jsd", "paper_table": "paper",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
