"""`fullformer complete`: fill a hull-only shape with interiors that fit it."""
import click

from ..render_blender import PREVIEW_ENGINES
from ..sample_config import SampleConfig
from .run_options import output_options, sampling_options


@click.command(name="complete")
@click.option("--vqudf", "vqudf_run", required=True,
              help="VQUDF run folder, .pt, or the name of a release in weights/")
@click.option("--completion", "completion_run", required=True,
              help="completion run folder or .pt (`fullformer train completion`), or a release name")
@click.option("--hull", "hull_path", required=True, type=click.Path(exists=True, dir_okay=False),
              help="hull mesh (OBJ/OFF/PLY/STL/GLB) or a cache .npz")
@click.option("--n", "n", default=4, show_default=True, type=int, help="number of completions")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False))
@sampling_options
@click.option("--max-rounds", default=None, type=int,
              help="cap on extraction rounds per cloud (default: fullformer.extract's)")
@click.option("--device", default=SampleConfig.device, show_default=True)
@output_options
@click.option("--preview-engine", type=click.Choice(PREVIEW_ENGINES), default=SampleConfig.preview_engine,
              show_default=True, help="PNG previews: auto = Blender when present (one child process for all), else "
                                      "matplotlib; none = no previews.")
def complete(vqudf_run, completion_run, hull_path, n, out_dir, seed, n_points, temperature, top_k, top_p, max_rounds,
             device, extraction, mesh, mesh_resolution, preview_engine):
    """Complete HULL N times: clouds (.ply/.npz), PNG previews with a cut-away, optional meshes, a JSON per
    shape with how well the hull was kept."""
    import logging

    from ..checkpoint import CheckpointError
    from ..complete import CompletionError, complete_hull
    from ..runlock import RunLockedError
    from ..sample import SampleError

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    extract_options = {"max_rounds": max_rounds} if max_rounds else None
    try:
        rec = complete_hull(vqudf_run, completion_run, hull_path, n, out_dir, seed=seed, n_points=n_points,
                            temperature=temperature, top_k=top_k or None,
                            top_p=top_p if top_p is not None and top_p < 1.0 else None,
                            device=device, mesh=mesh, mesh_resolution=mesh_resolution,
                            preview_engine=preview_engine, extraction=extraction,
                            extract_options=extract_options)
    except (CompletionError, SampleError, CheckpointError, RunLockedError, ValueError) as exc:
        raise click.ClickException(str(exc)) from exc
    for c in rec["completions"]:
        click.echo(f"{out_dir}/{c['name']}: {c['n_points']} points, interior fraction {c['interior_fraction']}, "
                   f"hull Chamfer {c.get('hull_chamfer')}"
                   + (f", mesh {c['mesh_faces']} faces" if "mesh_faces" in c else "")
                   + (f", no mesh: {c['mesh_error']}" if "mesh_error" in c else ""))
    made = rec.get("previews") or {}
    if made:
        click.echo(f"previews: {made['n']} by {', '.join(made['renderers'])} in {made['seconds']:.1f} s")
