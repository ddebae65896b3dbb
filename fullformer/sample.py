"""`fullformer sample`: new shapes from a trained transformer + VQUDF.

Per sample ``i``: the transformer draws K^3 codes (random stream ``(seed, i)``, see :mod:`fullformer.generate`)
-> :meth:`VQUDF.decode_indices` (codebook lookup) -> :meth:`VQUDF.udf` (implicit decoder) -> a dense point
cloud (:func:`fullformer.extract.dense_point_cloud`, NDF's algorithm) in the toolkit frame. Outputs in ``OUT``::

    sample_000.ply        the dense cloud (frame units)
    sample_000.npz        points (P, 3) float32, points_2048 (2048, 3) farthest-point subset (metrics),
                          tokens (K^3,) int32 code sequence, index, seed, end_prob
    sample_000.png        preview: iso view + a cut-away showing the interior (Blender), or front / side /
                          top / iso + cut-away (matplotlib)
    sample_000.mesh.ply   with ``mesh``: triangle mesh (frame units; :mod:`fullformer.mesh`)
    sample_000.mesh.png   with ``mesh``: the mesh's preview, the same views
    samples.json          settings, seeds, checkpoint paths + sha256s, per-sample stats (``preview`` /
                          ``mesh_preview``: file and the renderer that made it), ``previews``, provenance

Previews (``preview_engine``, :data:`fullformer.render_blender.PREVIEW_ENGINES`): ``auto`` renders them with
Blender when it is present (a child process, never bpy in this one) and with matplotlib otherwise or when
Blender fails; ``blender`` insists; ``matplotlib``; ``none`` writes none. They are made after all shapes are
sampled, all in ONE Blender process (:func:`fullformer.render_blender.render_previews`).

Resume: samples whose ``.npz`` and ``.ply`` (and, with ``mesh``, ``.mesh.ply``) exist are skipped, and only
their missing previews are made; a folder made with other checkpoints or settings is refused (choose another
``--out``); the preview engine is not a setting (a folder may be re-previewed with another one).
"""
from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from .config import config_to_dict, settings_changes
from .data.npzfile import write_npz
from .fileio import write_json_atomic
from .geometry.sampling import EVAL_CLOUD_POINTS, fps_subset
from .render_blender import DEFAULT_ENGINE, PREVIEW_RESOLUTION

logger = logging.getLogger(__name__)

SAMPLES_FILE = "samples.json"
N_FPS = EVAL_CLOUD_POINTS


@dataclass
class SampleConfig:
    """The settings of a sampling run and their defaults: :func:`sample_shapes` takes them as keyword arguments
    (:func:`fullformer.complete.complete_hull` the sampling ones), and the `fullformer sample` / `complete`
    options read their defaults from here."""

    seed: int = 0                   # sample i draws from the random stream (seed, i)
    n_points: int = 100_000         # dense cloud size per shape
    batch_size: int = 8             # shapes per batch of token sampling
    temperature: float = 1.0
    top_k: Optional[int] = None     # keep the k most likely codes; None (or 0): no top-k filter
    top_p: Optional[float] = None   # nucleus: smallest set with probability >= p; None (or 1): no nucleus filter
    device: str = "auto"            # auto | cpu | cuda | cuda:N
    amp: str = "auto"               # token sampling on CUDA: auto | off | bf16 | fp16 (CPU: fp32)
    extraction: str = "default"     # dense cloud procedure, one of fullformer.extract.METHODS
    mesh: Optional[str] = None      # also a mesh per sample: one of fullformer.mesh.MESH_METHODS
    mesh_resolution: Optional[int] = None  # grid nodes per axis for mesh "udf" (None: by device)
    preview_engine: str = DEFAULT_ENGINE  # PNG previews: one of fullformer.render_blender.PREVIEW_ENGINES


_D = SampleConfig  # the defaults below


class SampleError(ValueError):
    """The checkpoints do not fit together, or the output folder belongs to another sampling run."""


def sample_name(i: int) -> str:
    return f"sample_{i:03d}"


def _sample_done(out_dir: Path, i: int, mesh: bool = False) -> bool:
    stem = out_dir / sample_name(i)
    if not all((stem.with_suffix(s)).is_file() for s in (".npz", ".ply")):
        return False
    if mesh and not (out_dir / f"{sample_name(i)}.mesh.ply").is_file():
        return False
    try:
        with np.load(stem.with_suffix(".npz"), allow_pickle=False) as d:
            return "points" in d.files and d["points"].ndim == 2
    except Exception:  # a torn file from a killed run: redo it
        return False


def check_compatible(vqudf, gpt_cfg, gpt_task_state: dict, vqudf_sha: str, gpt_path: str, vqudf_path: str) -> None:
    """Raise SampleError when the transformer was not trained on this VQUDF's tokens."""
    m = gpt_cfg.model
    if m.codebook_size != vqudf.codebook_size or m.grid_size != vqudf.grid_size:
        raise SampleError(f"{gpt_path}: vocabulary mismatch: transformer has codebook_size {m.codebook_size}, "
                          f"K={m.grid_size}; VQUDF {vqudf_path} has codebook_size {vqudf.codebook_size}, "
                          f"K={vqudf.grid_size}")
    trained_on = gpt_task_state.get("vqudf_sha256")
    if trained_on and trained_on != vqudf_sha:
        raise SampleError(f"{gpt_path}: stale pairing: the transformer was trained on tokens of VQUDF sha256 "
                          f"{trained_on[:16]}..., but {vqudf_path} has sha256 {vqudf_sha[:16]}...")


def sample_shapes(vqudf_run, transformer_run, n: int, out_dir, seed: int = _D.seed, n_points: int = _D.n_points,
                  batch_size: int = _D.batch_size, temperature: float = _D.temperature, top_k: int | None = _D.top_k,
                  top_p: float | None = _D.top_p, device: str = _D.device, progress: bool = True,
                  extract_options: dict | None = None, amp: str = _D.amp, mesh: str | None = _D.mesh,
                  mesh_resolution: int | None = _D.mesh_resolution, preview_engine: str = _D.preview_engine,
                  preview_resolution=PREVIEW_RESOLUTION) -> dict:
    """Generate ``n`` shapes into ``out_dir`` (see the module docstring); returns the samples.json dict.

    amp: mixed precision of the token sampling on CUDA (auto | off | bf16 | fp16; CPU always runs fp32).
    mesh: also write ``sample_000.mesh.ply`` + a shaded ``sample_000.mesh.png`` (:func:`fullformer.mesh.mesh_to_file`:
    ``udf`` meshes the decoded field at ``mesh_resolution`` nodes per axis, ``bpa`` / ``poisson`` mesh the cloud);
    a sample without surface gets no mesh file (a warning, ``mesh_error`` in samples.json).
    preview_engine: auto | blender | matplotlib | none (module docstring); preview_resolution: (width, height)
    pixels per view of a Blender preview.
    extract_options: extra keyword arguments of :func:`fullformer.extract.dense_point_cloud`."""
    import torch
    from tqdm import tqdm

    from .data.tokens import sequence_to_grid
    from .device import amp_dtype, select_device
    from .extract import dense_point_cloud, vqudf_udf_fn
    from .generate import SamplingSettings, generate
    from .meshio import write_ply_points
    from .runs import load_gpt, load_vqudf
    from .provenance import provenance
    from .render_blender import PREVIEW_ENGINES, check_engine
    from .checkpoint import load_checkpoint, resolve_checkpoint

    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    check_engine(preview_engine, PREVIEW_ENGINES)
    settings = SamplingSettings(temperature=temperature, top_k=top_k or None, top_p=top_p)
    settings.check()
    dev = select_device(device)
    vqudf_path, gpt_path = str(resolve_checkpoint(vqudf_run)), str(resolve_checkpoint(transformer_run))
    vqudf, vqudf_cfg, vqudf_sha = load_vqudf(vqudf_run, dev)
    gpt, gpt_cfg, gpt_sha = load_gpt(transformer_run, dev)
    task_state = load_checkpoint(gpt_path, kind="gpt").get("task_state", {})
    check_compatible(vqudf, gpt_cfg, task_state, vqudf_sha, gpt_path, vqudf_path)

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    run_settings = {"seed": int(seed), "n_points": int(n_points), "temperature": float(temperature),
                    "top_k": settings.top_k, "top_p": top_p, "amp": str(amp_dtype(dev, amp)),
                    "extract_options": extract_options or {},
                    "vqudf_sha256": vqudf_sha, "transformer_sha256": gpt_sha}
    if mesh:  # only when asked, so folders sampled before meshes existed still resume
        from .mesh import default_resolution

        mesh_resolution = int(mesh_resolution or default_resolution(dev)) if mesh == "udf" else None
        run_settings["mesh"] = {"method": mesh, "resolution": mesh_resolution}
    record_path = out_dir / SAMPLES_FILE
    old = json.loads(record_path.read_text()) if record_path.exists() else None
    if old is not None:
        # only the keys this run sets: a folder sampled before an option existed still resumes without it
        before = {k: old.get("settings", {}).get(k) for k in run_settings}
        diff = settings_changes(before, run_settings)
        if diff:
            raise SampleError(f"{record_path}: folder holds samples made with other settings/checkpoints "
                              f"({'; '.join(diff[:6])}); choose another --out")
    per_sample = {int(s["index"]): s for s in (old or {}).get("samples", [])}
    todo = [i for i in range(n) if not _sample_done(out_dir, i, mesh=bool(mesh))]
    logger.info("sampling %d of %d shapes into %s (%d already done)", len(todo), n, out_dir, n - len(todo))

    previews = (old or {}).get("previews")

    def record(done: bool) -> dict:
        rec = provenance(None, settings=run_settings, n=n, batch_size=batch_size, device=str(dev),
                         vqudf_run=str(vqudf_run), vqudf_checkpoint=vqudf_path,
                         transformer_run=str(transformer_run), transformer_checkpoint=gpt_path,
                         vqudf_config=config_to_dict(vqudf_cfg), transformer_config=config_to_dict(gpt_cfg),
                         codebook_size=int(vqudf.codebook_size), grid_size=int(vqudf.grid_size),
                         frame="toolkit frame: bbox-centred, longest side 1, [-0.5, 0.5]^3",
                         complete=done, previews=previews,
                         samples=[per_sample[i] for i in sorted(per_sample) if i < n])
        write_json_atomic(record_path, rec)
        return rec

    record(False)
    bar = tqdm(total=len(todo), disable=not progress, desc="sample", unit="shape")
    for start in range(0, len(todo), batch_size):
        batch = todo[start:start + batch_size]
        t0 = time.time()
        codes, stats = generate(gpt, len(batch), seed=seed, settings=settings, batch_size=batch_size,
                                indices=batch, return_stats=True, amp=amp_dtype(dev, amp))
        t_tokens = (time.time() - t0) / len(batch)
        with torch.no_grad():
            z_q = vqudf.decode_indices(sequence_to_grid(codes, vqudf.grid_size).to(dev))
        for j, i in enumerate(batch):
            t1 = time.time()
            points, n_outside = _extract_inside_frame(dense_point_cloud, vqudf_udf_fn(vqudf, z_q[j:j + 1]),
                                                      n_points, seed, i, dev, extract_options or {})
            t_extract = time.time() - t1
            stem = out_dir / sample_name(i)
            fps = fps_subset(points, N_FPS).astype(np.float32)
            tokens = codes[j].numpy().astype(np.int32)
            write_npz(stem.with_suffix(".npz"), dict(points=points, points_2048=fps, tokens=tokens, index=np.int64(i),
                                                     seed=np.int64(seed), end_prob=np.float32(stats["end_prob"][j])))
            write_ply_points(stem.with_suffix(".ply"), points)
            stem.with_suffix(".png").unlink(missing_ok=True)  # a redone sample's old previews are stale
            (out_dir / f"{sample_name(i)}.mesh.png").unlink(missing_ok=True)
            per_sample[i] = {"index": i, "name": sample_name(i), "n_points": int(len(points)),
                             "dropped_outside_frame": int(n_outside),
                             "end_prob": float(stats["end_prob"][j]), "distinct_codes": int(len(np.unique(tokens))),
                             "seconds_tokens": round(t_tokens, 3), "seconds_extract": round(t_extract, 3)}
            if mesh:
                per_sample[i].update(mesh_shape(out_dir, sample_name(i), mesh, vqudf_udf_fn(vqudf, z_q[j:j + 1]),
                                                points, mesh_resolution, dev))
            if len(points) == 0:
                logger.warning("%s: extraction found no surface points", sample_name(i))
            bar.update(1)
        record(False)
    bar.close()
    if preview_engine != "none":
        previews = make_previews(out_dir, range(n), per_sample, preview_engine, preview_resolution) or previews
    rec = record(True)
    logger.info("wrote %d samples to %s", n, out_dir)
    return rec


def mesh_shape(out_dir: Path, name: str, method: str, udf_fn, points: np.ndarray, resolution, device) -> dict:
    """Write ``OUT/<name>.mesh.ply`` of one decoded shape (its preview is made with the others, see
    :func:`make_previews`) -> record fields: mesh_faces + seconds_mesh, or mesh_error (no surface to mesh)."""
    from .mesh import NoSurfaceError, estimate_udf_offset, mesh_to_file

    # a trained decoder stays a little above 0 on its surface: the cloud tells how much
    kw = {"udf_offset": estimate_udf_offset(udf_fn, points, device)} if method == "udf" else {}
    try:
        rec = mesh_to_file(out_dir / f"{name}.mesh.ply", method, udf_fn=udf_fn, points=points,
                           resolution=resolution, device=device, preview=False, **kw)
    except NoSurfaceError as exc:
        logger.warning("%s: no mesh: %s", name, exc)
        return {"mesh_error": str(exc)}
    return {"mesh_faces": rec["faces"], "seconds_mesh": rec["seconds"]}


def make_previews(out_dir: Path, indices, per_record: dict, engine: str, resolution,
                  name_of=None) -> dict | None:
    """Make the missing ``<name>.png`` (and, where a mesh exists, ``<name>.mesh.png``) of ``indices`` (names:
    ``name_of(i)``, default :func:`sample_name`; clouds: the ``points`` of ``<name>.npz``), all in one
    :func:`fullformer.render_blender.render_previews` call; record each one's renderer in ``per_record``.
    -> the ``previews`` summary of samples.json / completion.json (None when none was missing)."""
    from .render_blender import PREVIEW_VIEWS, load_geometry, render_previews

    name_of = name_of or sample_name
    items, where = [], []
    for i in indices:
        stem = out_dir / name_of(i)
        if not stem.with_suffix(".png").is_file() and stem.with_suffix(".npz").is_file():
            with np.load(stem.with_suffix(".npz"), allow_pickle=False) as d:
                points = np.asarray(d["points"], np.float32)
            items.append({"geometry": {"points": points}, "out_png": stem.with_suffix(".png"),
                          "title": f"{name_of(i)} ({len(points)} points)"})
            where.append((i, "preview"))
        mesh_ply, mesh_png = out_dir / f"{name_of(i)}.mesh.ply", out_dir / f"{name_of(i)}.mesh.png"
        if mesh_ply.is_file() and not mesh_png.is_file():
            items.append({"geometry": load_geometry(mesh_ply), "out_png": mesh_png, "title": f"{name_of(i)} mesh"})
            where.append((i, "mesh_preview"))
    if not items:
        return None
    t0 = time.perf_counter()
    results = render_previews(items, engine=engine, resolution=resolution)
    seconds = time.perf_counter() - t0
    for (i, key), res in zip(where, results):
        entry = {"file": Path(res["out_png"]).name, "renderer": res["renderer"]}
        if res.get("fallback_reason"):
            entry["fallback_reason"] = res["fallback_reason"]
        per_record.setdefault(i, {"index": i, "name": name_of(i)})[key] = entry
    renderers = sorted({r["renderer"] for r in results})
    logger.info("%d previews (%s) in %.1f s", len(results), ", ".join(renderers), seconds)
    return {"engine": engine, "renderers": renderers, "n": len(results), "seconds": round(seconds, 3),
            "blender_views": list(PREVIEW_VIEWS), "blender_resolution": [int(v) for v in resolution]}


def _extract_seed(seed: int, i: int, attempt: int = 0) -> int:
    return int(np.random.SeedSequence([int(seed), int(i), 1, attempt]).generate_state(1)[0])


def _extract_inside_frame(extract, udf_fn, n_points: int, seed: int, i: int, device, options: dict,
                          attempts: int = 4, inside=None):
    """Dense cloud of ``n_points`` inside the frame box: -> (points (P, 3) float32, points dropped).

    Why: gradient steps and resampling noise can carry points past [-0.5, 0.5]^3, where the decoder only
    extrapolates (border padding); the shape lives inside the frame by definition, so those are dropped and
    topped up by further extraction rounds (new seeds). P < n_points only if the field has too little surface.
    inside: (P, 3) -> (P,) bool, a tighter box than the frame where the caller knows one (e.g. a given hull's).
    """
    from .frame import inside_frame

    keep = inside or inside_frame

    kept, have, dropped = [], 0, 0
    for attempt in range(attempts):
        want = n_points - have
        pts = np.asarray(extract(udf_fn, n_points=want if attempt == 0 else max(want, 1024),
                                 seed=_extract_seed(seed, i, attempt), device=device, **options), dtype=np.float32)
        ok = keep(pts)
        dropped += int((~ok).sum())
        kept.append(pts[ok][:want])
        have += len(kept[-1])
        if have >= n_points or len(pts) == 0:
            break
    return np.concatenate(kept) if kept else np.zeros((0, 3), np.float32), dropped
