"""`fullformer demo` (placeholder until its issue lands)."""
import click


@click.command(name="demo")
def demo():
    """(not yet implemented)"""
    raise click.ClickException("not implemented yet")
