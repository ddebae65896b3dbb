"""`fullformer-prep sample-udf`: parse arguments, call :func:`curation.prep.run_sample_udf`, print the summary."""
import click

PRESETS = ("full_cars", "shapenet_cars", "planes", "chairs", "cpu_small")


@click.command("sample-udf")
@click.option("--shapenet-dir", required=True, type=click.Path(exists=True, file_okay=False),
              help="ShapeNetCore v2 style folder: DIR/<synset>/<id>/models/model_normalized.obj.")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Cache folder (CACHE/<id>.npz).")
@click.option("--manifest", type=click.Path(exists=True), default=None,
              help="Published manifest.json (or its folder); without it every model of the synset is processed.")
@click.option("--split", type=click.Choice(["train", "val", "test", "all"]), default="all", show_default=True,
              help="Which manifest split to process.")
@click.option("--preset", default="full_cars", show_default=True,
              help=f"Preprocessing preset ({', '.join(PRESETS)}) or a YAML file.")
@click.option("--synset", default=None, help="ShapeNet synset to process (default: the preset's / manifest's).")
@click.option("--workers", default=1, show_default=True, type=int, help="Parallel joblib worker processes.")
@click.option("--seed", default=0, show_default=True, type=int, help="Sampling seed (same seed, same entries).")
@click.option("--points-per-sigma", default=None, type=int,
              help="Override the preset's boundary query points per sigma (entries become a new preset tag).")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Override any preset field, e.g. --set n_surface_points=50000 (repeatable).")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
def sample_udf_cmd(shapenet_dir, out_dir, manifest, split, preset, synset, workers, seed, points_per_sigma,
                   overrides, no_progress):
    """Sample surface points, voxel input and exact UDF queries per model into CACHE/<id>.npz.

    Valid entries are skipped, stale ones redone; failures go to CACHE/errors.jsonl and the batch goes on.
    """
    import logging

    from fullformer.config import ConfigError

    from .prep import format_summary, run_sample_udf

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    overrides = list(overrides)
    if points_per_sigma is not None:
        overrides.append(f"n_boundary_per_sigma={points_per_sigma}")
    try:
        summary = run_sample_udf(shapenet_dir, out_dir, preset=preset, manifest=manifest, split=split,
                                 workers=workers, seed=seed, progress=not no_progress, overrides=overrides,
                                 synset=synset)
    except (ConfigError, FileNotFoundError, ValueError) as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(format_summary(summary))
