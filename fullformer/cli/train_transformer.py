"""`fullformer train transformer` (placeholder until its issue lands)."""
import click


@click.command(name="transformer")
def transformer():
    """(not yet implemented)"""
    raise click.ClickException("not implemented yet")
