"""GPU check: one table of the numbers that only a GPU can give, in one command that always finishes.

Sections (each fails or times out on its own with a clear row, e.g. out of memory at batch 8, and the rest
go on):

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
7. Optional (``--train-seconds N``): the real training loop (``train_vqudf``: data loading, autocast, grad
   scaler, checkpoint) on a small synthetic cache made on the spot, ``--vqudf-preset`` (default cpu-small)
   for N seconds; steps/s to set against the same section on a CPU.

How it runs: this process only orchestrates; the sections run in a child process (one CUDA context, one
torch import) that reports each row as it finishes. A section past its time limit (``--section-limit``;
the training section gets N + ``--section-limit`` s) becomes a TIMEOUT row: the child is killed and a fresh
one goes on with the next section; a child that dies (segfault, CUDA error) gives a FAILED row the same way.
``--total-limit`` bounds the whole run: sections it leaves no time for are SKIPPED rows. After every row the
table (markdown) and the raw rows (JSON) are rewritten atomically in ``--out``, so even a run cut short keeps
what it measured.

    python benchmarks/gpu_check.py --out runs/gpu_check                    # on the GPU machine (auto -> cuda)
    python benchmarks/gpu_check.py --out runs/gpu_check --train-seconds 180 --vqudf-preset cpu-small
    python benchmarks/gpu_check.py --quick         # tiny sizes; on a CPU-only machine runs on CPU (tests use it)
    python benchmarks/gpu_check.py --json out.json # the rows as JSON (atomically) without --out

Exit status 0 when every section ran, 1 when any failed, timed out or was skipped (the table says which).
"""
from __future__ import annotations

import argparse
import gc
import importlib.util
import json
import os
import selectors
import signal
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

    def device_name(self) -> str:
        return self.torch.cuda.get_device_name(self.device) if self.cuda else "CPU (no GPU)"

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

        dist = init_distributed(device)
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


# --- 7. the real training loop -----------------------------------------------------------------------------

def train_loop(ctx: Ctx, preset: str, seconds: float) -> dict:
    """``train_vqudf`` with ``preset`` for ``seconds`` on a synthetic cache of 8 cars at the preset's input
    resolution (256^3 with the paper's prep when the preset takes it from the cache)."""
    from curation.prep import run_sample_udf
    from fullformer.config import load_config
    from fullformer.runs import VQUDFConfig
    from fullformer.synth import write_synthetic_shapenet
    from fullformer.train.vqudf_task import train_vqudf

    model_set = VQUDF_QUICK if ctx.quick else []
    resolution = load_config(VQUDFConfig, preset, model_set).model.input_resolution
    if ctx.quick:  # 16^3, few queries: seconds on a CPU
        prep, prep_set = "cpu-small", ["voxel_resolution=16", "n_input_points=800", "n_boundary_per_sigma=600",
                                       "n_uniform=600", "n_surface_points=1000", "n_fps=64"]
    elif resolution is None:  # the preset takes it from the cache: the paper's cars
        prep, prep_set = "full-cars", []
    else:
        prep, prep_set = "cpu-small", [f"voxel_resolution={resolution}"]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        write_synthetic_shapenet(tmp / "synth", n_cars=8, seed=0, progress=False)
        run_sample_udf(tmp / "synth", tmp / "cache", preset=prep, overrides=prep_set, workers=-1, progress=False)
        t0 = time.perf_counter()
        summary = train_vqudf(preset, tmp / "cache", tmp / "run", max_steps=10**9, max_minutes=seconds / 60.0,
                              overrides=model_set + [f"train.device={ctx.device}", "train.val_every=0",
                                                     "train.checkpoint_every=0", "train.progress=false"])
        wall = time.perf_counter() - t0
    cfg = summary["config"]
    return _row("VQUDF train loop", f"{preset}, {cfg['model']['input_resolution']}^3, batch "
                f"{cfg['train']['batch_size']}, {summary['steps']} steps in {wall:.0f} s, amp {summary['amp']} "
                "(train_vqudf on 8 synthetic cars)", round(summary["steps_per_s"], 3), "steps/s",
                None if summary["peak_memory_mb"] is None else round(summary["peak_memory_mb"], 1))


def hang(ctx: Ctx) -> dict:
    """Test-only section that never finishes (the orchestrator's time limit must end it)."""
    time.sleep(3600)
    return _row("hang", "never")


# --- the sections, the child that runs them, and the orchestrator ---------------------------------------------

def section_names(train_seconds: float = 0.0, preset: str = "cpu-small", hang_first: bool = False) -> list[str]:
    """The sections in order (names double as ``--only`` targets)."""
    names = ["hang"] if hang_first else []
    names += [f"VQUDF {p} batch {b}" for p in ("paper", "recommended") for b in (1, 4, 8)]
    names += [f"GPT paper batch {b}" for b in (1, 4)]
    names += ["GPT sampling", "extraction", "decoder queries", "CD metrics", "torchrun"]
    if train_seconds > 0:
        names.append(f"train loop {preset}")
    return names


def run_section(ctx: Ctx, name: str, preset: str, train_seconds: float) -> dict:
    if name.startswith("VQUDF "):
        _, which, _, batch = name.split()
        return vqudf_steps(ctx, which, int(batch))
    if name.startswith("GPT paper batch "):
        return gpt_steps(ctx, int(name.rsplit(" ", 1)[1]))
    if name.startswith("train loop "):
        return train_loop(ctx, preset, train_seconds)
    return {"GPT sampling": kv_sampling, "extraction": extraction, "decoder queries": decoder_queries,
            "CD metrics": cd_metrics, "torchrun": torchrun_step, "hang": hang}[name](ctx)


CHILD_TAG = "GPU_CHECK_CHILD_EVENT "


def _emit(event: dict) -> None:
    print(CHILD_TAG + json.dumps(event), flush=True)


def child_main(names: list[str], device: str, quick: bool, preset: str, train_seconds: float) -> None:
    """Run ``names`` in order in this process, reporting each as JSON lines on stdout."""
    ctx = Ctx(device, quick)
    _emit({"event": "device", "device": str(ctx.device), "name": ctx.device_name()})
    for name in names:
        _emit({"event": "begin", "name": name})
        t0 = time.perf_counter()
        try:
            row = run_section(ctx, name, preset, train_seconds)
        except Exception as exc:  # one failing section (e.g. OOM at batch 8) must not stop the others
            row = _row(name.split(" ")[0], name, status=_failure(exc))
        finally:
            ctx.reset_memory()
        row["name"], row["wall_s"] = name, round(time.perf_counter() - t0, 2)
        _emit({"event": "row", "row": row})


class _Child:
    """A child process running sections; its stdout events are read with timeouts (no thread)."""

    def __init__(self, names, args, log_path: Path):
        cmd = [sys.executable, str(Path(__file__).resolve()), "--child", json.dumps(names), "--device", args.device,
               "--vqudf-preset", args.vqudf_preset, "--train-seconds", str(args.train_seconds)]
        cmd += ["--quick"] if args.quick else []
        self.log = open(log_path, "ab")
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=self.log, start_new_session=True)
        self.buffer = b""

    def next_event(self, deadline: float) -> dict | None:
        """The next event, or None when the deadline passed or the child ended without one."""
        while b"\n" not in self.buffer:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            with selectors.DefaultSelector() as sel:
                sel.register(self.proc.stdout, selectors.EVENT_READ)
                if not sel.select(timeout=min(left, 1.0)):
                    continue
            chunk = os.read(self.proc.stdout.fileno(), 65536)
            if not chunk:
                return None  # the child closed its stdout: it ended
            self.buffer += chunk
        line, self.buffer = self.buffer.split(b"\n", 1)
        text = line.decode(errors="replace")
        if not text.startswith(CHILD_TAG):
            return {"event": "output", "text": text}
        return json.loads(text[len(CHILD_TAG):])

    def stop(self) -> int | None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)  # the section's own children (torchrun) too
        code = self.proc.wait()
        self.proc.stdout.close()
        self.log.close()
        return code


def _tail(path: Path, n: int = 3) -> str:
    try:
        lines = [ln for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    return " | ".join(lines[-n:])[-300:]


def orchestrate(args, on_row=None) -> tuple[list[dict], dict]:
    """Run every selected section in child processes with per-section and total time limits. Returns
    (rows, device info); ``on_row(rows, device)`` is called after every row."""
    names = section_names(args.train_seconds, args.vqudf_preset, args.hang_first)
    if args.only:
        names = [n for n in names if any(o.lower() in n.lower() for o in args.only)]
    device = {"device": args.device, "name": None}
    rows: list[dict] = []
    t_start = time.monotonic()
    pending = list(names)
    with tempfile.TemporaryDirectory() as tmp:
        log_path = Path(tmp) / "child.log"
        while pending:
            if args.total_limit and time.monotonic() - t_start >= args.total_limit:
                for name in pending:
                    rows.append(_row(name.split(" ")[0], name, status=f"SKIPPED: total limit {args.total_limit:g} s "
                                     "reached"))
                    rows[-1]["name"] = name
                pending = []
                break
            child = _Child(pending, args, log_path)
            current, started = None, time.monotonic()
            by_total = False
            while pending:
                if current is None:
                    limit = args.section_limit + 60.0  # start-up (imports, CUDA context) or between two sections
                else:
                    limit = args.section_limit + (args.train_seconds if current.startswith("train loop") else 0.0)
                deadline = started + limit
                by_total = bool(args.total_limit) and t_start + args.total_limit < deadline
                if by_total:
                    deadline = t_start + args.total_limit
                event = child.next_event(deadline)
                if event is None:
                    break
                if event["event"] == "device":
                    device = {"device": event["device"], "name": event["name"]}
                elif event["event"] == "begin":
                    current, started = event["name"], time.monotonic()
                elif event["event"] == "row":
                    rows.append(event["row"])
                    pending.remove(event["row"]["name"])
                    current, started = None, time.monotonic()
                    if on_row:
                        on_row(rows, device)
            if not pending:
                child.stop()
                break
            timed_out = child.proc.poll() is None
            code = child.stop()
            name = current or pending[0]
            spent = time.monotonic() - started
            if timed_out and by_total:
                status = f"TIMEOUT: stopped after {spent:.0f} s, at the total limit of {args.total_limit:g} s"
            elif timed_out:
                status = f"TIMEOUT: stopped after {spent:.0f} s (limit {limit:g} s)"
            else:
                status = f"FAILED: the section's process ended (exit code {code}): {_tail(log_path)}"
            rows.append(_row(name.split(" ")[0], name, status=status))
            rows[-1]["name"], rows[-1]["wall_s"] = name, round(spent, 2)
            pending.remove(name)
            if on_row:
                on_row(rows, device)
    return rows, device


def format_table(rows, device: dict, quick: bool) -> str:
    name = device.get("name") or device.get("device")
    head = f"GPU check on {name}{' (--quick sizes)' if quick else ''}; memory: " \
           f"{'CUDA allocator peak' if str(device.get('device', '')).startswith('cuda') else 'process max RSS'} " \
           "(MiB)"
    lines = [head, "", "| section | setting | result | peak memory MiB | wall s | status |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        value = "" if r["value"] is None else f"{r['value']} {r['unit']}"
        mem = "" if r["peak_memory_mb"] is None else f"{r['peak_memory_mb']}"
        lines.append(f"| {r['section']} | {r['setting']} | {value} | {mem} | {r.get('wall_s', '')} | {r['status']} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="tiny sizes (seconds on CPU); for tests and dry runs")
    ap.add_argument("--device", default="auto", help="auto (cuda when present) | cpu | cuda | cuda:N")
    ap.add_argument("--only", nargs="*", default=None, help="run only sections whose name contains one of these")
    ap.add_argument("--out", default=None, help="folder for gpu_check.md (the table) and gpu_check.json (raw rows), "
                                                "rewritten after every row")
    ap.add_argument("--json", default=None, help="also write the rows to this JSON file")
    ap.add_argument("--section-limit", type=float, default=None,
                    help="seconds one section may take before it is a TIMEOUT row [default: 150; 90 with --quick]")
    ap.add_argument("--total-limit", type=float, default=0.0,
                    help="seconds for the whole run; sections left then are SKIPPED rows [default: 0 = none]")
    ap.add_argument("--train-seconds", type=float, default=0.0,
                    help="add the last section: the real training loop for this many seconds [default: 0 = off]")
    ap.add_argument("--vqudf-preset", default="cpu-small", help="VQUDF preset of the training-loop section")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--hang-first", action="store_true", help=argparse.SUPPRESS)  # tests: a section that hangs
    ap.add_argument("--torchrun-child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.torchrun_child:
        torchrun_child(args.device, args.quick)
        return 0
    if args.child is not None:
        child_main(json.loads(args.child), args.device, args.quick, args.vqudf_preset, args.train_seconds)
        return 0
    for option, value in (("--section-limit", args.section_limit), ("--total-limit", args.total_limit),
                          ("--train-seconds", args.train_seconds)):
        if value is not None and value < 0:
            ap.error(f"{option} must be >= 0, got {value:g}")
    if args.section_limit is None:
        args.section_limit = 90.0 if args.quick else 150.0
    from fullformer.fileio import write_json_atomic, write_text_atomic

    def write(rows, device):
        record = {"device": device, "quick": args.quick, "argv": sys.argv[1:], "rows": rows}
        if args.out:
            write_text_atomic(Path(args.out) / "gpu_check.md", format_table(rows, device, args.quick) + "\n")
            write_json_atomic(Path(args.out) / "gpu_check.json", record)
        if args.json:
            write_json_atomic(args.json, record)

    def on_row(rows, device):
        r = rows[-1]
        print(f"[{len(rows)}] {r['name']}: {r['value'] if r['value'] is not None else ''} {r['unit']} "
              f"({r['status']}, {r.get('wall_s', '?')} s)", file=sys.stderr, flush=True)
        write(rows, device)

    rows, device = orchestrate(args, on_row)
    write(rows, device)
    print(format_table(rows, device, args.quick), flush=True)
    return 0 if all(r["status"] == "ok" for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
