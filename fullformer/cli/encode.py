"""`fullformer encode` (placeholder until its issue lands)."""
import click


@click.command(name="encode")
def encode():
    """(not yet implemented)"""
    raise click.ClickException("not implemented yet")
