"""GPU check: one table of the numbers that only a GPU can give, ready to run in under 8 minutes on one GPU.

Sections (each fails on its own with a clear message, e.g. out of memory at batch 8, and the rest go on):

1. VQUDF ``paper`` and ``recommended`` training steps/s and peak memory at batch 1, 4, 8 (bf16 autocast on
   CUDA; 256^3 input, the paper's cars); random sparse voxels and query points: speed and memory do not depend
   on the values.
2. GPT ``paper`` training steps/s and peak memory at batch 1 and 4 (codebook 8192, K = 16 -> 4098 context,
   as the paper VQUDF's token set declares).
3. KV-cached sampling of one 4096-token shape with the paper GPT (untrained: speed only).
4. Extraction of 100k points (NDF's procedure, ``fullformer.extract.dense_point_cloud``) from an analytic
   sphere UDF, and 100k VQUDF decoder queries with gradients (the cost one extraction step pays per point).
5. Chamfer generation metrics (MMD / COV / 1-NNA) for 500 x 500 clouds of 2048 points.
6. One training step launched by ``torchrun --nproc_per_node 1`` (the launcher's environment end to end).

    python benchmarks/gpu_check.py                 # on the GPU machine (device auto -> cuda)
    python benchmarks/gpu_check.py --quick         # tiny sizes; on a CPU-only machine runs on CPU (tests use it)
    python benchmarks/gpu_check.py --json out.json # also write the rows as JSON (atomically)

Exit status 0 when every section ran, 1 when any failed (the table says which and why).
"""
from __future__ import annotations

import argparse
import gc
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def _sibling(name: str):
    """Import benchmarks/<name>.py by path (benchmarks/ is not a package)."""
    spec = importlib.util.spec_from_file_location(f"_bench_{name}", HERE / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


class Ctx:
    """Device, precision and sizes of this run (``--quick``: tiny sizes that finish in seconds on CPU)."""

    def __init__(self, device: str, quick: bool):
        import torch

        from fullformer.device import amp_dtype, select_device

        self.torch = torch
        self.device = select_device(device)
        self.amp = amp_dtype(self.device, "bf16")  # None on CPU: fp32
        self.quick = quick
        self.cuda = self.device.type == "cuda"

    def sync(self):
        if self.cuda:
            self.torch.cuda.synchronize(self.device)

    def reset_memory(self):
        gc.collect()
        if self.cuda:
            self.torch.cuda.empty_cache()
            self.torch.cuda.reset_peak_memory_stats(self.device)

    def peak_mb(self) -> float:
        from fullformer.device import peak_memory_mb

        return peak_memory_mb(self.device)

    def autocast(self):
        from fullformer.device import autocast

        return autocast(self.device, self.amp)


def _row(section, setting, value=None, unit="", memory_mb=None, status="ok"):
    return {"section": section, "setting": setting, "value": value, "unit": unit, "peak_memory_mb": memory_mb,
            "status": status}


def _failure(exc: BaseException) -> str:
    text = f"{type(exc).__name__}: {exc}".replace("\n", " ")
    if "out of memory" in text.lower():
        return "FAILED: out of memory"
    # keep both ends: the origin leads, the key and the allowed range come last
    return "FAILED: " + (text[:70] + " ... " + text[-130:] if len(text) > 200 else text)


def _timed(ctx: Ctx, step, warmup: int, steps: int) -> float:
    """Run ``step`` ``warmup`` times, then ``steps`` times timed; returns steps/s."""
    for _ in range(warmup):
        step()
    ctx.sync()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    ctx.sync()
    return steps / (time.perf_counter() - t0)


# --- 1. VQUDF ----------------------------------------------------------------------------------------------

VQUDF_QUICK = ["model.input_resolution=16", "model.grid_size=4", "model.quantizer.codebook_size=32",
               "model.quantizer.code_dim=16", "model.quantizer.buffer_size=1024", "model.quantizer.init_vectors=0",
               "model.quantizer.kmeans_iters=2",
               "model.encoder.channels=[4, 8, 8, 8, 8, 8]", "model.decoder.hidden=[32, 32]", "data.n_points=256"]


def vqudf_steps(ctx: Ctx, preset: str, batch: int) -> dict:
    from fullformer.config import load_config
    from fullformer.models.vqudf import VQUDF, udf_loss
    from fullformer.runs import VQUDFConfig

    torch = ctx.torch
    overrides = VQUDF_QUICK if ctx.quick else ["model.input_resolution=256"]  # the paper's cars
    cfg = load_config(VQUDFConfig, preset, overrides + [f"train.batch_size={batch}"])
    ctx.reset_memory()
    torch.manual_seed(0)
    model = VQUDF(cfg.model).to(ctx.device).train()
    opt = torch.optim.Adam(model.parameters(), lr=cfg.train.lr)
    r, m = cfg.model.input_resolution, cfg.data.n_points
    voxels = (torch.rand(batch, r, r, r, device=ctx.device) < 0.01).float()
    points = torch.rand(batch, m, 3, device=ctx.device) - 0.5
    target = torch.rand(batch, m, device=ctx.device) * 0.1

    def step():
        with ctx.autocast():
            out = model(voxels, points)
            loss = udf_loss(out["udf"], target, cfg.loss) + cfg.loss.vq_weight * out["vq_loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    # warm-up covers the data init of `recommended` (k-means after 2 x codebook_size vectors: 4 calls at batch 1)
    need = -(-cfg.model.quantizer.min_init_vectors // (batch * cfg.model.grid_size ** 3))
    rate = _timed(ctx, step, warmup=min(need, cfg.model.quantizer.init_max_batches) + 1, steps=2 if ctx.quick else 5)
    return _row("VQUDF train", f"{preset}, batch {batch}, {r}^3, K={cfg.model.grid_size}, "
                f"{'bf16' if ctx.amp else 'fp32'}", round(rate, 3), "steps/s", round(ctx.peak_mb(), 1))


# --- 2./3. GPT -----------------------------------------------------------------------------------------------

def _paper_gpt(ctx: Ctx):
    from fullformer.config import load_config
    from fullformer.runs import GPTConfig, fill_from_tokens

    if ctx.quick:
        cfg = load_config(GPTConfig, "paper", ["model.n_layer=2", "model.n_embd=64", "model.n_head=8"])
        return fill_from_tokens(cfg, codebook_size=32, grid_size=4)
    return fill_from_tokens(load_config(GPTConfig, "paper"), codebook_size=8192, grid_size=16)


def gpt_steps(ctx: Ctx, batch: int) -> dict:
    from fullformer.models.gpt import GPT, sequence_loss

    torch = ctx.torch
    cfg = _paper_gpt(ctx)
    ctx.reset_memory()
    torch.manual_seed(0)
    model = GPT(cfg.model).to(ctx.device).train()
    opt = torch.optim.Adam(model.parameters(), lr=cfg.train.lr, betas=tuple(cfg.train.betas))
    codes = torch.randint(0, cfg.model.codebook_size, (batch, cfg.model.sequence_length), device=ctx.device)

    def step():
        with ctx.autocast():
            loss = sequence_loss(model, codes, keep=cfg.model.keep)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    rate = _timed(ctx, step, warmup=1, steps=2 if ctx.quick else 5)
    return _row("GPT train", f"paper, batch {batch}, context {cfg.model.block_size}, "
                f"{model.num_parameters() / 1e6:.1f}M params", round(rate, 3), "steps/s", round(ctx.peak_mb(), 1))


def kv_sampling(ctx: Ctx) -> dict:
    from fullformer.generate import generate
    from fullformer.models.gpt import GPT

    torch = ctx.torch
    cfg = _paper_gpt(ctx)
    ctx.reset_memory()
    torch.manual_seed(0)
    model = GPT(cfg.model).to(ctx.device).eval()
    t0 = time.perf_counter()
    seq = generate(model, 1, seed=0, batch_size=1, amp=ctx.amp)
    ctx.sync()
    dt = time.perf_counter() - t0
    assert seq.shape == (1, cfg.model.sequence_length), seq.shape
    return _row("GPT sample", f"paper, KV cache, 1 shape x {seq.shape[1]} tokens", round(dt, 2), "s",
                round(ctx.peak_mb(), 1))


# --- 4. extraction ---------------------------------------------------------------------------------------------

def extraction(ctx: Ctx) -> dict:
    from fullformer.extract import dense_point_cloud

    n = 5000 if ctx.quick else 100_000
    ctx.reset_memory()

    def sphere(x):
        return (x.norm(dim=-1) - 0.3).abs()

    t0 = time.perf_counter()
    pts = dense_point_cloud(sphere, n_points=n, batch_size=min(n, 50_000), seed=0, device=ctx.device)
    ctx.sync()
    dt = time.perf_counter() - t0
    if len(pts) != n:
        raise RuntimeError(f"extraction returned {len(pts)} of {n} points")
    return _row("extraction", f"{n} points, NDF procedure, analytic sphere UDF", round(dt, 2), "s",
                round(ctx.peak_mb(), 1))


def decoder_queries(ctx: Ctx) -> dict:
    """100k queries of the paper VQUDF decoder with gradients (one descent step of extraction)."""
    from fullformer.config import load_config
    from fullformer.models.vqudf import VQUDF
    from fullformer.runs import VQUDFConfig

    torch = ctx.torch
    cfg = load_config(VQUDFConfig, "paper", VQUDF_QUICK if ctx.quick else ["model.input_resolution=256"])
    n = 5000 if ctx.quick else 100_000
    ctx.reset_memory()
    model = VQUDF(cfg.model).to(ctx.device).eval()
    k, c = cfg.model.grid_size, cfg.model.quantizer.code_dim
    z_q = torch.randn(1, c, k, k, k, device=ctx.device)
    x = (torch.rand(1, n, 3, device=ctx.device) - 0.5).requires_grad_(True)

    def step():
        f = model.udf(z_q, x)
        (g,) = torch.autograd.grad(f.sum(), x)
        return g

    rate = _timed(ctx, step, warmup=1, steps=2 if ctx.quick else 5)
    return _row("extraction", f"paper VQUDF decoder, {n} queries + gradient", round(rate * n / 1e6, 3),
                "M points/s", round(ctx.peak_mb(), 1))


# --- 5. metrics ------------------------------------------------------------------------------------------------

def cd_metrics(ctx: Ctx) -> dict:
    from fullformer.metrics.chamfer import pairwise_chamfer, self_pairwise_chamfer
    from fullformer.metrics.generation import generation_metrics

    g, p = (16, 256) if ctx.quick else (500, 2048)
    clouds = _sibling("metrics").shape_like_clouds
    gen, ref = clouds(g, p, seed=0), clouds(g, p, seed=1)
    ctx.reset_memory()
    t0 = time.perf_counter()
    d_gr = pairwise_chamfer(gen, ref, device=ctx.device)
    d_gg = self_pairwise_chamfer(gen, device=ctx.device)
    d_rr = self_pairwise_chamfer(ref, device=ctx.device)
    metrics = generation_metrics(d_gr, d_gg, d_rr)
    dt = time.perf_counter() - t0
    if not all(np.isfinite(v) for v in metrics.values() if isinstance(v, float)):
        raise RuntimeError(f"non-finite metrics {metrics}")
    return _row("CD metrics", f"MMD/COV/1-NNA, {g} x {g} clouds of {p} points", round(dt, 2), "s",
                round(ctx.peak_mb(), 1))


# --- 6. torchrun -------------------------------------------------------------------------------------------------

def torchrun_step(ctx: Ctx) -> dict:
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "1", "--standalone",
           str(Path(__file__).resolve()), "--torchrun-child", "--device", str(ctx.device)] + \
        (["--quick"] if ctx.quick else [])
    t0 = time.perf_counter()
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    dt = time.perf_counter() - t0
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
        raise RuntimeError(f"torchrun exited {proc.returncode}: {' | '.join(tail)}")
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("GPU_CHECK_CHILD ")]
    if not line:
        raise RuntimeError("torchrun child printed no result")
    summary = json.loads(line[-1].split(" ", 1)[1])
    if summary.get("steps") != 1:
        raise RuntimeError(f"torchrun child ran {summary.get('steps')} steps, expected 1")
    return _row("torchrun", f"--nproc_per_node 1, 1 GPT step on {summary['device']}, world size "
                f"{summary['world_size']}", round(dt, 1), "s (incl. launch)", summary.get("peak_memory_mb"))


def torchrun_child(device: str, quick: bool) -> None:
    """Inside torchrun: a tiny token set and one step of the real training loop (run_training). With
    ``quick`` (tests on a loaded CPU) only the launcher's environment and one plain step: no run folder,
    no plots, so the section stays within seconds."""
    if quick:
        import torch

        from fullformer.device import init_distributed, select_device
        from fullformer.models.gpt import GPT, GPTModelConfig, sequence_loss

        dist = init_distributed()
        dev = select_device(device)
        model = GPT(GPTModelConfig(codebook_size=16, grid_size=2, n_layer=1, n_head=2, n_embd=16,
                                   block_size=10)).to(dev)
        sequence_loss(model, torch.randint(0, 16, (2, 8), device=dev)).backward()
        if dist.is_main:
            print("GPU_CHECK_CHILD " + json.dumps({"steps": 1, "device": str(dev), "world_size": dist.world_size,
                                                   "peak_memory_mb": None}), flush=True)
        return
    from fullformer.data.tokens import TokenSet, save_token_set, split_path
    from fullformer.train.transformer_task import train_transformer

    v, k = 16, 3
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        tokens = Path(tmp) / "tokens"
        for split, n in (("train", 8), ("val", 2)):
            save_token_set(split_path(tokens, split), TokenSet(split, [f"s{i}" for i in range(n)],
                                                               rng.integers(0, v, (n, k ** 3)), v, k, "0" * 64))
        cfg = {"model": {"n_layer": 1, "n_head": 2, "n_embd": 32},
               "train": {"batch_size": 4, "max_steps": 1, "val_every": 0, "checkpoint_every": 0,
                         "progress": False, "device": device}}
        summary = train_transformer(cfg, tokens, Path(tmp) / "run")
    if int(os.environ.get("RANK", "0")) == 0:
        keep = ("steps", "device", "world_size", "peak_memory_mb", "steps_per_s")
        print("GPU_CHECK_CHILD " + json.dumps({k: summary.get(k) for k in keep}), flush=True)


# --- the table ---------------------------------------------------------------------------------------------------

def sections(ctx: Ctx):
    """(name, thunk) per table row, in order."""
    out = []
    for preset in ("paper", "recommended"):
        for b in (1, 4, 8):
            out.append((f"VQUDF {preset} batch {b}", lambda p=preset, b=b: vqudf_steps(ctx, p, b)))
    for b in (1, 4):
        out.append((f"GPT paper batch {b}", lambda b=b: gpt_steps(ctx, b)))
    out += [("GPT sampling", lambda: kv_sampling(ctx)), ("extraction", lambda: extraction(ctx)),
            ("decoder queries", lambda: decoder_queries(ctx)), ("CD metrics", lambda: cd_metrics(ctx)),
            ("torchrun", lambda: torchrun_step(ctx))]
    return out


def format_table(rows, ctx: Ctx) -> str:
    name = ctx.torch.cuda.get_device_name(ctx.device) if ctx.cuda else "CPU (no GPU)"
    head = f"GPU check on {name}{' (--quick sizes)' if ctx.quick else ''}; memory: " \
           f"{'CUDA allocator peak' if ctx.cuda else 'process max RSS'} (MiB)"
    lines = [head, "", "| section | setting | result | peak memory MiB | status |", "|---|---|---|---|---|"]
    for r in rows:
        value = "" if r["value"] is None else f"{r['value']} {r['unit']}"
        mem = "" if r["peak_memory_mb"] is None else f"{r['peak_memory_mb']}"
        lines.append(f"| {r['section']} | {r['setting']} | {value} | {mem} | {r['status']} |")
    return "\n".join(lines)


def run(device: str = "auto", quick: bool = False, only=None) -> list[dict]:
    ctx = Ctx(device, quick)
    rows = []
    for name, thunk in sections(ctx):
        if only and not any(o.lower() in name.lower() for o in only):
            continue
        t0 = time.perf_counter()
        try:
            rows.append(thunk())
        except Exception as exc:  # one failing section (e.g. OOM at batch 8) must not stop the others
            rows.append(_row(name.split(" ")[0], name, status=_failure(exc)))
        finally:
            ctx.reset_memory()
        rows[-1]["wall_s"] = round(time.perf_counter() - t0, 2)
    return rows, ctx


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="tiny sizes (seconds on CPU); for tests and dry runs")
    ap.add_argument("--device", default="auto", help="auto (cuda when present) | cpu | cuda | cuda:N")
    ap.add_argument("--only", nargs="*", default=None, help="run only sections whose name contains one of these")
    ap.add_argument("--json", default=None, help="also write the rows to this JSON file")
    ap.add_argument("--torchrun-child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.torchrun_child:
        torchrun_child(args.device, args.quick)
        return 0
    rows, ctx = run(args.device, args.quick, args.only)
    print(format_table(rows, ctx), flush=True)
    if args.json:
        from fullformer.fileio import write_json_atomic

        write_json_atomic(args.json, {"device": str(ctx.device), "quick": args.quick, "rows": rows})
    return 0 if all(r["status"] == "ok" for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
