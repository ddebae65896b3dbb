"""`fullformer sample`: new shapes from a trained transformer and VQUDF."""
import click

from ..render_blender import PREVIEW_ENGINES
from ..sample_config import SampleConfig
from .run_options import output_options, sampling_options

_S = SampleConfig  # the library's defaults


@click.command(name="sample")
@click.option("--vqudf", "vqudf_run", required=True,
              help="VQUDF run folder, .pt, or the name of a release in weights/ (e.g. synthetic-cars)")
@click.option("--transformer", "transformer_run", required=True,
              help="transformer run folder, .pt, or a release name")
@click.option("--n", "n", required=True, type=int, help="number of shapes")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False))
@sampling_options
@click.option("--batch-size", default=_S.batch_size, show_default=True, type=int)
@click.option("--device", default=_S.device, show_default=True)
@output_options
@click.option("--preview-engine", type=click.Choice(PREVIEW_ENGINES), default=_S.preview_engine, show_default=True,
              help="PNG previews: auto = Blender when present (one child process for all), else matplotlib; "
                   "none = no previews.")
def sample(vqudf_run, transformer_run, n, out_dir, seed, n_points, temperature, top_k, top_p, batch_size, device,
           extraction, mesh, mesh_resolution, preview_engine):
    """Generate new shapes: tokens -> UDF -> dense point clouds (.ply/.npz) with PNG previews (resumable)."""
    import logging

    from ..checkpoint import CheckpointError
    from ..data.tokens import TokenError
    from ..runlock import RunLockedError
    from ..sample import SampleError, sample_shapes

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        rec = sample_shapes(vqudf_run, transformer_run, n, out_dir, seed=seed, n_points=n_points,
                            batch_size=batch_size, temperature=temperature, top_k=top_k or None,
                            top_p=top_p if top_p is not None and top_p < 1.0 else None, device=device,
                            extraction=extraction,
                            mesh=mesh, mesh_resolution=mesh_resolution, preview_engine=preview_engine)
    except (SampleError, TokenError, CheckpointError, RunLockedError, ValueError) as exc:
        raise click.ClickException(str(exc)) from exc
    pts = [s["n_points"] for s in rec["samples"] if "n_points" in s]
    click.echo(f"{out_dir}: {len(pts)} samples, {min(pts) if pts else 0}-{max(pts) if pts else 0} points each")
    made = rec.get("previews") or {}
    if made.get("n"):
        click.echo(f"previews: {made['n']} by {', '.join(made['renderers'])} in {made['seconds']:.1f} s")
    fallbacks = {s["preview"]["fallback_reason"] for s in rec["samples"] if s.get("preview", {}).get("fallback_reason")}
    for reason in sorted(fallbacks):
        click.echo(f"previews fell back to matplotlib: {reason}", err=True)
