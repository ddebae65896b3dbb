"""`fullformer train completion`: the hull-conditioned transformer over (hull, full shape) token pairs."""
import click

from .run_options import training_run_options


@click.command(name="completion")
@click.option("--vqudf", "vqudf_run", required=True, type=click.Path(exists=True),
              help="VQUDF run folder or .pt that made TOKENS (checked).")
@click.option("--tokens", "tokens_dir", required=True, type=click.Path(exists=True, file_okay=False),
              help="Token set written by `fullformer encode` from a cache with hull inputs (TOKENS/hull/).")
@training_run_options("completion")
def completion(vqudf_run, tokens_dir, config, out_dir, max_steps, max_minutes, resume, overrides):
    """Train the completion transformer on the (hull, shape) pairs of TOKENS into RUN."""
    import logging

    from ..config import ConfigError
    from ..data.tokens import TokenError
    from ..checkpoint import CheckpointError
    from ..train.completion_task import train_completion

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        summary = train_completion(config, tokens_dir, out_dir, max_steps=max_steps, resume=resume,
                                   max_minutes=max_minutes, overrides=list(overrides), vqudf_run=vqudf_run)
    except (ConfigError, TokenError, CheckpointError, ValueError) as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(f"{out_dir}: {summary['steps']} steps on {summary['n_train_pairs']} pairs, train loss "
               f"{summary['final_train_loss']}, val loss {summary['final_val_loss']} ({summary['stopped']})")
