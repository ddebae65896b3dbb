"""`fullformer render`: a figure of a point cloud or mesh with Blender (Cycles, CPU) or matplotlib."""
import click

from ..render_blender import BLENDER_VIEWS as VIEWS, DEFAULT_ENGINE, RENDER_ENGINES


@click.command(name="render")
@click.option("--input", "input_path", required=True, type=click.Path(exists=True, dir_okay=False),
              help="Point cloud (.ply without faces, .xyz/.txt, .npy/.npz) or mesh (OBJ/OFF/PLY/STL/GLB).")
@click.option("--out", "out_png", required=True, type=click.Path(dir_okay=False), help="Output PNG.")
@click.option("--views", default="iso", show_default=True,
              help=f"Comma-separated views, tiled left to right: {', '.join(VIEWS)}.")
@click.option("--cutaway", is_flag=True, help="Add the cut-away view (one half removed: the cabin shows).")
@click.option("--engine", type=click.Choice(RENDER_ENGINES), default=DEFAULT_ENGINE, show_default=True,
              help="auto: Blender when installed, else (or when it fails) matplotlib.")
@click.option("--width", type=int, default=1024, show_default=True, help="Pixels per view (Blender).")
@click.option("--height", type=int, default=768, show_default=True)
@click.option("--samples", type=int, default=4, show_default=True, help="Cycles samples per pixel (denoised).")
@click.option("--point-radius", type=float, default=None,
              help="Sphere radius of each point (fraction of the shape's longest side; default 0.0035 at 100k "
                   "points, scaled with 1/sqrt(N)).")
@click.option("--threads", type=int, default=0, show_default=True, help="Render threads (0 = all cores).")
def render(input_path, out_png, views, cutaway, engine, width, height, samples, point_radius, threads):
    """Render INPUT to a PNG: clouds as small spheres, meshes shaded smooth, soft light, ground shadow."""
    import json

    from ..meshio import MeshError
    from ..render_blender import BlenderNotFound, render_views

    names = [v.strip() for v in views.split(",") if v.strip()]
    if cutaway and "cutaway" not in names:
        names.append("cutaway")
    bad = [v for v in names if v not in VIEWS]
    if bad or not names:
        raise click.BadParameter(f"unknown view(s) {bad}; choose from {', '.join(VIEWS)}", param_hint="--views")
    if width < 16 or height < 16 or samples < 1:
        raise click.BadParameter("width and height must be >= 16 pixels and samples >= 1")
    try:
        result = render_views(input_path, out_png, views=names, engine=engine, resolution=(width, height),
                              samples=samples, point_radius=point_radius, threads=threads)
    except (MeshError, BlenderNotFound, RuntimeError, ValueError) as exc:
        raise click.ClickException(str(exc)) from exc
    if result.get("fallback_reason"):
        click.echo(f"Blender failed, used matplotlib: {result['fallback_reason']}", err=True)
    click.echo(json.dumps(result, indent=2, default=str))
