"""`fullformer evaluate`: compare a generated set of point clouds with a reference set.

Inputs (``generated`` and ``reference``): a folder of ``.ply`` / ``.npz`` clouds (npz key ``points_2048`` when
present, else ``points``; when both ``x.ply`` and ``x.npz`` exist, as `fullformer sample` writes them, only
``x.npz`` is used), or a preprocessing cache folder (:mod:`fullformer.data.cache`; detected by
``<id>.npz`` entries holding ``surface_fps``; their 2048-point farthest-point subsets are used, restricted to
``split`` from ``splits.json`` when given), or one array file (N, P, 3) as other methods write their samples
(``.npy`` / ``.npz`` / ``.h5``, :func:`fullformer.cloudio.load_cloud_array`; it carries no frame, so the
frame must be chosen explicitly). Clouds whose point count differs from ``n_points`` are resampled:
a seeded subsample without replacement when they have more points, all points plus a seeded draw with
replacement when they have fewer (seed = ``seed`` and the cloud's index in its sorted folder).

Pipeline: load -> normalise both sets in ``frame`` (:mod:`.frames`) -> Chamfer matrices gen x ref, gen x gen,
ref x ref (the last cached on disk by a hash of the normalised reference set) -> MMD / COV / 1-NNA / JSD
(+ EMD with ``emd=True``, + interior metrics with ``interior=True``) -> ``out_dir/metrics.json`` (raw,
unscaled values; COV and 1-NNA as fractions) and ``out_dir/metrics.md`` (paper-style table).

Seeds: with ``seeds=K`` (or a list of seeds) the metrics are computed on K random subsets of the generated set,
each of the reference set's size and drawn without replacement (the common practice of sampling a larger
generated set); ``metrics`` then holds the mean over subsets, ``metrics_std`` the standard deviation and
``per_seed`` every subset's values. The distance matrices are computed once for the whole generated set and
indexed per subset. Without seeds every generated cloud is used once.

Interior metrics: every cloud is split with :func:`.interior.interior_mask`; the interior parts are
resampled to ``n_interior`` points (seeded, as above) and compared with Chamfer distance: ``MMD-CD-interior``
and ``COV-CD-interior`` over the clouds with at least ``min_interior_points`` interior points (those counts
are recorded), plus the mean interior fraction of each set.
"""
from __future__ import annotations

import hashlib
import json
import logging
import time
import warnings
from pathlib import Path

import numpy as np

from ..data.cache import list_entries
from ..fileio import write_json_atomic, write_text_atomic
from .chamfer import CD_VARIANT, pairwise_chamfer, self_pairwise_chamfer
from .frames import FRAME_DESCRIPTIONS, FRAMES, apply_frame
from .generation import coverage, mmd, one_nna
from .jsd import JSD_RESOLUTION, jsd_between_sets
from ..geometry.sampling import EVAL_CLOUD_POINTS, resample_cloud  # resample_cloud re-exported for callers

logger = logging.getLogger(__name__)

CLOUD_SUFFIXES = (".ply", ".npz")
DEFAULT_N_INTERIOR = 512
MIN_INTERIOR_POINTS = 16


# --- loading ---------------------------------------------------------------------------------------------


def _is_cache_dir(folder: Path) -> bool:
    for p in list_entries(folder)[:1]:
        try:
            with np.load(p) as data:
                return "surface_fps" in data.files
        except Exception:
            return False
    return False


def is_array_file(path) -> bool:
    """True when ``path`` is one array file of clouds (N, P, 3) (another method's samples), not a folder."""
    from ..cloudio import ARRAY_SUFFIXES

    p = Path(path)
    return p.is_file() and p.suffix.lower() in ARRAY_SUFFIXES


def _load_array_set(path: Path, n_points: int, seed: int, key: str | None) -> dict:
    """One array file (B, P, 3) -> the :func:`load_cloud_set` dict; clouds named ``<stem>[i]``."""
    from ..cloudio import load_cloud_array
    from ..meshio import MeshError

    try:
        arr = load_cloud_array(path, key=key)
    except MeshError as exc:
        raise ValueError(str(exc)) from exc
    resampled = 0
    if arr.shape[1] == 1:
        warnings.warn(f"{path}: clouds of 1 point (resampled to {n_points} copies; their metrics are not "
                      "meaningful)", stacklevel=2)
    if arr.shape[1] != n_points:
        resampled = len(arr)
        arr = np.stack([resample_cloud(c, n_points, np.random.default_rng([seed, i])) for i, c in enumerate(arr)])
    return {"names": [f"{path.stem}[{i}]" for i in range(len(arr))], "clouds": arr.astype(np.float32),
            "source": str(path) + (f":{key}" if key else ""), "kind": "array", "resampled": resampled,
            "failures": []}


def load_cloud_set(path, n_points: int = EVAL_CLOUD_POINTS, seed: int = 0, split: str | None = None,
                   key: str | None = None) -> dict:
    """Load a set of clouds. Returns {"names": [..], "clouds": (B, n_points, 3) float32, "source": str,
    "kind": "folder"|"cache"|"array", "resampled": int, "failures": [{"file", "error"}]}.

    ``path`` may also be one array file (B, P, 3) (``.npy``, ``.npz``, ``.h5``; ``key``: npz array or HDF5
    dataset, see :func:`fullformer.cloudio.load_cloud_array`). Raises ValueError naming the folder or file
    when it holds no usable cloud."""
    from ..data.cache import CacheError, load_entry, read_splits
    from ..meshio import MeshError, read_points

    folder = Path(path)
    if is_array_file(folder):
        return _load_array_set(folder, n_points, seed, key)
    if not folder.is_dir():
        raise ValueError(f"{folder}: not a folder of point clouds nor an array file (.npy/.npz/.h5 of (N, P, 3))")
    kind = "cache" if _is_cache_dir(folder) else "folder"
    if kind == "cache":
        if split is not None:
            splits = read_splits(folder)
            ids = set()
            for name in split.split("+"):  # "test+val" pools splits (small demo sets)
                if name not in splits:
                    raise ValueError(f"{folder}: unknown split {name!r} (have {sorted(splits)})")
                ids.update(splits[name])
            files = [folder / f"{i}.npz" for i in sorted(ids)]
        else:
            files = list_entries(folder)
    else:
        if split is not None:
            logger.debug("%s is not a preprocessing cache; split %s does not apply to it", folder, split)
        # One cloud per stem: `fullformer sample` writes sample_000.ply (dense) next to sample_000.npz (with
        # its points_2048 subset); the .npz wins.
        by_stem: dict[str, Path] = {}
        for p in sorted(folder.iterdir()):
            # sample_000.mesh.ply is the mesh of sample_000 (`--mesh`), not another cloud
            if (p.is_file() and p.suffix.lower() in CLOUD_SUFFIXES and not p.name.startswith(".")
                    and not p.name.endswith(".mesh.ply")):
                if p.stem not in by_stem or p.suffix.lower() == ".npz":
                    by_stem[p.stem] = p
        files = [by_stem[k] for k in sorted(by_stem)]
    names, clouds, failures, resampled = [], [], [], 0
    for index, f in enumerate(files):
        try:
            if kind == "cache":
                pts = load_entry(f, keys=("surface_fps",))["surface_fps"]
            elif f.suffix.lower() == ".npz":
                with np.load(f) as data:
                    key = "points_2048" if "points_2048" in data.files else "points"
                    if key not in data.files:
                        raise MeshError(f, f"npz has neither 'points_2048' nor 'points' (keys {data.files})")
                    pts = np.asarray(data[key], dtype=np.float32)
            else:
                pts = read_points(f)
            pts = np.asarray(pts, dtype=np.float32).reshape(-1, 3)
            if len(pts) == 0 or not np.all(np.isfinite(pts)):
                raise MeshError(f, "empty cloud or non-finite coordinates")
        except (MeshError, CacheError, OSError, ValueError) as exc:
            logger.warning("skipping %s: %s", f, exc)
            failures.append({"file": str(f), "error": str(exc)})
            continue
        if len(pts) == 1:  # resampling makes n_points copies of it: metrics that mean nothing, said aloud
            warnings.warn(f"{f}: a cloud of 1 point (resampled to {n_points} copies of it; its metrics are not "
                          "meaningful)", stacklevel=2)
        if len(pts) != n_points:
            resampled += 1
            pts = resample_cloud(pts, n_points, np.random.default_rng([seed, index]))
        names.append(f.stem)
        clouds.append(pts)
    if not clouds:
        raise ValueError(f"{folder}: no usable point clouds (.ply / .npz{' cache entries' if kind == 'cache' else ''}"
                         f"{' in split ' + split if split else ''}; {len(failures)} failed)")
    return {"names": names, "clouds": np.stack(clouds), "source": str(folder), "kind": kind,
            "resampled": resampled, "failures": failures}


# --- cached reference blocks -----------------------------------------------------------------------------

def set_hash(clouds: np.ndarray, *tags) -> str:
    """sha256 (hex, first 24) of a cloud set's float32 bytes and extra tags (frame, variant, ...)."""
    h = hashlib.sha256(np.ascontiguousarray(clouds, dtype=np.float32).tobytes())
    h.update(repr((clouds.shape,) + tags).encode())
    return h.hexdigest()[:24]


def _cached_self_block(name: str, clouds: np.ndarray, cache_dir: Path | None, compute, tags: tuple):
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


# --- metrics on one generated subset ---------------------------------------------------------------------

def _subset_metrics(sel: np.ndarray, gen: np.ndarray, ref: np.ndarray, blocks: dict, interior: dict | None) -> dict:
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


def _interior_parts(clouds: np.ndarray, n_interior: int, seed: int, tag: int, progress: bool):
    """-> (fractions (B,), indices of clouds with enough interior points, their resampled interiors)."""
    from .interior import interior_mask

    it = range(len(clouds))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="interior split", unit="cloud", leave=False)
    fracs, keep, parts = np.zeros(len(clouds)), [], []
    for i in it:
        mask = interior_mask(clouds[i])
        fracs[i] = mask.mean()
        if mask.sum() >= MIN_INTERIOR_POINTS:
            keep.append(i)
            parts.append(resample_cloud(clouds[i][mask], n_interior, np.random.default_rng([seed, tag, i])))
    return fracs, np.asarray(keep, dtype=np.int64), (np.stack(parts) if parts else np.zeros((0, n_interior, 3),
                                                                                            np.float32))


# --- the job ---------------------------------------------------------------------------------------------

def _seed_list(seeds) -> list[int] | None:
    if seeds is None:
        return None
    if isinstance(seeds, (int, np.integer)):
        if seeds < 1:
            raise ValueError(f"seeds must be >= 1, got {seeds}")
        return list(range(int(seeds)))
    return [int(s) for s in seeds]


def evaluate(generated, reference, out_dir, frame: str | None = "none", n_points: int = EVAL_CLOUD_POINTS, emd: bool = False,
             seeds=None, device="auto", interior: bool = True, split: str | None = None,
             cache_dir=None, seed: int = 0, emd_method: str = "auto", n_interior: int = DEFAULT_N_INTERIOR,
             chunk: int | None = None, backend: str = "auto", progress: bool = True,
             generated_key: str | None = None, reference_key: str | None = None) -> dict:
    """Evaluate ``generated`` against ``reference`` (folders or caches, see the module docstring).

    frame: "none" | "bbox_unit" | "bbox_pm1" (applied to both sets). seeds: None, K, or a list of seeds for
    K generated subsets of the reference size. split: cache split of the reference (and of the generated set
    when it is a cache too). cache_dir: where reference-reference blocks are cached (default
    ``out_dir/../.metric_cache``; False disables). emd_method: "auto" (exact for <= 256 points, else the
    APPROXIMATE Sinkhorn), "exact" or "sinkhorn". backend: Chamfer backend ("auto": kdtree on CPU, torch on
    CUDA; see :mod:`.chamfer`). Returns the dict written to ``out_dir/metrics.json``.

    Either set may be one array file (N, P, 3) as other methods write their samples (``generated_key`` /
    ``reference_key`` pick the npz array or HDF5 dataset). Such a file carries no frame, so ``frame=None``
    (the CLI's default) is refused for it: the caller must say how both sets are normalised.
    """
    from ..provenance import provenance
    from ..device import select_device
    from .emd import emd_variant, pairwise_emd

    if frame is None:
        arrays = [str(p) for p in (generated, reference) if is_array_file(p)]
        if arrays:
            # Another method's samples may be in its own frame (DPM: per-shape bbox in [-1, 1]); scoring them
            # against toolkit-frame clouds without saying so would give numbers off by large factors.
            raise ValueError(f"{', '.join(arrays)}: an array of clouds carries no frame; choose --frame: none (both "
                             "sets already in the toolkit frame [-0.5, 0.5]), bbox_unit (each cloud's bbox centred, "
                             "longest side 1) or bbox_pm1 (DPM's shape_bbox, [-1, 1])")
        frame = "none"
    if frame not in FRAMES:
        raise ValueError(f"unknown frame {frame!r}; choose one of {FRAMES}")
    t0 = time.time()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if cache_dir is None:
        cache_dir = out_dir.resolve().parent / ".metric_cache"
    elif cache_dir is False:
        cache_dir = None
    dev = select_device(device or "auto")
    seed_list = _seed_list(seeds)

    gen_set = load_cloud_set(generated, n_points, seed, split=split, key=generated_key)
    ref_set = load_cloud_set(reference, n_points, seed, split=split, key=reference_key)
    gen = apply_frame(gen_set["clouds"], frame)
    ref = apply_frame(ref_set["clouds"], frame)
    G, R = len(gen), len(ref)
    if G < 2 or R < 2:
        raise ValueError(f"need at least 2 clouds per set (generated {G}, reference {R})")
    logger.info("evaluate: %d generated vs %d reference clouds, %d points, frame %s, device %s",
                G, R, n_points, frame, dev)

    cd_kw = dict(device=dev, chunk=chunk, progress=progress, backend=backend)
    blocks = {"cd_gr": pairwise_chamfer(gen, ref, **cd_kw), "cd_gg": self_pairwise_chamfer(gen, **cd_kw)}
    blocks["cd_rr"], cd_cache = _cached_self_block("cd_rr", ref, cache_dir,
                                                   lambda: self_pairwise_chamfer(ref, **cd_kw), (frame, CD_VARIANT))
    emd_label = None
    if emd:
        # On CPU the exact assignment is both faster and exact (2048 points: ~8 s vs ~70 s per pair measured
        # on a loaded 2-core box); the batched Sinkhorn approximation is for CUDA.
        method = ("sinkhorn" if dev.type == "cuda" else "exact") if emd_method == "auto" else emd_method
        emd_label = emd_variant(method, "euclidean", 0.002 if method == "sinkhorn" else None,
                                100 if method == "sinkhorn" else None)
        kw = dict(method=method, cost="euclidean", device=dev, progress=progress)
        blocks["emd_gr"] = pairwise_emd(gen, ref, **kw)
        blocks["emd_gg"] = pairwise_emd(gen, gen, symmetric=True, **kw)
        blocks["emd_rr"], _ = _cached_self_block("emd_rr", ref, cache_dir,
                                                 lambda: pairwise_emd(ref, ref, symmetric=True, **kw),
                                                 (frame, emd_label))

    interior_data = None
    if interior:
        # The split is computed in each cloud's own bbox frame, so it does not depend on ``frame``; the
        # interior parts are compared in ``frame`` like everything else.
        frac_g, keep_g, parts_g = _interior_parts(gen, n_interior, seed, 1, progress)
        frac_r, keep_r, parts_r = _interior_parts(ref, n_interior, seed, 2, progress)
        cd = (pairwise_chamfer(parts_g, parts_r, **cd_kw) if len(parts_g) and len(parts_r)
              else np.zeros((len(parts_g), len(parts_r))))
        interior_data = {"frac_gen": frac_g, "frac_ref": frac_r, "gen_index": keep_g, "cd_gr": cd}

    if seed_list is None:
        subsets = [np.arange(G)]
    else:
        if G < R:
            raise ValueError(f"--seeds needs at least as many generated clouds ({G}) as reference clouds ({R})")
        if G == R:
            logger.warning("generated and reference sets have the same size: every seeded subset is the whole set")
        subsets = [np.sort(np.random.default_rng([seed, s]).choice(G, R, replace=False)) for s in seed_list]
    per_seed = [_subset_metrics(sel, gen, ref, blocks, interior_data) for sel in subsets]
    metrics, metrics_std = _aggregate(per_seed)

    result = {
        "metrics": metrics,
        "metrics_std": metrics_std if seed_list is not None else None,
        "per_seed": per_seed if seed_list is not None else None,
        "frame": frame,
        "frame_description": FRAME_DESCRIPTIONS[frame],
        "cd_variant": CD_VARIANT,
        "cd_backend": ("torch" if dev.type == "cuda" else "kdtree") if backend == "auto" else backend,
        "emd_variant": emd_label,
        "jsd_variant": f"base-2 JSD, {JSD_RESOLUTION}^3 grid i/{JSD_RESOLUTION - 1}-0.5 inside radius 0.5, "
                       "nearest grid point, counts pooled per set",
        "one_nna_tie_rule": "self excluded; ties between sets count as misclassified (gen == ref -> 0)",
        "interior_method": ("visibility on a splat (48^3 at 2048 points), 64 ray directions, interior = no ray "
                            "escapes; "
                            f"interior parts resampled to {n_interior} points, clouds with < "
                            f"{MIN_INTERIOR_POINTS} interior points left out") if interior else None,
        "n_points": n_points,
        "n_generated": G,
        "n_reference": R,
        "subset_size": int(len(subsets[0])),
        "seeds": seed_list,
        "resample_seed": seed,
        "generated": {k: gen_set[k] for k in ("source", "kind", "resampled", "failures")},
        "reference": {k: ref_set[k] for k in ("source", "kind", "resampled", "failures")},
        "split": split,
        "device": str(dev),
        "reference_block_cache": cd_cache,
        "seconds": round(time.time() - t0, 3),
        "provenance": provenance(),
    }
    write_json_atomic(out_dir / "metrics.json", result)
    write_text_atomic(out_dir / "metrics.md", format_report(result))
    logger.info("evaluate: wrote %s (%.1f s)", out_dir / "metrics.json", result["seconds"])
    return result


def _aggregate(per_seed: list[dict]) -> tuple[dict, dict]:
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


# --- the paper-style table -------------------------------------------------------------------------------

def _fmt(result: dict, key: str, scale: float, digits: int) -> str:
    v = result["metrics"].get(key)
    if v is None:
        return "n/a"
    s = f"{v * scale:.{digits}f}"
    std = (result.get("metrics_std") or {}).get(key)
    if result.get("seeds") and std is not None:
        s += f" ± {std * scale:.{digits}f}"
    return s


def format_report(result: dict) -> str:
    """metrics.md: the paper's table layout (MMD-CD x10^3, COV-CD %, JSD x10^2, 1-NNA-CD %)."""
    from .paper import PAPER_NOTE, paper_table

    m = result["metrics"]
    seeds = result.get("seeds")
    lines = ["# Generation metrics", "",
             f"Generated: `{result['generated']['source']}` ({result['n_generated']} clouds); reference: "
             f"`{result['reference']['source']}` ({result['n_reference']} clouds"
             f"{', split ' + result['split'] if result.get('split') else ''}); {result['n_points']} points per cloud.",
             f"Frame: **{result['frame']}** ({result['frame_description']}). CD: {result['cd_variant']}."
             + (f" EMD: {result['emd_variant']}." if result.get("emd_variant") else ""),
             (f"Mean ± std over {len(seeds)} generated subsets of {result['subset_size']} clouds (seeds {seeds})."
              if seeds else "All generated clouds used once (no --seeds)."), ""]
    head = ["", "MMD-CD (x10^3) ↓", "COV-CD (%) ↑", "JSD (x10^2) ↓", "1-NNA-CD (%)"]
    row = ["this run", _fmt(result, "MMD-CD", 1e3, 3), _fmt(result, "COV-CD", 100, 2), _fmt(result, "JSD", 100, 3),
           _fmt(result, "1-NNA-CD", 100, 2)]
    if "MMD-EMD" in m:
        head += ["MMD-EMD (x10^2) ↓", "COV-EMD (%) ↑", "1-NNA-EMD (%)"]
        row += [_fmt(result, "MMD-EMD", 1e2, 3), _fmt(result, "COV-EMD", 100, 2), _fmt(result, "1-NNA-EMD", 100, 2)]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head), "| " + " | ".join(row) + " |"]
    for p in paper_table():
        prow = [f"paper: FullFormer, {p['dataset']}", f"{p['MMD-CD x1e3']:.2f}", f"{p['COV-CD %']:.2f}",
                f"{p['JSD (paper scale)']:.2f} (paper scale)", "–"]
        prow += ["–"] * (len(head) - len(prow))
        lines.append("| " + " | ".join(prow) + " |")
    lines += ["", f"1-NNA per-set accuracies: generated {_fmt(result, '1-NNA-CD-acc-generated', 100, 2)} %, "
                  f"reference {_fmt(result, '1-NNA-CD-acc-reference', 100, 2)} % (50 % is ideal).", ""]
    if "MMD-CD-interior" in m:
        lines += ["## Interior", "",
                  "| MMD-CD-interior (x10^3) ↓ | COV-CD-interior (%) ↑ | interior fraction generated | "
                  "interior fraction reference | clouds with interior (gen / ref) |", "|---|---|---|---|---|",
                  f"| {_fmt(result, 'MMD-CD-interior', 1e3, 3)} | {_fmt(result, 'COV-CD-interior', 100, 2)} | "
                  f"{_fmt(result, 'interior_fraction_generated', 1, 3)} | "
                  f"{_fmt(result, 'interior_fraction_reference', 1, 3)} | "
                  f"{m.get('n_generated_with_interior')} / {m.get('n_reference_with_interior')} |", "",
                  f"Method: {result['interior_method']}.", ""]
    lines += [f"Note: {PAPER_NOTE}", "", "Raw, unscaled values are in metrics.json.", ""]
    return "\n".join(lines)


def load_metrics(out_dir) -> dict:
    """Read ``out_dir/metrics.json``."""
    return json.loads((Path(out_dir) / "metrics.json").read_text())
