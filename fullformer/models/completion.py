"""The completion transformer: the latent GPT over a full shape's tokens, conditioned on the WHOLE hull.

Design (aligned encoder-decoder; both halves are the GPT's own :class:`~fullformer.models.gpt.Block`):

* **Hull encoder**: the hull's K^3 VQUDF codes (same frozen VQUDF, same order as the full shape's:
  :mod:`fullformer.data.tokens`) -> own token + position embeddings -> ``n_encoder_layer`` GPT blocks with
  attention made *bidirectional* (``attn.causal = False``) -> LayerNorm -> Linear: one condition vector per
  grid cell, ``(B, K^3, C)``, each of which has seen every hull token.
* **Decoder**: an unmodified :class:`~fullformer.models.gpt.GPT` over ``[START] c_0 .. c_{K^3-1}``. Input
  position ``t`` predicts code ``c_t``, so the condition of cell ``t`` is added to the input embedding at
  position ``t`` (``GPT.forward(..., extra=...)``), and a learned vector at position K^3 (the [END]
  prediction). Hull and full shape share one frame and one grid, so cell ``t`` of the hull is exactly the
  part of the hull the decoder is about to write; the encoder's attention carries the rest of the hull.

Why not a prefix (hull tokens before [START] in one causal-with-prefix sequence) or cross-attention: the
prefix doubles the context (2 K^3 + 1 tokens: 1025 at K=8, 8193 at K=16, with attention cost growing as its
square) and needs a custom attention mask that the GPT's KV cache does not do; cross-attention needs a new
block type. The aligned sum keeps the decoder's context at K^3 + 1 and reuses the GPT's blocks, its KV cache
and its sampler (:func:`fullformer.generate.generate`) unchanged: :meth:`CompletionTransformer.bind` runs the
encoder once per hull and returns a GPT-like module that :func:`generate` samples from. Cost: see
docs/completion.md.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from .gpt import GPT, Block, GPTModelConfig, KVCache, make_inputs
from .ranges import check

CHECKPOINT_KIND = "completion"


@dataclass
class CompletionModelConfig(GPTModelConfig):
    """The GPT's architecture (decoder) plus the hull encoder's depth (same width and heads)."""

    n_encoder_layer: int = 2

    def __post_init__(self):
        super().__post_init__()
        check("n_encoder_layer", self.n_encoder_layer, ge=1, allowed="an integer >= 1")


class CompletionTransformer(nn.Module):
    """Hull encoder + GPT decoder (see the module docstring). ``cfg``: a :class:`CompletionModelConfig`."""

    def __init__(self, cfg: CompletionModelConfig):
        super().__init__()
        self.cfg = cfg
        self.decoder = GPT(cfg)
        n = cfg.sequence_length
        self.hull_emb = nn.Embedding(cfg.codebook_size, cfg.n_embd)
        self.hull_pos = nn.Embedding(n, cfg.n_embd)
        self.encoder = nn.ModuleList(Block(cfg, i) for i in range(cfg.n_encoder_layer))
        for block in self.encoder:
            block.attn.causal = False  # every cell's condition sees the whole hull
        self.enc_ln = nn.LayerNorm(cfg.n_embd, bias=cfg.bias)
        self.cond_proj = nn.Linear(cfg.n_embd, cfg.n_embd, bias=cfg.bias)
        self.end_cond = nn.Parameter(torch.zeros(1, 1, cfg.n_embd))
        for m in (self.hull_emb, self.hull_pos, self.encoder, self.cond_proj):
            m.apply(GPT._init_weights)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def condition(self, hull: torch.Tensor) -> torch.Tensor:
        """hull: (B, K^3) hull code indices -> (B, K^3 + 1, n_embd): the condition of every decoder position."""
        n = self.cfg.sequence_length
        if hull.dim() != 2 or hull.shape[1] != n:
            raise ValueError(f"hull codes must have shape (B, {n}), got {tuple(hull.shape)}")
        pos = torch.arange(n, device=hull.device)
        h = self.decoder.drop(self.hull_emb(hull) + self.hull_pos(pos))
        for block in self.encoder:
            h = block(h)
        h = self.cond_proj(self.enc_ln(h))
        return torch.cat([h, self.end_cond.to(h.dtype).expand(h.shape[0], 1, -1)], dim=1)

    def forward(self, idx: torch.Tensor, hull: torch.Tensor, cache: KVCache | None = None) -> torch.Tensor:
        """idx (B, T) decoder tokens (``[START] c_0 ..``), hull (B, K^3) -> logits (B, T, vocab_size)."""
        return self.decoder(idx, cache, extra=_slice(self.condition(hull), idx, cache))

    def bind(self, hull: torch.Tensor) -> "HullConditionedGPT":
        """A GPT-like module for one hull (1, K^3) (or one per batch row, (B, K^3)): the encoder runs once."""
        return HullConditionedGPT(self, hull)


def _slice(cond: torch.Tensor, idx: torch.Tensor, cache: KVCache | None) -> torch.Tensor:
    start = cache.length if cache is not None else 0
    return cond[:, start:start + idx.shape[1]]


class HullConditionedGPT(nn.Module):
    """The decoder with a fixed hull condition; has the GPT's ``cfg``, ``new_cache`` and ``forward(idx, cache)``
    so :func:`fullformer.generate.generate` samples it as it samples the unconditional GPT."""

    def __init__(self, model: CompletionTransformer, hull: torch.Tensor):
        super().__init__()
        self.model, self.cfg = model, model.cfg
        was_training = model.training
        model.eval()
        with torch.no_grad():
            self.register_buffer("cond", model.condition(hull.to(model.end_cond.device)).float())
        model.train(was_training)

    def new_cache(self, batch_size: int, max_len: int | None = None, device=None, dtype=None) -> KVCache:
        return self.model.decoder.new_cache(batch_size, max_len, device, dtype)

    def forward(self, idx: torch.Tensor, cache: KVCache | None = None) -> torch.Tensor:
        cond = _slice(self.cond, idx, cache)
        if cond.shape[0] not in (1, idx.shape[0]):
            raise ValueError(f"bound to {cond.shape[0]} hulls, asked for a batch of {idx.shape[0]}")
        return self.model.decoder(idx, cache, extra=cond)


def completion_loss(model, codes: torch.Tensor, hull: torch.Tensor, cfg: CompletionModelConfig,
                    keep: float = 1.0, generator=None) -> torch.Tensor:
    """Mean next-token cross-entropy (nats per token) of the full shape's ``codes`` (B, K^3) given ``hull``
    (B, K^3), including the [END] prediction. ``model`` may be DDP-wrapped (it is called, not bypassed)."""
    inputs, targets = make_inputs(codes, cfg, keep=keep, generator=generator)
    logits = model(inputs, hull)
    return F.cross_entropy(logits.float().reshape(-1, logits.shape[-1]), targets.reshape(-1))
