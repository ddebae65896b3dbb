"""`fullformer evaluate`: MMD / COV / 1-NNA (CD, optional EMD), JSD and interior metrics -> REPORT_DIR."""
import click

from ..metrics.evaluate import EvaluateConfig
from ..metrics.frames import FRAMES




@click.command(name="evaluate")
@click.option("--generated", "-g", required=True, type=click.Path(exists=True),
              help="Folder of generated clouds (.ply / .npz), a preprocessing cache, or one array file (N, P, 3) "
                   "(.npy / .npz / .h5, as PointFlow and DPM write their samples).")
@click.option("--reference", "-r", required=True, type=click.Path(exists=True),
              help="Folder of reference clouds (.ply / .npz), a preprocessing cache (uses surface_fps), or one "
                   "array file (N, P, 3).")
@click.option("--generated-key", default=None, help="npz array / HDF5 dataset in --generated (e.g. 02958343/test).")
@click.option("--reference-key", default=None, help="npz array / HDF5 dataset in --reference.")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="REPORT_DIR.")
@click.option("--frame", type=click.Choice(FRAMES), default=None,
              help="Normalisation applied to both sets (none = toolkit frame [-0.5, 0.5]; default none for "
                   "folders and caches; required when a set is an array file).")
@click.option("--points", "n_points", type=int, default=EvaluateConfig.n_points, show_default=True,
              help="Points per cloud (others are resampled, seeded).")
@click.option("--emd", is_flag=True,
              help="Also MMD/COV/1-NNA with EMD (Euclidean cost; exact on CPU, approximate Sinkhorn on CUDA; slow).")
@click.option("--seeds", type=int, default=EvaluateConfig.seeds,
              help="Mean ± std over K generated subsets of the reference size.")
@click.option("--split", default=EvaluateConfig.split, help="Cache split to use (train / val / test).")
@click.option("--device", default=EvaluateConfig.device, show_default=True, help="auto, cpu, cuda, cuda:1, ...")
@click.option("--no-interior", is_flag=True, help="Skip the interior split and interior metrics.")
@click.option("--cache-dir", type=click.Path(file_okay=False), default=None,
              help="Where reference-reference distance blocks are cached (default REPORT_DIR/../.metric_cache).")
@click.option("--seed", type=int, default=EvaluateConfig.seed, show_default=True,
              help="Seed for resampling and subsets.")
def evaluate(generated, reference, generated_key, reference_key, out_dir, frame, n_points, emd, seeds, split, device,
             no_interior, cache_dir, seed):
    """Score generated clouds against a reference set: MMD/COV/1-NNA (CD, EMD), JSD, interior metrics."""
    import logging

    from ..metrics.evaluate import evaluate as run_evaluate

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        result = run_evaluate(generated, reference, out_dir, frame=frame, n_points=n_points, emd=emd, seeds=seeds,
                              device=device, interior=not no_interior, split=split, cache_dir=cache_dir, seed=seed,
                              generated_key=generated_key, reference_key=reference_key)
    except ValueError as exc:
        raise click.ClickException(str(exc)) from exc
    m = result["metrics"]
    click.echo(f"MMD-CD {m['MMD-CD']:.6g}  COV-CD {m['COV-CD']:.4f}  1-NNA-CD {m['1-NNA-CD']:.4f}  "
               f"JSD {m['JSD']:.6g}  (frame {result['frame']}, raw values)")
    click.echo(f"wrote {out_dir}/metrics.json and {out_dir}/metrics.md")
