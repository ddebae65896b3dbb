"""Completion (hull -> full shape): pair data, the hull-conditioned transformer, its sampling, and the
`fullformer train completion` / `fullformer complete` commands end to end on a tiny set of real meshes."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from fullformer.generate import generate
from fullformer.models.completion import CompletionModelConfig, CompletionTransformer, completion_loss

QUIET = ["train.progress=false", "train.device=cpu"]
SEAT_EXTENTS = np.array([0.15, 0.15, 0.3])


def _tiny_cfg(v=16, k=3, **kw):
    base = dict(codebook_size=v, grid_size=k, block_size=k ** 3 + 2, n_layer=2, n_head=2, n_embd=32,
                n_encoder_layer=2)
    base.update(kw)
    return CompletionModelConfig(**base)


# --- the model ---------------------------------------------------------------------------------------------

def test_conditional_model_sees_the_whole_hull_and_stays_causal():
    torch.manual_seed(0)
    cfg = _tiny_cfg()
    model = CompletionTransformer(cfg).eval()
    hull = torch.randint(0, cfg.codebook_size, (1, cfg.sequence_length))
    seq = torch.cat([torch.full((1, 1), cfg.start_id), torch.randint(0, cfg.codebook_size, (1, 10))], dim=1)
    with torch.no_grad():
        base = model(seq, hull)
        late = hull.clone()
        late[0, -1] = (late[0, -1] + 1) % cfg.codebook_size  # the LAST hull token
        changed = model(seq, late)
        seq2 = seq.clone()
        seq2[0, -1] = (seq2[0, -1] + 1) % cfg.codebook_size  # a later full-shape token
        causal = model(seq2, hull)
    assert (changed[0, 0] - base[0, 0]).abs().max() > 1e-4  # position 0 already sees the end of the hull
    assert torch.allclose(causal[0, :-1], base[0, :-1], atol=1e-6)  # the decoder stays causal
    with pytest.raises(ValueError, match="hull codes must have shape"):
        model(seq, hull[:, :5])


def test_kv_cached_sampling_equals_uncached_and_is_seeded():
    torch.manual_seed(1)
    cfg = _tiny_cfg()
    model = CompletionTransformer(cfg)
    hull = torch.randint(0, cfg.codebook_size, (1, cfg.sequence_length))
    bound = model.bind(hull)
    cached = generate(bound, 5, seed=3, use_cache=True, batch_size=2)
    uncached = generate(bound, 5, seed=3, use_cache=False, batch_size=5)
    assert cached.shape == (5, cfg.sequence_length) and cached.max() < cfg.codebook_size
    assert torch.equal(cached, uncached)
    assert torch.equal(generate(bound, 2, seed=3), cached[:2])
    other = generate(model.bind((hull + 1) % cfg.codebook_size), 5, seed=3)
    assert not torch.equal(other, cached)  # the hull changes what is drawn


def test_model_learns_to_read_the_end_of_the_hull_at_position_zero():
    """Pairs whose first full-shape code is the hull's LAST code: only a model that sees the whole hull
    before writing position 0 can get it right (a hull-prefix-causal model sees nothing at position 0)."""
    torch.manual_seed(0)
    cfg = _tiny_cfg(v=8, k=2, n_layer=1, n_encoder_layer=1)
    model = CompletionTransformer(cfg)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    gen = torch.Generator().manual_seed(0)

    def batch(n):
        hull = torch.randint(0, cfg.codebook_size, (n, cfg.sequence_length), generator=gen)
        full = hull.clone()
        full[:, 0] = hull[:, -1]
        return full, hull

    for _ in range(120):
        full, hull = batch(32)
        loss = completion_loss(model, full, hull, cfg)
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    full, hull = batch(256)
    from fullformer.models.gpt import make_inputs

    inputs, _ = make_inputs(full, cfg)
    with torch.no_grad():
        first = model(inputs, hull)[:, 0, :cfg.codebook_size].argmax(-1)
    assert (first == hull[:, -1]).float().mean() > 0.9  # chance: 1/8


# --- pair data + end to end ----------------------------------------------------------------------------------

def _box_car(i: int, seat: bool):
    """A closed box 'hull' (1 x ~0.45 x 0.45) with, optionally, a seat block strictly inside it."""
    import trimesh

    hull = trimesh.creation.box(extents=[1.0, 0.4 + 0.05 * (i % 3), 0.45])
    if not seat:
        return hull
    s = trimesh.creation.box(extents=SEAT_EXTENTS)
    s.apply_translation([0.1 * (i % 2) - 0.05, -0.05, 0.0])
    return trimesh.util.concatenate([hull, s])


def _seat_box_frame(mesh_source, i):
    """The seat's bbox in the toolkit frame of ``mesh_source`` (lo, hi)."""
    from fullformer.frame import frame_transform_for

    tf = frame_transform_for(mesh_source.vertices)
    c = np.array([0.1 * (i % 2) - 0.05, -0.05, 0.0])
    return tf.to_frame(c - SEAT_EXTENTS / 2), tf.to_frame(c + SEAT_EXTENTS / 2)


@pytest.fixture(scope="module")
def pairs(tmp_path_factory):
    """6 box cars with seats + 1 hull-only box, preprocessed for real, with hull inputs, a tiny VQUDF, tokens."""
    from click.testing import CliRunner

    from fullformer.cli import main
    from fullformer.data.cache import entry_path, save_entry, write_splits
    from fullformer.data.hulls import add_hull_inputs, interior_faces_fn
    from fullformer.data.preprocess import load_prep_config, preprocess_mesh
    from fullformer.geometry.interior import InteriorParams
    from fullformer.train.vqudf_task import train_vqudf

    root = tmp_path_factory.mktemp("completion")
    prep = load_prep_config("cpu_small", ["n_boundary_per_sigma=1024", "n_uniform=512", "n_surface_points=4096"])
    ids, meshes = [], {}
    for i in range(7):
        seat = i < 6
        mesh = _box_car(i, seat)
        mid = f"{i:032x}"
        path = root / "meshes" / f"{mid}.obj"
        path.parent.mkdir(parents=True, exist_ok=True)
        mesh.export(path)
        save_entry(entry_path(root / "cache", mid), preprocess_mesh(path, prep, seed=0, model_id=mid, n_threads=1))
        ids.append(mid)
        meshes[mid] = (mesh, i)
    write_splits(root / "cache", {"train": ids[:4] + ids[6:], "val": ids[4:5], "test": ids[5:6]})
    summary = add_hull_inputs(root / "cache", mask_fn=interior_faces_fn(InteriorParams(resolution=64)),
                              progress=False)
    # a slim VQUDF that overfits the 7 boxes enough in 40 steps for its field to have a surface to extract
    train_vqudf("cpu-small", root / "cache", root / "vqudf", max_steps=40,
                overrides=QUIET + ["train.val_every=0", "train.checkpoint_every=0", "data.n_points=512",
                                   "data.val_far_points=256", "train.batch_size=4", "train.lr=3e-3",
                                   "model.encoder.channels=[4,8,8,8,8,8]", "model.decoder.hidden=[64,64]"])
    res = CliRunner().invoke(main, ["encode", "--vqudf", str(root / "vqudf"), "--cache", str(root / "cache"),
                                    "--out", str(root / "tokens"), "--device", "cpu"])
    assert res.exit_code == 0, res.output
    return {"root": root, "ids": ids, "meshes": meshes, "hull_summary": summary}


def test_pair_data_holds_the_hull_without_the_seat(pairs):
    from fullformer.data.cache import entry_path, load_entry, unpack_voxels
    from fullformer.data.hulls import add_hull_inputs
    from fullformer.frame import grid_node_coords

    ids, root = pairs["ids"], pairs["root"]
    s = pairs["hull_summary"]
    assert sorted(s["added"]) == sorted(ids[:6]) and s["no_interior"] == [ids[6]] and not s["failures"]
    for mid in ids[:6]:
        entry = load_entry(entry_path(root / "cache", mid))
        r = entry.voxel_resolution
        full, hull = entry.voxels(), unpack_voxels(entry.hull_voxels_packed, r)
        assert entry.hull_voxels_packed.shape == entry.voxels_packed.shape
        lo, hi = _seat_box_frame(*pairs["meshes"][mid])
        nodes = np.stack(np.meshgrid(*(grid_node_coords(r),) * 3, indexing="ij"), axis=-1)  # [ix, iy, iz]
        near_seat = np.all((nodes > lo - 0.02) & (nodes < hi + 0.02), axis=-1)
        assert full[near_seat].sum() > 20 and hull[near_seat].sum() == 0  # the seat is in the shape, not the hull
        # every hull voxel lies on the box's surface (its exact signed distance, within a voxel diagonal), and
        # the hull has at least as many voxels as the full shape's shell part (same points on less area)
        i = pairs["meshes"][mid][1]
        q = np.abs(nodes[hull]) - np.array([1.0, 0.4 + 0.05 * (i % 3), 0.45]) / 2  # frame = source here
        sdf = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
        assert np.abs(sdf).max() <= np.sqrt(3) / (r - 1)
        assert hull.sum() >= (full & ~near_seat).sum()
    assert load_entry(entry_path(root / "cache", ids[6])).hull_voxels_packed is None  # hull-only: not a pair
    again = add_hull_inputs(root / "cache", progress=False)  # resume: nothing recomputed
    assert sorted(again["kept"]) == sorted(ids[:6]) and not again["added"]


def test_encode_writes_hull_tokens_and_pairs_match(pairs):
    from fullformer.data.hulls import hull_tokens_dir
    from fullformer.data.tokens import load_tokens
    from fullformer.train.completion_task import load_pairs

    root, ids = pairs["root"], pairs["ids"]
    hull = load_tokens(hull_tokens_dir(root / "tokens"))
    full = load_tokens(root / "tokens")
    assert sorted(hull["train"].ids) == sorted(ids[:4]) and hull["val"].ids == [ids[4]]
    assert hull["train"].sequences.shape == (4, 512) and hull["train"].vqudf_sha256 == full["train"].vqudf_sha256
    data, _ = load_pairs(root / "tokens")
    item = data["train"][0]
    assert len(data["train"]) == 4 and item["codes"].shape == (512,) and item["hull"].shape == (512,)
    row = full["train"].ids.index(data["train"].ids[0])
    assert np.array_equal(item["codes"].numpy(), full["train"].sequences[row])
    summary = json.loads((root / "tokens" / "tokens.json").read_text())
    assert summary["hull"]["n"] == {"train": 4, "val": 1, "test": 1}


@pytest.mark.slow
def test_train_and_complete_cli_end_to_end(pairs, tmp_path):
    from click.testing import CliRunner

    from fullformer.cli import main

    root = pairs["root"]
    run = tmp_path / "completion"
    res = CliRunner().invoke(main, [
        "train", "completion", "--config", "cpu-small", "--vqudf", str(root / "vqudf"), "--tokens",
        str(root / "tokens"), "--out", str(run), "--max-steps", "6", "--set", "model.n_layer=1", "--set",
        "model.n_encoder_layer=1", "--set", "model.n_embd=32", "--set", "model.n_head=2", "--set",
        "train.batch_size=2", "--set", "train.val_every=0", "--set", "train.checkpoint_every=0",
        *sum((["--set", q] for q in QUIET), [])])
    assert res.exit_code == 0, res.output
    assert "6 steps on 4 pairs" in res.output and (run / "checkpoints" / "last.pt").is_file()

    hull_mesh = root / "meshes" / f"{pairs['ids'][6]:s}.obj"  # the hull-only box
    out = tmp_path / "done"
    res = CliRunner().invoke(main, ["complete", "--vqudf", str(root / "vqudf"), "--completion", str(run), "--hull",
                                    str(hull_mesh), "--n", "2", "--out", str(out), "--points", "500",
                                    "--seed", "5", "--max-rounds", "3", "--device", "cpu", "--mesh", "bpa",
                                    "--preview-engine", "matplotlib"])
    assert res.exit_code == 0, res.output
    summary = json.loads((out / "completion.json").read_text())
    assert len(summary["completions"]) == 2 and len(summary["vqudf_sha256"]) == 64
    for i in range(2):
        stem = out / f"completion_{i:03d}"
        with np.load(stem.with_suffix(".npz")) as d:
            pts, sub, interior, tokens = d["points"], d["points_2048"], d["interior_2048"], d["tokens"]
            assert d["hull_tokens"].shape == (512,)
        assert 0 < len(pts) <= 500 and pts.shape[1:] == (3,) and np.all(np.abs(pts) <= 0.5 + 1e-6)
        assert sub.shape == (2048, 3) and interior.shape == (2048,) and tokens.max() < 64
        rec = json.loads(stem.with_suffix(".json").read_text())
        assert 0.0 <= rec["interior_fraction"] <= 1.0 and rec["hull_chamfer"] > 0 and rec["hull_to_completion"] > 0
        assert stem.with_suffix(".png").stat().st_size > 1000 and stem.with_suffix(".ply").stat().st_size > len(pts) * 12
        assert Path(f"{stem}.hull.png").stat().st_size > 1000  # the input hull next to the completion
        assert rec["preview"]["renderer"] == "matplotlib"
        assert rec["mesh_faces"] > 0 and Path(f"{stem}.mesh.ply").is_file() and Path(f"{stem}.mesh.png").is_file()
        assert rec["n_points"] == len(pts) and rec["n_points_scored"] == 2048 and rec["dropped_outside_hull_box"] >= 0
    assert summary["previews"]["n"] >= 2 and summary["settings"]["mesh"]["method"] == "bpa"
    # resume: a re-run keeps finished completions; one whose record is missing (killed while writing it) is
    # redone to the same cloud; other settings are refused
    args = ["complete", "--vqudf", str(root / "vqudf"), "--completion", str(run), "--hull", str(hull_mesh), "--n",
            "2", "--out", str(out), "--points", "500", "--seed", "5", "--max-rounds", "3", "--device", "cpu",
            "--mesh", "bpa", "--preview-engine", "none"]
    first = np.load(out / "completion_001.npz")["points"]
    kept = (out / "completion_000.npz").stat().st_mtime_ns
    (out / "completion_001.json").unlink()
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    assert (out / "completion_000.npz").stat().st_mtime_ns == kept
    assert np.array_equal(np.load(out / "completion_001.npz")["points"], first)
    assert len(json.loads((out / "completion.json").read_text())["completions"]) == 2
    res = CliRunner().invoke(main, [a if a != "5" else "6" for a in args])
    assert res.exit_code != 0 and "other settings" in res.output
    # a cache entry works as the hull too (its stored hull input)
    res = CliRunner().invoke(main, ["complete", "--vqudf", str(root / "vqudf"), "--completion", str(run), "--hull",
                                    str(root / "cache" / f"{pairs['ids'][5]}.npz"), "--n", "1", "--out",
                                    str(tmp_path / "from_npz"), "--points", "300", "--max-rounds", "2",
                                    "--device", "cpu"])
    assert res.exit_code == 0, res.output


def test_bad_inputs_are_clear_errors(pairs, tmp_path):
    from click.testing import CliRunner

    from fullformer.cli import main
    from fullformer.data.tokens import TokenError
    from fullformer.train.completion_task import train_completion

    root = pairs["root"]
    bare = tmp_path / "tokens_without_hulls"
    bare.mkdir()
    for f in (root / "tokens").glob("*.npz"):
        (bare / f.name).write_bytes(f.read_bytes())
    with pytest.raises(TokenError, match="no hull tokens"):
        train_completion("cpu-small", bare, tmp_path / "run", max_steps=1, overrides=QUIET)
    assert not (tmp_path / "run").exists()
    from fullformer.complete import CompletionError, hull_input

    bad = tmp_path / "hull.obj"
    bad.write_text("this is not a mesh\n")
    with pytest.raises(CompletionError, match="hull.obj"):
        hull_input(bad, 32, 3000)
    res = CliRunner().invoke(main, ["complete", "--vqudf", str(root / "vqudf"), "--completion", str(root / "vqudf"),
                                    "--hull", str(bad), "--n", "1", "--out", str(tmp_path / "o")])
    assert res.exit_code != 0 and "checkpoint" in res.output  # a VQUDF run is not a completion run


def test_hull_box_keeps_the_cabin_and_drops_surface_outside_the_hull():
    """A completion lies inside its hull's box (a hull bounds its car): a point of a floating fragment under
    the car is dropped, a cabin point far from every hull voxel is kept. Hull made with trimesh here."""
    import trimesh

    from fullformer.complete import hull_box_test
    from fullformer.geometry.voxel import voxelize_points

    hull = trimesh.creation.box(extents=[0.9, 0.3, 0.4])  # a low, long body: y from -0.15 to 0.15
    surface = np.asarray(trimesh.sample.sample_surface(hull, 4000, seed=0)[0], np.float32)
    inside = hull_box_test(voxelize_points(surface, 32))
    cabin = np.array([[0.0, 0.0, 0.0], [0.3, -0.1, 0.1]])       # inside, >= 0.05 from every hull face
    fragment = np.array([[0.1, -0.4, 0.0], [0.0, 0.0, 0.49]])    # under the car; beyond its side
    assert inside(cabin).all() and not inside(fragment).any()
    edge = np.array([[0.45 + 0.5 / 31, 0.0, 0.0]])                # half a cell past the hull: voxel rounding
    assert inside(edge).all()
    assert hull_box_test(np.zeros((8, 8, 8), bool))(np.array([[0.5, 0.5, 0.5], [0.6, 0, 0]])).tolist() == [True, False]
