"""`fullformer encode`: the frozen VQUDF turns every cached shape into its token sequence."""
import click


@click.command(name="encode")
@click.option("--vqudf", "vqudf_run", required=True, type=click.Path(exists=True), help="VQUDF run folder or .pt")
@click.option("--cache", "cache_dir", required=True, type=click.Path(exists=True, file_okay=False),
              help="preprocessing cache (CACHE/<id>.npz + splits.json)")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="token set folder")
@click.option("--device", default="auto", show_default=True)
@click.option("--batch-size", default=8, show_default=True, type=int)
def encode(vqudf_run, cache_dir, out_dir, device, batch_size):
    """Encode every cached shape into VQUDF token sequences (TOKENS/<split>.npz, tied to the checkpoint)."""
    import logging

    from ..data.tokens import TokenError
    from ..encode import encode_cache
    from ..checkpoint import CheckpointError

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        summary = encode_cache(vqudf_run, cache_dir, out_dir, device=device, batch_size=batch_size)
    except (TokenError, CheckpointError, ValueError) as exc:  # ValueError: a bad --batch-size, a torn file
        raise click.ClickException(str(exc)) from exc
    splits = ", ".join(f"{k} {v['n']}" for k, v in summary["splits"].items())
    click.echo(f"{out_dir}: {splits} sequences of {summary['grid_size'] ** 3} tokens "
               f"(codebook {summary['codebook_size']}, {len(summary['failures'])} failures)")
