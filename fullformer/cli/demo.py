"""`fullformer demo`: the whole pipeline on a built-in synthetic default."""
import click

from ..config import list_presets


@click.command()
@click.option("--out", "out_dir", default="runs/demo", show_default=True, type=click.Path(file_okay=False),
              help="Output folder (re-running resumes finished stages).")
@click.option("--minutes", type=float, default=None, help="Total training budget in minutes (VQUDF + transformer).")
@click.option("--config", "config", default="default", show_default=True,
              help=f"Demo preset name ({', '.join(list_presets('demo'))}) or a YAML file.")
@click.option("--set", "overrides", multiple=True, help="Override a config key, e.g. --set n_cars=30.")
def demo(out_dir, minutes, config, overrides):
    """Run synth -> curate -> prep -> train -> sample -> evaluate on CPU and write REPORT.md."""
    import logging

    from fullformer.demo import StageError, run_demo

    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s: %(message)s")
    for handler in logging.getLogger().handlers:  # the console shows stage lines + warnings; OUT/demo.log has it all
        handler.setLevel(logging.WARNING)
    try:
        run_demo(out_dir, config, minutes=minutes, overrides=list(overrides))
    except StageError as exc:
        raise click.ClickException(f"{exc} (outputs of earlier stages are kept in {out_dir}; re-run to resume)")
    except ValueError as exc:  # e.g. the folder was made with another config
        raise click.ClickException(str(exc))
