"""Sampling token sequences from the latent transformer.

:func:`generate` starts every sequence at [START] and draws exactly K^3 codes: the [START]/[END] logits are
masked out at code positions, so every sample decodes to a full grid. The probability the model gives
[END] after the last code is returned as a sanity statistic (a trained model should put it near 1).

Seeding: sample ``i`` draws its randomness from its own stream ``numpy.random.default_rng([seed, i])`` (one
uniform number per token, inverse-CDF sampling), so a sample depends on ``(seed, i)`` only -- not on the
batch it was drawn in (up to float round-off between batch shapes), nor on which other samples are drawn
(resuming a half-written sample folder regenerates exactly the missing ones). ``use_cache=False`` recomputes the whole prefix for
every token: the reference path for tests and the speed benchmark.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import torch
from tqdm import tqdm

from .device import autocast
from .models.gpt import GPT

logger = logging.getLogger(__name__)


@dataclass
class SamplingSettings:
    temperature: float = 1.0
    top_k: int | None = None      # keep the k most likely codes (None / 0: all)
    top_p: float | None = None    # nucleus: smallest set with cumulative probability >= p (None / 1: all)

    def check(self) -> None:
        if not self.temperature > 0:
            raise ValueError(f"temperature must be > 0, got {self.temperature}")
        if self.top_k is not None and self.top_k < 0:
            raise ValueError(f"top_k must be >= 0, got {self.top_k}")
        if self.top_p is not None and not 0.0 < self.top_p <= 1.0:
            raise ValueError(f"top_p must be in (0, 1], got {self.top_p}")


def filter_logits(logits: torch.Tensor, settings: SamplingSettings) -> torch.Tensor:
    """logits (B, V) -> probabilities (B, V) after temperature, top-k and top-p."""
    logits = logits.float() / settings.temperature
    if settings.top_k:
        k = min(int(settings.top_k), logits.shape[-1])
        kth = torch.topk(logits, k, dim=-1).values[:, -1:]
        logits = logits.masked_fill(logits < kth, float("-inf"))
    probs = torch.softmax(logits, dim=-1)
    if settings.top_p is not None and settings.top_p < 1.0:
        sorted_p, order = torch.sort(probs, dim=-1, descending=True)
        before = torch.cumsum(sorted_p, dim=-1) - sorted_p  # mass strictly above each entry
        sorted_p = sorted_p.masked_fill(before >= settings.top_p, 0.0)  # the top entry always survives
        probs = torch.zeros_like(probs).scatter_(-1, order, sorted_p)
        probs = probs / probs.sum(dim=-1, keepdim=True)
    return probs


def _draw(probs: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Inverse-CDF sampling: probs (B, V), u (B,) uniform in [0, 1) -> (B,) indices."""
    cdf = torch.cumsum(probs, dim=-1)
    idx = torch.searchsorted(cdf, (u.to(cdf.dtype) * cdf[:, -1]).unsqueeze(-1).contiguous(), right=True).squeeze(-1)
    return idx.clamp_(max=probs.shape[-1] - 1)


def sample_uniforms(n_tokens: int, seed: int, indices, device) -> torch.Tensor:
    """(B, n_tokens) uniforms in [0, 1); row j from ``default_rng([seed, indices[j]])`` (same on every device)."""
    rows = np.stack([np.random.default_rng([int(seed), int(i)]).random(n_tokens) for i in indices])
    return torch.from_numpy(rows).to(device)


@torch.no_grad()
def generate(model: GPT, n: int, seed: int = 0, settings: SamplingSettings | None = None, batch_size: int = 8,
             use_cache: bool = True, progress: bool = False, return_stats: bool = False, indices=None,
             amp=None):
    """Sample ``n`` shapes' code sequences: -> (n, K^3) long tensor on CPU (codes in [0, V)).

    indices: the sample numbers to draw (default ``range(n)``; ``n`` is then ignored); sample ``i`` uses the
    random stream ``(seed, i)``. With ``return_stats`` also returns {"end_prob": (n,) P([END] | all codes)}.
    amp: an autocast dtype (``fullformer.device.amp_dtype``) for the forward passes on CUDA, or None (fp32).
    """
    settings = settings or SamplingSettings()
    settings.check()
    cfg = model.cfg
    was_training = model.training
    model.eval()
    device = next(model.parameters()).device
    out, end_probs = [], []
    bar = tqdm(total=n * cfg.sequence_length, disable=not progress, unit="tok", desc="sample tokens")
    indices = list(range(n)) if indices is None else [int(i) for i in indices]
    bar.total = len(indices) * cfg.sequence_length
    for start in range(0, len(indices), batch_size):
        u = sample_uniforms(cfg.sequence_length, seed, indices[start:start + batch_size], device)
        with autocast(device, amp):
            codes, end_p = _generate_batch(model, u, settings, use_cache, device, bar)
        out.append(codes.cpu())
        end_probs.append(end_p.cpu())
    bar.close()
    model.train(was_training)
    codes = torch.cat(out) if out else torch.zeros((0, cfg.sequence_length), dtype=torch.long)
    if return_stats:
        return codes, {"end_prob": torch.cat(end_probs) if end_probs else torch.zeros(0)}
    return codes


def _generate_batch(model: GPT, u, settings, use_cache, device, bar):
    """u: (B, K^3) uniforms -> (codes (B, K^3), P([END]) (B,))."""
    cfg = model.cfg
    b, length, v = u.shape[0], cfg.sequence_length, cfg.codebook_size
    seq = torch.full((b, length + 1), cfg.start_id, dtype=torch.long, device=device)
    cache = model.new_cache(b, max_len=length + 1) if use_cache else None
    for i in range(length + 1):
        if use_cache:
            logits = model(seq[:, i:i + 1], cache)[:, -1]
        else:
            logits = model(seq[:, :i + 1])[:, -1]
        if i == length:  # after the last code: only read P([END]) as a sanity statistic
            end_p = torch.softmax(logits.float() / settings.temperature, dim=-1)[:, cfg.end_id]
            break
        probs = filter_logits(logits[:, :v], settings)  # START/END masked out of code positions
        seq[:, i + 1] = _draw(probs, u[:, i])
        bar.update(b)
    return seq[:, 1:], end_p
