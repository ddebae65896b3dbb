"""`fullformer-prep hulls`: completion training pairs -- store each cabin car's hull input in its cache entry."""
import click

from .cli_curate import interior_options


@click.command("hulls")
@click.option("--cache", "cache_dir", required=True, type=click.Path(exists=True, file_okay=False),
              help="cache written by `fullformer-prep sample-udf` (entries keep their source mesh path)")
@interior_options
@click.option("--overwrite", is_flag=True, help="recompute hulls already stored")
def hulls_cmd(cache_dir, overwrite, **interior):
    """Add the optional `hull_voxels_packed` key (the hull = exterior faces, same frame and sampling) to every
    entry whose shape has interior faces; `fullformer encode` then writes hull tokens to TOKENS/hull/."""
    import logging

    from fullformer.data.hulls import add_hull_inputs, interior_faces_fn
    from fullformer.geometry.interior import InteriorParams

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    out = add_hull_inputs(cache_dir, mask_fn=interior_faces_fn(InteriorParams(**interior)),
                          overwrite=overwrite)
    click.echo(f"{cache_dir}: {len(out['added'])} hulls added, {len(out['kept'])} kept, "
               f"{len(out['no_interior'])} shapes without interior (no pair), {len(out['failures'])} failures")
    for f in out["failures"]:
        click.echo(f"  {f['id']}: {f['error']}", err=True)
    if out["failures"]:
        raise SystemExit(1)
