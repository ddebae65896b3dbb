"""The main job on a built-in default: the whole FullFormer pipeline, end to end, on a small synthetic set.

    synth -> filter (Blender) -> split -> publish -> prep -> train VQUDF -> reconstruct -> encode
          -> train transformer -> sample -> evaluate -> REPORT.md

This is the top floor (like the CLIs): it may call both ``fullformer`` and ``curation``. Each stage writes
its outputs under ``OUT/<stage>/`` and resumes (:mod:`.stages`); a failure raises
:class:`fullformer.demo.stages.StageError` naming the stage.
"""
from __future__ import annotations

import json
import logging
from collections.abc import Callable
from pathlib import Path

from curation.filter import run_filter
from curation.manifest import publish
from curation.prep import run_sample_udf
from curation.split import run_split

from ..config import config_to_dict, load_config, settings_changes
from ..data.cache import entry_path, read_splits
from ..encode import encode_cache
from ..fileio import write_json_atomic
from ..metrics.evaluate import evaluate
from ..provenance import provenance
from ..reconstruct import mesh_path_for, reconstruct
from ..render_blender import render_views
from ..sample import sample_shapes
from ..synth import write_synthetic_shapenet
from ..train.transformer_task import train_transformer
from ..train.vqudf_task import train_vqudf
from .config import DemoConfig, DemoPaths
from .report import write_report
from .stages import run_stages, say

logger = logging.getLogger(__name__)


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
    report = write_report(out, cfg, summaries)
    say(progress, f"report: {report}")
    return summaries


def pipeline_stages(cfg: DemoConfig, paths: "DemoPaths", progress: bool) -> list[tuple[str, Callable[[], dict]]]:
    """The demo's stages in order, as (name, thunk) pairs (the quality and decoder benchmarks reuse the first ones)."""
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


# --- stages ------------------------------------------------------------------------------------------------

def _synth(cfg: DemoConfig, p: DemoPaths) -> dict:
    return write_synthetic_shapenet(p.shapenet, n_cars=cfg.n_cars, seed=cfg.seed, progress=False)


def _filter(cfg: DemoConfig, p: DemoPaths, progress: bool) -> dict:
    return run_filter(p.shapenet, p.curation, backend=cfg.filter_backend, n_points=cfg.filter_points,
                      workers=cfg.workers, min_interior_ratio=cfg.filter_min_interior_ratio, seed=cfg.seed,
                      progress=progress)


def _split(cfg: DemoConfig, p: DemoPaths) -> dict:
    return run_split(p.curation / "selected.txt", p.curation, seed=cfg.seed)


def _publish(cfg: DemoConfig, p: DemoPaths) -> dict:
    path = publish(p.curation, p.shapenet, "demo-full-cars", manifests_root=p.manifests)
    return {"manifest": str(path)}


def _prep(cfg: DemoConfig, p: DemoPaths, progress: bool) -> dict:
    summary = run_sample_udf(p.shapenet, p.cache, preset=cfg.prep_preset, manifest=p.manifest, split="all",
                             workers=cfg.workers, seed=cfg.seed, progress=progress)
    if summary.get("failed"):
        logger.warning("prep: %s models failed (see %s)", summary["failed"], p.cache / "errors.jsonl")
    return summary


def _train_vqudf(cfg: DemoConfig, p: DemoPaths) -> dict:
    return train_vqudf(cfg.vqudf_preset, p.cache, p.vqudf, max_steps=cfg.vqudf_max_steps, resume=True,
                       max_minutes=cfg.vqudf_minutes, overrides=cfg.vqudf_overrides)


def _reconstruct(cfg: DemoConfig, p: DemoPaths) -> dict:
    """Reconstructions of the first test shapes, each pictured next to its input; the first also as a mesh
    (MeshUDF-style, :mod:`fullformer.mesh`) with a figure."""
    splits = read_splits(p.cache)
    ids = (splits["test"] + splits["val"] + splits["train"])[: cfg.n_reconstructions]
    rows = []
    for k, model_id in enumerate(ids):
        ply = p.recon / f"{model_id}.ply"
        mesh = "udf" if k == 0 and cfg.mesh_resolution else None
        result = reconstruct(p.vqudf, entry_path(p.cache, model_id), ply, n_points=cfg.sample_points,
                             max_rounds=cfg.extract_max_rounds, mesh=mesh, mesh_resolution=cfg.mesh_resolution)
        row = {"id": model_id, "chamfer": float(result["chamfer"]), "png": result["picture"]}
        if mesh and "mesh_error" in result["mesh"]:  # an undertrained field: say so in the report, keep going
            row["mesh_error"] = result["mesh"]["mesh_error"]
        elif mesh:
            mesh_path = mesh_path_for(ply)
            row.update({"mesh": str(mesh_path), "mesh_faces": int(result["mesh"].get("faces", 0)),
                        **_figure(cfg, mesh_path, p.recon / f"{model_id}.mesh.figure.png")})
        rows.append(row)
    return {"reconstructions": rows}


def _figure(cfg: DemoConfig, geometry: Path, png: Path) -> dict:
    """Iso view + cut-away of a cloud or mesh, rendered by Blender when present (matplotlib otherwise)."""
    res = render_views(geometry, png, views=("iso", "cutaway"), engine=cfg.figure_engine,
                       resolution=tuple(cfg.figure_size))
    return {"figure": str(png), "figure_renderer": res["renderer"]}


def _encode(cfg: DemoConfig, p: DemoPaths) -> dict:
    return encode_cache(p.vqudf, p.cache, p.tokens)


def _train_transformer(cfg: DemoConfig, p: DemoPaths) -> dict:
    return train_transformer(cfg.gpt_preset, p.tokens, p.gpt, max_steps=cfg.gpt_max_steps, resume=True,
                             max_minutes=cfg.gpt_minutes, overrides=cfg.gpt_overrides)


def _sample(cfg: DemoConfig, p: DemoPaths) -> dict:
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
    result = evaluate(p.samples, p.cache, p.report, frame="none", n_points=cfg.eval_points,
                      split=cfg.reference_split)
    return {"metrics": result["metrics"], "report": str(p.report / "metrics.md")}
