"""Options every `fullformer train ...` command shares, declared once."""
import click


def training_run_options(command):
    """--config, --out, --max-steps, --max-minutes, --resume, --set (keyword args config, out_dir, max_steps,
    max_minutes, resume, overrides)."""
    for option in reversed([
        click.option("--config", "config", default=None,
                     help="Preset name (cpu-small, paper) or YAML path; optional with --resume "
                          "(reuses RUN/config.yaml)."),
        click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Run folder to write."),
        click.option("--max-steps", type=click.IntRange(min=1), default=None, help="Stop after this many optimizer steps."),
        click.option("--max-minutes", type=click.FloatRange(min=0, min_open=True), default=None,
                     help="Stop (with a checkpoint) after this many minutes."),
        click.option("--resume", is_flag=True, help="Continue from RUN/checkpoints/last.pt."),
        click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
                     help="Override a config key (repeatable), e.g. train.lr=1e-4."),
    ]):
        command = option(command)
    return command
