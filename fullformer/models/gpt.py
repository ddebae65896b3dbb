"""The latent transformer: a nanoGPT-style decoder-only GPT over VQUDF token sequences.

Vocabulary: the V codebook indices ``0 .. V-1`` plus two specials with their own ids, ``[START] = V`` and
``[END] = V + 1`` (taming-transformers shares the start token with code 0; we do not). A shape of K^3 codes
``c_0 .. c_{K^3-1}`` (order: :mod:`fullformer.data.tokens`) is the sequence ``[START] c_0 .. c_{K^3-1} [END]``;
the model reads ``[START] c_0 .. c_{K^3-1}`` (K^3 + 1 tokens) and predicts ``c_0 .. c_{K^3-1} [END]``.

Learned absolute positions, pre-LayerNorm blocks, attention through
:func:`torch.nn.functional.scaled_dot_product_attention`, tied input/output embeddings, and a :class:`KVCache`
so sampling costs one token of compute per step instead of the whole prefix.

Optional input corruption (``keep < 1``), as in the authors' released code: during training each input
code is replaced by a uniformly random code with probability ``1 - keep``; targets stay the true codes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import torch
import torch.nn as nn
import torch.nn.functional as F

from .ranges import RangeError, check


@dataclass
class GPTModelConfig:
    """Architecture. ``codebook_size``, ``grid_size`` and ``block_size`` are declared once, by the token set
    (so by the VQUDF checkpoint): leave them null in a preset and training fills them in
    (:func:`fullformer.runs.fill_from_tokens`); a number given anyway must match the token set."""

    codebook_size: Optional[int] = None  # V: VQUDF codes; vocab = V + 2 ([START] = V, [END] = V + 1)
    grid_size: Optional[int] = None      # K: a shape is K^3 tokens
    block_size: Optional[int] = None     # context length, >= K^3 + 1; null: K^3 + 2 ([START] + codes + [END])
    n_layer: int = 4
    n_head: int = 4
    n_embd: int = 128
    dropout: float = 0.0
    bias: bool = True
    keep: float = 1.0             # input-token keep rate in training (authors' code: 0.3); 1.0 = off

    def __post_init__(self):
        check("codebook_size", self.codebook_size, ge=1, allowed="an integer >= 1, or null (from the token set)")
        check("grid_size", self.grid_size, ge=1, allowed="an integer >= 1, or null (from the token set)")
        check("n_layer", self.n_layer, ge=1, allowed="an integer >= 1")
        check("n_head", self.n_head, ge=1, allowed="an integer >= 1")
        check("n_embd", self.n_embd, ge=1, allowed="an integer >= 1")
        if self.n_embd % self.n_head:
            raise RangeError("n_embd", self.n_embd, f"a multiple of n_head={self.n_head}")
        check("dropout", self.dropout, ge=0.0, lt=1.0)
        check("keep", self.keep, gt=0.0, le=1.0, allowed="(0, 1] (1 = no input corruption)")
        if self.block_size is not None:
            need = self.grid_size ** 3 + 1 if self.grid_size is not None else 2
            check("block_size", self.block_size, ge=need,
                  allowed=f"an integer >= K^3 + 1 = {need} ([START] + the codes)" if self.grid_size
                  else "an integer >= 2, or null (K^3 + 2)")

    @property
    def complete(self) -> bool:
        """Whether the token-set values are filled in (a model can be built)."""
        return self.codebook_size is not None and self.grid_size is not None and self.block_size is not None

    @property
    def vocab_size(self) -> int:
        return self.codebook_size + 2

    @property
    def start_id(self) -> int:
        return self.codebook_size

    @property
    def end_id(self) -> int:
        return self.codebook_size + 1

    @property
    def sequence_length(self) -> int:
        return self.grid_size ** 3


class KVCache:
    """Keys and values of every layer for the tokens seen so far.

    k, v: (n_layer, B, n_head, max_len, head_dim); ``length`` tokens are filled.
    """

    def __init__(self, cfg: GPTModelConfig, batch_size: int, max_len: int, device, dtype=torch.float32):
        shape = (cfg.n_layer, batch_size, cfg.n_head, max_len, cfg.n_embd // cfg.n_head)
        self.k = torch.zeros(shape, device=device, dtype=dtype)
        self.v = torch.zeros(shape, device=device, dtype=dtype)
        self.length = 0
        self.max_len = max_len


class CausalSelfAttention(nn.Module):
    def __init__(self, cfg: GPTModelConfig, layer_index: int):
        super().__init__()
        self.n_head, self.n_embd, self.layer_index = cfg.n_head, cfg.n_embd, layer_index
        self.causal = True  # False: bidirectional (the completion model's hull encoder, models/completion.py)
        self.qkv = nn.Linear(cfg.n_embd, 3 * cfg.n_embd, bias=cfg.bias)
        self.proj = nn.Linear(cfg.n_embd, cfg.n_embd, bias=cfg.bias)
        self.dropout = cfg.dropout
        self.resid_drop = nn.Dropout(cfg.dropout)

    def forward(self, x: torch.Tensor, cache: KVCache | None = None) -> torch.Tensor:
        """x: (B, T, C) -> (B, T, C). With ``cache`` the T new tokens attend to the cached prefix too."""
        b, t, c = x.shape
        q, k, v = self.qkv(x).split(self.n_embd, dim=2)
        q, k, v = (z.view(b, t, self.n_head, c // self.n_head).transpose(1, 2) for z in (q, k, v))  # (B, H, T, D)
        mask, causal = None, self.causal
        if cache is not None:
            past = cache.length
            cache.k[self.layer_index, :, :, past:past + t] = k
            cache.v[self.layer_index, :, :, past:past + t] = v
            k = cache.k[self.layer_index, :, :, :past + t].to(q.dtype)  # no-op when the dtypes agree
            v = cache.v[self.layer_index, :, :, :past + t].to(q.dtype)
            if past > 0:
                causal = False
                if t > 1:  # new token i (absolute past + i) sees keys 0 .. past + i
                    mask = torch.ones(t, past + t, dtype=torch.bool, device=x.device).tril(diagonal=past)
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, is_causal=causal,
                                           dropout_p=self.dropout if self.training else 0.0)
        y = y.transpose(1, 2).contiguous().view(b, t, c)
        return self.resid_drop(self.proj(y))


class Block(nn.Module):
    def __init__(self, cfg: GPTModelConfig, layer_index: int):
        super().__init__()
        self.ln1 = nn.LayerNorm(cfg.n_embd, bias=cfg.bias)
        self.attn = CausalSelfAttention(cfg, layer_index)
        self.ln2 = nn.LayerNorm(cfg.n_embd, bias=cfg.bias)
        self.mlp = nn.Sequential(nn.Linear(cfg.n_embd, 4 * cfg.n_embd, bias=cfg.bias), nn.GELU(),
                                 nn.Linear(4 * cfg.n_embd, cfg.n_embd, bias=cfg.bias), nn.Dropout(cfg.dropout))

    def forward(self, x, cache=None):
        x = x + self.attn(self.ln1(x), cache)
        return x + self.mlp(self.ln2(x))


class GPT(nn.Module):
    def __init__(self, cfg: GPTModelConfig):
        super().__init__()
        if not cfg.complete:
            raise ValueError("GPT config lacks codebook_size / grid_size / block_size: fill them from the token "
                             "set (fullformer.runs.fill_from_tokens) before building the model")
        if cfg.n_embd % cfg.n_head:
            raise ValueError(f"n_embd {cfg.n_embd} is not divisible by n_head {cfg.n_head}")
        if cfg.block_size < cfg.sequence_length + 1:
            raise ValueError(f"block_size {cfg.block_size} < K^3 + 1 = {cfg.sequence_length + 1} "
                             f"([START] + {cfg.sequence_length} codes for K={cfg.grid_size})")
        if not 0.0 < cfg.keep <= 1.0:
            raise ValueError(f"keep must be in (0, 1], got {cfg.keep}")
        self.cfg = cfg
        self.tok_emb = nn.Embedding(cfg.vocab_size, cfg.n_embd)
        self.pos_emb = nn.Embedding(cfg.block_size, cfg.n_embd)
        self.drop = nn.Dropout(cfg.dropout)
        self.blocks = nn.ModuleList(Block(cfg, i) for i in range(cfg.n_layer))
        self.ln_f = nn.LayerNorm(cfg.n_embd, bias=cfg.bias)
        self.head = nn.Linear(cfg.n_embd, cfg.vocab_size, bias=False)
        self.head.weight = self.tok_emb.weight  # weight tying (nanoGPT)
        self.apply(self._init_weights)
        for name, p in self.named_parameters():  # GPT-2 scaled init of residual projections
            if name.endswith("attn.proj.weight") or name.endswith("mlp.2.weight"):
                nn.init.normal_(p, mean=0.0, std=0.02 / math.sqrt(2 * cfg.n_layer))

    @staticmethod
    def _init_weights(m):
        if isinstance(m, nn.Linear):
            nn.init.normal_(m.weight, mean=0.0, std=0.02)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.Embedding):
            nn.init.normal_(m.weight, mean=0.0, std=0.02)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def new_cache(self, batch_size: int, max_len: int | None = None, device=None, dtype=None) -> KVCache:
        """An empty cache; dtype defaults to the autocast dtype when autocast is on (keys come out in it)."""
        p = self.tok_emb.weight
        device = torch.device(device or p.device)
        if dtype is None:
            dtype = (torch.get_autocast_dtype(device.type) if torch.is_autocast_enabled(device.type) else p.dtype)
        return KVCache(self.cfg, batch_size, max_len or self.cfg.block_size, device, dtype)

    def forward(self, idx: torch.Tensor, cache: KVCache | None = None, extra: torch.Tensor | None = None) -> torch.Tensor:
        """idx: (B, T) token ids -> logits (B, T, vocab_size). With ``cache``, idx continues the cached prefix
        (positions ``cache.length ..``) and the cache is extended by T. ``extra`` (B or 1, T, n_embd): added to
        the input embeddings (the completion model's per-position hull condition)."""
        b, t = idx.shape
        start = cache.length if cache is not None else 0
        if start + t > self.cfg.block_size or (cache is not None and start + t > cache.max_len):
            raise ValueError(f"sequence of {start + t} tokens exceeds the context of {self.cfg.block_size}")
        pos = torch.arange(start, start + t, device=idx.device)
        x = self.tok_emb(idx) + self.pos_emb(pos)
        x = self.drop(x if extra is None else x + extra)
        for block in self.blocks:
            x = block(x, cache)
        if cache is not None:
            cache.length += t
        return self.head(self.ln_f(x))


# --- training objective -----------------------------------------------------------------------------------

def make_inputs(codes: torch.Tensor, cfg: GPTModelConfig, keep: float = 1.0, generator=None):
    """codes: (B, K^3) code indices -> (inputs (B, K^3 + 1), targets (B, K^3 + 1)).

    inputs = [START] + codes (each code replaced by a random code with probability 1 - keep);
    targets = codes + [END].
    """
    b = codes.shape[0]
    inp = codes
    if keep < 1.0:
        keep_mask = torch.rand(codes.shape, device=codes.device, generator=generator) < keep
        random_codes = torch.randint(0, cfg.codebook_size, codes.shape, device=codes.device, generator=generator)
        inp = torch.where(keep_mask, codes, random_codes)
    start = torch.full((b, 1), cfg.start_id, dtype=codes.dtype, device=codes.device)
    end = torch.full((b, 1), cfg.end_id, dtype=codes.dtype, device=codes.device)
    return torch.cat([start, inp], dim=1), torch.cat([codes, end], dim=1)


def sequence_loss(model, codes: torch.Tensor, keep: float = 1.0, cfg: GPTModelConfig | None = None,
                  generator=None) -> torch.Tensor:
    """Mean next-token cross-entropy (nats per token) of ``codes`` (B, K^3), including the [END] prediction.

    model: a GPT, or a wrapper of one (DDP) -- then pass its ``cfg``; it is called, not bypassed."""
    cfg = cfg or model.cfg
    inputs, targets = make_inputs(codes, cfg, keep=keep, generator=generator)
    logits = model(inputs)
    return F.cross_entropy(logits.float().reshape(-1, logits.shape[-1]), targets.reshape(-1))


CHECKPOINT_KIND = "gpt"
