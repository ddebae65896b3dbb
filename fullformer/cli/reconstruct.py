"""`fullformer reconstruct`: encode, quantize, decode and extract one shape with a trained VQUDF."""
import click

from .run_options import output_options


@click.command(name="reconstruct")
@click.option("--run", "run", required=True,
              help="VQUDF run folder, checkpoint, or the name of a release in weights/ (e.g. synthetic-cars).")
@click.option("--input", "input_path", required=True, type=click.Path(exists=True, dir_okay=False),
              help="Mesh file (OBJ/OFF/PLY/STL/GLB), cache entry .npz, or point cloud (.ply without faces, "
                   ".xyz/.txt, .npy/.npz of (N, 3)).")
@click.option("--cloud-frame", type=click.Choice(["bbox", "toolkit"]), default="bbox", show_default=True,
              help="Point-cloud input: normalise by its own bbox, or it is already in the toolkit frame.")
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False), help="Output point cloud .ply.")
@click.option("--points", "n_points", type=int, default=100_000, show_default=True, help="Points to extract.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--device", default="auto", show_default=True)
@output_options
def reconstruct(run, input_path, cloud_frame, out, n_points, seed, device, extraction, mesh, mesh_resolution):
    """Encode, quantize and decode a mesh or cache entry; write its dense cloud and print the Chamfer distance."""
    import json

    from ..checkpoint import CheckpointError
    from ..data.cache import CacheError
    from ..meshio import MeshError
    from ..reconstruct import reconstruct as run_reconstruct

    try:
        result = run_reconstruct(run, input_path, out, n_points=n_points, device=device, seed=seed,
                                 cloud_frame=cloud_frame, extraction=extraction, mesh=mesh,
                                 mesh_resolution=mesh_resolution)
    except (CacheError, MeshError, CheckpointError, ValueError) as exc:
        raise click.ClickException(str(exc)) from exc
    if result["n_points"] == 0:  # an undertrained model: its UDF never gets near zero, so nothing is extracted
        raise click.ClickException(f"{input_path}: no surface found: the decoded UDF stays above the extraction "
                                   f"threshold everywhere (undertrained model? train longer); wrote an empty "
                                   f"cloud to {out}")
    click.echo(f"chamfer distance (squared, sum of means, toolkit frame, {result['chamfer_points']} pts): "
               f"{result['chamfer']:.6g}")
    click.echo(f"picture: {result['picture']} (the reconstruction next to its input)")
    if mesh:
        if "mesh_error" in result["mesh"]:
            raise click.ClickException(f"{input_path}: --mesh {mesh}: {result['mesh']['mesh_error']}")
        click.echo(f"mesh: {result['mesh']['out']} ({result['mesh']['faces']} faces)")
    click.echo(json.dumps(result, indent=2, default=str))
