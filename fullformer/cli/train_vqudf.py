"""`fullformer train vqudf`: train the VQUDF autoencoder on a preprocessing cache."""
import click

from .run_options import training_run_options


@click.command(name="vqudf")
@click.option("--cache", "cache", required=True, type=click.Path(file_okay=False), help="UDF cache folder.")
@training_run_options("vqudf")
def vqudf(cache, config, out_dir, max_steps, max_minutes, resume, overrides):
    """Train VQUDF (IF-Net encoder + codebook + UDF decoder); writes checkpoints, log.csv, curves.png."""
    import json
    import logging

    from ..config import ConfigError
    from ..data.cache import CacheError
    from ..checkpoint import CheckpointError
    from ..train.vqudf_task import train_vqudf

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if config is None and not resume:
        raise click.UsageError("--config is required unless --resume")
    try:
        summary = train_vqudf(config, cache, out_dir, max_steps=max_steps, resume=resume, max_minutes=max_minutes,
                              overrides=list(overrides))
    except (ConfigError, CacheError, CheckpointError) as exc:
        raise click.ClickException(str(exc)) from exc
    summary.pop("config", None)
    click.echo(json.dumps(summary, indent=2, default=str))
