"""`fullformer-curate filter|split|publish|verify` (placeholders until the curation issue lands)."""
import click


@click.command("filter")
def filter_cmd():
    """Score every model's interior_ratio (Blender or open3d) and select cars with interiors."""
    raise click.ClickException("not implemented yet")


@click.command("split")
def split_cmd():
    """Seeded 70/20/10 train/val/test split of the selected ids."""
    raise click.ClickException("not implemented yet")


@click.command("publish")
def publish_cmd():
    """Write data_manifests/NAME: manifest.json, split lists, DATASHEET.md."""
    raise click.ClickException("not implemented yet")


@click.command("verify")
def verify_cmd():
    """Check a ShapeNet copy against a published manifest (missing / changed files)."""
    raise click.ClickException("not implemented yet")
