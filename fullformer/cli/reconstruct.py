"""`fullformer reconstruct` (placeholder until its issue lands)."""
import click


@click.command(name="reconstruct")
def reconstruct():
    """(not yet implemented)"""
    raise click.ClickException("not implemented yet")
