"""`fullformer train {vqudf,transformer}`."""
import click

from .train_transformer import transformer
from .train_vqudf import vqudf


@click.group()
def train():
    """Train the VQUDF autoencoder or the latent transformer."""


train.add_command(vqudf)
train.add_command(transformer)
