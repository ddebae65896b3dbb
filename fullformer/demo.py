"""The main job on a built-in default: the whole FullFormer pipeline, end to end, on a small synthetic set.

    synth -> filter (Blender) -> split -> publish -> prep -> train VQUDF -> reconstruct -> encode
          -> train transformer -> sample -> evaluate -> REPORT.md

This is the top floor (like the CLIs): it may call both ``fullformer`` and ``curation``. Each stage writes
its outputs under ``OUT/<stage>/`` and, when it finished, a marker ``OUT/stages/<stage>.json`` with its
summary; re-running skips finished stages (resume). A failure raises :class:`StageError` naming the stage,
and everything earlier stages produced stays on disk.
"""
from __future__ import annotations

import json
import logging
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, ClassVar

from .config import config_to_dict, load_config, settings_changes
from .fileio import write_json_atomic, write_text_atomic
from .geometry.sampling import EVAL_CLOUD_POINTS
from .provenance import provenance

logger = logging.getLogger(__name__)


@dataclass
class DemoConfig:
    """What the demo runs. Presets: ``fullformer/configs/demo/{default,ci}.yaml``."""

    preset_dir: ClassVar[str] = "demo"
    seed: int = 0
    n_cars: int = 80
    filter_backend: str = "blender"  # blender | open3d
    filter_points: int = 10000
    filter_min_interior_ratio: float = 0.03  # geometric rule: hulls score <= 0.03 (data_manifests/README.md)
    workers: int = 2
    prep_preset: str = "cpu-small"
    vqudf_preset: str = "cpu-small"
    vqudf_overrides: list[str] = field(default_factory=list)
    gpt_preset: str = "cpu-small"
    gpt_overrides: list[str] = field(default_factory=list)
    vqudf_minutes: float = 5.0
    gpt_minutes: float = 2.5
    vqudf_max_steps: int = 100000
    gpt_max_steps: int = 100000
    n_reconstructions: int = 2
    n_samples: int = 8
    sample_points: int = 20000
    extract_max_rounds: int = 20  # caps extraction on a barely trained field (short runs)
    eval_points: int = EVAL_CLOUD_POINTS
    reference_split: str = "test"
    mesh_resolution: int = 96  # meshes of the first reconstruction and of the samples (0: no meshes)
    figure_engine: str = "auto"  # report figures and sample previews: fullformer.render_blender.RENDER_ENGINES
    figure_size: list[int] = field(default_factory=lambda: [640, 480])  # pixels per view (width, height)


class StageError(RuntimeError):
    """A demo stage failed; ``stage`` names it. Earlier stages' outputs are kept."""

    def __init__(self, stage: str, cause: BaseException):
        self.stage = stage
        super().__init__(f"demo stage '{stage}' failed: {type(cause).__name__}: {cause}")


def run_demo(out_dir, config: DemoConfig | str | None = "default", minutes: float | None = None,
             overrides=None, progress: bool = True) -> dict:
    """Run (or resume) the whole pipeline into ``out_dir``; returns {stage: summary} and writes REPORT.md.

    minutes: total training budget (VQUDF + transformer), split in the preset's proportion.
    """
    cfg = config if isinstance(config, DemoConfig) else load_config(DemoConfig, config, overrides=overrides)
    if minutes is not None:
        total = cfg.vqudf_minutes + cfg.gpt_minutes
        cfg.vqudf_minutes, cfg.gpt_minutes = (minutes * cfg.vqudf_minutes / total, minutes * cfg.gpt_minutes / total)
    out = Path(out_dir)
    (out / "stages").mkdir(parents=True, exist_ok=True)
    _check_same_config(out, cfg)
    write_json_atomic(out / "demo_config.json", provenance(config_to_dict(cfg)))
    log_handler = logging.FileHandler(out / "demo.log")
    log_handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    for name in ("fullformer", "curation"):
        logging.getLogger(name).addHandler(log_handler)
        logging.getLogger(name).setLevel(logging.INFO)
    try:
        return _run_stages(out, cfg, progress)
    finally:
        for name in ("fullformer", "curation"):
            logging.getLogger(name).removeHandler(log_handler)
        log_handler.close()


def _run_stages(out: Path, cfg: DemoConfig, progress: bool) -> dict:
    summaries = run_stages(out, pipeline_stages(cfg, DemoPaths(out), progress), progress)
    from .demo_report import write_report

    report = write_report(out, cfg, summaries)
    _say(progress, f"report: {report}")
    return summaries


def pipeline_stages(cfg: DemoConfig, paths: "DemoPaths", progress: bool) -> list[tuple[str, Callable[[], dict]]]:
    """The demo's stages in order, as (name, thunk) pairs (benchmarks/quality.py reuses the first ones)."""
    return [
        ("synth", lambda: _synth(cfg, paths)),
        ("filter", lambda: _filter(cfg, paths, progress)),
        ("split", lambda: _split(cfg, paths)),
        ("publish", lambda: _publish(cfg, paths)),
        ("prep", lambda: _prep(cfg, paths, progress)),
        ("train_vqudf", lambda: _train_vqudf(cfg, paths)),
        ("reconstruct", lambda: _reconstruct(cfg, paths)),
        ("encode", lambda: _encode(cfg, paths)),
        ("train_transformer", lambda: _train_transformer(cfg, paths)),
        ("sample", lambda: _sample(cfg, paths)),
        ("evaluate", lambda: _evaluate(cfg, paths)),
    ]


def run_stages(out: Path, stages: list[tuple[str, Callable[[], dict]]], progress: bool) -> dict:
    """Run (or resume) named stages in order; returns {stage: summary}.

    A finished stage leaves ``OUT/stages/<name>.json`` and is skipped on the next run; a failing one leaves
    ``OUT/stages/<name>.failed.txt`` (the traceback) and raises :class:`StageError`."""
    (out / "stages").mkdir(parents=True, exist_ok=True)
    summaries = {}
    for i, (name, fn) in enumerate(stages, start=1):
        marker = out / "stages" / f"{name}.json"
        if marker.exists():
            summaries[name] = json.loads(marker.read_text())["summary"]
            logger.info("[%d/%d] %s: done earlier, skipped", i, len(stages), name)
            _say(progress, f"[{i}/{len(stages)}] {name}: already done (resume)")
            continue
        _say(progress, f"[{i}/{len(stages)}] {name} ...")
        start = time.time()
        try:
            summary = fn()
        except Exception as exc:
            write_text_atomic(out / "stages" / f"{name}.failed.txt", traceback.format_exc())
            raise StageError(name, exc) from exc
        summary = dict(summary or {}, seconds=round(time.time() - start, 2))
        write_json_atomic(marker, {"stage": name, "summary": summary})
        summaries[name] = summary
        _say(progress, f"[{i}/{len(stages)}] {name}: done in {summary['seconds']:.1f} s")
    return summaries


# Training budgets may change between resumed runs; anything else would silently mix two experiments.
_RESUMABLE_KEYS = {"vqudf_minutes", "gpt_minutes", "vqudf_max_steps", "gpt_max_steps"}


def _check_same_config(out: Path, cfg: DemoConfig) -> None:
    recorded = out / "demo_config.json"
    if not recorded.exists():
        return
    before = json.loads(recorded.read_text()).get("config", {})
    changed = settings_changes(before, config_to_dict(cfg), ignore=_RESUMABLE_KEYS)
    if changed:
        raise ValueError(f"{out} was made with a different demo config ({'; '.join(changed)}); "
                         "use a new --out, or delete the folder to start over")


class DemoPaths:
    """Where each stage writes, under OUT."""

    def __init__(self, root: Path):
        self.root = root
        self.shapenet = root / "shapenet"
        self.curation = root / "curation"
        self.manifests = root / "manifests"
        self.manifest = self.manifests / "demo-full-cars" / "manifest.json"
        self.cache = root / "cache"
        self.vqudf = root / "runs" / "vqudf"
        self.recon = root / "reconstructions"
        self.tokens = root / "tokens"
        self.gpt = root / "runs" / "transformer"
        self.samples = root / "samples"
        self.report = root / "report"


def _say(progress: bool, text: str) -> None:
    logger.info(text)
    if progress:
        print(text, flush=True)


# --- stages ------------------------------------------------------------------------------------------------

def _synth(cfg: DemoConfig, p: DemoPaths) -> dict:
    from .synth import write_synthetic_shapenet

    return write_synthetic_shapenet(p.shapenet, n_cars=cfg.n_cars, seed=cfg.seed, progress=False)


def _filter(cfg: DemoConfig, p: DemoPaths, progress: bool) -> dict:
    from curation.filter import run_filter

    return run_filter(p.shapenet, p.curation, backend=cfg.filter_backend, n_points=cfg.filter_points,
                      workers=cfg.workers, min_interior_ratio=cfg.filter_min_interior_ratio, seed=cfg.seed,
                      progress=progress)


def _split(cfg: DemoConfig, p: DemoPaths) -> dict:
    from curation.split import run_split

    return run_split(p.curation / "selected.txt", p.curation, seed=cfg.seed)


def _publish(cfg: DemoConfig, p: DemoPaths) -> dict:
    from curation.manifest import publish

    path = publish(p.curation, p.shapenet, "demo-full-cars", manifests_root=p.manifests)
    return {"manifest": str(path)}


def _prep(cfg: DemoConfig, p: DemoPaths, progress: bool) -> dict:
    from curation.prep import run_sample_udf

    summary = run_sample_udf(p.shapenet, p.cache, preset=cfg.prep_preset, manifest=p.manifest, split="all",
                             workers=cfg.workers, seed=cfg.seed, progress=progress)
    if summary.get("failed"):
        logger.warning("prep: %s models failed (see %s)", summary["failed"], p.cache / "errors.jsonl")
    return summary


def _train_vqudf(cfg: DemoConfig, p: DemoPaths) -> dict:
    from .train.vqudf_task import train_vqudf

    return train_vqudf(cfg.vqudf_preset, p.cache, p.vqudf, max_steps=cfg.vqudf_max_steps, resume=True,
                       max_minutes=cfg.vqudf_minutes, overrides=cfg.vqudf_overrides)


def _reconstruct(cfg: DemoConfig, p: DemoPaths) -> dict:
    import numpy as np

    from .data.cache import entry_path, load_entry, read_splits
    from .meshio import read_points
    from .reconstruct import reconstruct
    from .render import render_side_by_side

    splits = read_splits(p.cache)
    ids = (splits["test"] + splits["val"] + splits["train"])[: cfg.n_reconstructions]
    rows = []
    for k, model_id in enumerate(ids):
        npz = entry_path(p.cache, model_id)
        ply = p.recon / f"{model_id}.ply"
        result = reconstruct(p.vqudf, npz, ply, n_points=cfg.sample_points, max_rounds=cfg.extract_max_rounds)
        entry = load_entry(npz)
        png = p.recon / f"{model_id}.png"
        recon = read_points(ply) if result["n_points"] else np.zeros((0, 3), np.float32)
        render_side_by_side({"ground truth": entry.surface_points, "VQUDF reconstruction": recon}, png)
        row = {"id": model_id, "chamfer": float(result["chamfer"]), "png": str(png)}
        if k == 0 and cfg.mesh_resolution:
            row.update(_reconstruct_mesh(cfg, p, npz, ply if result["n_points"] else None, model_id))
        rows.append(row)
    return {"reconstructions": rows}


def _reconstruct_mesh(cfg: DemoConfig, p: DemoPaths, npz: Path, ply: Path | None, model_id: str) -> dict:
    """The first reconstruction also as a mesh (MeshUDF-style, :mod:`fullformer.mesh`) with a figure.
    ``ply``: the dense reconstruction (None when it is empty)."""
    from .mesh import NoSurfaceError, reconstruct_mesh

    mesh_path = p.recon / f"{model_id}.mesh.ply"
    try:
        rec = reconstruct_mesh(p.vqudf, npz, mesh_path, method="udf", resolution=cfg.mesh_resolution,
                               cloud_ply=ply)
    except NoSurfaceError as exc:  # an undertrained field: say so in the report, keep going
        logger.warning("reconstruct: no mesh for %s: %s", model_id, exc)
        return {"mesh_error": str(exc)}
    figure = _figure(cfg, mesh_path, p.recon / f"{model_id}.mesh.figure.png")
    return {"mesh": str(mesh_path), "mesh_faces": int(rec.get("faces", 0)), **figure}


def _figure(cfg: DemoConfig, geometry: Path, png: Path) -> dict:
    """Iso view + cut-away of a cloud or mesh, rendered by Blender when present (matplotlib otherwise)."""
    from .render_blender import render_views

    res = render_views(geometry, png, views=("iso", "cutaway"), engine=cfg.figure_engine,
                       resolution=tuple(cfg.figure_size))
    return {"figure": str(png), "figure_renderer": res["renderer"]}


def _encode(cfg: DemoConfig, p: DemoPaths) -> dict:
    from .encode import encode_cache

    return encode_cache(p.vqudf, p.cache, p.tokens)


def _train_transformer(cfg: DemoConfig, p: DemoPaths) -> dict:
    from .train.transformer_task import train_transformer

    return train_transformer(cfg.gpt_preset, p.tokens, p.gpt, max_steps=cfg.gpt_max_steps, resume=True,
                             max_minutes=cfg.gpt_minutes, overrides=cfg.gpt_overrides)


def _sample(cfg: DemoConfig, p: DemoPaths) -> dict:
    from .sample import sample_shapes

    # the previews are the report's figures (iso + cut-away, Blender when present): rendered once, in one batch
    rec = sample_shapes(p.vqudf, p.gpt, cfg.n_samples, p.samples, seed=cfg.seed, n_points=cfg.sample_points,
                        extract_options={"max_rounds": cfg.extract_max_rounds},
                        mesh="udf" if cfg.mesh_resolution else None, mesh_resolution=cfg.mesh_resolution or None,
                        preview_engine=cfg.figure_engine, preview_resolution=tuple(cfg.figure_size))
    figures = []
    for s in rec.get("samples", [])[:2]:  # the report's figures: the first two samples
        stem = p.samples / s["name"]
        geometry, preview = ((stem.with_suffix(".mesh.ply"), s.get("mesh_preview")) if s.get("mesh_faces")
                             else (stem.with_suffix(".ply"), s.get("preview")))
        if s.get("n_points") and preview:
            figures.append({"name": s["name"], "geometry": str(geometry), "figure": str(p.samples / preview["file"]),
                            "figure_renderer": preview["renderer"]})
    return {"n": cfg.n_samples, "figures": figures,
            "meshes": sum(1 for s in rec.get("samples", []) if s.get("mesh_faces"))}


def _evaluate(cfg: DemoConfig, p: DemoPaths) -> dict:
    from .metrics.evaluate import evaluate

    result = evaluate(p.samples, p.cache, p.report, frame="none", n_points=cfg.eval_points,
                      split=cfg.reference_split)
    return {"metrics": result["metrics"], "report": str(p.report / "metrics.md")}
