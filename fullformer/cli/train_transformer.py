"""`fullformer train transformer`: the latent GPT over a token set."""
import click

from .run_options import training_run_options


@click.command(name="transformer")
@click.option("--tokens", "tokens_dir", required=True, type=click.Path(exists=True, file_okay=False),
              help="Token set written by `fullformer encode`.")
@training_run_options("gpt")
def transformer(tokens_dir, config, out_dir, max_steps, max_minutes, resume, overrides):
    """Train the GPT on TOKENS into RUN (checkpoints, log.csv, curves.png, summary.json)."""
    import logging

    from ..config import ConfigError
    from ..data.tokens import TokenError
    from ..checkpoint import CheckpointError
    from ..train.transformer_task import train_transformer

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        summary = train_transformer(config, tokens_dir, out_dir, max_steps=max_steps, resume=resume,
                                    max_minutes=max_minutes, overrides=list(overrides))
    except (ConfigError, TokenError, CheckpointError) as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(f"{out_dir}: {summary['steps']} steps, train loss {summary['final_train_loss']}, "
               f"val loss {summary['final_val_loss']} ({summary['stopped']})")
