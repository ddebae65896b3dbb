"""`fullformer evaluate` (placeholder until its issue lands)."""
import click


@click.command(name="evaluate")
def evaluate():
    """(not yet implemented)"""
    raise click.ClickException("not implemented yet")
