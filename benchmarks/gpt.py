"""Benchmark: latent-transformer sampling speed with and without the KV cache, and seconds per generated shape.

    python benchmarks/gpt.py                                  # cpu-small GPT at 4096 tokens, on CPU
    python benchmarks/gpt.py --device cuda --preset paper     # the paper GPT (12 x 1024, K=16) on a GPU
    python benchmarks/gpt.py --vqudf RUN --transformer RUN    # end to end with real checkpoints
    python benchmarks/gpt.py --quick                          # K = 8 (512 tokens), 1 small shape: < 1 min

1. **Tokens/s at 4096 tokens** (K = 16, context 4098; the cpu-small preset is widened to that context).
   *Cached*: a full 4096-token generation with :func:`fullformer.generate.generate` (batch 1, and batch
   ``--batch``). *Uncached* (the reference path, which recomputes the whole prefix per token): a full run is
   O(T^2) and takes many minutes on CPU, so the cost of one uncached step is measured at prefix lengths
   512, 1024, ..., 4096 and integrated over t = 1..4096 (trapezoid) -> seconds for the whole sequence
   (labelled ``estimated``); ``--full-uncached`` runs it for real instead. A direct check generates the
   first 64 tokens both ways and compares them.
2. **Seconds per generated shape end to end** (tokens + codebook lookup + UDF decoding + dense point-cloud
   extraction + FPS + files + preview) by :func:`fullformer.sample.sample_shapes`. Without ``--vqudf`` /
   ``--transformer`` it trains a cpu-small VQUDF for ``--vqudf-steps`` steps on box shapes (a random one
   has no surface to extract) and pairs it with a randomly initialised GPT of ``--preset`` sized to the
   VQUDF's K and codebook (cpu-small: K=8 -> 512 tokens); token timing does not depend on training.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

# Run as a script, benchmarks/ is sys.path[0]: drop it so no file here can shadow a project package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np
import torch

from curation.prep import run_sample_udf
from fullformer.checkpoint import last_checkpoint_path, save_checkpoint
from fullformer.config import config_to_dict, load_config
from fullformer.device import amp_dtype, autocast, select_device
from fullformer.generate import generate
from fullformer.models.gpt import GPT
from fullformer.runs import GPTConfig, VQUDFConfig, fill_from_tokens, load_run
from fullformer.sample import sample_shapes
from fullformer.synth import write_synthetic_shapenet
from fullformer.train.vqudf_task import train_vqudf


def _sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _gpt_at_4096(preset: str, device, grid_size: int = 16):

    # the token set of the same-named VQUDF preset declares the codebook; K = 16 -> 4096 tokens
    codebook = load_config(VQUDFConfig, preset).model.quantizer.codebook_size
    cfg = fill_from_tokens(load_config(GPTConfig, preset), codebook_size=codebook, grid_size=grid_size)
    torch.manual_seed(0)
    return GPT(cfg.model).to(device).eval(), cfg


@torch.no_grad()
def uncached_step_seconds(model, length: int, batch: int, device, repeats: int = 3) -> float:
    """Seconds of one uncached sampling step with a prefix of ``length`` tokens (a full forward)."""
    x = torch.randint(0, model.cfg.codebook_size, (batch, length), device=device)
    model(x[:, :8])
    _sync(device)
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        model(x)[:, -1]
        _sync(device)
        best = min(best, time.perf_counter() - t)
    return best


def bench_tokens(preset: str, device, batch: int, full_uncached: bool, amp, grid_size: int = 16) -> dict:

    model, cfg = _gpt_at_4096(preset, device, grid_size)
    n_tok = cfg.model.sequence_length
    out = {"preset": preset, "device": str(device), "parameters_M": round(model.num_parameters() / 1e6, 2),
           "tokens": n_tok, "n_layer": cfg.model.n_layer, "n_embd": cfg.model.n_embd,
           "torch_threads": torch.get_num_threads(), "amp": str(amp)}
    with autocast(device, amp):
        # correctness spot check: both paths give the same first 64 tokens
        model.cfg.grid_size = 4  # 64 codes, same weights and context
        a = generate(model, 1, seed=0, use_cache=True)
        b = generate(model, 1, seed=0, use_cache=False)
        model.cfg.grid_size = grid_size
        out["first_64_tokens_equal"] = bool(torch.equal(a, b))
        for b_size in sorted({1, batch}):
            _sync(device)
            t = time.perf_counter()
            generate(model, b_size, seed=0, batch_size=b_size, use_cache=True)
            _sync(device)
            s = time.perf_counter() - t
            out[f"cached_b{b_size}_s_per_sequence"] = round(s / b_size, 3)
            out[f"cached_b{b_size}_tokens_per_s"] = round(n_tok * b_size / s, 1)
        if full_uncached:
            t = time.perf_counter()
            generate(model, 1, seed=0, batch_size=1, use_cache=False)
            _sync(device)
            total = time.perf_counter() - t
            out["uncached_b1_method"] = "measured"
        else:
            lengths = [1] + [n_tok // 8 * i for i in range(1, 9)]
            costs = [uncached_step_seconds(model, L, 1, device) for L in lengths]
            out["uncached_step_s_at"] = {str(L): round(c, 4) for L, c in zip(lengths, costs)}
            total = float(np.trapz(costs, lengths))
            out["uncached_b1_method"] = "estimated (integrated step cost)"
    out["uncached_b1_s_per_sequence"] = round(total, 2)
    out["uncached_b1_tokens_per_s"] = round(n_tok / total, 2)
    out["speedup_cached_vs_uncached_b1"] = round(total / out["cached_b1_s_per_sequence"], 1)
    return out


def _write_box_cache(root: Path, n: int = 4, resolution: int = 32, n_query: int = 2048) -> None:
    """A small real cache: ``n`` synthetic cars through the toolkit's own preprocessing (``cpu-small`` preset,
    ``resolution``^3 voxels, ``n_query`` queries per sigma) -- enough to give a VQUDF a surface to decode."""

    write_synthetic_shapenet(root.parent / "synth", n_cars=n, seed=0, progress=False)
    run_sample_udf(root.parent / "synth", root, preset="cpu-small", progress=False,
                   overrides=[f"voxel_resolution={resolution}", f"n_boundary_per_sigma={n_query}"])


def _quick_runs(root: Path, preset: str, vqudf_steps: int) -> tuple[Path, Path]:
    """A VQUDF trained ``vqudf_steps`` steps on a box cache (so the UDF has a surface) + a randomly
    initialised GPT of ``preset`` matching its K and codebook (token timing does not depend on training)."""

    _write_box_cache(root / "cache")
    train_vqudf("cpu-small", root / "cache", root / "vqudf", max_steps=vqudf_steps,
                overrides=["train.progress=false", "train.val_every=0", "train.checkpoint_every=0",
                           "data.n_points=1024", "train.batch_size=2"])
    vq = load_run(root / "vqudf", "vqudf").model
    k, v = vq.grid_size, vq.codebook_size
    gcfg = fill_from_tokens(load_config(GPTConfig, preset), codebook_size=v, grid_size=k)
    torch.manual_seed(0)
    save_checkpoint(last_checkpoint_path(root / "gpt"), kind="gpt", model=GPT(gcfg.model),
                    config=config_to_dict(gcfg))
    return root / "vqudf", root / "gpt"


def bench_end_to_end(args, device) -> dict:

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if args.vqudf and args.transformer:
            vq_run, gpt_run, source = Path(args.vqudf), Path(args.transformer), "given checkpoints"
        else:
            vq_run, gpt_run = _quick_runs(tmp, args.preset, args.vqudf_steps)
            source = f"cpu-small VQUDF after {args.vqudf_steps} steps on box shapes + random {args.preset} GPT"
        t = time.perf_counter()
        rec = sample_shapes(vq_run, gpt_run, args.shapes, tmp / "samples", seed=0, n_points=args.points,
                            batch_size=args.shapes, device=str(device), progress=False)
        wall = time.perf_counter() - t
    s = rec["samples"]
    return {"source": source, "shapes": len(s), "points_per_shape": args.points,
            "tokens_per_shape": rec["grid_size"] ** 3,
            "s_per_shape_end_to_end": round(wall / max(len(s), 1), 2),
            "s_per_shape_tokens": round(float(np.mean([x["seconds_tokens"] for x in s])), 2),
            "s_per_shape_extract": round(float(np.mean([x["seconds_extract"] for x in s])), 2),
            "points_found": [x["n_points"] for x in s],
            "dropped_outside_frame": [x["dropped_outside_frame"] for x in s]}


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="cpu-small")
    p.add_argument("--device", default="cpu")
    p.add_argument("--batch", type=int, default=8, help="batch size for the batched cached run")
    p.add_argument("--full-uncached", action="store_true", help="really run the uncached 4096-token generation")
    p.add_argument("--amp", default="auto", help="CUDA autocast: auto | off | bf16 | fp16")
    p.add_argument("--shapes", type=int, default=2, help="shapes for the end-to-end timing (0: skip)")
    p.add_argument("--points", type=int, default=100_000, help="dense cloud size per shape")
    p.add_argument("--vqudf", default=None)
    p.add_argument("--transformer", default=None)
    p.add_argument("--vqudf-steps", type=int, default=30, help="steps of the quick VQUDF (no --vqudf given)")
    p.add_argument("--skip-tokens", action="store_true", help="only the end-to-end timing")
    p.add_argument("--json", default=None, help="also write the results to this file")
    p.add_argument("--quick", action="store_true", help="K = 8 (512 tokens), batch 2, one 1000-point shape "
                                                        "after 3 VQUDF steps: the same tables in < 1 minute")
    args = p.parse_args()
    grid_size = 16
    if args.quick:
        grid_size, args.batch, args.shapes, args.points, args.vqudf_steps = 8, 2, 1, 1000, 3

    device = select_device(args.device)
    results = {}
    if not args.skip_tokens:
        results["tokens"] = bench_tokens(args.preset, device, args.batch, args.full_uncached,
                                         amp_dtype(device, args.amp), grid_size)
        print(json.dumps(results["tokens"], indent=2), flush=True)
    if args.shapes:
        results["end_to_end"] = bench_end_to_end(args, device)
        print(json.dumps(results["end_to_end"], indent=2), flush=True)
    if args.json:
        from fullformer.fileio import write_json_atomic

        write_json_atomic(args.json, results)


if __name__ == "__main__":
    main()
