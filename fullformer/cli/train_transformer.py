"""`fullformer train transformer`: the latent GPT over a token set."""
import click


@click.command(name="transformer")
@click.option("--config", "config", default=None,
              help="preset name (paper, cpu-small) or YAML path; with --resume defaults to RUN/config.yaml")
@click.option("--tokens", "tokens_dir", required=True, type=click.Path(exists=True, file_okay=False),
              help="token set written by `fullformer encode`")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="run folder")
@click.option("--max-steps", type=int, default=None, help="override train.max_steps")
@click.option("--max-minutes", type=float, default=None, help="wall-clock budget (a checkpoint is written)")
@click.option("--resume", is_flag=True, help="continue RUN/checkpoints/last.pt")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help="config override, e.g. train.lr=1e-4")
def transformer(config, tokens_dir, out_dir, max_steps, max_minutes, resume, overrides):
    """Train the GPT on TOKENS into RUN (checkpoints, log.csv, curves.png, summary.json)."""
    import logging

    from ..config import ConfigError
    from ..data.tokens import TokenError
    from ..train.checkpoint import CheckpointError
    from ..train.transformer_task import train_transformer

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        summary = train_transformer(config, tokens_dir, out_dir, max_steps=max_steps, resume=resume,
                                    max_minutes=max_minutes, overrides=list(overrides))
    except (ConfigError, TokenError, CheckpointError) as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(f"{out_dir}: {summary['steps']} steps, train loss {summary['final_train_loss']}, "
               f"val loss {summary['final_val_loss']} ({summary['stopped']})")
