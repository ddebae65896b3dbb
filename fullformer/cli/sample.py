"""`fullformer sample` (placeholder until its issue lands)."""
import click


@click.command(name="sample")
def sample():
    """(not yet implemented)"""
    raise click.ClickException("not implemented yet")
