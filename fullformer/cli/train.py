"""`fullformer train {vqudf,transformer,completion}`."""
import click

from .train_completion import completion
from .train_transformer import transformer
from .train_vqudf import vqudf


@click.group()
def train():
    """Train the VQUDF autoencoder, the latent transformer or the completion transformer."""


train.add_command(vqudf)
train.add_command(transformer)
train.add_command(completion)
