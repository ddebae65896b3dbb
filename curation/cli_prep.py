"""`fullformer-prep sample-udf`: parse arguments, call :func:`curation.prep.run_sample_udf`, print the summary."""
import click

from fullformer.config import list_presets
from fullformer.limits import check_seed, check_workers

from .cluster import SCHEDULER_HELP, parse_scheduler

PRESETS = tuple(list_presets("prep"))
DEFAULT_PRESET = "full-cars"  # the paper's Full Cars preprocessing


def limit_callback(check):
    """A click callback running ``check(value, option)`` (a :mod:`fullformer.limits` check): a bad value is a
    usage error naming the option, the value and the limit, before any work."""
    def callback(ctx, param, value):
        if value is None:
            return None
        try:
            return check(value, param.opts[0])
        except ValueError as exc:
            raise click.BadParameter(str(exc), ctx=ctx, param=param) from None
    return callback


# --workers: 1 .. 4 x the cores, or -1 for one per core; --seed: [0, 2^32)
check_workers_option = limit_callback(check_workers)
check_seed_option = limit_callback(check_seed)


def check_scheduler_option(ctx, param, value):
    """click callback for every ``--scheduler``: local:N or a Dask address (a usage error otherwise)."""
    try:
        parse_scheduler(value)
    except ValueError as exc:
        raise click.BadParameter(str(exc), ctx=ctx, param=param) from None
    return value


def scheduler_option(command):
    """``--scheduler`` (keyword arg ``scheduler``), the same on every batch command."""
    return click.option("--scheduler", default=None, metavar="local:N|tcp://HOST:PORT",
                        callback=check_scheduler_option, help=SCHEDULER_HELP)(command)


@click.command("sample-udf")
@click.option("--shapenet-dir", default=None, type=click.Path(exists=True, file_okay=False),
              help="ShapeNetCore v2 style folder: DIR/<synset>/<id>/models/model_normalized.obj.")
@click.option("--input-dir", default=None, type=click.Path(exists=True, file_okay=False),
              help="Or any tree of mesh files (ids from relative paths; map in OUT/input_ids.json).")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Cache folder (CACHE/<id>.npz).")
@click.option("--manifest", type=click.Path(exists=True), default=None,
              help="Published manifest.json (or its folder); without it every model of the synset is processed.")
@click.option("--split", type=click.Choice(["train", "val", "test", "all"]), default="all", show_default=True,
              help="Which manifest split to process.")
@click.option("--preset", default=DEFAULT_PRESET, show_default=True,
              help=f"Preprocessing preset ({', '.join(PRESETS)}) or a YAML file.")
@click.option("--synset", default=None, help="ShapeNet synset to process (default: the preset's / manifest's).")
@click.option("--workers", default=1, show_default=True, type=int, callback=check_workers_option,
              help="Parallel joblib worker processes (-1: one per CPU core).")
@scheduler_option
@click.option("--seed", default=0, show_default=True, type=int, callback=check_seed_option,
              help="Sampling seed (same seed, same entries).")
@click.option("--allow-changed", is_flag=True,
              help="With --manifest: process models whose file no longer matches the manifest's sha256 "
                   "(default: refuse them, with a row in errors.jsonl).")
@click.option("--points-per-sigma", default=None, type=int,
              help="Override the preset's boundary query points per sigma (entries become a new preset tag).")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Override any preset field, e.g. --set n_surface_points=50000 (repeatable).")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
def sample_udf_cmd(shapenet_dir, input_dir, out_dir, manifest, split, preset, synset, workers, scheduler, seed,
                   allow_changed, points_per_sigma, overrides, no_progress):
    """Sample surface points, voxel input and exact UDF queries per model into CACHE/<id>.npz.

    Valid entries are skipped, stale ones redone; failures go to CACHE/errors.jsonl and the batch goes on.
    """
    import logging

    from fullformer.config import ConfigError

    from .cluster import ClusterError
    from .prep import format_summary, run_sample_udf

    if (shapenet_dir is None) == (input_dir is None):
        raise click.UsageError("give exactly one of --shapenet-dir and --input-dir")
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    overrides = list(overrides)
    if points_per_sigma is not None:
        overrides.append(f"n_boundary_per_sigma={points_per_sigma}")
    try:
        summary = run_sample_udf(shapenet_dir, out_dir, preset=preset, manifest=manifest, split=split,
                                 workers=workers, seed=seed, progress=not no_progress, overrides=overrides,
                                 synset=synset, input_dir=input_dir, allow_changed=allow_changed,
                                 scheduler=scheduler)
    except (ConfigError, FileNotFoundError, ValueError, ClusterError) as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(format_summary(summary))


@click.command("export")
@click.option("--cache", "cache_dir", required=True, type=click.Path(exists=True, file_okay=False),
              help="Preprocessing cache (CACHE/<id>.npz + splits.json).")
@click.option("--format", "fmt", required=True, type=click.Choice(["pointflow", "dpm"]),
              help="pointflow: <synset>/<split>/<id>.npy (15000, 3); dpm: shapenet.hdf5 [synset][split] (B, 2048, 3).")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Output folder.")
@click.option("--points", "n_points", type=int, default=None, help="Points per shape (default 15000 / 2048).")
@click.option("--seed", default=0, show_default=True, type=int, help="Subsampling seed.")
def export_cmd(cache_dir, fmt, out_dir, n_points, seed):
    """Write the cache's shapes (toolkit frame) in the layouts PointFlow / DPM's ShapeNet loaders read."""
    import json

    from fullformer.data.cache import CacheError

    from .export import export_cache

    try:
        summary = export_cache(cache_dir, fmt, out_dir, seed=seed, n_points=n_points)
    except (CacheError, ValueError) as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(json.dumps({k: v for k, v in summary.items() if k != "ids"}, indent=2))
    click.echo(f"normalisation note: {out_dir}/NORMALISATION.md")
