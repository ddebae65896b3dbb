"""Per-cell quantizers: the vector quantizer with the usual guards against codebook collapse, finite scalar
quantization (:class:`FiniteScalarQuantizer`) and the pass-through of the continuous line
(:class:`NoQuantizer`). All three share one interface: ``forward(z_e) -> (z_q, indices, vq_loss, stats)``,
``lookup(indices)``, ``usage()``, ``reset_usage()``, ``codebook_size``.

The vector quantizer (as public VQ-VAE code does it):

``z_e`` vectors (one per grid cell) are replaced by their nearest code (squared Euclidean distance, or cosine
when ``l2_normalize``); the gradient passes straight through to the encoder. Loss (VQ-VAE, with beta on the
*encoder* term -- taming's default puts it on the codebook term, a known bug)::

    vq_loss = ||sg[z_e] - e||^2  +  beta * ||z_e - sg[e]||^2          (EMA mode: only the second term)

Options against collapse: ``init="kmeans"`` (k-means on encoder outputs) or ``"data"`` (random encoder
outputs) instead of ``"random"`` (uniform +-1/V, taming's init). The data-driven inits wait until
``init_vectors`` encoder outputs (default 2 x codebook_size) are gathered in the ring buffer, over as many
training calls as that takes (at batch 1 and K=16 one call gives only 4096 vectors for 8192 codes), for at
most ``init_max_batches`` calls; then they run on what there is if that is at least one vector per code,
else the random init is kept; both cases log a warning. Until then the codebook is the random init; dead-code restart
(every ``restart_every`` training calls, codes used fewer than ``dead_threshold`` times since the last check
are replaced by random recent encoder outputs); EMA codebook updates (decay 0.99, Laplace smoothing) instead
of the codebook loss; l2-normalised codes. Usage is counted over training calls until :meth:`reset_usage`
(the VQUDF task resets it every epoch) and reported by :meth:`usage` (fraction of codes used, perplexity).

Randomness (k-means seeds, restarts) draws from torch's global RNG, which checkpoints save and restore.
Under DDP, statistics are all-reduced and the codebook is broadcast from rank 0 after init/restart.

No host-device sync per step: the statistics come back as 0-d tensors (the trainer converts them when it
writes a log row), and the counters the control flow reads (initialised?, calls since the last restart
check, ring-buffer fill) are mirrored in Python ints; their buffers stay the checkpointed truth and the
mirrors are re-read after ``load_state_dict``. Only the dead-code check (every ``restart_every`` calls) and
the one-time data init read a value back.
"""
from __future__ import annotations

import logging
import math

import torch
import torch.nn as nn
import torch.nn.functional as F

INIT_MODES = ("kmeans", "data", "random")

logger = logging.getLogger(__name__)


def _dist_ready() -> bool:
    return torch.distributed.is_available() and torch.distributed.is_initialized()


def _nearest(z: torch.Tensor, codes: torch.Tensor, chunk: int = 8192) -> torch.Tensor:
    """(N, D), (V, D) -> (N,) long index of the nearest code (squared distance), in row chunks (memory)."""
    out = torch.empty(z.shape[0], dtype=torch.long, device=z.device)
    c2 = (codes * codes).sum(1)
    for i in range(0, z.shape[0], chunk):
        zi = z[i:i + chunk]
        d = c2[None, :] - 2.0 * zi @ codes.t()  # ||z||^2 is constant per row
        out[i:i + chunk] = d.argmin(1)
    return out


def kmeans(x: torch.Tensor, k: int, iters: int = 10) -> torch.Tensor:
    """(N, D) samples -> (k, D) centroids (k-means++-free: seeded from random samples, with replacement
    and a small jitter when N < k; empty clusters are re-seeded from random samples)."""
    n = x.shape[0]
    idx = torch.randperm(n, device=x.device)[:k] if n >= k else torch.randint(n, (k,), device=x.device)
    centroids = x[idx].clone()
    if n < k:
        centroids += 1e-3 * x.std().clamp_min(1e-6) * torch.randn_like(centroids)
    for _ in range(iters):
        assign = _nearest(x, centroids)
        counts = torch.bincount(assign, minlength=k).to(x.dtype)
        sums = torch.zeros_like(centroids).index_add_(0, assign, x)
        empty = counts == 0
        centroids = torch.where(empty[:, None], centroids, sums / counts.clamp_min(1)[:, None])
        if empty.any() and n >= k:
            centroids[empty] = x[torch.randint(n, (int(empty.sum()),), device=x.device)]
    return centroids


def _resync_after_load(module, incompatible_keys) -> None:
    module._sync_mirrors()


class _CountsUsage:
    """Code usage of a quantizer that counts each code's uses in its ``usage_counts`` buffer (V,) long."""

    def usage(self) -> dict:
        """Usage since the last :meth:`reset_usage` (summed over DDP ranks): fraction of codes used, codes
        used, perplexity."""
        counts = self.usage_counts.clone()
        if _dist_ready():
            torch.distributed.all_reduce(counts)
        return usage_stats(counts)

    def reset_usage(self) -> None:
        self.usage_counts.zero_()


class VectorQuantizer(_CountsUsage, nn.Module):
    """z_e (B, D, *grid) -> (z_q (B, D, *grid), indices (B, *grid) long, vq_loss scalar, stats dict).

    stats (0-d float tensors, detached, on z_e's device: no host sync): codebook_loss, commitment_loss,
    perplexity (this batch), batch_usage (fraction of codes used in this batch), restarted (codes restarted
    in this call).
    """

    def __init__(self, codebook_size: int, dim: int, beta: float = 0.25, init: str = "kmeans",
                 kmeans_iters: int = 10, ema: bool = False, ema_decay: float = 0.99, eps: float = 1e-5,
                 restart_dead: bool = True, restart_every: int = 20, dead_threshold: float = 1.0,
                 buffer_size: int = 16384, l2_normalize: bool = False, init_vectors: int = 0,
                 init_max_batches: int = 64):
        super().__init__()
        if init not in INIT_MODES:
            raise ValueError(f"quantizer init must be one of {INIT_MODES}, got {init!r}")
        self.codebook_size, self.dim, self.beta = int(codebook_size), int(dim), float(beta)
        self.init_mode, self.kmeans_iters = init, int(kmeans_iters)
        # vectors the data-driven init waits for (capped by the ring buffer that holds them)
        self.init_vectors = min(int(init_vectors) or 2 * self.codebook_size, int(buffer_size))
        self.init_max_batches = int(init_max_batches)
        self.ema, self.ema_decay, self.eps = bool(ema), float(ema_decay), float(eps)
        self.restart_dead, self.restart_every = bool(restart_dead), int(restart_every)
        self.dead_threshold, self.l2_normalize = float(dead_threshold), bool(l2_normalize)
        v, d = self.codebook_size, self.dim
        weight = torch.empty(v, d).uniform_(-1.0 / v, 1.0 / v)
        if self.ema:
            self.register_buffer("codebook", weight)
            self.register_buffer("ema_cluster_size", torch.ones(v))
            self.register_buffer("ema_embed_sum", weight.clone())
        else:
            self.codebook = nn.Parameter(weight)
        # Everything below lives in the state dict so a resumed run continues exactly.
        self.register_buffer("initialized", torch.tensor(init == "random"))
        self.register_buffer("window_counts", torch.zeros(v))          # uses since the last restart check
        self.register_buffer("calls_since_check", torch.zeros((), dtype=torch.long))
        self.register_buffer("usage_counts", torch.zeros(v, dtype=torch.long))  # uses since reset_usage()
        self.register_buffer("recent", torch.zeros(int(buffer_size), d))  # ring buffer of encoder outputs
        self.register_buffer("recent_ptr", torch.zeros((), dtype=torch.long))
        self.register_buffer("recent_filled", torch.zeros((), dtype=torch.long))
        self.register_buffer("init_calls", torch.zeros((), dtype=torch.long))  # training calls spent gathering
        self._sync_mirrors()
        self.register_load_state_dict_post_hook(_resync_after_load)

    def _sync_mirrors(self) -> None:
        """Python copies of the counters the control flow reads (one sync here, none per step)."""
        self._initialized = bool(self.initialized)
        self._calls_since_check = int(self.calls_since_check)
        self._recent_ptr, self._recent_filled = int(self.recent_ptr), int(self.recent_filled)
        self._init_calls = int(self.init_calls)

    # --- lookups ------------------------------------------------------------------------------------

    def codes(self) -> torch.Tensor:
        """(V, D) the codebook as used for lookup (l2-normalised when configured)."""
        cb = self.codebook.float()
        return F.normalize(cb, dim=1) if self.l2_normalize else cb

    def lookup(self, indices: torch.Tensor) -> torch.Tensor:
        """indices (B, *grid) long -> z_q (B, D, *grid)."""
        if indices.numel() and (int(indices.min()) < 0 or int(indices.max()) >= self.codebook_size):
            raise ValueError(f"code index out of range [0, {self.codebook_size}): "
                             f"min {int(indices.min())}, max {int(indices.max())}")
        e = self.codes()[indices]                                  # (B, *grid, D)
        return e.movedim(-1, 1).contiguous()

    # --- forward ------------------------------------------------------------------------------------

    def forward(self, z_e: torch.Tensor):
        shape = z_e.shape                                          # (B, D, *grid)
        if shape[1] != self.dim:
            raise ValueError(f"quantizer expects {self.dim} channels, got {shape[1]}")
        with torch.autocast(device_type=z_e.device.type, enabled=False):
            z = z_e.float().movedim(1, -1).reshape(-1, self.dim)   # (N, D), fp32 for distances
            if self.l2_normalize:
                z = F.normalize(z, dim=1)
            restarted = torch.zeros((), device=z.device)
            stored = False
            if self.training:
                with torch.no_grad():
                    if not self._initialized:
                        self._gather_for_init(z.detach())
                        stored = True
                    restarted = self._maybe_restart(z.device)
            codes = self.codes()
            with torch.no_grad():
                indices = _nearest(z.detach(), codes.detach())
            e = codes[indices]                                     # (N, D), grad reaches the codebook
            commitment = self.beta * F.mse_loss(z, e.detach())
            if self.ema:
                codebook_loss = torch.zeros((), device=z.device)
            else:
                codebook_loss = F.mse_loss(z.detach(), e)
            vq_loss = codebook_loss + commitment
            z_q = z + (e - z).detach()                             # straight-through estimator
            counts = torch.bincount(indices, minlength=self.codebook_size)
            if self.training:
                with torch.no_grad():
                    self._track(z.detach(), indices, counts, store=not stored)
            probs = counts.float() / max(indices.numel(), 1)
            perplexity = torch.exp(-(probs * torch.log(probs.clamp_min(1e-12))).sum())
        z_q = z_q.reshape(shape[0], *shape[2:], self.dim).movedim(-1, 1).to(z_e.dtype)
        stats = {  # tensors: converting here would wait for the device every step
            "codebook_loss": codebook_loss.detach(),
            "commitment_loss": commitment.detach(),
            "perplexity": perplexity.detach(),
            "batch_usage": (counts > 0).float().mean(),
            "restarted": restarted.float(),
        }
        return z_q, indices.reshape(shape[0], *shape[2:]), vq_loss, stats

    # --- codebook health ----------------------------------------------------------------------------

    def _gather_for_init(self, z: torch.Tensor) -> None:
        """Add this call's encoder outputs to the ring buffer; initialise once enough are gathered (or the
        wait is over). z: (N, D) fp32."""
        self._store(z)
        self._init_calls += 1
        self.init_calls.fill_(self._init_calls)
        have = self._recent_filled
        if have >= self.init_vectors:
            self._data_init(self.recent[:have])
        elif self._init_calls >= self.init_max_batches:
            if have >= self.codebook_size:
                logger.warning("quantizer %s init: only %d of %d encoder outputs after %d training calls; "
                               "initialising from those", self.init_mode, have, self.init_vectors, self._init_calls)
                self._data_init(self.recent[:have])
            else:
                logger.warning("quantizer %s init: only %d encoder outputs for %d codes after %d training calls; "
                               "keeping the random init", self.init_mode, have, self.codebook_size, self._init_calls)
                self._mark_initialized()

    def _mark_initialized(self) -> None:
        self._initialized = True
        self.initialized.fill_(True)

    def _data_init(self, z: torch.Tensor) -> None:
        if self.init_mode == "kmeans":
            new = kmeans(z, self.codebook_size, self.kmeans_iters)
        else:  # "data": random encoder outputs
            n = z.shape[0]
            idx = torch.randperm(n, device=z.device)[:self.codebook_size] if n >= self.codebook_size \
                else torch.randint(n, (self.codebook_size,), device=z.device)
            new = z[idx] + (0 if n >= self.codebook_size else 1e-3 * z.std() * torch.randn_like(z[idx]))
        self.codebook.data.copy_(new)
        if self.ema:
            self.ema_embed_sum.copy_(new)
            self.ema_cluster_size.fill_(1.0)
        self._broadcast_codebook()
        self._mark_initialized()

    def _maybe_restart(self, device) -> torch.Tensor:
        """Replace codes unused for ``restart_every`` calls by random recent encoder outputs; returns the
        number restarted (0-d tensor). Only a check call (every ``restart_every`` calls) reads the dead
        count back from the device; the other calls stay sync-free."""
        zero = torch.zeros((), device=device)
        if not self.restart_dead or self.restart_every <= 0 or not self._initialized:
            return zero
        self._calls_since_check += 1
        self.calls_since_check.fill_(self._calls_since_check)
        if self._calls_since_check < self.restart_every:
            return zero
        counts = self.window_counts.clone()
        if _dist_ready():
            torch.distributed.all_reduce(counts)
        self._calls_since_check = 0
        self.calls_since_check.zero_()
        self.window_counts.zero_()
        dead = counts < self.dead_threshold
        n_dead, filled = int(dead.sum()), self._recent_filled
        if n_dead == 0 or filled == 0:
            return zero
        pick = self.recent[torch.randint(filled, (n_dead,), device=self.recent.device)]
        self.codebook.data[dead] = pick.to(self.codebook.dtype)
        if self.ema:
            self.ema_embed_sum[dead] = pick
            self.ema_cluster_size[dead] = 1.0
        self._broadcast_codebook()
        return torch.full((), float(n_dead), device=device)

    def _store(self, z: torch.Tensor) -> None:
        """Ring buffer of recent encoder outputs (restart candidates, the data init's sample)."""
        size = self.recent.shape[0]
        take = z[torch.randperm(z.shape[0], device=z.device)[:size]] if z.shape[0] > size else z
        pos = (self._recent_ptr + torch.arange(take.shape[0], device=z.device)) % size
        self.recent[pos] = take
        self._recent_ptr = (self._recent_ptr + take.shape[0]) % size
        self._recent_filled = min(size, self._recent_filled + take.shape[0])
        self.recent_ptr.fill_(self._recent_ptr)
        self.recent_filled.fill_(self._recent_filled)

    def _track(self, z: torch.Tensor, indices: torch.Tensor, counts: torch.Tensor, store: bool = True) -> None:
        self.usage_counts += counts
        self.window_counts += counts.float()
        if store:
            self._store(z)
        if self.ema:
            n = counts.float()
            sums = torch.zeros_like(self.ema_embed_sum).index_add_(0, indices, z)
            if _dist_ready():
                torch.distributed.all_reduce(n)
                torch.distributed.all_reduce(sums)
            d = self.ema_decay
            self.ema_cluster_size.mul_(d).add_(n, alpha=1 - d)
            self.ema_embed_sum.mul_(d).add_(sums, alpha=1 - d)
            total = self.ema_cluster_size.sum()
            smoothed = (self.ema_cluster_size + self.eps) / (total + self.codebook_size * self.eps) * total
            self.codebook.copy_(self.ema_embed_sum / smoothed[:, None])

    def _broadcast_codebook(self) -> None:
        if _dist_ready():
            torch.distributed.broadcast(self.codebook.data, src=0)
            if self.ema:
                torch.distributed.broadcast(self.ema_embed_sum, src=0)
                torch.distributed.broadcast(self.ema_cluster_size, src=0)

    # --- usage reporting ----------------------------------------------------------------------------


def usage_stats(counts: torch.Tensor) -> dict:
    """(V,) code counts -> {codebook_usage: fraction used, codes_used, perplexity (exp of the entropy)}."""
    counts = counts.double()
    total = float(counts.sum())
    if total <= 0:
        return {"codebook_usage": 0.0, "codes_used": 0, "perplexity": 0.0}
    p = counts / total
    entropy = float(-(p[p > 0] * torch.log(p[p > 0])).sum())
    return {"codebook_usage": float((counts > 0).double().mean()), "codes_used": int((counts > 0).sum()),
            "perplexity": math.exp(entropy)}


def _code_stats(indices: torch.Tensor, codebook_size: int):
    """(N,) long code indices -> ((V,) counts, perplexity 0-d, batch_usage 0-d); no host sync."""
    counts = torch.bincount(indices, minlength=codebook_size)
    probs = counts.float() / max(indices.numel(), 1)
    perplexity = torch.exp(-(probs * torch.log(probs.clamp_min(1e-12))).sum())
    return counts, perplexity, (counts > 0).float().mean()


class FiniteScalarQuantizer(_CountsUsage, nn.Module):
    """FSQ (Mentzer et al., "Finite Scalar Quantization: VQ-VAE Made Simple"): z_e (B, D, *grid) ->
    (z_q (B, D, *grid), indices (B, *grid) long, vq_loss 0, stats) -- the same interface as
    :class:`VectorQuantizer`.

    Each z_e vector is projected (linear, D -> d = len(levels)), every one of the d values is squashed into
    ``levels[i]`` integer steps (tanh bound, rounding with a straight-through gradient), scaled to [-1, 1]
    and projected back (linear, d -> D). The implicit codebook is the grid of all level combinations:
    prod(levels) codes, index = mixed-radix number of the d digits (first dimension fastest). There is no
    codebook to learn, so no codebook loss, no initialisation and no collapse to guard against.
    """

    def __init__(self, levels, dim: int):
        super().__init__()
        levels = [int(v) for v in levels]
        if not levels or min(levels) < 2:
            raise ValueError(f"FSQ levels must be integers >= 2, got {levels}")
        self.levels_list, self.dim = levels, int(dim)
        self.codebook_size = math.prod(levels)
        self.register_buffer("levels", torch.tensor(levels, dtype=torch.long), persistent=False)
        basis = [1]
        for v in levels[:-1]:
            basis.append(basis[-1] * v)
        self.register_buffer("basis", torch.tensor(basis, dtype=torch.long), persistent=False)
        self.project_in = nn.Linear(self.dim, len(levels))
        self.project_out = nn.Linear(len(levels), self.dim)
        self.register_buffer("usage_counts", torch.zeros(self.codebook_size, dtype=torch.long))

    def _bound(self, z: torch.Tensor) -> torch.Tensor:
        """(N, d) -> (N, d) in (-L/2, L/2) per dimension, so that rounding gives exactly L integer steps
        (even L: steps -L/2 .. L/2 - 1, hence the half-step offset)."""
        lv = self.levels.float()
        half = (lv - 1) * (1 + 1e-3) / 2
        offset = torch.where(self.levels % 2 == 0, 0.5, 0.0)
        shift = torch.atanh(offset / half)
        return torch.tanh(z + shift) * half - offset

    def _normalised(self, steps: torch.Tensor) -> torch.Tensor:
        """integer steps (N, d) -> values in [-1, 1] (step / (L // 2))."""
        return steps / (self.levels // 2).float()

    def _indices(self, steps: torch.Tensor) -> torch.Tensor:
        digits = (steps.round().long() + self.levels // 2)          # 0 .. L-1
        return (digits * self.basis).sum(-1)

    def codes(self) -> torch.Tensor:
        """(V, d) every code's values in [-1, 1], in index order (before the output projection)."""
        idx = torch.arange(self.codebook_size, device=self.basis.device)
        digits = (idx[:, None] // self.basis) % self.levels
        return self._normalised((digits - self.levels // 2).float())

    def lookup(self, indices: torch.Tensor) -> torch.Tensor:
        """indices (B, *grid) long -> z_q (B, D, *grid)."""
        if indices.numel() and (int(indices.min()) < 0 or int(indices.max()) >= self.codebook_size):
            raise ValueError(f"code index out of range [0, {self.codebook_size}): "
                             f"min {int(indices.min())}, max {int(indices.max())}")
        digits = (indices[..., None] // self.basis) % self.levels   # (B, *grid, d)
        values = self._normalised((digits - self.levels // 2).float())
        return self.project_out(values).movedim(-1, 1).contiguous()

    def forward(self, z_e: torch.Tensor):
        shape = z_e.shape
        if shape[1] != self.dim:
            raise ValueError(f"quantizer expects {self.dim} channels, got {shape[1]}")
        with torch.autocast(device_type=z_e.device.type, enabled=False):
            z = self.project_in(z_e.float().movedim(1, -1).reshape(-1, self.dim))   # (N, d)
            bounded = self._bound(z)
            steps = bounded + (bounded.round() - bounded).detach()                 # straight-through
            indices = self._indices(steps.detach())
            z_q = self.project_out(self._normalised(steps))                        # (N, D)
            counts, perplexity, batch_usage = _code_stats(indices, self.codebook_size)
            if self.training:
                with torch.no_grad():
                    self.usage_counts += counts
        zero = torch.zeros((), device=z_e.device)
        z_q = z_q.reshape(shape[0], *shape[2:], self.dim).movedim(-1, 1).to(z_e.dtype)
        stats = {"codebook_loss": zero, "commitment_loss": zero, "perplexity": perplexity.detach(),
                 "batch_usage": batch_usage, "restarted": zero}
        return z_q, indices.reshape(shape[0], *shape[2:]), zero, stats


class NoQuantizer(nn.Module):
    """The continuous line: z_e passes unchanged (z_q = z_e), so the same encoder and decoder train and
    decode without quantization. Same interface as :class:`VectorQuantizer`; ``indices`` are all
    :data:`NO_CODE` (-1) and there is no codebook: :meth:`lookup` refuses (such a model makes no tokens)."""

    codebook_size = 0

    def __init__(self, dim: int):
        super().__init__()
        self.dim = int(dim)

    def lookup(self, indices: torch.Tensor) -> torch.Tensor:
        raise ValueError("this VQUDF has no quantizer (model.quantizer.kind: none): it has no codebook, so it "
                         "cannot decode token indices")

    def forward(self, z_e: torch.Tensor):
        if z_e.shape[1] != self.dim:
            raise ValueError(f"quantizer expects {self.dim} channels, got {z_e.shape[1]}")
        zero = torch.zeros((), device=z_e.device)
        indices = torch.full((z_e.shape[0], *z_e.shape[2:]), NO_CODE, dtype=torch.long, device=z_e.device)
        stats = {"codebook_loss": zero, "commitment_loss": zero, "perplexity": zero, "batch_usage": zero,
                 "restarted": zero}
        return z_e, indices, zero, stats

    def usage(self) -> dict:
        return {"codebook_usage": 0.0, "codes_used": 0, "perplexity": 0.0}

    def reset_usage(self) -> None:
        pass


NO_CODE = -1  # the index a model without a quantizer reports for every cell
QUANTIZER_KINDS = ("vq", "fsq", "none")
