"""Reference lines: the same shapes' clouds made each way a benchmark compares against, and their scores.

A generator's numbers mean little alone; each line says what one part of the pipeline allows, scored the
same way against the same test split (by the benchmarks, with :func:`fullformer.metrics.evaluate.evaluate`):

=================  ====================================================================================
``data``           the shapes' own dense surface samples (the cache's ``surface_points``): what a perfect
                   generator reaches
``uniform``        ground truth at the cloud size: ``n`` area-uniform samples of the mesh (a perfect
                   extraction of that many points)
``extraction``     the mesh's *exact* UDF through the toolkit's extraction and cloud handling
                   (:func:`fullformer.decode.dense_cloud`): what the extraction allows
``decoder``        VQUDF reconstructions (:func:`fullformer.decode.reconstruction_cloud`): what the decoder
                   allows
``unigram``        every token drawn alone from its position's codes in the training tokens, decoded like a
                   sample (:func:`unigram_sequences`): a floor
=================  ====================================================================================

Per shape, :func:`score_cloud` gives the Chamfer distance to the ground truth, the F-score at 1% of the
diagonal, the recall of interior parts and the interior fraction, the last two from the synthetic models'
exact per-face truth (:class:`fullformer.synth.truth.SynthTruth`), not from a cloud heuristic.
"""
from __future__ import annotations

import numpy as np

from .decode import DenseCloud, dense_cloud, reconstruction_cloud
from .extract import DEFAULT_METHOD
from .geometry.sampling import EVAL_CLOUD_POINTS, fps_subset
from .metrics.chamfer import chamfer_distance
from .metrics.fscore import surface_scores
from .synth.truth import SynthTruth

LINES = ("data", "uniform", "extraction", "decoder", "unigram")
TRUTH_POINTS = 20_000     # ground-truth samples per shape the per-shape scores are measured against
TRUTH_SEED = 1_000_003    # their random stream (never one a cloud is drawn with)


def uniform_cloud(truth: SynthTruth, n_points: int, index: int) -> DenseCloud:
    """``n_points`` area-uniform ground-truth samples (stream ``index``) -> DenseCloud."""
    return DenseCloud(truth.sample(n_points, index)[0])


def extraction_cloud(truth: SynthTruth, n_points: int, seed: int, index: int, method: str = DEFAULT_METHOD,
                     options: dict | None = None) -> DenseCloud:
    """The exact UDF of the mesh through the toolkit's extraction (as a sample's field would be)."""
    return dense_cloud(truth.udf_fn(), n_points, seed, index, "cpu", method, options)


def decoder_cloud(vqudf, voxels: np.ndarray, n_points: int, seed: int, index: int, method: str = DEFAULT_METHOD,
                  options: dict | None = None, device=None) -> DenseCloud:
    """A VQUDF's reconstruction of the input grid ``voxels`` (with the reconstruction's occupancy guard)."""
    return reconstruction_cloud(vqudf, voxels, n_points, seed, index, device, method, options)


def score_cloud(points: np.ndarray, truth: SynthTruth, n_truth: int = TRUTH_POINTS,
                n_chamfer: int = EVAL_CLOUD_POINTS) -> dict:
    """One cloud (P, 3) frame units against its shape's ground truth -> {chamfer (squared, sum of means,
    2048-point farthest-point subsets), f_score, precision, recall, interior_recall (at 1% of the diagonal,
    against ``n_truth`` exact samples), interior_fraction (share of points whose nearest face is interior),
    interior_fraction_truth (the samples'), n_points}."""
    gt, gt_interior = truth.sample(n_truth, TRUTH_SEED)
    points = np.asarray(points, np.float32).reshape(-1, 3)
    out = {"n_points": int(len(points)), "interior_fraction_truth": float(gt_interior.mean())}
    if len(points) == 0:
        return {**out, "chamfer": float("nan"), "f_score": 0.0, "precision": 0.0, "recall": 0.0,
                "interior_recall": 0.0, "interior_fraction": float("nan")}
    out["chamfer"] = chamfer_distance(fps_subset(points, n_chamfer, 0, pad=False),
                                      fps_subset(gt, n_chamfer, 0, pad=False))
    out.update(surface_scores(points, gt, gt_interior))
    out["interior_fraction"] = float(truth.nearest_face_interior(points).mean())
    return out


def unigram_sequences(train: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, L) token sequences whose every position is drawn from that position's codes in ``train`` (N, L):
    the per-position code frequencies with no correlation between positions (the floor generator)."""
    picks = rng.integers(0, len(train), size=(n, train.shape[1]))  # a random training shape per position
    return train[picks, np.arange(train.shape[1])]
