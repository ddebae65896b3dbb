"""`fullformer-curate filter|split|publish|verify`: parse arguments, call one library function, print."""
import json

import click

from .cli_prep import check_workers_option


@click.command("filter")
@click.option("--shapenet-dir", default=None, type=click.Path(exists=True, file_okay=False),
              help="ShapeNetCore v2 style folder: DIR/<synset>/<id>/models/model_normalized.obj.")
@click.option("--input-dir", default=None, type=click.Path(exists=True, file_okay=False),
              help="Or any tree of mesh files (ids from relative paths; map in OUT/input_ids.json).")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False),
              help="Curation folder: scores.jsonl, selected.txt, curation.json (re-running resumes).")
@click.option("--synset", default="02958343", show_default=True, help="Synset to score (cars: 02958343).")
@click.option("--backend", type=click.Choice(["blender", "open3d"]), default="blender", show_default=True)
@click.option("--points", "n_points", default=10000, show_default=True, help="Surface samples per model.")
@click.option("--workers", default=1, show_default=True, type=int, callback=check_workers_option,
              help="Parallel worker processes (-1: one per CPU core).")
@click.option("--min-interior-ratio", type=float, default=None,
              help="Keep models with interior_ratio >= R (default 0.03 when no --target-count).")
@click.option("--target-count", type=int, default=None, help="Keep the N highest ratios (ties by id).")
@click.option("--resolution", default=256, show_default=True,
              help="Interior definition: voxels along the bbox's longest side.")
@click.option("--closing-radius", default=0.02, show_default=True,
              help="Ball radius (fraction of the bbox diagonal): openings narrower than twice it stay closed.")
@click.option("--pocket-depth", default=0.03, show_default=True,
              help="Shallow pockets beyond the ball's reach (fraction of the diagonal) count as outside.")
@click.option("--min-cavity-radius", default=0.03, show_default=True,
              help="An enclosed cavity counts when a ball this large (fraction of the diagonal) fits in it.")
@click.option("--margin", default=1.75, show_default=True, help="Touch tolerance in voxels.")
@click.option("--seed", default=0, show_default=True, help="Sampling seed.")
@click.option("--timeout", "timeout_s", default=120.0, show_default=True, help="Per-model timeout (s), Blender.")
@click.option("--rescore-errors", is_flag=True, help="Score models with error rows again.")
def filter_cmd(shapenet_dir, input_dir, out_dir, synset, backend, n_points, workers, min_interior_ratio, target_count,
               resolution, closing_radius, pocket_depth, min_cavity_radius, margin, seed, timeout_s, rescore_errors):
    """Score every model's interior_ratio (Blender or open3d) and select cars with interiors."""
    import logging

    from fullformer.geometry.interior import InteriorParams

    from .filter import run_filter

    if min_interior_ratio is not None and target_count is not None:
        raise click.UsageError("use --min-interior-ratio or --target-count, not both")
    if (shapenet_dir is None) == (input_dir is None):
        raise click.UsageError("give exactly one of --shapenet-dir and --input-dir")
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        summary = run_filter(shapenet_dir, out_dir, synset=synset, backend=backend, n_points=n_points,
                             workers=workers, min_interior_ratio=min_interior_ratio, target_count=target_count,
                             interior=InteriorParams(resolution=resolution, closing_radius=closing_radius,
                                                     pocket_depth=pocket_depth, min_cavity_radius=min_cavity_radius,
                                                     margin=margin), seed=seed,
                             timeout_s=timeout_s, rescore_errors=rescore_errors, input_dir=input_dir)
    except (ValueError, FileNotFoundError, RuntimeError) as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(json.dumps(summary, indent=2))


@click.command("split")
@click.option("--selected", "selected_txt", required=True, type=click.Path(exists=True, dir_okay=False),
              help="selected.txt from `filter`.")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Where train/val/test.txt go.")
@click.option("--seed", default=0, show_default=True, help="Shuffle seed.")
def split_cmd(selected_txt, out_dir, seed):
    """Seeded 70/20/10 train/val/test split of the selected ids."""
    from .split import run_split

    summary = run_split(selected_txt, out_dir, seed)
    click.echo(f"train {summary['train']} / val {summary['val']} / test {summary['test']} (seed {seed}) -> {out_dir}")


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
