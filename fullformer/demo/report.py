"""REPORT.md of a demo run: every picture and number the stages produced, in pipeline order."""
from __future__ import annotations

from pathlib import Path

from ..fileio import write_text_atomic
from .config import DemoConfig, DemoPaths


def write_report(out: Path, cfg: DemoConfig, summaries: dict) -> Path:
    """Write OUT/REPORT.md linking every picture the stages produced."""
    p = DemoPaths(out)

    def rel(path) -> str:
        return str(Path(path).resolve().relative_to(out.resolve()))

    lines = ["# FullFormer demo report", "",
             "A small end-to-end run on a synthetic ShapeNet-style car set (CPU presets; not the paper's scale).",
             ""]
    stage_rows = [f"| {name} | {s.get('seconds', 0):.1f} |" for name, s in summaries.items()]
    lines += ["## Stages", "", "| stage | seconds |", "|---|---|", *stage_rows, ""]

    f = summaries.get("filter", {})
    sp = summaries.get("split", {})
    hist = next(iter(sorted(p.manifests.glob("*/*.png"))), None)
    lines += ["## 1. Curation (Blender interior filter)", "",
              f"Scored {f.get('n_scored', '?')} of {f.get('n_models', '?')} cars with backend "
              f"`{cfg.filter_backend}` ({f.get('models_per_s', '?')} models/s, {f.get('n_errors', 0)} errors), "
              f"selected {f.get('n_selected', '?')} with interior_ratio >= {cfg.filter_min_interior_ratio}; "
              f"split train / val / test = {sp.get('train', '?')} / {sp.get('val', '?')} / {sp.get('test', '?')}.",
              ""]
    if hist:
        lines += [f"![interior-ratio histogram]({rel(hist)})", ""]

    pr = summaries.get("prep", {})
    lines += ["## 2. Preprocessing", "",
              f"`{cfg.prep_preset}` preset: done {pr.get('done', '?')}, skipped {pr.get('skipped', '?')}, "
              f"failed {pr.get('failed', '?')}.", ""]

    lines += ["## 3. VQUDF training", ""]
    for run, title in ((p.vqudf, "VQUDF"), (p.gpt, "transformer")):
        for png in sorted(run.glob("*.png")):
            lines += [f"![{title} training curves]({rel(png)})", ""]
        if title == "VQUDF":
            rec = summaries.get("reconstruct", {}).get("reconstructions", [])
            if rec:
                lines += ["### Reconstructions next to their ground truth", "",
                          "| model | Chamfer (squared, frame units) |", "|---|---|"]
                lines += [f"| {r['id']} | {r['chamfer']:.5f} |" for r in rec]
                lines += [""] + [f"![reconstruction {r['id']}]({rel(r['png'])})" for r in rec] + [""]
                lines += _mesh_lines(rec[0], "reconstruction", rel)
            lines += ["## 4. Transformer training", ""]

    lines += ["## 5. Generated samples (with cut-away views of the interior)", ""]
    sm = summaries.get("sample", {})
    for fig in sm.get("figures", []):
        kind = "mesh" if fig["geometry"].endswith(".mesh.ply") else "point cloud"
        lines += [f"![{fig['name']} {kind}]({rel(fig['figure'])})",
                  f"*{fig['name']}, generated {kind} (iso view and cut-away; rendered with "
                  f"{fig['figure_renderer']})*", ""]
    if sm.get("meshes") is not None:
        lines += [f"{sm['meshes']} of {sm.get('n', '?')} samples were meshed (`sample_XXX.mesh.ply`).", ""]
    previews = [png for png in sorted(p.samples.glob("sample_*.png")) if png.stem.count(".") == 0]
    for png in previews[: cfg.n_samples]:
        lines += [f"![{png.stem}]({rel(png)})"]
    lines += [""]

    lines += ["## 6. Metrics", ""]
    md = p.report / "metrics.md"
    if md.exists():
        lines += [md.read_text(), ""]
    path = out / "REPORT.md"
    write_text_atomic(path, "\n".join(lines) + "\n")
    return path


def _mesh_lines(row: dict, what: str, rel) -> list[str]:
    """Markdown for the mesh of one reconstruction (or why there is none)."""
    if row.get("mesh_error"):
        return [f"No mesh for {row['id']}: {row['mesh_error']}", ""]
    if not row.get("figure"):
        return []
    return [f"![{what} mesh]({rel(row['figure'])})",
            f"*{what.capitalize()} of {row['id']} as a triangle mesh ({row.get('mesh_faces', '?')} faces, "
            f"`{Path(row['mesh']).name}`; rendered with {row['figure_renderer']})*", ""]

