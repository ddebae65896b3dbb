"""`fullformer`: train (vqudf, transformer, completion), encode, sample, complete, reconstruct, evaluate, render,
demo. Each subcommand lives in its own module here, only parses arguments, and calls one library function (heavy
imports happen inside the command)."""
from __future__ import annotations

import click

from ..cligroup import ToolkitGroup
from .complete import complete
from .demo import demo
from .encode import encode
from .evaluate import evaluate
from .reconstruct import reconstruct
from .render import render
from .sample import sample
from .train import train


@click.group(cls=ToolkitGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="fullformer")
def main():
    """FullFormer: generate 3D shapes with interiors (VQUDF + latent transformer).

    Data preparation lives in `fullformer-curate` (dataset curation) and `fullformer-prep` (UDF caches).
    """


for _cmd in (train, encode, sample, reconstruct, evaluate, demo, complete, render):
    main.add_command(_cmd)
