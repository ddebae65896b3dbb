"""Quality of a triangle mesh against a ground-truth mesh (docs/reference.md, "Meshing UDFs": Chamfer,
normal consistency, F-score, non-manifold edges), and the recall of labelled faces (a car's interior parts).

Conventions: ``n_samples`` area-uniform samples on each mesh; each sample's distance is its exact distance
to the *other mesh's surface* (:class:`fullformer.geometry.udf.MeshDistance`, not to the other sample set, so
the number has no sampling floor). Chamfer-L2 = mean squared distance pred->gt + mean squared distance
gt->pred (squared, sum of means: the toolkit's ``CD_VARIANT``), in squared units of the input (frame units^2
in the toolkit). Normal consistency = mean |n_sample . n_closest triangle| over both directions (a UDF has no
orientation, so the absolute value). F-score at tau: harmonic mean of precision (pred samples within tau of
gt) and recall (gt samples within tau of pred); tau is given as a fraction of the gt bbox diagonal.
"""
from __future__ import annotations

import numpy as np

from .chamfer import CD_VARIANT


def edge_stats(mesh) -> dict:
    """Non-manifold edges (shared by > 2 faces), boundary edges (1 face), components (faces joined by edges)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    _, counts = np.unique(mesh.edges_sorted, axis=0, return_counts=True)
    adj = mesh.face_adjacency
    nf = len(mesh.faces)
    graph = coo_matrix((np.ones(len(adj)), (adj[:, 0], adj[:, 1])), shape=(nf, nf))
    n_comp = connected_components(graph, directed=False)[0] if nf else 0
    return {"non_manifold_edges": int((counts > 2).sum()), "boundary_edges": int((counts == 1).sum()),
            "components": int(n_comp)}


def mesh_quality(pred, gt, n_samples: int = 100_000, thresholds=(0.005, 0.01), seed: int = 0,
                 gt_face_labels: np.ndarray | None = None, label_threshold: float = 0.01) -> dict:
    """Compare ``pred`` with ``gt`` (trimesh.Trimesh, same units) -> dict of numbers (see module docstring).

    thresholds: F-score distances as fractions of the gt bbox diagonal. gt_face_labels: optional (F_gt,) bool
    marking gt faces (e.g. interior parts); ``labelled_recall`` is the fraction of gt samples on them within
    ``label_threshold`` x diagonal of ``pred``.
    """
    from ..geometry.sampling import sample_surface
    from ..geometry.udf import MeshDistance, point_triangle_distance

    rng = np.random.default_rng(seed)
    diag = float(np.linalg.norm(gt.bounds[1] - gt.bounds[0]))
    p_pts, p_face = sample_surface(pred.vertices, pred.faces, n_samples, rng, return_faces=True)
    g_pts, g_face = sample_surface(gt.vertices, gt.faces, n_samples, rng, return_faces=True)
    to_gt, to_pred = MeshDistance(gt.vertices, gt.faces), MeshDistance(pred.vertices, pred.faces)
    tri_gt = to_gt.closest_triangle(p_pts)
    tri_pred = to_pred.closest_triangle(g_pts)
    d_pg = point_triangle_distance(p_pts, to_gt.vertices[to_gt.faces[tri_gt]])
    d_gp = point_triangle_distance(g_pts, to_pred.vertices[to_pred.faces[tri_pred]])
    n_pred, n_gt = np.asarray(pred.face_normals), np.asarray(gt.face_normals)
    nc = 0.5 * (np.abs(np.einsum("ij,ij->i", n_pred[p_face], n_gt[tri_gt])).mean()
                + np.abs(np.einsum("ij,ij->i", n_gt[g_face], n_pred[tri_pred])).mean())
    out = {"chamfer_l2": float((d_pg ** 2).mean() + (d_gp ** 2).mean()), "chamfer_variant": CD_VARIANT,
           "normal_consistency": float(nc), "diagonal": diag, "n_samples": int(n_samples)}
    for t in thresholds:
        precision, recall = float((d_pg <= t * diag).mean()), float((d_gp <= t * diag).mean())
        f = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
        out[f"fscore@{t:g}"] = f
        out[f"precision@{t:g}"], out[f"recall@{t:g}"] = precision, recall
    if gt_face_labels is not None:
        on = np.asarray(gt_face_labels, dtype=bool)[g_face]
        out["labelled_recall"] = float((d_gp[on] <= label_threshold * diag).mean()) if on.any() else float("nan")
    out.update(edge_stats(pred))
    return out
