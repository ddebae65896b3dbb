"""`fullformer-prep sample-udf` (placeholder until the preprocessing issue lands)."""
import click


@click.command("sample-udf")
def sample_udf_cmd():
    """Sample surface points, voxel input and exact UDF queries per model into CACHE/<id>.npz."""
    raise click.ClickException("not implemented yet")
