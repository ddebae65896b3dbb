"""Options that several commands share, declared once: training runs (`fullformer train ...`) and sampling
(`fullformer sample`, `fullformer complete`). Sampling defaults come from the library's
:class:`fullformer.sample_config.SampleConfig`."""
import click

from ..config import list_presets
from ..sample_config import SampleConfig

_S = SampleConfig  # the library's sampling defaults


def training_run_options(preset_dir: str):
    """Decorator: --config, --out, --max-steps, --max-minutes, --resume, --set (keyword args config, out_dir,
    max_steps, max_minutes, resume, overrides); --config's help lists the presets in ``configs/<preset_dir>/``."""
    return lambda command: _training_run_options(command, preset_dir)


def _training_run_options(command, preset_dir: str):
    for option in reversed([
        click.option("--config", "config", default=None,
                     help=f"Preset name ({', '.join(list_presets(preset_dir))}) or YAML path; optional with "
                          "--resume (reuses RUN/config.yaml)."),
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


def sampling_options(command):
    """--seed, --points, --temperature, --top-k, --top-p (keyword args seed, n_points, temperature, top_k, top_p)."""
    for option in reversed([
        click.option("--seed", default=_S.seed, show_default=True, type=int),
        click.option("--points", "n_points", default=_S.n_points, show_default=True, type=int,
                     help="dense cloud size"),
        click.option("--temperature", default=_S.temperature, show_default=True, type=float),
        click.option("--top-k", default=_S.top_k, type=int, help="keep the k most likely codes [default: all; 0: all]"),
        click.option("--top-p", default=_S.top_p, type=float,
                     help="nucleus filter: smallest set with probability >= p [default: none; 1: none]"),
    ]):
        command = option(command)
    return command


def output_options(command):
    """--extraction, --mesh, --mesh-resolution (keyword args extraction, mesh, mesh_resolution): how a decoded
    field becomes a cloud and, optionally, a mesh written as ``<name>.mesh.ply`` (+ ``.mesh.png``)."""
    for option in reversed([
        click.option("--extraction", type=click.Choice(["even", "resample", "ndf"]), default=_S.extraction,
                     show_default=True,
                     help="even: points spread evenly over the surface (every part its area's share); resample: "
                          "the earlier NDF-style procedure (kept for comparison); ndf: NDF's generation.py "
                          "procedure exactly."),
        click.option("--mesh", "mesh", type=click.Choice(["udf", "bpa", "poisson"]), default=_S.mesh,
                     help="Also write <name>.mesh.ply (+ .mesh.png): udf meshes the decoded field directly "
                          "(MeshUDF-style), bpa / poisson mesh the dense cloud."),
        click.option("--mesh-resolution", type=int, default=_S.mesh_resolution,
                     help="Grid nodes per axis for --mesh udf [default: 128 on CPU, 256 on GPU]."),
    ]):
        command = option(command)
    return command

