"""`fullformer-curate filter|split|publish|verify`: parse arguments, call one library function, print."""
import dataclasses
import json

import click

from fullformer.geometry.interior import InteriorParams

from .cli_prep import check_seed_option, check_workers_option, scheduler_option
from .filter import BACKENDS, FilterConfig

DEFAULTS = FilterConfig()


def interior_options(command):
    """One --option per field of the interior definition, default and help from InteriorParams."""
    for field in reversed(dataclasses.fields(InteriorParams)):
        command = click.option(f"--{field.name.replace('_', '-')}", field.name, type=type(field.default),
                               default=field.default, show_default=True,
                               help="Interior definition. " + InteriorParams.HELP[field.name])(command)
    return command


@click.command("filter")
@click.option("--shapenet-dir", default=None, type=click.Path(exists=True, file_okay=False),
              help="ShapeNetCore v2 style folder: DIR/<synset>/<id>/models/model_normalized.obj.")
@click.option("--input-dir", default=None, type=click.Path(exists=True, file_okay=False),
              help="Or any tree of mesh files (ids from relative paths; map in OUT/input_ids.json).")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False),
              help="Curation folder: scores.jsonl, selected.txt, curation.json (re-running resumes).")
@click.option("--synset", default=DEFAULTS.synset, show_default=True, help=f"Synset to score (cars: {DEFAULTS.synset}).")
@click.option("--backend", type=click.Choice(BACKENDS), default=DEFAULTS.backend, show_default=True)
@click.option("--points", "n_points", default=DEFAULTS.n_points, show_default=True, help="Surface samples per model.")
@click.option("--workers", default=DEFAULTS.workers, show_default=True, type=int, callback=check_workers_option,
              help="Parallel worker processes (-1: one per CPU core).")
@scheduler_option
@click.option("--min-interior-ratio", type=float, default=None,
              help=f"Keep models with interior_ratio >= R (default {DEFAULTS.min_interior_ratio} when no --target-count).")
@click.option("--target-count", type=int, default=None, help="Keep the N highest ratios (ties by id).")
@interior_options
@click.option("--seed", default=DEFAULTS.seed, show_default=True, type=int, callback=check_seed_option,
              help="Sampling seed.")
@click.option("--timeout", "timeout_s", default=DEFAULTS.timeout_s, show_default=True, help="Per-model timeout (s), Blender.")
@click.option("--rescore-errors", is_flag=True, help="Score models with error rows again.")
def filter_cmd(shapenet_dir, input_dir, out_dir, synset, backend, n_points, workers, scheduler, min_interior_ratio,
               target_count, seed, timeout_s, rescore_errors, **interior):
    """Score every model's interior_ratio (Blender or open3d) and select cars with interiors."""
    import logging

    from .cluster import ClusterError
    from .filter import run_filter

    if min_interior_ratio is not None and target_count is not None:
        raise click.UsageError("use --min-interior-ratio or --target-count, not both")
    if (shapenet_dir is None) == (input_dir is None):
        raise click.UsageError("give exactly one of --shapenet-dir and --input-dir")
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        summary = run_filter(shapenet_dir, out_dir, synset=synset, backend=backend, n_points=n_points,
                             workers=workers, min_interior_ratio=min_interior_ratio, target_count=target_count,
                             interior=InteriorParams(**interior), seed=seed,
                             timeout_s=timeout_s, rescore_errors=rescore_errors, input_dir=input_dir,
                             scheduler=scheduler)
    except (ValueError, FileNotFoundError, RuntimeError, ClusterError) as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(json.dumps(summary, indent=2))
    if summary["n_lost"]:
        click.echo(f"{summary['n_lost']} models were lost with their workers (no score row): re-run the same "
                   "command to score them", err=True)


@click.command("split")
@click.option("--selected", "selected_txt", required=True, type=click.Path(exists=True, dir_okay=False),
              help="selected.txt from `filter`.")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Where train/val/test.txt go.")
@click.option("--seed", default=0, show_default=True, type=int, callback=check_seed_option, help="Shuffle seed.")
def split_cmd(selected_txt, out_dir, seed):
    """Seeded 70/20/10 train/val/test split of the selected ids."""
    from .split import run_split

    summary = run_split(selected_txt, out_dir, seed)
    click.echo(f"train {summary['train']} / val {summary['val']} / test {summary['test']} (seed {seed}) -> {out_dir}")
    for warning in summary["warnings"]:  # an empty split: evaluate / validation will miss it later
        click.echo(f"WARNING {warning}", err=True)


@click.command("publish")
@click.option("--curation", "curation_dir", required=True, type=click.Path(exists=True, file_okay=False),
              help="Curation folder (filter + split outputs).")
@click.option("--shapenet-dir", required=True, type=click.Path(exists=True, file_okay=False))
@click.option("--name", required=True, help="Dataset name: the folder under --root.")
@click.option("--root", "manifests_root", default="data_manifests", show_default=True, type=click.Path(file_okay=False))
def publish_cmd(curation_dir, shapenet_dir, name, manifests_root):
    """Write data_manifests/NAME: manifest.json, split lists, DATASHEET.md."""
    from .manifest import publish

    try:
        path = publish(curation_dir, shapenet_dir, name, manifests_root=manifests_root)
    except (ValueError, FileNotFoundError) as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(f"published {path}")


@click.command("verify")
@click.option("--manifest", "manifest_path", required=True, type=click.Path(exists=True),
              help="manifest.json (or its folder).")
@click.option("--shapenet-dir", required=True, type=click.Path(exists=True, file_okay=False))
@click.option("--strict", is_flag=True, help="Model folders the manifest does not list are an error, not a warning.")
def verify_cmd(manifest_path, shapenet_dir, strict):
    """Check a ShapeNet copy against a published manifest (missing / changed / unlisted files)."""
    from .manifest import ManifestError, verify

    try:
        report = verify(manifest_path, shapenet_dir, strict=strict)
    except ManifestError as exc:
        raise click.ClickException(str(exc)) from exc
    for item in report["missing"]:
        click.echo(f"MISSING {item['id']}: {item['path']}")
    for item in report["changed"]:
        click.echo(f"CHANGED {item['id']}: {item['path']} (sha256 {item['actual'][:12]}..., "
                   f"expected {item['expected'][:12]}...)")
    for problem in report["split_lists"]:
        click.echo(f"SPLIT {problem}")
    for item in report["extra"]:  # warning unless --strict
        click.echo(f"{'EXTRA' if strict else 'WARNING extra'} {item['id']}: {item['path']} (not in the manifest)")
    click.echo(f"{report['n_verified']}/{report['n_models']} models verified"
               + (f", {len(report['extra'])} unlisted model(s) under the synset" if report["extra"] else "")
               + ('' if report['ok'] else ' -- DIFFERENCES FOUND'))
    if not report["ok"]:
        raise SystemExit(1)
