"""`fullformer sample`: new shapes from a trained transformer + VQUDF.

Per sample ``i``: the transformer draws K^3 codes (random stream ``(seed, i)``, see :mod:`fullformer.generate`),
then :mod:`fullformer.decode` turns them into files: codebook lookup -> implicit decoder -> the even dense
cloud (:func:`fullformer.decode.dense_cloud`) in the toolkit frame -> optional mesh -> previews. Outputs in
``OUT`` (the per-shape files are :mod:`fullformer.decode`'s)::

    sample_000.ply / .npz / .json   the dense cloud; npz: points, points_2048, tokens (K^3,) int32, index,
                                    seed, end_prob; json: the sample's record (written last)
    sample_000.png                  preview (Blender: iso + cut-away; matplotlib: front / side / top / iso +
                                    cut-away); with ``mesh``: sample_000.mesh.ply + .mesh.png
    samples.json                    settings, seeds, checkpoint paths + sha256s, every sample's record,
                                    ``previews``, provenance

Previews (``preview_engine``, :data:`fullformer.render_blender.PREVIEW_ENGINES`): ``auto`` renders them with
Blender when it is present (a child process, never bpy in this one) and with matplotlib otherwise or when
Blender fails; ``blender`` insists; ``matplotlib``; ``none`` writes none. They are made after all shapes are
sampled, all in ONE Blender process.

Resume: a sample whose record, ``.npz`` and ``.ply`` (and, with ``mesh``, ``.mesh.ply``) exist is skipped
(a killed run redoes only the shape it was writing; ``--n`` may change between runs); a folder made with
other checkpoints or settings is refused (choose another ``--out``); the preview engine is not a setting.
One writer per folder: a second `sample` into it stops with :class:`fullformer.runlock.RunLockedError`.
"""
from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .config import config_to_dict, settings_changes
from .decode import decode_codes, make_previews, mesh_resolution_for, read_record, shape_done, udf_of_codes, \
    write_shape
from .device import amp_dtype, select_device
from .extract import METHODS
from .fileio import write_json_atomic
from .frame import FRAME_DESCRIPTION
from .generate import SamplingSettings, generate
from .limits import check_point_count, check_seed
from .provenance import provenance
from .render_blender import PREVIEW_ENGINES, PREVIEW_RESOLUTION, check_engine
from .runlock import run_lock
from .runs import load_run
from .sample_config import SampleConfig

logger = logging.getLogger(__name__)

SAMPLES_FILE = "samples.json"


DEFAULTS = SampleConfig()


class SampleError(ValueError):
    """The checkpoints do not fit together, or the output folder belongs to another sampling run."""


def sample_name(i: int) -> str:
    return f"sample_{i:03d}"


def check_compatible(vqudf_run, token_run) -> None:
    """Raise SampleError when the transformer (or completion) run was not trained on this VQUDF's tokens.
    Both are :class:`fullformer.runs.Run`."""
    vqudf, m = vqudf_run.model, token_run.config.model
    if m.codebook_size != vqudf.codebook_size or m.grid_size != vqudf.grid_size:
        raise SampleError(f"{token_run.path}: vocabulary mismatch: it has codebook_size {m.codebook_size}, "
                          f"K={m.grid_size}; VQUDF {vqudf_run.path} has codebook_size {vqudf.codebook_size}, "
                          f"K={vqudf.grid_size}")
    trained_on = token_run.task_state.get("vqudf_sha256")
    if trained_on and trained_on != vqudf_run.trained_sha256:
        raise SampleError(f"{token_run.path}: stale pairing: it was trained on tokens of VQUDF sha256 "
                          f"{trained_on[:16]}..., but {vqudf_run.path} is sha256 {vqudf_run.trained_sha256[:16]}...")


def check_settings(record_path: Path, run_settings: dict) -> dict | None:
    """The folder's earlier record, or None for a new folder; SampleError when it was made with other
    settings (only the keys this run sets are compared: a folder made before an option existed resumes)."""
    if not record_path.exists():
        return None
    try:
        old = json.loads(record_path.read_text())
    except ValueError as exc:
        raise SampleError(f"{record_path}: unreadable record ({exc}); choose another --out") from exc
    before = {k: old.get("settings", {}).get(k) for k in run_settings}
    diff = settings_changes(before, run_settings)
    if diff:
        raise SampleError(f"{record_path}: folder holds shapes made with other settings/checkpoints "
                          f"({'; '.join(diff[:6])}); choose another --out")
    return old


def sample_shapes(vqudf_run, transformer_run, n: int, out_dir, seed: int = DEFAULTS.seed,
                  n_points: int = DEFAULTS.n_points, batch_size: int = DEFAULTS.batch_size,
                  temperature: float = DEFAULTS.temperature, top_k: int | None = DEFAULTS.top_k,
                  top_p: float | None = DEFAULTS.top_p, device: str = DEFAULTS.device, progress: bool = True,
                  extraction: str = DEFAULTS.extraction, extract_options: dict | None = None,
                  amp: str = DEFAULTS.amp, mesh: str | None = DEFAULTS.mesh,
                  mesh_resolution: int | None = DEFAULTS.mesh_resolution,
                  preview_engine: str = DEFAULTS.preview_engine, preview_resolution=PREVIEW_RESOLUTION) -> dict:
    """Generate ``n`` shapes into ``out_dir`` (see the module docstring); returns the samples.json dict.

    amp: mixed precision of the token sampling on CUDA (auto | off | bf16 | fp16; CPU always runs fp32).
    extraction: one of :data:`fullformer.extract.METHODS`; extract_options: its extra keyword arguments.
    mesh: also write ``sample_000.mesh.ply`` + a shaded ``.mesh.png`` (``udf`` meshes the decoded field at
    ``mesh_resolution`` nodes per axis, ``bpa`` / ``poisson`` mesh the cloud); a sample without surface gets
    no mesh file (a warning, ``mesh_error`` in its record). preview_engine: auto | blender | matplotlib |
    none; preview_resolution: (width, height) pixels per view of a Blender preview."""
    if int(n) != n or n < 0:
        raise ValueError(f"n must be an integer >= 0, got {n}")
    n_points, seed = check_point_count(n_points), check_seed(seed)
    if extraction not in METHODS:
        raise ValueError(f"extraction must be one of {METHODS}, got {extraction!r}")
    check_engine(preview_engine, PREVIEW_ENGINES)
    settings = SamplingSettings(temperature=temperature, top_k=top_k or None, top_p=top_p)
    settings.check()
    dev = select_device(device)
    vq, gpt = load_run(vqudf_run, "vqudf", dev), load_run(transformer_run, "gpt", dev)
    check_compatible(vq, gpt)
    mesh_resolution = mesh_resolution_for(mesh, mesh_resolution, dev)
    out_dir = Path(out_dir)
    run_settings = {"seed": int(seed), "n_points": int(n_points), "temperature": float(temperature),
                    "top_k": settings.top_k, "top_p": top_p, "amp": str(amp_dtype(dev, amp)),
                    "extraction": extraction, "extract_options": extract_options or {},
                    "vqudf_sha256": vq.sha256, "transformer_sha256": gpt.sha256}
    if mesh:  # only when asked, so folders sampled before meshes existed still resume
        run_settings["mesh"] = {"method": mesh, "resolution": mesh_resolution}
    with run_lock(out_dir, "fullformer sample"):
        record_path = out_dir / SAMPLES_FILE
        old = check_settings(record_path, run_settings)
        todo = [i for i in range(n) if not shape_done(out_dir, sample_name(i), mesh=bool(mesh))]
        logger.info("sampling %d of %d shapes into %s (%d already done)", len(todo), n, out_dir, n - len(todo))
        previews = (old or {}).get("previews")

        def record(done: bool) -> dict:
            samples = [r for r in (read_record(out_dir, sample_name(i)) for i in range(n)) if r is not None]
            rec = provenance(None, settings=run_settings, n=n, batch_size=batch_size, device=str(dev),
                             vqudf_run=str(vqudf_run), vqudf_checkpoint=str(vq.path),
                             transformer_run=str(transformer_run), transformer_checkpoint=str(gpt.path),
                             vqudf_config=config_to_dict(vq.config), transformer_config=config_to_dict(gpt.config),
                             codebook_size=int(vq.model.codebook_size), grid_size=int(vq.model.grid_size),
                             frame=FRAME_DESCRIPTION, complete=done, previews=previews, samples=samples)
            write_json_atomic(record_path, rec)
            return rec

        record(False)
        bar = tqdm(total=len(todo), disable=not progress, desc="sample", unit="shape")
        for start in range(0, len(todo), batch_size):
            batch = todo[start:start + batch_size]
            t0 = time.time()
            codes, stats = generate(gpt.model, len(batch), seed=seed, settings=settings, batch_size=batch_size,
                                    indices=batch, return_stats=True, amp=amp_dtype(dev, amp))
            t_tokens = (time.time() - t0) / len(batch)
            clouds = decode_codes(vq.model, codes.numpy(), n_points, seed, batch, dev, extraction, extract_options)
            for j, (i, cloud) in enumerate(zip(batch, clouds)):
                tokens = codes[j].numpy().astype(np.int32)
                if len(cloud.points) == 0:
                    logger.warning("%s: extraction found no surface points", sample_name(i))
                write_shape(out_dir, sample_name(i), cloud.points,
                            arrays={"tokens": tokens, "index": np.int64(i), "seed": np.int64(seed),
                                    "end_prob": np.float32(stats["end_prob"][j])},
                            record={"index": i, "dropped_outside_frame": cloud.dropped_outside,
                                    "end_prob": float(stats["end_prob"][j]),
                                    "distinct_codes": int(len(np.unique(tokens))),
                                    "seconds_tokens": round(t_tokens, 3), "seconds_extract": round(cloud.seconds, 3)},
                            mesh=mesh, udf_fn=udf_of_codes(vq.model, tokens, dev) if mesh else None,
                            mesh_resolution=mesh_resolution, device=dev)
                bar.update(1)
            record(False)
        bar.close()
        if preview_engine != "none":
            previews = make_previews(out_dir, [sample_name(i) for i in range(n)], preview_engine,
                                     preview_resolution) or previews
        rec = record(True)
    logger.info("wrote %d samples to %s", n, out_dir)
    return rec
