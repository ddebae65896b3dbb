"""`fullformer-curate` (synth, filter, split, publish, verify) and `fullformer-prep` (sample-udf).

Commands only parse arguments and call library functions; heavy imports happen inside the commands.
"""
from __future__ import annotations

import click

from fullformer.cligroup import ToolkitGroup

from .cli_curate import filter_cmd, publish_cmd, split_cmd, verify_cmd
from .cli_hulls import hulls_cmd
from .cli_prep import check_seed_option, export_cmd, sample_udf_cmd


@click.group(cls=ToolkitGroup, context_settings={"help_option_names": ["-h", "--help"]})
def curate():
    """Build and verify datasets: synthetic ShapeNet-style sets, the Full Cars interior filter and split."""


@curate.command("synth")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Output folder (ShapeNet v2 layout).")
@click.option("--cars", default=20, show_default=True, type=click.IntRange(min=0),
              help="Number of cars (synset 02958343).")
@click.option("--planes", default=0, show_default=True, type=click.IntRange(min=0),
              help="Number of airplanes (synset 02691156).")
@click.option("--chairs", default=0, show_default=True, type=click.IntRange(min=0),
              help="Number of chairs (synset 03001627).")
@click.option("--seed", default=0, show_default=True, type=int, callback=check_seed_option,
              help="Random seed (same seed, same bytes).")
def synth_cmd(out_dir, cars, planes, chairs, seed):
    """Write a procedural ShapeNet-style set with known interiors (+ synth_labels.csv)."""
    from fullformer.synth import write_synthetic_shapenet

    summary = write_synthetic_shapenet(out_dir, n_cars=cars, n_planes=planes, n_chairs=chairs, seed=seed)
    click.echo(f"wrote {summary['cars']} cars, {summary['planes']} planes, {summary['chairs']} chairs to "
               f"{out_dir} in {summary['seconds']:.1f} s; labels: {summary['labels_csv']}")


for _cmd in (filter_cmd, split_cmd, publish_cmd, verify_cmd):
    curate.add_command(_cmd)


@click.group(cls=ToolkitGroup, context_settings={"help_option_names": ["-h", "--help"]})
def prep():
    """Preprocess meshes into UDF training caches (.npz per model)."""


prep.add_command(sample_udf_cmd)
prep.add_command(export_cmd)
prep.add_command(hulls_cmd)
