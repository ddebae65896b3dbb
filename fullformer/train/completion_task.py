"""The completion task on the shared training loop (:mod:`fullformer.train.loop`).

Data: pairs of one split -- the full shape's (K^3,) codes from ``TOKENS/<split>.npz`` and its hull's codes
from ``TOKENS/hull/<split>.npz`` (:mod:`fullformer.data.hulls`), matched by model id; shapes without a hull
(no interior) are not pairs. Loss: next-token cross-entropy of the full shape's ``[START] codes -> codes
[END]`` given the whole hull (:func:`fullformer.models.completion.completion_loss`), with the GPT's optional
input corruption in training only.

Checks before anything is written: both token sets load, come from the same VQUDF checkpoint (else the
pairs mix codebooks), fit the config's vocabulary and K, are not stale, and the train split holds pairs.
"""
from __future__ import annotations

import logging

import torch
from torch.utils.data import Dataset

from ..data.hulls import hull_tokens_dir
from ..checkpoint import checkpoint_sha256, resolve_checkpoint
from ..data.tokens import TokenError, TokenSet, check_fresh, check_recorded_checkpoint, load_tokens
from ..models.completion import CHECKPOINT_KIND, CompletionTransformer, completion_loss
from ..runs import CompletionConfig, fill_from_tokens
from .loop import run_training
from .token_task import TokenTask, resolve_token_config

logger = logging.getLogger(__name__)


class PairDataset(Dataset):
    """Items: {"codes": (K^3,) long full-shape codes, "hull": (K^3,) long hull codes} of one split."""

    def __init__(self, full: TokenSet, hull: TokenSet):
        row = {mid: i for i, mid in enumerate(full.ids)}
        self.ids = [mid for mid in hull.ids if mid in row]
        missing = len(hull.ids) - len(self.ids)
        if missing:
            logger.warning("%s: %d hulls have no full-shape tokens in %s (left out)", hull.path, missing, full.path)
        self.codes = torch.as_tensor(full.sequences[[row[m] for m in self.ids]], dtype=torch.long).reshape(
            len(self.ids), full.sequence_length)
        hrow = {mid: i for i, mid in enumerate(hull.ids)}
        self.hull = torch.as_tensor(hull.sequences[[hrow[m] for m in self.ids]], dtype=torch.long).reshape(
            len(self.ids), hull.sequence_length)

    def __len__(self) -> int:
        return len(self.ids)

    def __getitem__(self, i):
        return {"codes": self.codes[i], "hull": self.hull[i]}


def load_pairs(tokens_dir, splits=("train", "val")) -> dict[str, PairDataset]:
    """Split -> :class:`PairDataset`; raises TokenError (naming the file) when the two token sets disagree."""
    full = load_tokens(tokens_dir, splits=splits)
    hdir = hull_tokens_dir(tokens_dir)
    if not hdir.is_dir():
        raise TokenError(f"{hdir}: no hull tokens (the cache has no hull inputs: run add_hull_inputs / "
                         f"`fullformer-prep` with hulls, then `fullformer encode` again)")
    hull = load_tokens(hdir, splits=splits)
    for s in splits:
        if (hull[s].vqudf_sha256, hull[s].codebook_size, hull[s].grid_size) != (
                full[s].vqudf_sha256, full[s].codebook_size, full[s].grid_size):
            raise TokenError(f"{hull[s].path}: hull tokens were encoded with another VQUDF than {full[s].path}")
    return {s: PairDataset(full[s], hull[s]) for s in splits}, full


class CompletionTask(TokenTask):
    kind = CHECKPOINT_KIND

    def build_model(self):
        model = CompletionTransformer(self.cfg.model)
        logger.info("completion transformer: %.2fM parameters, %d pairs (train)", model.num_parameters() / 1e6,
                    len(self.datasets["train"]))
        return model

    def sequence_loss(self, model, batch, keep: float):
        return completion_loss(model, batch["codes"], batch["hull"], self.cfg.model, keep=keep)


def train_completion(config, tokens_dir, out_dir, max_steps=None, resume=False, max_minutes=None,
                     overrides=None, vqudf_run=None) -> dict:
    """Train the completion transformer on the pairs of ``tokens_dir`` into ``out_dir``; returns the summary.

    config: preset name ("paper", "cpu-small"), YAML path, dict, CompletionConfig, or None when resuming.
    vqudf_run: when given, the token sets must have been made by this VQUDF checkpoint (else TokenError).
    """
    cfg, name = resolve_token_config(CompletionConfig, config, out_dir, resume, overrides)
    pairs, full = load_pairs(tokens_dir)
    ts = full["train"]
    cfg = fill_from_tokens(cfg, ts.codebook_size, ts.grid_size, source=f"{ts.path} ({name})")
    check_recorded_checkpoint(full["train"])
    if vqudf_run is not None:
        ckpt = resolve_checkpoint(vqudf_run)
        check_fresh(full["train"], checkpoint_sha256(ckpt), what=str(ckpt))
    if len(pairs["train"]) == 0:
        raise TokenError(f"{hull_tokens_dir(tokens_dir) / 'train.npz'}: the train split holds no (hull, shape) pairs")
    task = CompletionTask(cfg, full, pairs, tokens_dir)
    summary = run_training(task, cfg.train, out_dir, max_steps=max_steps, resume=resume, max_minutes=max_minutes)
    summary.update(tokens_dir=str(tokens_dir), vqudf_sha256=full["train"].vqudf_sha256,
                   parameters=task.model.num_parameters(), n_train_pairs=len(pairs["train"]))
    return summary
