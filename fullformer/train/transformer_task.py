"""The latent-transformer task on the shared training loop (:mod:`fullformer.train.loop`).

Data: the ``train`` / ``val`` splits of a token set (:mod:`fullformer.data.tokens`); each item is one shape's
(K^3,) code sequence. Loss: next-token cross-entropy over ``[START] codes -> codes [END]`` (nats per token),
with the optional input corruption of :func:`fullformer.models.gpt.make_inputs` in training only.

Checks before anything is written: the token set loads and validates, the GPT config takes its vocabulary
(codebook size), grid size and context length from it (:func:`fullformer.runs.fill_from_tokens`; a value the
config states anyway must agree), and -- where the VQUDF checkpoint recorded in the token set still exists --
that checkpoint is unchanged (else the token set is stale). The token set's VQUDF sha256 is stored in the
checkpoint's ``task_state`` so ``fullformer sample`` can refuse a VQUDF that does not match.
"""
from __future__ import annotations

import logging

import torch
from torch.utils.data import Dataset

from ..config import check_run_budget
from ..data.tokens import TokenError, TokenSet, check_recorded_checkpoint, load_tokens
from ..models.gpt import CHECKPOINT_KIND, GPT, sequence_loss
from ..runs import GPTConfig, fill_from_tokens
from .loop import run_training
from .token_task import TokenTask, resolve_token_config

logger = logging.getLogger(__name__)


class TokenDataset(Dataset):
    """Items: {"codes": (K^3,) long} of one split."""

    def __init__(self, ts: TokenSet):
        self.codes = torch.as_tensor(ts.sequences, dtype=torch.long)

    def __len__(self) -> int:
        return self.codes.shape[0]

    def __getitem__(self, i):
        return {"codes": self.codes[i]}


class TransformerTask(TokenTask):
    kind = CHECKPOINT_KIND

    def build_model(self):
        model = GPT(self.cfg.model)
        logger.info("GPT: %.2fM parameters, vocab %d, context %d", model.num_parameters() / 1e6,
                    self.cfg.model.vocab_size, self.cfg.model.block_size)
        return model

    def sequence_loss(self, model, batch, keep: float):
        return sequence_loss(model, batch["codes"], keep=keep, cfg=self.cfg.model)


def check_vocabulary(cfg: GPTConfig, ts: TokenSet, config_name: str = "config") -> None:
    """Raise TokenError when the token set's codebook size or grid size differ from the GPT config's."""
    m = cfg.model
    if ts.codebook_size != m.codebook_size:
        raise TokenError(f"{ts.path}: vocabulary mismatch: token set has codebook_size {ts.codebook_size}, "
                         f"{config_name} has model.codebook_size {m.codebook_size} "
                         "(leave model.codebook_size out of the config: the token set declares it)")
    if ts.grid_size != m.grid_size:
        raise TokenError(f"{ts.path}: grid mismatch: token set has K={ts.grid_size} ({ts.sequence_length} tokens), "
                         f"{config_name} has model.grid_size {m.grid_size} (leave model.grid_size and model.block_size "
                         "out of the config: the token set declares them)")


def train_transformer(config, tokens_dir, out_dir, max_steps=None, resume=False, max_minutes=None,
                      overrides=None) -> dict:
    """Train the latent transformer on ``tokens_dir`` into the run folder ``out_dir``; returns the loop summary.

    config: a preset name ("paper", "cpu-small"), a YAML path, a dict, a GPTConfig, or None when resuming
    (then ``RUN/config.yaml``). overrides: ["a.b=v", ...]. The token set is validated (readable, vocabulary
    and K match the config, not stale) before anything is written.
    """
    cfg, name = resolve_token_config(GPTConfig, config, out_dir, resume, overrides)
    cfg.train.check_device()
    check_run_budget(max_steps, max_minutes)
    tokens = load_tokens(tokens_dir, splits=("train", "val"))
    # codebook size, K and the context length are declared once, by the token set (its VQUDF checkpoint)
    cfg = fill_from_tokens(cfg, tokens["train"].codebook_size, tokens["train"].grid_size,
                           f"the token set {tokens['train'].path}")
    for ts in tokens.values():
        check_vocabulary(cfg, ts, name)
    check_recorded_checkpoint(tokens["train"])
    if len(tokens["train"]) == 0:
        raise TokenError(f"{tokens['train'].path}: the train split holds no sequences")
    task = TransformerTask(cfg, tokens, {s: TokenDataset(ts) for s, ts in tokens.items()}, tokens_dir)
    summary = run_training(task, cfg.train, out_dir, max_steps=max_steps, resume=resume, max_minutes=max_minutes)
    summary["tokens_dir"] = str(tokens_dir)
    summary["vqudf_sha256"] = tokens["train"].vqudf_sha256
    summary["parameters"] = task.model.num_parameters()
    return summary
