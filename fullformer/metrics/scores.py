"""Computing the metrics of `fullformer evaluate` from two normalised cloud sets (the job: :mod:`.evaluate`).

Distance blocks gen x ref, gen x gen, ref x ref (the last cached on disk by a hash of the normalised
reference set) -> per generated subset MMD / COV / 1-NNA / JSD (+ EMD, + interior metrics) -> mean and
standard deviation over the subsets.

Interior metrics: every cloud is split with :func:`.interior.interior_mask` (THE interior definition),
through the dense cloud its file holds when there is one (:func:`interior_masks`); the interior parts of the
evaluated clouds are resampled to ``n_interior`` points (seeded) and compared with Chamfer distance:
``MMD-CD-interior`` and ``COV-CD-interior`` over the clouds with at least :data:`MIN_INTERIOR_POINTS`
interior points (those counts are recorded), plus the mean interior fraction of each set.
"""
from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import numpy as np
from joblib import Parallel, delayed
from tqdm import tqdm

from ..fileio import atomic_path
from ..geometry.sampling import resample_cloud
from .chamfer import CD_VARIANT, pairwise_chamfer, self_pairwise_chamfer
from .cloudsets import load_dense_cloud
from .emd import emd_variant, pairwise_emd
from .generation import coverage, mmd, one_nna
from .interior import interior_mask, method_description, method_record
from .jsd import jsd_between_sets

logger = logging.getLogger(__name__)

MIN_INTERIOR_POINTS = 16


def set_hash(clouds: np.ndarray, *tags) -> str:
    """sha256 (hex, first 24) of a cloud set's float32 bytes and extra tags (frame, variant, ...)."""
    h = hashlib.sha256(np.ascontiguousarray(clouds, dtype=np.float32).tobytes())
    h.update(repr((clouds.shape,) + tags).encode())
    return h.hexdigest()[:24]


def cached_self_block(name: str, clouds: np.ndarray, cache_dir: Path | None, compute, tags: tuple):
    """Load the (R, R) block for ``clouds`` from ``cache_dir`` or compute and store it."""
    if cache_dir is None:
        return compute(), None
    key = set_hash(clouds, name, *tags)
    path = Path(cache_dir) / f"{name}-{key}.npy"
    if path.is_file():
        try:
            block = np.load(path)
            if block.shape == (len(clouds), len(clouds)):
                logger.info("reference block %s loaded from %s", name, path)
                return block, str(path)
        except (OSError, ValueError) as exc:
            logger.warning("ignoring unreadable metric cache %s (%s)", path, exc)
    block = compute()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as fh:
        np.save(fh, block)
    tmp.replace(path)
    return block, str(path)


def subset_metrics(sel: np.ndarray, gen: np.ndarray, ref: np.ndarray, blocks: dict, interior: dict | None) -> dict:
    """All metrics for the generated clouds ``sel`` (indices into the generated set)."""
    d_gr = blocks["cd_gr"][sel]
    d_gg = blocks["cd_gg"][np.ix_(sel, sel)]
    nna = one_nna(d_gg, blocks["cd_rr"], d_gr)
    out = {"MMD-CD": mmd(d_gr), "COV-CD": coverage(d_gr), "1-NNA-CD": nna["accuracy"],
           "1-NNA-CD-acc-generated": nna["acc_generated"], "1-NNA-CD-acc-reference": nna["acc_reference"],
           "JSD": jsd_between_sets(gen[sel], ref)}
    if "emd_gr" in blocks:
        e_gr = blocks["emd_gr"][sel]
        e_nna = one_nna(blocks["emd_gg"][np.ix_(sel, sel)], blocks["emd_rr"], e_gr)
        out.update({"MMD-EMD": mmd(e_gr), "COV-EMD": coverage(e_gr), "1-NNA-EMD": e_nna["accuracy"],
                    "1-NNA-EMD-acc-generated": e_nna["acc_generated"],
                    "1-NNA-EMD-acc-reference": e_nna["acc_reference"]})
    if interior is not None:
        g_ok = np.isin(interior["gen_index"], sel)  # rows of the interior matrix that belong to this subset
        d = interior["cd_gr"][g_ok]
        out["interior_fraction_generated"] = float(interior["frac_gen"][sel].mean())
        out["interior_fraction_reference"] = float(interior["frac_ref"].mean())
        out["n_generated_with_interior"] = int(g_ok.sum())
        out["n_reference_with_interior"] = int(d.shape[1])
        out["MMD-CD-interior"] = mmd(d) if d.shape[0] and d.shape[1] else None
        out["COV-CD-interior"] = coverage(d) if d.shape[1] else None
    return out


def _split_one(pts: np.ndarray, file, kind: str, dense_points: int, seed: int):
    """The interior split of one cloud -> (mask (P,) bool, points it ran on, failure dict or None)."""
    failure = None
    try:
        dense = load_dense_cloud(file, kind, dense_points, seed)
    except (OSError, ValueError, KeyError) as exc:  # CacheError is a ValueError
        failure = {"file": str(file), "error": f"dense cloud: {exc}"}
        dense = None
    if dense is not None and len(dense) <= len(pts):
        dense = None  # nothing denser than the evaluated cloud
    return interior_mask(pts, dense), len(pts) if dense is None else len(dense), failure


def interior_masks(cloud_set: dict, dense_points: int, seed: int, progress: bool, desc: str, workers: int = 1):
    """The interior split of every cloud of a loaded set (:func:`.cloudsets.load_cloud_set`) -> (masks: list
    of (P,) bool, points each split ran on (B,) int, failures [{"file", "error"}]).

    Each cloud is split through the densest cloud its file holds (:func:`.cloudsets.load_dense_cloud`,
    subsampled to ``dense_points``) when there is one, else on its own points; a dense cloud that cannot be
    read is recorded and the cloud's own points are used. workers: processes splitting clouds side by side
    (1: in this process; -1: one per CPU core); each cloud's split is the same either way."""
    pairs = list(zip(cloud_set["clouds"], cloud_set["files"]))
    tasks = (delayed(_split_one)(pts, file, cloud_set["kind"], dense_points, seed) for pts, file in pairs)
    results = Parallel(n_jobs=workers if len(pairs) > 1 else 1, return_as="generator")(tasks)
    if progress:
        results = tqdm(results, total=len(pairs), desc=desc, unit="cloud", leave=False)
    masks, counts, failures = [], np.zeros(len(pairs), dtype=np.int64), []
    for i, (mask, count, failure) in enumerate(results):
        if failure is not None:
            logger.warning("interior split of %s on its evaluated points: %s", failure["file"], failure["error"])
            failures.append(failure)
        masks.append(mask)
        counts[i] = count
    return masks, counts, failures


def cached_interior_masks(cloud_set: dict, dense_points: int, seed: int, progress: bool, desc: str,
                          cache_dir: Path | None, workers: int = 1):
    """:func:`interior_masks` of a set, kept in ``cache_dir`` between evaluations (the reference set is split
    the same way every time; the split is most of an evaluation's cost). The key covers the clouds, each
    file's path, size and modification time, the split's settings, ``dense_points`` and ``seed``; a split
    with failures is not kept. Same return value as :func:`interior_masks`."""
    if cache_dir is None:
        return interior_masks(cloud_set, dense_points, seed, progress, desc, workers)
    stamps = []
    for f in cloud_set["files"]:
        st = Path(f).stat() if f is not None and Path(f).exists() else None
        stamps.append((str(f), st.st_size if st else None, st.st_mtime_ns if st else None))
    key = set_hash(cloud_set["clouds"], "interior", dense_points, seed, repr(interior_settings()), tuple(stamps))
    path = Path(cache_dir) / f"interior-{key}.npz"
    if path.is_file():
        try:
            with np.load(path) as data:
                masks, counts = data["masks"], data["counts"]
            if masks.shape == cloud_set["clouds"].shape[:2]:
                logger.info("interior split of %s loaded from %s", cloud_set["source"], path)
                return list(masks), counts, []
        except (OSError, ValueError, KeyError) as exc:
            logger.warning("ignoring unreadable interior cache %s (%s)", path, exc)
    masks, counts, failures = interior_masks(cloud_set, dense_points, seed, progress, desc, workers)
    if not failures:
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, masks=np.stack(masks), counts=counts)
    return masks, counts, failures


def interior_parts(clouds: np.ndarray, masks: list, n_interior: int, seed: int, tag: int):
    """-> (fractions (B,), indices of clouds with enough interior points, their interiors resampled to
    ``n_interior`` points (K, n_interior, 3))."""
    fracs, keep, parts = np.zeros(len(clouds)), [], []
    for i, mask in enumerate(masks):
        fracs[i] = mask.mean()
        if mask.sum() >= MIN_INTERIOR_POINTS:
            keep.append(i)
            parts.append(resample_cloud(clouds[i][mask], n_interior, np.random.default_rng([seed, tag, i])))
    return fracs, np.asarray(keep, dtype=np.int64), (np.stack(parts) if parts else np.zeros((0, n_interior, 3),
                                                                                            np.float32))


def distance_blocks(gen: np.ndarray, ref: np.ndarray, frame: str, cache_dir, cd_kw: dict, emd: bool,
                    emd_method: str, dev, progress: bool, emd_workers: int = 1) -> tuple[dict, str | None, str | None]:
    """-> (blocks {"cd_gr", "cd_gg", "cd_rr"[, "emd_gr", "emd_gg", "emd_rr"]}, path of the cached cd_rr block
    or None, EMD variant label or None). Each block is computed once and shared by MMD, COV and 1-NNA (and
    by every generated subset). cd_kw: keyword arguments of :func:`.chamfer.pairwise_chamfer`; emd_workers:
    worker processes of the exact EMD (:func:`.emd.pairwise_emd`)."""
    blocks = {"cd_gr": pairwise_chamfer(gen, ref, **cd_kw), "cd_gg": self_pairwise_chamfer(gen, **cd_kw)}
    blocks["cd_rr"], cd_cache = cached_self_block("cd_rr", ref, cache_dir,
                                                  lambda: self_pairwise_chamfer(ref, **cd_kw), (frame, CD_VARIANT))
    emd_label = None
    if emd:
        # On CPU the exact network simplex is both faster and exact (2048 points: ~2 s vs ~70 s per pair of
        # the Sinkhorn approximation on a loaded 2-core box); the batched approximation is for CUDA.
        method = ("sinkhorn" if dev.type == "cuda" else "exact") if emd_method == "auto" else emd_method
        emd_label = emd_variant(method, "euclidean", 0.002 if method == "sinkhorn" else None,
                                100 if method == "sinkhorn" else None)
        kw = dict(method=method, cost="euclidean", device=dev, progress=progress, workers=emd_workers)
        blocks["emd_gr"] = pairwise_emd(gen, ref, **kw)
        blocks["emd_gg"] = pairwise_emd(gen, gen, symmetric=True, **kw)
        blocks["emd_rr"], _ = cached_self_block("emd_rr", ref, cache_dir,
                                                lambda: pairwise_emd(ref, ref, symmetric=True, **kw),
                                                (frame, emd_label))
    return blocks, cd_cache, emd_label


def interior_blocks(gen: np.ndarray, ref: np.ndarray, masks_gen: list, masks_ref: list, n_interior: int,
                    seed: int, cd_kw: dict) -> dict:
    """Interior fractions of both sets and the Chamfer matrix of their interior parts (those with enough
    interior points): {"frac_gen", "frac_ref", "gen_index", "cd_gr"}. masks_*: :func:`interior_masks`."""
    # The split ran in each cloud's own bbox, so it does not depend on the evaluation frame; the interior
    # parts are compared in that frame like everything else.
    frac_g, keep_g, parts_g = interior_parts(gen, masks_gen, n_interior, seed, 1)
    frac_r, keep_r, parts_r = interior_parts(ref, masks_ref, n_interior, seed, 2)
    cd = (pairwise_chamfer(parts_g, parts_r, **cd_kw) if len(parts_g) and len(parts_r)
          else np.zeros((len(parts_g), len(parts_r))))
    return {"frac_gen": frac_g, "frac_ref": frac_r, "gen_index": keep_g, "cd_gr": cd}


def interior_method(n_interior: int) -> str:
    """metrics.json's ``interior_method``: the split's rule (:func:`.interior.method_description`) and how the
    interior parts are compared, read from the constants in use."""
    return (f"{method_description()}; interior parts resampled to {n_interior} points, clouds with < "
            f"{MIN_INTERIOR_POINTS} interior points left out")


def interior_settings() -> dict:
    """metrics.json's ``interior_settings``: the split's parameters (:func:`.interior.method_record`)."""
    return method_record()


def generated_subsets(n_generated: int, n_reference: int, seed: int, seeds: list[int] | None) -> list[np.ndarray]:
    """Indices of the generated clouds each metric row uses: all of them once (``seeds`` None), else one
    random subset of the reference set's size per seed, drawn without replacement."""
    if seeds is None:
        return [np.arange(n_generated)]
    if n_generated < n_reference:
        raise ValueError(f"--seeds needs at least as many generated clouds ({n_generated}) as reference clouds "
                         f"({n_reference})")
    if n_generated == n_reference:
        logger.warning("generated and reference sets have the same size: every seeded subset is the whole set")
    return [np.sort(np.random.default_rng([seed, s]).choice(n_generated, n_reference, replace=False)) for s in seeds]


def seed_list(seeds) -> list[int] | None:
    if seeds is None:
        return None
    if isinstance(seeds, (int, np.integer)):
        if seeds < 1:
            raise ValueError(f"seeds must be >= 1, got {seeds}")
        return list(range(int(seeds)))
    return [int(s) for s in seeds]


def aggregate(per_seed: list[dict]) -> tuple[dict, dict]:
    """Per-subset metric dicts -> (mean, std) over the subsets (a count shared by all subsets stays an int)."""
    mean, std = {}, {}
    for key in per_seed[0]:
        vals = [r[key] for r in per_seed if r[key] is not None]
        if not vals:
            mean[key], std[key] = None, None
            continue
        arr = np.asarray(vals, dtype=np.float64)
        is_count = key.startswith("n_")
        mean[key] = int(arr[0]) if is_count and len(set(vals)) == 1 else float(arr.mean())
        std[key] = float(arr.std()) if len(arr) > 1 else 0.0
    return mean, std
