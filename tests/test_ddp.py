"""Data-parallel training that has actually run: ``torchrun --nproc_per_node 2`` (gloo, CPU) trains VQUDF and the
GPT through the command line, and the 2-process run follows a 1-process run of the same global batch.

Tolerance (stated, measured): the first step's loss -- the same weights on the same global batch, split over
two ranks with batch norm synchronised -- agrees to 1e-6 relative; every later training and validation loss
to 1e-3 relative over the first 4 steps (measured: <= 1.2e-4; the runs drift apart slowly after that,
6e-3 by step 6). A resumed 2-process run matches the uninterrupted one bit for bit. Parameters are not
compared one by one: the two runs differ in float32 summation order only, but Adam's first steps move a
parameter by +-lr whatever the size of its gradient, so the sign of a near-zero gradient (rounding noise)
decides a full step (measured: conv biases up to 4e-3 apart while the losses agree to 1e-4). Tiny configs,
4-6 steps, one thread per process.
"""
from __future__ import annotations

import csv
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from fullformer.checkpoint import CheckpointError, load_checkpoint, last_checkpoint_path
from fullformer.data.cache import write_splits
from fullformer.data.tokens import TokenSet, save_token_set, split_path
from fullformer.train.transformer_task import train_transformer
from fullformer.train.vqudf_task import train_vqudf

from inode_watch import InodeWatch

pytestmark = pytest.mark.slow  # real processes: a few seconds each on idle cores

CAR = "02958343"
REPO = Path(__file__).resolve().parents[1]
PREP = ["n_input_points=800", "voxel_resolution=16", "n_boundary_per_sigma=600", "n_uniform=600",
        "n_surface_points=1000", "n_fps=64"]
# cpu-small shrunk to 16^3 and K = 4; a random codebook without restarts (see test_vqudf_ddp_with_...)
VQUDF_SET = ["model.input_resolution=16", "model.grid_size=4", "model.encoder.channels=[4, 8, 8, 8, 8, 8]",
             "model.decoder.hidden=[32, 32]", "model.quantizer.codebook_size=32", "model.quantizer.code_dim=16",
             "model.quantizer.buffer_size=1024", "data.n_points=256", "data.val_n_points=512",
             "data.val_far_points=256", "train.log_every=1", "train.val_every=2", "train.checkpoint_every=2",
             "train.keep_checkpoint_every=2", "train.progress=false", "train.device=cpu"]
EQUIVALENT = ["model.quantizer.init=random", "model.quantizer.restart_dead=false"]
GPT_SET = ["model.n_layer=1", "model.n_head=2", "model.n_embd=32", "train.max_steps=4", "train.val_every=2",
           "train.checkpoint_every=2", "train.log_every=1", "train.progress=false", "train.device=cpu"]
RTOL_FIRST, RTOL = 1e-6, 1e-3


@pytest.fixture(scope="module")
def cache(synth_root, tmp_path_factory) -> Path:
    """10 synthetic cars at 16^3: 8 train (2 steps of a global batch of 4 per epoch), 2 val."""
    from curation.prep import run_sample_udf

    out = tmp_path_factory.mktemp("ddp_cache")
    paths = sorted((synth_root / CAR).glob("*/models/model_normalized.obj"))[:10]
    summary = run_sample_udf(None, out, preset="cpu-small", overrides=PREP, model_paths=paths, progress=False)
    assert summary["done"] == 10
    ids = sorted(p.parent.parent.name for p in paths)
    write_splits(out, {"train": ids[:8], "val": ids[8:]})
    return out


@pytest.fixture(scope="module")
def tokens(tmp_path_factory) -> Path:
    """A token set (16 train, 4 val sequences; 16 codes, K = 3) with structure a GPT can learn."""
    out = tmp_path_factory.mktemp("ddp_tokens")
    rng = np.random.default_rng(0)
    for split, n in (("train", 16), ("val", 4)):
        base = rng.integers(0, 4, (n, 1))
        seq = (base + np.arange(27)[None, :] // 9 + rng.integers(0, 2, (n, 27))) % 16
        save_token_set(split_path(out, split), TokenSet(split, [f"s{i}" for i in range(n)], seq, 16, 3, "0" * 64))
    return out


def _torchrun(args: list[str], timeout: int = 300) -> str:
    """`torchrun --standalone --nproc_per_node 2 -m fullformer.cli ARGS`, one thread per process."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "fullformer.cli", *args]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"torchrun failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
    return proc.stdout + proc.stderr


def _sets(items: list[str]) -> list[str]:
    return [a for item in items for a in ("--set", item)]


def _train_losses(run: Path) -> dict[int, float]:
    with open(run / "log.csv") as fh:
        rows = [r for r in csv.DictReader(fh) if r["split"] == "train"]
    steps = [int(r["step"]) for r in rows]
    assert len(steps) == len(set(steps)), f"{run}/log.csv has a step twice: {steps}"  # one writer
    return {int(r["step"]): float(r["loss"]) for r in rows}


def _val_losses(run: Path) -> dict[int, float]:
    with open(run / "log.csv") as fh:
        return {int(r["step"]): float(r["loss"]) for r in csv.DictReader(fh) if r["split"] == "val"}


def _assert_losses_follow(got: dict, ref: dict, steps) -> None:
    assert sorted(got) == list(steps), sorted(got)
    for step, loss in got.items():
        rel = RTOL_FIRST if step == 1 else RTOL
        assert loss == pytest.approx(ref[step], rel=rel), (step, loss, ref[step])


def test_vqudf_two_processes_match_one_process_of_the_global_batch_and_resume_exactly(cache, tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    train_vqudf("cpu-small", cache, one, max_steps=4, overrides=VQUDF_SET + EQUIVALENT + ["train.batch_size=4"])

    watch = InodeWatch(two / "checkpoints", "step-*.pt")
    watch.start()
    base = ["train", "vqudf", "--cache", str(cache)]
    out = _torchrun(base + ["--out", str(two), "--config", "cpu-small", "--max-steps", "6"]
                    + _sets(VQUDF_SET + EQUIVALENT + ["train.batch_size=2"]))
    seen = watch.finish()
    assert "batch-norm layers synchronised over 2 ranks" in out
    # rank 0 alone wrote: each kept checkpoint once, one log row per step (_train_losses checks)
    assert sorted(seen) == ["step-2.pt", "step-4.pt", "step-6.pt"] and all(len(v) == 1 for v in seen.values()), seen
    ckpt = load_checkpoint(two)
    assert ckpt["step"] == 6 and ckpt["provenance"]["world_size"] == 2 and len(ckpt["rng"]["ranks"]) == 2
    assert not torch.equal(ckpt["rng"]["ranks"][0]["torch"], ckpt["rng"]["ranks"][1]["torch"])  # per-rank streams

    ref, got = _train_losses(one), _train_losses(two)
    _assert_losses_follow({s: v for s, v in got.items() if s <= 4}, ref, [1, 2, 3, 4])
    for step in (2, 4):  # sharded validation of the model == one process's validation
        assert _val_losses(two)[step] == pytest.approx(_val_losses(one)[step], rel=RTOL), step

    # --resume under DDP: the same run interrupted after step 4 (its last.pt is the step-4 checkpoint) and resumed
    # with torchrun ends bit for bit where the uninterrupted run ended
    cut = tmp_path / "cut"
    shutil.copytree(two, cut)
    shutil.copy(cut / "checkpoints" / "step-4.pt", last_checkpoint_path(cut))
    _torchrun(base + ["--out", str(cut), "--resume", "--max-steps", "6"])
    assert _train_losses(cut) == got and _val_losses(cut) == _val_losses(two)
    a, b = load_checkpoint(cut)["model"], load_checkpoint(two)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a), [k for k in a if not torch.equal(a[k], b[k])]

    # resuming with another number of processes is refused before anything is written
    before = last_checkpoint_path(two).stat().st_mtime_ns
    with pytest.raises(CheckpointError, match=r"trained by 2 process\(es\), this launch has 1.*nproc_per_node 2"):
        train_vqudf(None, cache, two, max_steps=8, resume=True)
    assert last_checkpoint_path(two).stat().st_mtime_ns == before


def test_vqudf_ddp_with_the_data_driven_codebook_keeps_replicas_identical(cache, tmp_path):
    """The k-means init and dead-code restarts draw from rank 0's encoder outputs and broadcast the codebook;
    the loop checks at every checkpoint that the replicas agree (it raises otherwise)."""
    run = tmp_path / "kmeans"
    _torchrun(["train", "vqudf", "--cache", str(cache), "--out", str(run), "--config", "cpu-small",
               "--max-steps", "4"] + _sets(VQUDF_SET + ["train.batch_size=2", "model.quantizer.restart_every=2",
                                                         "train.keep_checkpoint_every=0"]))
    ckpt = load_checkpoint(run)
    assert ckpt["step"] == 4 and bool(ckpt["model"]["quantizer.initialized"])
    with open(run / "log.csv") as fh:
        epochs = [r for r in csv.DictReader(fh) if r["split"] == "epoch"]
    # epoch 0's end (step 2): the usage counts all-reduced over the ranks (step 4 stops before epoch 1's end)
    assert len(epochs) == 1 and 0 < float(epochs[0]["codebook_usage"]) <= 1


def test_gpt_two_processes_match_one_process_of_the_global_batch(tokens, tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    train_transformer("cpu-small", tokens, one, overrides=GPT_SET + ["train.batch_size=8"])
    _torchrun(["train", "transformer", "--tokens", str(tokens), "--out", str(two), "--config", "cpu-small"]
              + _sets(GPT_SET + ["train.batch_size=4"]))
    _assert_losses_follow(_train_losses(two), _train_losses(one), [1, 2, 3, 4])
    for step, loss in _val_losses(two).items():
        assert loss == pytest.approx(_val_losses(one)[step], rel=RTOL), step
    assert load_checkpoint(two)["step"] == 4
