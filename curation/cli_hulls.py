"""`fullformer-prep hulls`: completion training pairs -- store each cabin car's hull input in its cache entry."""
import click

from .cli_curate import interior_options
from .cli_prep import check_workers_option, scheduler_option


@click.command("hulls")
@click.option("--cache", "cache_dir", required=True, type=click.Path(exists=True, file_okay=False),
              help="cache written by `fullformer-prep sample-udf` (entries keep their source mesh path)")
@interior_options
@click.option("--overwrite", is_flag=True, help="recompute hulls already stored")
@click.option("--workers", default=1, show_default=True, type=int, callback=check_workers_option,
              help="Parallel joblib worker processes (-1: one per CPU core).")
@scheduler_option
def hulls_cmd(cache_dir, overwrite, workers, scheduler, **interior):
    """Add the optional `hull_voxels_packed` key (the hull = exterior faces, same frame and sampling) to every
    entry whose shape has interior faces; `fullformer encode` then writes hull tokens to TOKENS/hull/."""
    import logging

    from fullformer.geometry.interior import InteriorParams

    from .cluster import ClusterError
    from .prep import run_hulls

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        out = run_hulls(cache_dir, InteriorParams(**interior), overwrite=overwrite, workers=workers,
                        scheduler=scheduler)
    except ClusterError as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(f"{cache_dir}: {len(out['added'])} hulls added, {len(out['kept'])} kept, "
               f"{len(out['no_interior'])} shapes without interior (no pair), {len(out['failures'])} failures")
    for f in out["failures"]:
        click.echo(f"  {f['id']}: {f['error']}", err=True)
    if out["failures"]:
        raise SystemExit(1)
