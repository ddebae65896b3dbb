"""`fullformer train vqudf`: train the VQUDF autoencoder on a preprocessing cache."""
import click


@click.command(name="vqudf")
@click.option("--config", "config", default=None,
              help="Preset name (cpu-small, paper) or YAML path. Optional with --resume (reuses RUN/config.yaml).")
@click.option("--cache", "cache", required=True, type=click.Path(file_okay=False), help="UDF cache folder.")
@click.option("--out", "out", required=True, type=click.Path(file_okay=False), help="Run folder to write.")
@click.option("--max-steps", type=int, default=None, help="Stop after this many optimizer steps.")
@click.option("--max-minutes", type=float, default=None, help="Stop (with a checkpoint) after this many minutes.")
@click.option("--resume", is_flag=True, help="Continue from RUN/checkpoints/last.pt.")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help="Override a config key (repeatable).")
def vqudf(config, cache, out, max_steps, max_minutes, resume, overrides):
    """Train VQUDF (IF-Net encoder + codebook + UDF decoder); writes checkpoints, log.csv, curves.png."""
    import json
    import logging

    from ..config import ConfigError
    from ..data.cache import CacheError
    from ..train.checkpoint import CheckpointError
    from ..train.vqudf_task import train_vqudf

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if config is None and not resume:
        raise click.UsageError("--config is required unless --resume")
    try:
        summary = train_vqudf(config, cache, out, max_steps=max_steps, resume=resume, max_minutes=max_minutes,
                              overrides=list(overrides))
    except (ConfigError, CacheError, CheckpointError) as exc:
        raise click.ClickException(str(exc)) from exc
    summary.pop("config", None)
    click.echo(json.dumps(summary, indent=2, default=str))
