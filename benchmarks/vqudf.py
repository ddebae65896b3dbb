"""VQUDF speed and memory: training steps/s + peak memory, and time to extract a dense point cloud.

    python benchmarks/vqudf.py                                   # cpu-small on CPU
    python benchmarks/vqudf.py --quick                           # 4 steps after 1 warm-up, 10k points
    python benchmarks/vqudf.py --run runs/vqudf                  # + extraction timing with a trained model
    python benchmarks/vqudf.py --device cuda --preset paper --batch 4

Training steps use random sparse voxel grids and random query points/targets (speed does not depend on the
data), the preset's model, Adam, grad clipping and mixed precision as the training loop sets them up.
Extraction times ``fullformer.extract.dense_point_cloud`` on a trained model (``--run``) for the first
cache entry given by ``--input`` (or a random voxel grid when there is none -- an untrained field finds
few surface points, so pass ``--run`` for meaningful numbers).
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from fullformer.config import load_config
from fullformer.data.cache import load_entry
from fullformer.device import amp_dtype, autocast, peak_memory_mb, select_device
from fullformer.extract import dense_point_cloud, vqudf_udf_fn
from fullformer.models.vqudf import VQUDF, udf_loss
from fullformer.runs import VQUDFConfig, load_run


def bench_train(preset: str, device: torch.device, batch: int, steps: int, warmup: int, overrides: list[str]):

    cfg = load_config(VQUDFConfig, preset, overrides)
    torch.manual_seed(0)
    model = VQUDF(cfg.model).to(device).train()
    opt = torch.optim.Adam(model.parameters(), lr=cfg.train.lr)
    amp = amp_dtype(device, cfg.train.amp)
    scaler = torch.amp.GradScaler(device.type, enabled=amp == torch.float16)
    r, m = cfg.model.input_resolution, cfg.data.n_points
    vox = (torch.rand(batch, r, r, r, device=device) < 0.02).float()
    pts = torch.rand(batch, m, 3, device=device) - 0.5
    tgt = torch.rand(batch, m, device=device) * 0.05
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)

    def step():
        with autocast(device, amp):
            out = model(vox, pts)
            loss = udf_loss(out["udf"], tgt, cfg.loss) + out["vq_loss"]
        opt.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.unscale_(opt)
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.train.grad_clip)
        scaler.step(opt)
        scaler.update()

    for _ in range(warmup):
        step()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    t = time.perf_counter()
    for _ in range(steps):
        step()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    dt = time.perf_counter() - t
    return {"preset": preset, "device": str(device), "amp": str(amp) if amp else "off", "batch": batch,
            "input_resolution": r, "grid_size": cfg.model.grid_size, "codebook": cfg.model.quantizer.codebook_size,
            "n_points": m, "params": sum(p.numel() for p in model.parameters()),
            "steps_per_s": steps / dt, "peak_memory_mb": peak_memory_mb(device)}


def bench_extract(run: str | None, input_path: str | None, device: torch.device, n_points: int, batch_size: int):

    if run is None:
        return {"extract": "skipped (pass --run RUN for a trained field)"}
    loaded = load_run(run, "vqudf", device)
    model = loaded.model
    r = model.input_resolution
    if input_path:
        vox = torch.from_numpy(load_entry(input_path).voxels().astype(np.float32))[None].to(device)
    else:
        vox = (torch.rand(1, r, r, r, device=device) < 0.02).float()
    with torch.no_grad():
        z_q, _, _, _ = model.quantize(model.encode(vox))
    t = time.perf_counter()
    pts = dense_point_cloud(vqudf_udf_fn(model, z_q), n_points=n_points, batch_size=batch_size, seed=0,
                            device=device)
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return {"extract_points": int(len(pts)), "extract_target": n_points, "extract_s": time.perf_counter() - t,
            "extract_batch_size": batch_size}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="cpu-small")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--batch", type=int, default=None, help="batch size (default: the preset's)")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--run", default=None, help="trained VQUDF run for the extraction timing")
    ap.add_argument("--input", default=None, help="cache entry .npz to extract (with --run)")
    ap.add_argument("--extract-points", type=int, default=100_000)
    ap.add_argument("--extract-batch", type=int, default=50_000)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--quick", action="store_true", help="4 steps after 1 warm-up, 10k extraction points")
    args = ap.parse_args()
    if args.quick:
        args.steps, args.warmup, args.extract_points = 4, 1, min(args.extract_points, 10_000)
    if args.threads:
        torch.set_num_threads(args.threads)


    device = select_device(args.device)
    batch = args.batch or load_config(VQUDFConfig, args.preset, args.overrides).train.batch_size
    res = bench_train(args.preset, device, batch, args.steps, args.warmup, args.overrides)
    res.update(bench_extract(args.run, args.input, device, args.extract_points, args.extract_batch))
    res["torch_threads"] = torch.get_num_threads()
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
