"""Latent transformer: token order and files, KV cache, learning, sampling, `fullformer sample` end to end."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

from fullformer.data.tokens import (TokenError, TokenSet, cell_position, grid_to_sequence, load_token_set,
                                    save_token_set, sequence_to_grid, split_path, token_cell)
from fullformer.frame import cell_centers, inside_frame
from fullformer.generate import SamplingSettings, filter_logits, generate
from fullformer.models.gpt import GPT, GPTModelConfig, make_inputs, sequence_loss
from fullformer.runs import load_run

QUIET = ["train.progress=false", "train.device=cpu"]


# --- order -------------------------------------------------------------------------------------------------

def test_grid_sequence_order_matches_cell_centers():
    k = 4
    grid = torch.arange(2 * k ** 3).reshape(2, k, k, k)
    seq = grid_to_sequence(grid)
    assert seq.shape == (2, k ** 3)
    assert torch.equal(sequence_to_grid(seq, k), grid)
    centers = cell_centers(k)
    for pos in (0, 1, 5, 17, k ** 3 - 1):
        ix, iy, iz = token_cell(pos, k)
        assert seq[1, pos] == grid[1, ix, iy, iz]
        assert cell_position(ix, iy, iz, k) == pos
        np.testing.assert_allclose(centers[pos], (np.array([ix, iy, iz]) + 0.5) / k - 0.5)
    assert token_cell(1, k) == (0, 0, 1)  # z fastest
    assert token_cell(k * k, k) == (1, 0, 0)  # x slowest
    with pytest.raises(ValueError):
        token_cell(k ** 3, k)


# --- KV cache ------------------------------------------------------------------------------------------------

def _tiny(v=16, k=3, **kw):
    torch.manual_seed(0)
    return GPT(GPTModelConfig(codebook_size=v, grid_size=k, block_size=k ** 3 + 2, n_layer=2, n_head=2,
                              n_embd=32, **kw)).eval()


def test_cached_and_uncached_logits_agree_at_every_position():
    model = _tiny()
    codes = torch.randint(0, 16, (3, 27))
    inputs, _ = make_inputs(codes, model.cfg)
    with torch.no_grad():
        full = model(inputs)  # (3, 28, 18)
        cache = model.new_cache(3)
        stepwise = torch.cat([model(inputs[:, i:i + 1], cache) for i in range(inputs.shape[1])], dim=1)
        cache = model.new_cache(3)  # prefill in chunks (mask with a cached prefix)
        chunked = torch.cat([model(inputs[:, a:b], cache) for a, b in ((0, 10), (10, 11), (11, 28))], dim=1)
    assert stepwise.shape == full.shape == chunked.shape
    torch.testing.assert_close(stepwise, full, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(chunked, full, atol=1e-5, rtol=1e-5)
    # A different prefix changes later logits (the cache really carries the context)
    other = inputs.clone()
    other[:, 1] = (other[:, 1] + 1) % 16
    with torch.no_grad():
        assert not torch.allclose(model(other)[:, 5], full[:, 5])


def test_sampling_cached_matches_uncached_and_is_seeded():
    model = _tiny()
    a = generate(model, 5, seed=3, batch_size=2)
    b = generate(model, 5, seed=3, batch_size=5, use_cache=False)
    assert a.shape == (5, 27) and a.dtype == torch.long
    assert torch.equal(a, b)  # same tokens, whatever the path and batch size
    assert int(a.min()) >= 0 and int(a.max()) < 16  # never [START]/[END] at code positions
    assert not torch.equal(a, generate(model, 5, seed=4))
    assert torch.equal(generate(model, 2, seed=3, indices=[3, 4]), a[3:5])  # per-sample streams (resume)
    greedy = generate(model, 2, seed=0, settings=SamplingSettings(top_k=1))
    assert torch.equal(greedy, generate(model, 2, seed=9, settings=SamplingSettings(top_p=1e-6)))


def test_filter_logits_top_k_top_p_temperature():
    logits = torch.log(torch.tensor([[0.5, 0.25, 0.15, 0.1]]))
    p = filter_logits(logits, SamplingSettings(top_k=2))
    torch.testing.assert_close(p, torch.tensor([[2 / 3, 1 / 3, 0.0, 0.0]]))
    p = filter_logits(logits, SamplingSettings(top_p=0.7))  # 0.5 + 0.25 reaches 0.7
    torch.testing.assert_close(p, torch.tensor([[2 / 3, 1 / 3, 0.0, 0.0]]))
    cold = filter_logits(logits, SamplingSettings(temperature=0.1))
    assert cold[0, 0] > 0.99
    with pytest.raises(ValueError):
        SamplingSettings(temperature=0).check()


def test_specials_have_their_own_ids_and_corruption_keeps_targets():
    cfg = GPTModelConfig(codebook_size=10, grid_size=2, block_size=10)
    assert (cfg.start_id, cfg.end_id, cfg.vocab_size) == (10, 11, 12)
    codes = torch.randint(0, 10, (64, 8))
    inputs, targets = make_inputs(codes, cfg, keep=0.3)
    assert torch.all(inputs[:, 0] == 10) and torch.all(targets[:, -1] == 11)
    assert torch.equal(targets[:, :-1], codes)
    kept = (inputs[:, 1:] == codes).float().mean().item()
    assert 0.3 < kept < 0.5  # 30% kept + 10% of the replacements hit the same code by chance
    with pytest.raises(ValueError):
        GPT(GPTModelConfig(codebook_size=10, grid_size=4, block_size=64))  # needs >= 65


# --- learning a synthetic distribution ----------------------------------------------------------------------

V, K = 8, 3


def _markov(rng, n, nxt):
    s = np.zeros((n, K ** 3), np.int64)
    s[:, 0] = rng.integers(0, V, n)
    for t in range(1, K ** 3):
        s[:, t] = np.where(rng.random(n) < 0.8, nxt[s[:, t - 1], 0], nxt[s[:, t - 1], 1])
    return s


@pytest.fixture(scope="module")
def markov_tokens(tmp_path_factory):
    """A first-order Markov chain over 8 codes (each code has 2 successors, p = 0.8 / 0.2), K = 3."""
    root = tmp_path_factory.mktemp("markov")
    rng = np.random.default_rng(0)
    nxt = rng.integers(0, V, size=(V, 2))
    for split, n in (("train", 256), ("val", 64), ("test", 0)):
        save_token_set(split_path(root, split),
                       TokenSet(split, [f"m{i}" for i in range(n)], _markov(rng, n, nxt), V, K, "f" * 64))
    return root


def _markov_cfg(steps=120):
    return {"model": {"codebook_size": V, "grid_size": K, "block_size": K ** 3 + 2, "n_layer": 2, "n_head": 2,
                      "n_embd": 32},
            "train": {"lr": 3e-3, "betas": [0.9, 0.95], "batch_size": 16, "max_steps": steps, "val_every": 0,
                      "checkpoint_every": 0, "log_every": 5, "progress": False, "device": "cpu"}}


def test_tiny_gpt_learns_markov_chain(markov_tokens, tmp_path):
    from fullformer.train.transformer_task import train_transformer

    summary = train_transformer(_markov_cfg(), markov_tokens, tmp_path / "run")
    assert summary["steps"] == 120 and (tmp_path / "run" / "curves.png").is_file()
    train, val = load_token_set(split_path(markov_tokens, "train")), load_token_set(split_path(markov_tokens, "val"))
    freq = np.bincount(train.sequences.ravel(), minlength=V) / train.sequences.size
    unigram_nll = float(-np.log(freq[val.sequences]).mean())  # ~1.9 nats
    run = load_run(tmp_path / "run", "gpt")
    model, cfg, sha = run.model, run.config, run.sha256
    assert len(sha) == 64 and cfg.model.codebook_size == V
    with torch.no_grad():
        nll = float(sequence_loss(model, torch.as_tensor(val.sequences)))
    # entropy rate of the chain ~0.54 nats/token; a model that learnt nothing sits at the unigram NLL
    assert nll < 0.5 * unigram_nll, (nll, unigram_nll)
    # generated sequences follow the chain: most transitions are one of the two allowed successors
    rng = np.random.default_rng(0)
    nxt = rng.integers(0, V, size=(V, 2))
    s = generate(model, 16, seed=0).numpy()
    allowed = (s[:, 1:] == nxt[s[:, :-1], 0]) | (s[:, 1:] == nxt[s[:, :-1], 1])
    assert allowed.mean() > 0.9


def test_transformer_resume_continues_the_same_trajectory(markov_tokens, tmp_path):
    from fullformer.train.transformer_task import train_transformer

    cfg = _markov_cfg(steps=10)
    cfg["train"].update(log_every=1, checkpoint_every=5)
    cfg["model"]["keep"] = 0.5  # corruption draws from the RNG: resume must restore it
    train_transformer(cfg, markov_tokens, tmp_path / "full")
    train_transformer(cfg, markov_tokens, tmp_path / "cut", max_steps=5)
    train_transformer(None, markov_tokens, tmp_path / "cut", resume=True)

    def losses(run):
        with open(run / "log.csv") as fh:
            return [float(r["loss"]) for r in csv.DictReader(fh) if r["split"] == "train"]

    assert len(losses(tmp_path / "full")) == 10
    np.testing.assert_allclose(losses(tmp_path / "cut"), losses(tmp_path / "full"), rtol=1e-5)


# --- clear errors --------------------------------------------------------------------------------------------

def test_corrupt_token_file_is_a_clear_error(markov_tokens, tmp_path):
    bad = tmp_path / "train.npz"
    bad.write_bytes(split_path(markov_tokens, "train").read_bytes()[:300])
    with pytest.raises(TokenError, match="train.npz.*unreadable"):
        load_token_set(bad)
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(TokenError, match="other.npz.*missing keys"):
        load_token_set(tmp_path / "other.npz")
    out_of_range = TokenSet("train", ["a"], np.full((1, 27), 9), V, K, "f" * 64)
    save_token_set(tmp_path / "range.npz", out_of_range)
    with pytest.raises(TokenError, match="range.npz.*outside"):
        load_token_set(tmp_path / "range.npz")


def test_vocabulary_comes_from_the_token_set_and_a_stated_mismatch_is_caught_before_training(markov_tokens,
                                                                                               tmp_path):
    import yaml

    from fullformer.config import ConfigError
    from fullformer.train.transformer_task import train_transformer

    for override, needle in (("model.codebook_size=64", r"model\.codebook_size=64, but the token set .* 8"),
                             ("model.grid_size=8", r"model\.grid_size=8, but the token set .* 3")):
        with pytest.raises(ConfigError, match=needle):
            train_transformer("cpu-small", markov_tokens, tmp_path / "run", overrides=QUIET + [override])
        assert not (tmp_path / "run").exists()
    # the preset states none of the three: they come from the token set (V = 8, K = 3) into the run's records
    train_transformer("cpu-small", markov_tokens, tmp_path / "ok", max_steps=1, overrides=QUIET + [
        "model.n_layer=1", "model.n_embd=32", "model.n_head=2", "train.batch_size=2", "train.val_every=0"])
    cfg = load_run(tmp_path / "ok", "gpt").config
    assert (cfg.model.codebook_size, cfg.model.grid_size, cfg.model.block_size) == (V, K, K ** 3 + 2)
    saved = yaml.safe_load((tmp_path / "ok" / "config.yaml").read_text())["model"]
    assert (saved["codebook_size"], saved["grid_size"], saved["block_size"]) == (V, K, K ** 3 + 2)


# --- end to end: cache -> VQUDF -> encode -> GPT -> `fullformer sample` ---------------------------------------

def _write_tiny_cache(root, n=6, resolution=32, n_query=1024, seed=0):
    """Six box 'cars' with a seat block inside, as real cache entries (exact UDFs)."""
    import trimesh

    from fullformer.data.cache import CacheEntry, entry_path, pack_voxels, save_entry, write_splits
    from fullformer.frame import nearest_node_index, normalize_mesh
    from fullformer.geometry.udf import unsigned_distance

    rng = np.random.default_rng(seed)
    ids = []
    for i in range(n):
        hull = trimesh.creation.box(extents=[1.0, 0.4 + 0.05 * (i % 3), 0.45])
        seat = trimesh.creation.box(extents=[0.15, 0.15, 0.3])
        seat.apply_translation([0.1 * (i % 2) - 0.05, -0.05, 0.0])
        mesh, tf = normalize_mesh(trimesh.util.concatenate([hull, seat]))
        surf = np.asarray(trimesh.sample.sample_surface(mesh, 3000, seed=i)[0], dtype=np.float32)
        occ = np.zeros((resolution,) * 3, bool)
        occ[tuple(nearest_node_index(surf, resolution).T)] = True
        sigmas = np.array([0.08, 0.02, 0.003], np.float32)
        bp = np.stack([surf[rng.integers(0, len(surf), n_query)] + rng.normal(0, s, (n_query, 3))
                       for s in sigmas]).astype(np.float32)
        udf = unsigned_distance(mesh.vertices, mesh.faces, bp.reshape(-1, 3)).reshape(3, n_query)
        up = np.random.default_rng([seed, i, 19]).uniform(-0.5, 0.5, (n_query, 3)).astype(np.float32)  # far field
        mid = f"{i:032x}"
        save_entry(entry_path(root, mid), CacheEntry(
            model_id=mid, synset="02958343", preset="test", seed=seed, source_sha256="0" * 64,
            frame_center=tf.center, frame_scale=tf.scale, input_points=surf, voxel_resolution=resolution,
            voxels_packed=pack_voxels(occ), sigmas=sigmas, boundary_points=bp, boundary_udf=udf,
            surface_points=surf, surface_fps=surf[:2048], uniform_points=up,
            uniform_udf=unsigned_distance(mesh.vertices, mesh.faces, up).astype(np.float32)))
        ids.append(mid)
    write_splits(root, {"train": ids[:4], "val": ids[4:5], "test": ids[5:]})


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    from click.testing import CliRunner

    from fullformer.cli import main
    from fullformer.train.transformer_task import train_transformer
    from fullformer.train.vqudf_task import train_vqudf

    root = tmp_path_factory.mktemp("e2e")
    _write_tiny_cache(root / "cache")
    train_vqudf("cpu-small", root / "cache", root / "vqudf", max_steps=60,  # enough for a field with a surface
                overrides=QUIET + ["train.val_every=0", "train.checkpoint_every=0", "data.n_points=512",
                                   "train.batch_size=2"])
    res = CliRunner().invoke(main, ["encode", "--vqudf", str(root / "vqudf"), "--cache", str(root / "cache"),
                                    "--out", str(root / "tokens"), "--device", "cpu"])
    assert res.exit_code == 0, res.output
    train_transformer("cpu-small", root / "tokens", root / "gpt", max_steps=10,
                      overrides=QUIET + ["model.n_layer=1", "model.n_embd=32", "model.n_head=2",
                                         "train.val_every=0", "train.checkpoint_every=0", "train.batch_size=4"])
    return root


def test_encode_writes_fresh_token_sets(pipeline):
    from fullformer.checkpoint import checkpoint_sha256

    sha = checkpoint_sha256(pipeline / "vqudf")
    sizes = {}
    for split in ("train", "val", "test"):
        ts = load_token_set(split_path(pipeline / "tokens", split))
        assert ts.vqudf_sha256 == sha and ts.codebook_size == 64 and ts.grid_size == 8
        assert ts.sequences.shape == (len(ts.ids), 512)
        sizes[split] = len(ts)
    assert sizes == {"train": 4, "val": 1, "test": 1}
    summary = json.loads((pipeline / "tokens" / "tokens.json").read_text())
    assert summary["vqudf_sha256"] == sha


def test_fullformer_sample_writes_valid_clouds(pipeline, tmp_path):
    from click.testing import CliRunner

    from fullformer.cli import main

    out = tmp_path / "samples"
    args = ["sample", "--vqudf", str(pipeline / "vqudf"), "--transformer", str(pipeline / "gpt"), "--n", "2",
            "--out", str(out), "--points", "2000", "--preview-engine", "matplotlib", "--batch-size", "2",
            "--top-k", "20", "--device", "cpu"]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    rec = json.loads((out / "samples.json").read_text())
    assert rec["complete"] and len(rec["samples"]) == 2 and rec["settings"]["top_k"] == 20
    assert len(rec["settings"]["vqudf_sha256"]) == 64 and rec["transformer_checkpoint"].endswith("last.pt")
    for i in range(2):
        with np.load(out / f"sample_{i:03d}.npz") as d:
            pts, sub, tokens = d["points"], d["points_2048"], d["tokens"]
        # a 60-step VQUDF decoding 10-step GPT codes may find little surface: this test is about the files
        # (their quality is the demo's and the overfit test's job); whatever was found is valid and recorded
        assert pts.ndim == 2 and pts.shape[1] == 3 and len(pts) <= 2000 and np.all(np.isfinite(pts))
        assert inside_frame(pts).all() and rec["samples"][i]["n_points"] == len(pts)
        assert sub.shape == ((2048, 3) if len(pts) else (0, 3)) and tokens.shape == (512,) and tokens.max() < 64
        assert (out / f"sample_{i:03d}.ply").stat().st_size >= len(pts) * 12
        assert (out / f"sample_{i:03d}.png").stat().st_size > 1000
        assert rec["samples"][i]["preview"] == {"file": f"sample_{i:03d}.png", "renderer": "matplotlib"}
    assert rec["previews"]["engine"] == "matplotlib" and rec["previews"]["n"] == 2
    # resume: finished samples are not redone; a folder from other settings is refused
    mtime = (out / "sample_000.npz").stat().st_mtime_ns
    (out / "sample_001.png").unlink()
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    assert (out / "sample_000.npz").stat().st_mtime_ns == mtime and (out / "sample_001.png").is_file()
    rec = json.loads((out / "samples.json").read_text())
    assert rec["previews"]["n"] == 1 and rec["samples"][1]["preview"]["renderer"] == "matplotlib"
    res = CliRunner().invoke(main, args[:-4] + ["--seed", "5", "--device", "cpu"])
    assert res.exit_code != 0 and "other settings" in res.output


def test_sample_killed_mid_run_resumes_to_the_uninterrupted_outputs(pipeline, tmp_path):
    """kill -9 of `fullformer sample` after its first shape: the re-run (also with a larger --n) redoes only
    what is missing and ends with the same clouds as a run that was never interrupted."""
    import os
    import signal
    import subprocess
    import sys
    import time

    def cmd(out, n):
        return [sys.executable, "-m", "fullformer.cli", "sample", "--vqudf", str(pipeline / "vqudf"), "--transformer",
                str(pipeline / "gpt"), "--n", str(n), "--out", str(out), "--points", "1500", "--preview-engine",
                "none", "--batch-size", "1", "--device", "cpu"]

    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    subprocess.run(cmd(whole, 3), check=True, env=env, capture_output=True, timeout=600)
    proc = subprocess.Popen(cmd(killed, 2), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while not (killed / "sample_000.json").exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert (killed / "sample_000.json").exists()
    res = subprocess.run(cmd(killed, 3), env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    rec = json.loads((killed / "samples.json").read_text())
    assert rec["complete"] and [s["index"] for s in rec["samples"]] == [0, 1, 2]
    for i in range(3):
        with np.load(whole / f"sample_{i:03d}.npz") as a, np.load(killed / f"sample_{i:03d}.npz") as b:
            assert np.array_equal(a["points"], b["points"]) and np.array_equal(a["tokens"], b["tokens"])


def test_release_weights_load_by_name_and_sample_like_the_runs(pipeline, tmp_path, monkeypatch):
    """A release (model-only files + release.json) is a few times smaller than the run's checkpoint, loads by
    name, and samples exactly what the run folders sample."""
    from click.testing import CliRunner

    import fullformer.weights as weights
    from fullformer.checkpoint import CheckpointError
    from fullformer.cli import main
    from fullformer.runs import load_run

    folder = weights.make_release("tiny", {"vqudf": pipeline / "vqudf", "gpt": pipeline / "gpt"},
                                  notes="test weights", root=tmp_path / "weights")
    rec = json.loads((folder / "release.json").read_text())
    assert set(rec["files"]) == {"vqudf", "gpt"} and rec["files"]["vqudf"]["step"] == 60
    assert (folder / "vqudf.pt").stat().st_size < 0.6 * (pipeline / "vqudf" / "checkpoints" / "last.pt").stat().st_size
    monkeypatch.setattr(weights, "WEIGHTS_DIR", tmp_path / "weights")
    run = load_run("tiny", "vqudf")
    assert run.path == folder / "vqudf.pt" and run.sha256 == rec["files"]["vqudf"]["sha256"]
    with pytest.raises(CheckpointError, match="no completion weights"):
        load_run("tiny", "completion")
    outs = {}
    for name, vq, gpt in (("by_name", "tiny", "tiny"), ("by_run", str(pipeline / "vqudf"), str(pipeline / "gpt"))):
        outs[name] = tmp_path / name
        res = CliRunner().invoke(main, ["sample", "--vqudf", vq, "--transformer", gpt, "--n", "1", "--out",
                                        str(outs[name]), "--points", "1000", "--preview-engine", "none",
                                        "--device", "cpu"])
        assert res.exit_code == 0, res.output
    with np.load(outs["by_name"] / "sample_000.npz") as a, np.load(outs["by_run"] / "sample_000.npz") as b:
        assert np.array_equal(a["points"], b["points"]) and np.array_equal(a["tokens"], b["tokens"])


def test_stale_tokens_and_mismatched_checkpoints_are_clear_errors(pipeline, tmp_path):
    import shutil

    from fullformer.sample import SampleError, check_compatible, sample_shapes
    from fullformer.train.transformer_task import train_transformer
    from fullformer.train.vqudf_task import train_vqudf

    vq_run, gpt_run = load_run(pipeline / "vqudf", "vqudf"), load_run(pipeline / "gpt", "gpt")
    check_compatible(vq_run, gpt_run)  # the pair the fixture trained
    gpt_run.config.model.codebook_size = 128
    with pytest.raises(SampleError, match="vocabulary mismatch"):
        check_compatible(vq_run, gpt_run)
    # the VQUDF moves on (2 more steps): its old tokens and the transformer trained on them are stale
    shutil.copytree(pipeline / "vqudf", tmp_path / "vqudf")
    shutil.copytree(pipeline / "tokens", tmp_path / "tokens")
    for split in ("train", "val", "test"):  # point the copied token set at the copied checkpoint
        ts = load_token_set(split_path(tmp_path / "tokens", split))
        ts.vqudf_checkpoint = str((tmp_path / "vqudf" / "checkpoints" / "last.pt").resolve())
        save_token_set(split_path(tmp_path / "tokens", split), ts)
    train_vqudf(None, pipeline / "cache", tmp_path / "vqudf", max_steps=10, resume=True)
    with pytest.raises(TokenError, match="stale token set"):
        train_transformer("cpu-small", tmp_path / "tokens", tmp_path / "gpt2", overrides=QUIET)
    with pytest.raises(SampleError, match="stale pairing"):
        sample_shapes(tmp_path / "vqudf", pipeline / "gpt", 1, tmp_path / "s", device="cpu", progress=False)


def test_paper_preset_builds_and_runs_a_short_sequence():
    from fullformer.config import load_config
    from fullformer.runs import GPTConfig, fill_from_tokens

    cfg = load_config(GPTConfig, "paper")
    assert cfg.model.codebook_size is None and cfg.model.block_size is None  # declared by the token set
    cfg = fill_from_tokens(cfg, codebook_size=8192, grid_size=16)  # the paper VQUDF's token set
    m = cfg.model
    assert (m.n_layer, m.n_head, m.codebook_size, m.grid_size, m.keep) == (12, 8, 8192, 16, 1.0)
    assert (m.start_id, m.end_id) == (8192, 8193) and m.block_size == 16 ** 3 + 2 and cfg.train.lr == 4.5e-6
    torch.manual_seed(0)
    model = GPT(m).eval()
    assert model.num_parameters() > 40e6
    codes = torch.randint(0, 8192, (1, 7))
    with torch.no_grad():
        inputs, _ = make_inputs(codes, m)
        full = model(inputs)
        cache = model.new_cache(1, max_len=8)
        step = torch.cat([model(inputs[:, i:i + 1], cache) for i in range(8)], dim=1)
    assert full.shape == (1, 8, 8194)
    torch.testing.assert_close(step, full, atol=1e-4, rtol=1e-4)
