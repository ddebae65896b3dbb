"""`fullformer train vqudf` (placeholder until its issue lands)."""
import click


@click.command(name="vqudf")
def vqudf():
    """(not yet implemented)"""
    raise click.ClickException("not implemented yet")
