"""Reliability: logs that do not grow, kill-safe batches, safe checkpoints, validated manifests and
command-line values, the silent oddities made loud, one writer per output folder. Each test failed before
its fix; the case catalogue of tests/fuzz_cases.py covers every class more broadly."""
from __future__ import annotations

import csv
import json
import os
import pickle
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from corrupt import GOOD_OBJ, write_corrupt_corpus
from fullformer.train.loop import TrainTask

CAR = "02958343"
REPO = Path(__file__).resolve().parents[1]
# The smallest preprocessing that is still complete (a few seconds per model on one core).
TINY = ["n_input_points=500", "voxel_resolution=16", "n_boundary_per_sigma=300", "n_surface_points=600",
        "n_fps=64", "n_uniform=200"]


def _tiny(prep_overrides=TINY):
    """TINY minus any key the preset does not know (presets gain keys while the toolkit grows)."""
    from fullformer.config import config_to_dict
    from fullformer.data.preprocess import load_prep_config

    known = config_to_dict(load_prep_config("cpu-small"))
    return [o for o in prep_overrides if o.split("=")[0] in known]


def _car_paths(synth_root, n=None):
    paths = sorted((synth_root / CAR).glob("*/models/model_normalized.obj"))
    return paths[:n] if n else paths


# --- errors.jsonl: one row per failed model ---------------------------------------------------------------

def test_errors_jsonl_holds_one_row_per_failed_model_across_reruns(tmp_path, synth_root):
    from curation.prep import run_sample_udf

    corpus = write_corrupt_corpus(tmp_path / "corpus")
    fixable = tmp_path / "corpus" / "fixable" / "model_normalized.obj"
    fixable.parent.mkdir()
    fixable.write_text(GOOD_OBJ[:-8] + "f\n")  # bare f: refused
    paths = [*corpus.values(), fixable]
    out = tmp_path / "cache"
    kw = dict(preset="cpu-small", overrides=_tiny(), model_paths=paths, progress=False)
    for _ in range(2):  # an identical re-run must not duplicate rows
        summary = run_sample_udf(None, out, **kw)
        assert summary["failed"] == len(paths)
        rows = [json.loads(line) for line in (out / "errors.jsonl").read_text().splitlines()]
        assert sorted(r["model_id"] for r in rows) == sorted([*corpus, "fixable"])
        assert all(r["path"] in r["error"] for r in rows)
    fixable.write_bytes(_car_paths(synth_root)[0].read_bytes())  # the user repairs one file
    summary = run_sample_udf(None, out, **kw)
    assert summary["done"] == 1
    rows = [json.loads(line) for line in (out / "errors.jsonl").read_text().splitlines()]
    assert sorted(r["model_id"] for r in rows) == sorted(corpus)  # the repaired model's row is gone


# --- kill safety: workers die with their parent ------------------------------------------------------------

def _children(pid: int) -> list[int]:
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.append(int(stat.parent.name))
    return kids


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc to find the worker processes")
def test_killing_the_parent_alone_stops_its_workers_and_a_rerun_finishes(synth_root, tmp_path):
    from curation.prep import run_sample_udf
    from fullformer.data.cache import list_entries

    n_total = 5
    src = tmp_path / "shapenet"
    for path in _car_paths(synth_root, n_total):
        dest = src / CAR / path.parents[1].name / "models"
        dest.mkdir(parents=True)
        shutil.copy(path, dest / path.name)
    out = tmp_path / "cache"
    cmd = [sys.executable, "-c", "from curation.cli import prep; prep()", "sample-udf", "--shapenet-dir", str(src),
           "--out", str(out), "--preset", "cpu-small", "--no-progress", "--workers", "2"]
    for item in _tiny():
        cmd += ["--set", item]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)  # its own group: the test kills only the parent
    workers: set[int] = set()
    deadline = time.time() + 120
    try:
        while len(list_entries(out)) < 2 and proc.poll() is None and time.time() < deadline:
            workers.update(_children(proc.pid))
            time.sleep(0.05)
        workers.update(_children(proc.pid))
        workers = {w for w in workers if _alive(w) and "python" in Path(f"/proc/{w}/cmdline").read_bytes().decode(
            errors="replace")}
        os.kill(proc.pid, signal.SIGKILL)  # the parent alone, not its process group
        killed_at = time.time()
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert workers, "no worker processes were seen"
    before = {p.name: p.stat().st_mtime_ns for p in list_entries(out)}
    assert 2 <= len(before) < n_total, f"kill came too late: {len(before)} of {n_total}"
    while any(_alive(w) for w in workers) and time.time() < killed_at + 10:
        time.sleep(0.05)
    stopped_after = time.time() - killed_at
    leftover = [w for w in workers if _alive(w)]
    for w in leftover:  # clean up before failing
        os.kill(w, signal.SIGKILL)
    assert not leftover, f"workers {leftover} still running {stopped_after:.1f} s after the parent's death"
    assert stopped_after < 5.0
    time.sleep(1.0)
    after = {p.name: p.stat().st_mtime_ns for p in list_entries(out)}
    assert after == before, "an entry was written after the parent's death"
    assert all(ns < killed_at * 1e9 for ns in after.values())

    summary = run_sample_udf(src, out, preset="cpu-small", overrides=_tiny(), progress=False)
    assert summary["skipped"] == len(before) and summary["done"] == n_total - len(before)
    assert summary["failed"] == 0
    assert all((out / name).stat().st_mtime_ns == ns for name, ns in before.items()), "finished work was redone"


def test_in_process_and_remote_workers_are_not_armed():
    from fullformer.fileio import stop_with_parent

    assert stop_with_parent(os.getpid()) is False  # sequential backend: the batch process itself
    assert stop_with_parent(os.getppid() + 100000) is False  # not our parent (e.g. a Dask/Ray worker)


# --- checkpoints load with weights_only=True ---------------------------------------------------------------

class _Payload:
    def __init__(self, flag):
        self.flag = flag

    def __reduce__(self):  # what a malicious .pt does: run a call while being unpickled
        return (Path.touch, (Path(self.flag),))


def test_malicious_checkpoint_is_refused_and_runs_nothing(tmp_path):
    from fullformer.checkpoint import CheckpointError, load_checkpoint

    flag = tmp_path / "pwned"
    bad = tmp_path / "run" / "checkpoints" / "last.pt"
    bad.parent.mkdir(parents=True)
    torch.save({"format": "fullformer-checkpoint", "format_version": 1, "kind": "vqudf", "x": _Payload(flag)}, bad)
    with open(tmp_path / "plain.pkl", "wb") as fh:  # the same trick through plain pickle does run
        pickle.dump(_Payload(tmp_path / "control"), fh)
    with open(tmp_path / "plain.pkl", "rb") as fh:
        pickle.load(fh)
    assert (tmp_path / "control").exists()
    with pytest.raises(CheckpointError, match="refused to load.*could run arbitrary code") as info:
        load_checkpoint(tmp_path / "run")
    assert str(bad) in str(info.value)
    assert not flag.exists()


def test_checkpoint_restores_every_rng_exactly(tmp_path):
    import random

    from fullformer.checkpoint import load_checkpoint, save_checkpoint, set_rng_state

    model = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(model.parameters())
    model(torch.randn(4, 3)).sum().backward()
    opt.step()
    random.random(), np.random.normal(), torch.rand(1)  # move every generator off its seed
    save_checkpoint(tmp_path / "a.pt", kind="t", model=model, optimizer=opt, config={"x": [1, 2]})
    expected = (random.random(), np.random.normal(), float(torch.rand(1)))
    ckpt = load_checkpoint(tmp_path / "a.pt", kind="t")
    set_rng_state(ckpt["rng"])
    assert (random.random(), np.random.normal(), float(torch.rand(1))) == expected
    assert torch.equal(ckpt["model"]["weight"], model.state_dict()["weight"])


# --- log.csv of a resumed run ------------------------------------------------------------------------------

class _EpochTask(TrainTask):
    """A real (tiny) regression task whose epoch ends after 2 steps (batch 2 of 4 samples) with an epoch row.
    ``crash_at``: the loss raises at that step, as a kill after the step's checkpoint would stop the run."""

    kind = "toy"

    def __init__(self, crash_at=None):
        torch.manual_seed(0)
        self.model = torch.nn.Linear(2, 1)
        x = torch.randn(4, 2)
        self.data = torch.utils.data.TensorDataset(x, x.sum(1, keepdim=True))
        self.crash_at, self.steps = crash_at, 0

    def train_dataset(self):
        return self.data

    def loss(self, model, batch):
        if self.steps == self.crash_at:
            raise KeyboardInterrupt
        self.steps += 1
        x, y = batch
        return torch.nn.functional.mse_loss(model(x), y), {}

    def on_epoch_end(self, epoch, ctx):
        return {"epoch_marker": float(epoch)}

    def config_dict(self):
        return {"task": "toy"}


def test_resumed_run_does_not_repeat_the_row_at_the_resume_step(tmp_path):
    from fullformer.train.loop import TrainConfig, run_training

    cfg = TrainConfig(batch_size=2, max_steps=4, checkpoint_every=2, val_every=0, log_every=1, progress=False,
                      device="cpu")
    run_training(_EpochTask(), cfg, tmp_path / "full")
    with pytest.raises(KeyboardInterrupt):  # checkpoint at step 2, epoch row at step 2, then "killed"
        run_training(_EpochTask(crash_at=3), cfg, tmp_path / "cut")
    run_training(_EpochTask(), cfg, tmp_path / "cut", resume=True)

    def rows(run):
        with open(run / "log.csv") as fh:
            return [(r["step"], r["epoch"], r["split"]) for r in csv.DictReader(fh)]

    cut = rows(tmp_path / "cut")
    assert len(cut) == len(set(cut)), f"repeated rows: {cut}"
    assert [r for r in cut if r[2] != "val"] == [r for r in rows(tmp_path / "full") if r[2] != "val"]


def test_max_steps_below_one_is_refused_before_any_folder(tmp_path):
    from fullformer.cli import main
    from fullformer.train.loop import TrainConfig, run_training

    with pytest.raises(ValueError, match="max_steps must be >= 1"):
        run_training(_EpochTask(), TrainConfig(progress=False), tmp_path / "run", max_steps=-5)
    res = CliRunner().invoke(main, ["train", "vqudf", "--cache", str(tmp_path), "--out", str(tmp_path / "r"),
                                    "--config", "cpu-small", "--max-steps", "-5"])
    assert res.exit_code == 2 and "--max-steps" in res.output and "-5" in res.output, res.output
    assert not (tmp_path / "run").exists() and not (tmp_path / "r").exists()


# --- command-line values checked before any work -------------------------------------------------------------

@pytest.mark.parametrize("args, needle", [
    (["--workers", "0"], "--workers"), (["--workers", "-3"], "--workers"), (["--seed", "-1"], "--seed")])
def test_prep_cli_refuses_bad_values_before_work(tmp_path, args, needle):
    from curation.cli import curate, prep

    src = tmp_path / "src"
    (src / CAR).mkdir(parents=True)
    res = CliRunner().invoke(prep, ["sample-udf", "--shapenet-dir", str(src), "--out", str(tmp_path / "out"),
                                    "--preset", "cpu-small", "--no-progress", *args])
    assert res.exit_code == 2 and needle in res.output and "Traceback" not in res.output, res.output
    assert not (tmp_path / "out").exists()
    if needle == "--workers":
        res = CliRunner().invoke(curate, ["filter", "--shapenet-dir", str(src), "--out", str(tmp_path / "cur"),
                                          "--backend", "open3d", *args])
        assert res.exit_code == 2 and needle in res.output, res.output
        assert not (tmp_path / "cur").exists()


def test_prep_library_checks_workers_and_seed(tmp_path):
    from curation.prep import run_sample_udf

    for kw in ({"workers": 0}, {"workers": -3}, {"workers": 10 ** 4}, {"seed": -1}, {"seed": 2 ** 32}):
        with pytest.raises(ValueError, match=r"(workers|seed)=.* is out of range"):
            run_sample_udf(tmp_path, tmp_path / "out", preset="cpu-small", **kw)
    assert not (tmp_path / "out").exists()


# --- manifests: ids validated, tampered files refused, extras reported -------------------------------------

def _manifest(path, ids, synset=CAR, sha=None):
    models = [{"id": i, "split": "train", "interior_ratio": 0.5, "n_points": 1, "n_interior": 1, "faces": 1,
               "sha256": (sha or {}).get(i, "0" * 64)} for i in ids]
    counts = {"selected": len(ids), "train": len(ids), "val": 0, "test": 0}
    path.write_text(json.dumps({"schema_version": 1, "name": "t", "source": {"synset": synset}, "curation": {},
                                "counts": counts, "models": models}))
    return path


@pytest.mark.parametrize("ids, synset, needle", [
    (["../../../../etc"], CAR, "model id '../../../../etc' is not a plain id"),
    (["a" * 31 + "/"], CAR, "is not a plain id"),
    (["..", "0" * 32], CAR, "model id '..' is not a plain id"),
    (["0" * 32], "02958343/..", "synset '02958343/..' is not a plain id"),
    ([""], CAR, "is not a plain id"),
    (["0" * 32 + "\x00"], CAR, "is not a plain id"),
])
def test_manifest_ids_are_validated_before_any_file_is_touched(tmp_path, ids, synset, needle):
    from curation.manifest import ManifestError, load_manifest
    from curation.prep import run_sample_udf

    m = _manifest(tmp_path / "manifest.json", ids, synset)
    with pytest.raises(ManifestError, match=re.escape(needle)) as info:
        load_manifest(m)
    assert str(m) in str(info.value)
    with pytest.raises(ManifestError):
        run_sample_udf(tmp_path, tmp_path / "out", preset="cpu-small", manifest=m, progress=False)
    assert not list((tmp_path / "out").glob("*"))  # nothing but the (empty) cache folder


def test_sample_udf_refuses_a_model_changed_since_the_manifest(synth_root, tmp_path):
    from curation.prep import run_sample_udf
    from fullformer.meshio import file_sha256

    src = tmp_path / "shapenet"
    paths = []
    for path in _car_paths(synth_root, 2):
        dest = src / CAR / path.parents[1].name / "models"
        dest.mkdir(parents=True)
        paths.append(Path(shutil.copy(path, dest / path.name)))
    ids = [p.parents[1].name for p in paths]
    m = _manifest(tmp_path / "manifest.json", ids, sha={i: file_sha256(p) for i, p in zip(ids, paths)})
    with open(paths[1], "a") as fh:
        fh.write("# edited after publishing\n")
    out = tmp_path / "cache"
    summary = run_sample_udf(src, out, preset="cpu-small", overrides=_tiny(), manifest=m, progress=False)
    assert (summary["done"], summary["failed"]) == (1, 1)
    (row,) = [json.loads(line) for line in (out / "errors.jsonl").read_text().splitlines()]
    assert row["model_id"] == ids[1] and "changed since the manifest" in row["error"] and str(paths[1]) in row["error"]
    summary = run_sample_udf(src, out, preset="cpu-small", overrides=_tiny(), manifest=m, progress=False,
                             allow_changed=True)
    assert (summary["done"], summary["skipped"], summary["changed"], summary["failed"]) == (1, 1, 1, 0)
    assert not (out / "errors.jsonl").exists()


def test_verify_reports_models_the_manifest_does_not_list(synth_root, tmp_path):
    from curation.cli import curate
    from curation.manifest import verify
    from fullformer.meshio import file_sha256

    src = tmp_path / "shapenet"
    paths = []
    for path in _car_paths(synth_root, 3):
        dest = src / CAR / path.parents[1].name / "models"
        dest.mkdir(parents=True)
        paths.append(Path(shutil.copy(path, dest / path.name)))
    ids = [p.parents[1].name for p in paths[:2]]
    m = _manifest(tmp_path / "manifest.json", ids, sha={i: file_sha256(p) for i, p in zip(ids, paths)})
    report = verify(m, src)
    assert report["ok"] and [e["id"] for e in report["extra"]] == [paths[2].parents[1].name]
    assert not verify(m, src, strict=True)["ok"]
    args = ["verify", "--manifest", str(m), "--shapenet-dir", str(src)]
    res = CliRunner().invoke(curate, args)
    assert res.exit_code == 0 and "WARNING extra" in res.output and "1 unlisted" in res.output, res.output
    res = CliRunner().invoke(curate, args + ["--strict"])
    assert res.exit_code == 1 and "EXTRA" in res.output, res.output


# --- silent oddities made loud -------------------------------------------------------------------------------

def test_evaluating_clouds_of_one_point_warns(tmp_path):
    from fullformer.meshio import write_ply_points
    from fullformer.metrics.cloudsets import load_cloud_set

    rng = np.random.default_rng(0)
    for folder, n in (("one", 1), ("many", 64)):
        (tmp_path / folder).mkdir()
        for i in range(2):
            write_ply_points(tmp_path / folder / f"c{i}.ply", rng.normal(size=(n, 3)).astype(np.float32))
    with pytest.warns(UserWarning, match="a cloud of 1 point"):
        load_cloud_set(tmp_path / "one", n_points=32)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_cloud_set(tmp_path / "many", n_points=32)


@pytest.mark.slow
def test_reconstruct_with_an_undertrained_model_says_no_surface_was_found(synth_root, tmp_path):
    from fullformer.cli import main
    from fullformer.data.cache import entry_path, save_entry
    from fullformer.data.preprocess import load_prep_config, preprocess_mesh
    from fullformer.train.vqudf_task import train_vqudf

    prep = load_prep_config("cpu-small", overrides=[o for o in _tiny() if not o.startswith("voxel_resolution")])
    entry = preprocess_mesh(_car_paths(synth_root, 1)[0], prep, seed=0)  # the model's own voxel resolution
    target = save_entry(entry_path(tmp_path / "cache", entry.model_id), entry) or entry_path(tmp_path / "cache",
                                                                                            entry.model_id)
    train_vqudf("cpu-small", tmp_path / "cache", tmp_path / "run", max_steps=1,
                overrides=["train.progress=false", "train.val_every=0", "data.n_points=256", "train.batch_size=1"])
    # A field that never comes near a surface (a diverged or badly initialised decoder): its output layer set
    # to the constant 1.0. (A one-step model may already put a soft minimum near the input.)
    ckpt_path = tmp_path / "run" / "checkpoints" / "last.pt"
    ckpt = torch.load(ckpt_path, weights_only=True)
    ckpt["model"]["decoder.out.weight"].zero_()
    ckpt["model"]["decoder.out.bias"].fill_(1.0)
    torch.save(ckpt, ckpt_path)
    out = tmp_path / "rec.ply"
    res = CliRunner().invoke(main, ["reconstruct", "--run", str(tmp_path / "run"), "--input", str(target),
                                    "--out", str(out), "--points", "200"])
    assert res.exit_code == 1, res.output
    assert "no surface found" in res.output and str(target) in res.output, res.output


def test_checkpoint_written_before_the_change_still_loads(tmp_path):
    """Format-1 files kept numpy's RNG state as a tuple with an array: its few numpy types are allow-listed."""
    import random

    from fullformer.checkpoint import load_checkpoint, set_rng_state

    path = tmp_path / "old.pt"
    torch.save({"format": "fullformer-checkpoint", "format_version": 1, "kind": "t", "model": {},
                "rng": {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state(),
                        "cuda": None}}, path)
    expected = np.random.normal()
    ckpt = load_checkpoint(path, kind="t")
    set_rng_state(ckpt["rng"])
    assert np.random.normal() == expected


def test_cosine_schedule_decays_to_lr_final_and_a_resumed_run_follows_it(tmp_path):
    """lr_at: lr at step 0, lr * lr_final at the last step, monotone between; the loop sets it every step
    (logged as ``lr``) and a run cut at step 3 and resumed logs the uninterrupted run's rates and losses."""
    from fullformer.models.ranges import RangeError
    from fullformer.train.loop import TrainConfig, lr_at, run_training

    cfg = TrainConfig(lr=1e-2, lr_schedule="cosine", lr_final=0.1, batch_size=2, max_steps=6, checkpoint_every=1,
                      val_every=0, log_every=1, progress=False, device="cpu")
    rates = [lr_at(cfg, s, 6) for s in range(6)]
    assert rates[0] == pytest.approx(1e-2) and rates[-1] == pytest.approx(1e-3)
    assert all(a > b for a, b in zip(rates, rates[1:]))
    assert lr_at(TrainConfig(lr=1e-2), 5, 6) == pytest.approx(1e-2)   # constant: unchanged
    run_training(_EpochTask(), cfg, tmp_path / "full")
    with pytest.raises(KeyboardInterrupt):
        run_training(_EpochTask(crash_at=3), cfg, tmp_path / "cut")
    run_training(_EpochTask(), cfg, tmp_path / "cut", resume=True)

    def logged(run):
        with open(run / "log.csv") as fh:
            return [(int(r["step"]), float(r["lr"]), float(r["loss"])) for r in csv.DictReader(fh)
                    if r["split"] == "train"]

    full = logged(tmp_path / "full")
    assert [round(lr, 8) for _, lr, _ in full] == [round(r, 8) for r in rates]
    assert logged(tmp_path / "cut") == full
    with pytest.raises(RangeError, match="lr_schedule"):
        TrainConfig(lr_schedule="step")
