"""VQUDF: model wiring, quantizer, extraction, training loop (resume, errors), overfit + reconstruction.

Budget: ~200 s on 2 cores (the overfit run dominates). Data: four synthetic cars from the session's
``synth_root`` (three with seats), preprocessed with the ``cpu_small`` prep preset.
"""
from __future__ import annotations

import csv
import shutil

import numpy as np
import pytest
import torch

from fullformer.config import ConfigError, load_config
from fullformer.data.cache import CacheError, entry_path, load_entry, save_entry, write_splits
from fullformer.models.quantizer import VectorQuantizer
from fullformer.models.vqudf import VQUDF
from fullformer.runs import VQUDFConfig

FAST = ["train.progress=false", "train.val_every=0", "train.log_every=1"]


def _car_mesh(synth_root, row):
    return synth_root / row["synset"] / row["id"] / "models" / "model_normalized.obj"


@pytest.fixture(scope="module")
def cars(synth_labels):
    """The first four synthetic cars (seed 0: hatchback with seats, pickup without, pickup with seats, soup)."""
    cars = [r for r in synth_labels if r["family"] == "car"][:4]
    assert cars[0]["has_interior"] == "1" and int(cars[0]["seat_rows"]) >= 1, "car 0 should have seats"
    return cars


@pytest.fixture(scope="module")
def cache(cars, synth_root, tmp_path_factory):
    from fullformer.data.preprocess import load_prep_config, preprocess_mesh

    cache_dir = tmp_path_factory.mktemp("vqudf_cache")
    prep = load_prep_config("cpu_small")
    ids = []
    for row in cars:
        entry = preprocess_mesh(_car_mesh(synth_root, row), prep, seed=0)
        save_entry(entry_path(cache_dir, entry.model_id), entry)
        ids.append(entry.model_id)
    write_splits(cache_dir, {"train": ids, "val": ids[:1]})
    return cache_dir


# --- model wiring --------------------------------------------------------------------------------------

def test_shapes_straight_through_and_nonnegative():
    cfg = load_config(VQUDFConfig, "cpu-small")
    torch.manual_seed(0)
    model = VQUDF(cfg.model).train()
    r, k, c = cfg.model.input_resolution, cfg.model.grid_size, cfg.model.quantizer.code_dim
    vox = (torch.rand(2, r, r, r) < 0.05).float()
    pts = torch.rand(2, 300, 3) - 0.5
    out = model(vox, pts)
    assert out["z_e"].shape == (2, c, k, k, k) and out["z_q"].shape == (2, c, k, k, k)
    assert out["indices"].shape == (2, k, k, k) and out["indices"].dtype == torch.long
    assert out["udf"].shape == (2, 300) and bool((out["udf"] >= 0).all())
    # the UDF term alone reaches the encoder's first conv: the straight-through path is connected
    out["udf"].sum().backward()
    g = model.encoder.conv_in.weight.grad
    assert g is not None and float(g.abs().sum()) > 0
    model.eval()
    with torch.no_grad():
        z_q, idx, _, _ = model.quantize(model.encode(vox))
        assert torch.allclose(model.decode_indices(idx), z_q)
        far = torch.rand(2, 500, 3) * 4 - 2  # also outside the box
        assert bool((model.udf(z_q, far) >= 0).all())
    assert model.codebook_size == cfg.model.quantizer.codebook_size and model.grid_size == k
    assert model.input_resolution == r
    with pytest.raises(ValueError, match="voxels of shape"):
        model.encode(torch.zeros(1, r + 1, r + 1, r + 1))


def test_commitment_weight_is_on_the_encoder_term():
    vq = VectorQuantizer(8, 4, beta=0.25, init="random", restart_dead=False).train()
    z = torch.randn(1, 4, 3, 3, 3, requires_grad=True)
    z_q, idx, loss, _ = vq(z)
    loss.backward()
    e = vq.codes()[idx.flatten()].detach()
    zf = z.detach().movedim(1, -1).reshape(-1, 4)
    n = zf.numel()
    expected_z = (2 * 0.25 * (zf - e) / n).reshape(1, 3, 3, 3, 4).movedim(-1, 1)
    assert torch.allclose(z.grad, expected_z, atol=1e-6)  # encoder: beta * ||z_e - sg[e]||^2
    expected_cb = torch.zeros(8, 4).index_add_(0, idx.flatten(), 2 * (e - zf) / n)
    assert torch.allclose(vq.codebook.grad, expected_cb, atol=1e-6)  # codebook: ||sg[z_e] - e||^2
    # straight-through: z_q carries code values forward
    assert torch.allclose(z_q.detach().movedim(1, -1).reshape(-1, 4), e)


def test_kmeans_init_and_dead_code_restart():
    torch.manual_seed(0)
    centres = torch.randn(16, 8) * 5
    data = (centres[torch.randint(16, (4096,))] + 0.05 * torch.randn(4096, 8)).t().reshape(1, 8, 16, 16, 16)
    vq = VectorQuantizer(16, 8, init="kmeans", restart_dead=False).train()
    vq(data)
    assert vq.usage()["codebook_usage"] >= 0.75
    # a codebook far from the data collapses onto few codes; restarts bring the dead ones back
    vq = VectorQuantizer(16, 8, init="random", restart_dead=True, restart_every=2).train()
    vq.codebook.data += 100.0
    for _ in range(3):
        _, _, _, stats = vq(data)
    vq.reset_usage()
    vq(data)
    assert vq.usage()["codebook_usage"] >= 0.5


def test_ema_quantizer_moves_codes_to_data():
    torch.manual_seed(0)
    data = (torch.randn(1, 4, 8, 8, 8) + 3.0)
    vq = VectorQuantizer(4, 4, init="random", ema=True, ema_decay=0.5, restart_dead=False).train()
    for _ in range(20):
        _, _, loss, stats = vq(data)
    assert stats["codebook_loss"] == 0.0
    used = vq.codebook[torch.unique(vq(data)[1])]
    assert float((used.mean(0) - 3.0).abs().max()) < 0.5


@pytest.mark.parametrize("ema", [False, True])
def test_quantizer_steps_return_tensor_stats_without_reading_the_device(ema, monkeypatch):
    """A training step between restart checks reads nothing back (no host-device sync, costly on a GPU):
    every value-reading conversion raises while it runs, and the stats come back as 0-d tensors."""
    torch.manual_seed(0)
    data = torch.randn(2, 8, 6, 6, 6)
    vq = VectorQuantizer(16, 8, init="random", ema=ema, restart_dead=True, restart_every=50).train()
    vq(data)  # anything done once (first call) is out of the way

    def read_back(*args, **kwargs):
        raise AssertionError("the quantizer read a value back from the device")

    for name in ("item", "tolist", "numpy", "__bool__", "__int__", "__float__", "__index__"):
        monkeypatch.setattr(torch.Tensor, name, read_back)
    for _ in range(3):
        _, _, loss, stats = vq(data)
    monkeypatch.undo()
    assert set(stats) == {"codebook_loss", "commitment_loss", "perplexity", "batch_usage", "restarted"}
    assert all(torch.is_tensor(v) and v.dim() == 0 and not v.requires_grad for v in stats.values()), stats
    assert float(stats["perplexity"]) >= 1.0 and 0.0 < float(stats["batch_usage"]) <= 1.0 and loss.dim() == 0


# --- extraction ----------------------------------------------------------------------------------------

def test_dense_point_cloud_on_a_sphere_is_seeded_and_handles_no_surface():
    from fullformer.extract import dense_point_cloud

    def sphere(x):
        return (x.norm(dim=-1) - 0.3).abs()

    pts = dense_point_cloud(sphere, n_points=5000, batch_size=4096, seed=1)
    assert pts.shape == (5000, 3) and pts.dtype == np.float32
    assert np.abs(np.linalg.norm(pts, axis=1) - 0.3).max() < 0.009
    # covers the sphere: every octant gets points
    octants = {tuple(s) for s in (pts > 0).astype(int)}
    assert len(octants) == 8
    assert np.array_equal(pts, dense_point_cloud(sphere, n_points=5000, batch_size=4096, seed=1))
    with pytest.warns(RuntimeWarning, match="no point"):
        empty = dense_point_cloud(lambda x: x.sum(-1) * 0 + 0.5, n_points=100, batch_size=100)
    assert empty.shape == (0, 3)


def test_decoder_stays_fp32_under_bf16_autocast():
    """Query coordinates, grid_sample and the distance output stay float32 under autocast."""
    from fullformer.models.decoder import ImplicitUDFDecoder

    torch.manual_seed(0)
    dec = ImplicitUDFDecoder(8, hidden=(64, 64)).eval()
    grid = torch.randn(1, 8, 16, 16, 16) * 4.0                  # a rough grid: the output depends on position
    surf = torch.rand(1, 2000, 3) - 0.5
    pts = surf + 0.003 * torch.randn_like(surf)                  # sigma = 0.003 queries
    with torch.no_grad():
        ref = dec(grid, pts)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = dec(grid, pts)
            out_bf16_grid = dec(grid.bfloat16(), pts)            # the encoder's output dtype under autocast
        ref_bf16_grid = dec(grid.bfloat16().float(), pts)
        rounded = dec(grid, pts.bfloat16().float())              # what casting the coordinates would do
    assert out.dtype == torch.float32 and out_bf16_grid.dtype == torch.float32
    assert (out - ref).abs().max() < 1e-4 and (out_bf16_grid - ref_bf16_grid).abs().max() < 1e-4
    assert (rounded - ref).abs().max() > 1e-4                    # the test can tell: bf16 coordinates differ


# --- training: errors before training, paper wiring, resume -------------------------------------------

def test_unknown_key_and_bad_cache_fail_before_training(cache, tmp_path):
    from fullformer.train.vqudf_task import train_vqudf

    out = tmp_path / "run"
    with pytest.raises(ConfigError, match="quantiser"):
        train_vqudf("cpu-small", cache, out, max_steps=1, overrides=["model.quantiser.beta=0.5"])
    assert not out.exists()
    bad = tmp_path / "bad_cache"
    shutil.copytree(cache, bad)
    victim = sorted(bad.glob("*.npz"))[1]
    victim.write_bytes(victim.read_bytes()[:1000])  # a torn write
    with pytest.raises(CacheError, match=victim.name):
        train_vqudf("cpu-small", bad, out, max_steps=1, overrides=FAST)
    assert not out.exists()
    with pytest.raises(CacheError, match="voxel resolution 32"):
        train_vqudf("cpu-small", cache, out, max_steps=1, overrides=FAST + ["model.input_resolution=64"])
    assert not out.exists()


def test_paper_preset_one_training_step_at_reduced_resolution(cache, tmp_path):
    from fullformer.train.vqudf_task import train_vqudf

    summary = train_vqudf("paper", cache, tmp_path / "paper", max_steps=1, overrides=FAST + [
        "model.input_resolution=32", "data.n_points=256", "data.val_n_points=256", "train.num_workers=0",
        "model.quantizer.kmeans_iters=1"])
    assert summary["steps"] == 1 and np.isfinite(summary["final_train_loss"])
    from fullformer.runs import load_run

    run = load_run(tmp_path / "paper", "vqudf")
    model, cfg, sha = run.model, run.config, run.sha256
    assert model.encoder.out_channels == 497 and model.grid_size == 16
    assert tuple(model.quantizer.codebook.shape) == (8192, 512) and len(sha) == 64
    assert cfg.train.lr == 1e-6 and cfg.train.batch_size == 1


def _train_losses(run_dir):
    with open(run_dir / "log.csv") as fh:
        return [(int(r["step"]), float(r["loss"])) for r in csv.DictReader(fh) if r["split"] == "train"]


@pytest.fixture
def one_thread():
    """Multi-threaded CPU kernels (oneDNN conv backward) reduce in a varying order, so even two uninterrupted
    runs differ in the last bits and chaotic steps (argmin code choices) amplify that; one thread is exact."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def test_resume_continues_the_same_trajectory(cache, tmp_path, one_thread):
    from click.testing import CliRunner

    from fullformer.cli import main
    from fullformer.train.vqudf_task import train_vqudf

    small = FAST + ["data.n_points=256", "train.batch_size=2", "train.checkpoint_every=3",
                    "model.quantizer.restart_every=2"]  # restarts draw random numbers: RNG state matters
    full = train_vqudf("cpu-small", cache, tmp_path / "a", max_steps=8, overrides=small)
    assert full["steps"] == 8
    train_vqudf("cpu-small", cache, tmp_path / "b", max_steps=5, overrides=small)  # "interrupted" mid-epoch
    args = ["train", "vqudf", "--cache", str(cache), "--out", str(tmp_path / "b"), "--max-steps", "8"]
    for s in small:
        args += ["--set", s]
    res = CliRunner().invoke(main, args + ["--resume"])  # no --config: reuses RUN/config.yaml
    assert res.exit_code == 0, res.output
    a, b = _train_losses(tmp_path / "a"), _train_losses(tmp_path / "b")
    assert [s for s, _ in a] == list(range(1, 9)) and [s for s, _ in b] == list(range(1, 9))
    assert [l for _, l in b] == [l for _, l in a]  # bit-identical trajectory (log.csv keeps 7 digits)
    # without --resume the CLI refuses to overwrite a run, with a clear message
    res = CliRunner().invoke(main, args + ["--config", "cpu-small"])
    assert res.exit_code != 0 and "--resume" in res.output, res.output


# --- overfit: reconstruction quality, interior, codebook usage ------------------------------------------

# Measured (cpu-small, these 4 cars, 20k extracted points, 2048-point FPS Chamfer): CD 3.6e-3 / 3.3e-3 / 2.9e-3
# after 100 steps, 1.2e-3 / 1.0e-3 / 1.2e-3 after 200 (car 0: 1.2e-3 .. 1.55e-3 over runs, multi-threaded CPU
# training is not bit-reproducible); Chamfer between different cars' surfaces 0.8e-3 .. 3.2e-3.
# Seat recall ~0.5 after 100-300 steps; the hull-only surface of the same car gives 0.0005 (car 0).
OVERFIT_STEPS = 200
# frame units^2. Measured after 200 steps: 1.2e-3 .. 2.5e-3 (multi-threaded CPU training is not bit-exact);
# after 100 steps >= 2.9e-3; an untrained model gives no surface at all. The seat check below is the sharp one.
CD_BAR = 3.5e-3
# fraction of seat surface samples with a reconstructed point within 0.02 frame units: measured 0.24-0.5 after
# 200 steps; a cloud of the hull surface alone scores 0.0005, so the bar still demands seats.
SEAT_RECALL_BAR = 0.15


def _seat_points(mesh_path, entry, n=2000):
    import trimesh

    scene = trimesh.load(mesh_path, process=False)
    seats = [g for name, g in scene.geometry.items() if name.startswith("seat")]
    assert seats, f"{mesh_path}: no seat groups"
    mesh = trimesh.util.concatenate(seats)
    return entry.transform.to_frame(trimesh.sample.sample_surface(mesh, n, seed=0)[0])


def test_overfit_reconstructs_cars_with_seats_and_keeps_the_codebook_alive(cache, cars, synth_root, tmp_path):
    from scipy.spatial import cKDTree

    from fullformer.meshio import load_mesh, read_points
    from fullformer.runs import load_run
    from fullformer.reconstruct import reconstruct
    from fullformer.train.vqudf_task import train_vqudf

    run = tmp_path / "overfit"
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # one thread: CPU training is then bit-reproducible, so this test cannot flake
    try:
        summary = train_vqudf("cpu-small", cache, run, max_steps=OVERFIT_STEPS,
                              overrides=["train.progress=false", "train.val_every=100", "train.log_every=10"])
    finally:
        torch.set_num_threads(threads)
    assert summary["steps"] == OVERFIT_STEPS
    assert (run / "curves.png").stat().st_size > 0 and (run / "config.yaml").exists()
    with open(run / "log.csv") as fh:  # the far-field check runs at every validation
        val_rows = [r for r in csv.DictReader(fh) if r["split"] == "val"]
    assert val_rows and all(r["far_false_rate"] != "" and r["far_false_share"] != "" for r in val_rows)
    # codebook usage over the whole synthetic set (eval-mode encoding of every shape)
    model = load_run(run, "vqudf").model
    used = set()
    for p in cache.glob("*.npz"):
        vox = torch.from_numpy(load_entry(p).voxels().astype(np.float32))[None]
        with torch.no_grad():
            used |= set(model.quantize(model.encode(vox))[1].flatten().tolist())
    assert len(used) / model.codebook_size > 0.5, f"codebook collapsed: {len(used)} codes used"

    seated = cars[0]
    entry = load_entry(entry_path(cache, seated["id"]))
    res = reconstruct(run, entry_path(cache, seated["id"]), tmp_path / "rec.ply", n_points=20000)
    print("overfit reconstruction:", res["chamfer"], res["seconds"])
    print("far field:", res["far_field"], "extraction:", res["extraction"])
    assert res["far_field"]["n_far"] > 0 and res["extraction"]["method"] == "even"
    assert res["n_points"] == 20000 and res["chamfer"] < CD_BAR, res
    pts = read_points(tmp_path / "rec.ply")
    seats = _seat_points(_car_mesh(synth_root, seated), entry)
    d_seat, _ = cKDTree(pts).query(seats)
    print("seat recall:", np.mean(d_seat < 0.02))
    assert np.mean(d_seat < 0.02) > SEAT_RECALL_BAR, f"seat recall {np.mean(d_seat < 0.02):.3f}"

    # a mesh input comes back in the mesh's own (source) frame
    mesh_path = _car_mesh(synth_root, seated)
    res_mesh = reconstruct(run, mesh_path, tmp_path / "rec_mesh.ply", n_points=5000)
    src = read_points(tmp_path / "rec_mesh.ply")
    mesh = load_mesh(mesh_path)
    assert res_mesh["frame"] == "source" and res_mesh["chamfer"] < 1.5 * CD_BAR
    # robust bbox (a few floaters may stick out): 1st / 99th percentiles against the mesh's bounds
    np.testing.assert_allclose(np.percentile(src, 1, axis=0), mesh.bounds[0], atol=0.05)
    np.testing.assert_allclose(np.percentile(src, 99, axis=0), mesh.bounds[1], atol=0.05)


# --- levers: finite scalar quantization, the continuous line, the point encoder, the conv upsampler ------

def test_fsq_codes_round_trip_and_every_dimension_takes_exactly_its_levels():
    from fullformer.models.quantizer import FiniteScalarQuantizer

    torch.manual_seed(0)
    fsq = FiniteScalarQuantizer([8, 5, 5, 5], dim=16).train()
    assert fsq.codebook_size == 1000 and fsq.codes().shape == (1000, 4)
    # the bound gives exactly L integer steps per dimension, even L included (8: -4 .. 3)
    z = torch.linspace(-20, 20, 20001)[:, None].repeat(1, 4)
    steps = fsq._bound(z).round()
    for i, lv in enumerate([8, 5, 5, 5]):
        assert sorted(steps[:, i].unique().tolist()) == list(range(-(lv // 2), lv - lv // 2))
    # every index in [0, 1000) names a distinct code, and lookup(index) is the forward's z_q
    assert len({tuple(c) for c in fsq.codes().tolist()}) == 1000
    z_e = (torch.randn(2, 16, 4, 4, 4) * 3).requires_grad_()
    z_q, idx, loss, stats = fsq(z_e)
    assert idx.shape == (2, 4, 4, 4) and int(idx.min()) >= 0 and int(idx.max()) < 1000
    assert float(loss) == 0.0 and float(stats["perplexity"]) > 1.0
    assert torch.allclose(fsq.lookup(idx), z_q, atol=1e-6)
    z_q.sum().backward()  # straight-through: the encoder side gets a gradient
    assert z_e.grad is not None and float(z_e.grad.abs().sum()) > 0
    assert fsq.usage()["codes_used"] == len(torch.unique(idx))
    with pytest.raises(ValueError, match="out of range"):
        fsq.lookup(torch.tensor([1000]))


def test_continuous_line_passes_the_encoding_through_and_has_no_tokens():
    cfg = load_config(VQUDFConfig, "cpu-small", ["model.quantizer.kind=none"])
    torch.manual_seed(0)
    model = VQUDF(cfg.model).eval()
    vox = (torch.rand(1, 32, 32, 32) < 0.05).float()
    with torch.no_grad():
        z_e = model.encode(vox)
        z_q, idx, loss, _ = model.quantize(z_e)
    assert torch.equal(z_q, z_e) and bool((idx == -1).all()) and float(loss) == 0.0
    assert not model.is_quantized and model.codebook_size == 0
    with pytest.raises(ValueError, match="no quantizer"):
        model.decode_indices(torch.zeros(1, 8, 8, 8, dtype=torch.long))


def test_fsq_codebook_size_must_match_its_levels():
    with pytest.raises(ConfigError, match=r"model\.quantizer\.codebook_size=64.*1000"):
        load_config(VQUDFConfig, "cpu-small", ["model.quantizer.kind=fsq", "model.quantizer.levels=[8,5,5,5]"])
    with pytest.raises(ConfigError, match=r"model\.encoder\.input"):
        load_config(VQUDFConfig, "cpu-small", ["model.encoder.input=mesh"])


def test_point_encoder_sees_where_inside_a_voxel_a_point_lies():
    """Two inputs with the same occupancy grid (every point in the same voxel) but points at different
    places inside the voxels: the occupancy-only encoder cannot tell them apart, the point encoder can."""
    from fullformer import frame
    from fullformer.geometry.voxel import voxelize_points
    from fullformer.models.pointnet import LocalPoolPointNet

    rng = np.random.default_rng(0)
    r = 32
    nodes = rng.integers(0, r, size=(200, 3))
    centre = frame.node_index_to_frame(nodes, r)
    half = 0.45 / (r - 1)  # stay inside each node's voxel
    a = centre + rng.uniform(-half, half, size=centre.shape)
    b = centre + rng.uniform(-half, half, size=centre.shape)
    assert np.array_equal(voxelize_points(a, r), voxelize_points(b, r))
    torch.manual_seed(0)
    net = LocalPoolPointNet(r, channels=8, blocks=2)
    with torch.no_grad():
        fa = net(torch.tensor(a, dtype=torch.float32)[None])
        fb = net(torch.tensor(b, dtype=torch.float32)[None])
    assert fa.shape == (1, 8, r, r, r)
    occupied = torch.from_numpy(voxelize_points(a, r))
    assert float(fa[0][:, ~occupied].abs().max()) == 0.0          # nothing where no point falls
    assert float((fa - fb)[0][:, occupied].abs().mean()) > 1e-3    # sub-voxel positions reach the grid
    cfg = load_config(VQUDFConfig, "cpu-small", ["model.encoder.input=both", "model.encoder.point_channels=8"])
    model = VQUDF(cfg.model).eval()
    vox = torch.from_numpy(voxelize_points(a, r).astype(np.float32))[None]
    with torch.no_grad():
        za = model.encode(vox, torch.tensor(a, dtype=torch.float32)[None])
        zb = model.encode(vox, torch.tensor(b, dtype=torch.float32)[None])
    assert model.uses_input_points and float((za - zb).abs().max()) > 1e-4
    with pytest.raises(ValueError, match="input_points"):
        model.encode(vox)


def test_upsampler_keeps_nodes_and_reuses_its_volume_only_for_the_same_grid():
    from fullformer.models.decoder import ImplicitUDFDecoder

    torch.manual_seed(0)
    dec = ImplicitUDFDecoder(8, hidden=(32,), upsample_channels=[16, 8]).eval()
    grid = torch.randn(1, 8, 8, 8, 8)
    vols = dec.volumes(grid)
    assert [tuple(v.shape) for v in vols] == [(1, 8, 8, 8, 8), (1, 8, 29, 29, 29)]   # 8 -> 15 -> 29 nodes
    pts = torch.rand(1, 500, 3) - 0.5
    with torch.no_grad():
        first = dec(grid, pts)
        assert dec.volumes(grid)[1] is vols[1]                  # same grid object, unchanged: reused
        grid.mul_(2.0)                                          # changed in place: recomputed
        changed = dec(grid, pts)
    assert not torch.allclose(first, changed)
    with torch.no_grad():
        assert torch.allclose(changed, dec(grid.clone(), pts), atol=1e-6)   # a copy decodes the same
    dec.train()
    assert dec.volumes(grid)[1] is not dec.volumes(grid)[1]      # training: never reused


def test_lever_variants_train_resume_and_load(cache, tmp_path, one_thread):
    """The point encoder (input points from the cache), FSQ and the upsampler through the real training
    loop, validation with the far-field check, checkpoint and loading; and the continuous line."""
    from fullformer.runs import load_run
    from fullformer.train.vqudf_task import train_vqudf

    levers = ["model.encoder.input=both", "model.encoder.point_channels=4", "model.quantizer.kind=fsq",
              "model.quantizer.levels=[4,4,4]", "model.quantizer.codebook_size=64",
              "model.decoder.upsample_channels=[8]", "data.n_points=256", "train.batch_size=2",
              "train.progress=false", "train.val_every=3", "train.log_every=1"]
    summary = train_vqudf("cpu-small", cache, tmp_path / "levers", max_steps=3, overrides=levers)
    assert summary["steps"] == 3 and np.isfinite(summary["final_train_loss"])
    with open(tmp_path / "levers" / "log.csv") as fh:
        val = [r for r in csv.DictReader(fh) if r["split"] == "val"]
    assert val and val[-1]["far_false_rate"] != ""
    model = load_run(tmp_path / "levers", "vqudf").model
    entry = load_entry(sorted(cache.glob("*.npz"))[0])
    vox = torch.from_numpy(entry.voxels().astype(np.float32))[None]
    pts = torch.from_numpy(entry.input_points)[None]
    with torch.no_grad():
        z_q, idx, _, _ = model.quantize(model.encode(vox, pts))
        assert torch.allclose(model.decode_indices(idx), z_q, atol=1e-6)   # tokens decode to the same grid
    assert model.codebook_size == 64 and idx.shape == (1, 8, 8, 8)
    summary = train_vqudf("cpu-small", cache, tmp_path / "levers", max_steps=4, resume=True, overrides=levers)
    assert summary["steps"] == 4
    cont = train_vqudf("cpu-small", cache, tmp_path / "cont", max_steps=2, overrides=FAST + [
        "model.quantizer.kind=none", "data.n_points=256", "train.batch_size=2"])
    assert cont["steps"] == 2 and not load_run(tmp_path / "cont", "vqudf").model.is_quantized


def test_point_features_can_stand_in_for_the_first_conv():
    from fullformer.geometry.voxel import voxelize_points

    cfg = load_config(VQUDFConfig, "cpu-small", ["model.encoder.input=points"])
    torch.manual_seed(0)
    model = VQUDF(cfg.model).eval()
    assert not hasattr(model.encoder, "conv_in") and model.point_encoder.channels == cfg.model.encoder.channels[0]
    pts = torch.rand(2, 500, 3) - 0.5
    vox = torch.from_numpy(np.stack([voxelize_points(p.numpy(), 32) for p in pts]).astype(np.float32))
    with torch.no_grad():
        z_e = model.encode(vox, pts)
        moved = model.encode(vox, pts + 0.3 / 31 * (torch.rand_like(pts) - 0.5))  # points moved < 0.15 voxel
    assert z_e.shape == (2, 32, 8, 8, 8) and float((z_e - moved).abs().max()) > 1e-4


@pytest.mark.parametrize("upsample", [(), (16,)])
@pytest.mark.parametrize("batch", [1, 2])
def test_decoder_equals_the_plain_per_offset_layout_in_value_and_every_gradient(upsample, batch):
    """The plain layout: per neighbour offset the grid's channels, then the upsampled volume's, then the point's
    coordinates, through the MLP as nn.Linear layers (the checkpoints of trained models depend on that column
    order). Training mode must give its very numbers in value and every gradient; eval mode samples one merged
    volume and runs the MLP on transposed activations: equal to float32 rounding."""
    from fullformer.models.decoder import ImplicitUDFDecoder, sample_grid

    torch.manual_seed(0)
    dec = ImplicitUDFDecoder(32, hidden=(64, 64), upsample_channels=upsample).train()
    grid = torch.randn(batch, 32, 8, 8, 8, requires_grad=True)
    pts = (torch.rand(batch, 300, 3) - 0.5) * 1.1   # a few points past the box: border padding on both paths
    pts.requires_grad_(True)

    def plain(grid, points):
        p = points[:, :, None, :] + dec.offsets
        feats = torch.cat([sample_grid(v, p) for v in dec.volumes(grid)], dim=-1).reshape(batch, 300, -1)
        raw = dec.out(dec.mlp(torch.cat([feats, points], dim=-1))).squeeze(-1)
        return raw + (torch.relu(raw) - raw).detach()

    def run(fn):
        dec.zero_grad()
        grid.grad = pts.grad = None
        y = fn(grid, pts)
        (y ** 2).sum().backward()
        return [y.detach().clone(), grid.grad.clone(), pts.grad.clone(), *[p.grad.clone() for p in dec.parameters()]]

    trained, reference = run(dec), run(plain)         # training mode: the very same numbers
    assert all(torch.equal(a, b) for a, b in zip(trained, reference))
    dec.eval()                                        # eval mode: the fast layout, equal to rounding
    plain_eval = lambda grid, points: torch.relu(plain(grid, points))
    for a, b in zip(run(dec), run(plain_eval)):
        assert torch.allclose(a, b, rtol=1e-4, atol=1e-6), float((a - b).abs().max())
    # the check itself can fail: a decoder whose first layer read the sampled rows unpermuted differs
    dec._column_order = lambda channels: torch.arange(dec.mlp[0].weight.shape[1])
    with torch.no_grad():
        assert not torch.allclose(plain_eval(grid, pts), dec(grid, pts), rtol=1e-4, atol=1e-6)


def test_one_shapes_cpu_queries_split_over_threads_give_the_same_udf():
    """Many queries of one shape on CPU run as one batch item per thread (grid_sample's parallel axis); the
    UDF must not depend on it (bit for bit), nor its gradient (batched and plain matrix products round alike
    only up to float32)."""
    from fullformer.models.decoder import ImplicitUDFDecoder, cpu_parts

    torch.manual_seed(0)
    dec = ImplicitUDFDecoder(16, hidden=(32,), upsample_channels=(8,)).eval()
    grid = torch.randn(1, 16, 8, 8, 8)
    pts = (torch.rand(1, 9001, 3) - 0.5).requires_grad_(True)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        assert cpu_parts(pts[:, :9000]) == 2 and cpu_parts(pts[:, :100]) == 1 and cpu_parts(pts.expand(2, -1, -1)) == 1
        split = dec(grid, pts)
        (g_split,) = torch.autograd.grad(split.sum(), pts)
        one = dec._raw(dec.sampled_volume(grid), pts).relu()   # the unsplit path
        (g_one,) = torch.autograd.grad(one.sum(), pts)
    finally:
        torch.set_num_threads(threads)
    assert split.shape == (1, 9001) and torch.equal(split, one)
    assert torch.allclose(g_split, g_one, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("upsample", [(), (8,)])
@pytest.mark.parametrize("coords", [True, False])
def test_folded_field_is_the_eval_udf_in_value_and_point_gradient(upsample, coords):
    """The extraction field folds the first layer into per-node tables (decoder.FoldedField): the same UDF as
    the eval-mode forward to float32 rounding, and the same gradient w.r.t. the points -- inside the box, past
    it (border padding: zero gradient along a clipped axis) and on grid nodes (cell boundaries)."""
    from fullformer.models.decoder import FoldedField, ImplicitUDFDecoder

    torch.manual_seed(0)
    dec = ImplicitUDFDecoder(16, hidden=(32, 32), upsample_channels=upsample, use_point_coords=coords).eval()
    grid = torch.randn(1, 16, 8, 8, 8)
    nodes = torch.from_numpy(np.stack(np.meshgrid(*[np.linspace(-0.5, 0.5, 15)] * 3, indexing="ij"), -1))
    pts = torch.cat([(torch.rand(2000, 3) - 0.5) * 1.2, nodes.reshape(-1, 3)[::7].float()])
    field = dec.field(grid)
    assert isinstance(field, FoldedField)             # the CPU default
    plain = dec.field(grid, folded=False)
    x1, x2 = pts.clone().requires_grad_(True), pts.clone().requires_grad_(True)
    folded_f, plain_f = field(x1), plain(x2)
    (g1,) = torch.autograd.grad((folded_f ** 2).sum(), x1)
    (g2,) = torch.autograd.grad((plain_f ** 2).sum(), x2)
    assert folded_f.shape == (len(pts),) and float(plain_f.detach().max()) > 0
    assert torch.allclose(folded_f, plain_f, rtol=1e-4, atol=1e-6), float((folded_f - plain_f).abs().max())
    assert torch.allclose(g1, g2, rtol=1e-3, atol=1e-5), float((g1 - g2).abs().max())
    assert field(torch.zeros(0, 3)).shape == (0,)
    # the check itself can fail: a table whose offset blocks are swapped is another function
    field.table = torch.roll(field.table, field.table.shape[0] // 7, dims=0)
    with torch.no_grad():
        assert not torch.allclose(field(pts), plain(pts), rtol=1e-4, atol=1e-6)
