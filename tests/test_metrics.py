"""Generation metrics: known answers for CD / MMD / COV / 1-NNA / JSD / EMD, frames, the interior split on
synthetic cars with known interiors, and `fullformer evaluate` end to end (library + CLI)."""
from __future__ import annotations

import itertools
import json
import os

import numpy as np
import pytest
import torch

from fullformer.metrics import (chamfer_distance, coverage, jsd_between_sets, mmd, one_nna, paper_table,
                                pairwise_chamfer, self_pairwise_chamfer)
from fullformer.metrics.emd import emd_exact, emd_sinkhorn, pairwise_emd
from fullformer.geometry.sampling import resample_cloud
from fullformer.metrics.cloudsets import load_cloud_set
from fullformer.metrics.evaluate import evaluate
from fullformer.metrics.frames import apply_frame, normalize_cloud
from fullformer.metrics.interior import interior_mask


def _clouds(n, p, seed, spread=0.4):
    rng = np.random.default_rng(seed)
    # Shapes that differ: anisotropic blobs with per-cloud scales and offsets.
    scales = rng.uniform(0.3, 1.0, (n, 1, 3)) * spread
    return (rng.normal(size=(n, p, 3)) * scales * 0.5 + rng.uniform(-0.05, 0.05, (n, 1, 3))).astype(np.float32)


def _all_blocks(gen, ref):
    return self_pairwise_chamfer(gen), self_pairwise_chamfer(ref), pairwise_chamfer(gen, ref)


# --- Chamfer ---------------------------------------------------------------------------------------------

def test_chamfer_of_two_single_points_is_twice_squared_distance():
    a, b = np.array([[0.1, -0.2, 0.3]]), np.array([[0.4, 0.2, -0.1]])
    expected = 2 * np.sum((a - b) ** 2)
    assert chamfer_distance(a, b) == pytest.approx(expected, rel=1e-12)
    assert chamfer_distance(torch.tensor(a), torch.tensor(b)) == pytest.approx(expected, rel=1e-12)
    assert pairwise_chamfer(a[None], b[None])[0, 0] == pytest.approx(expected, rel=1e-5)


@pytest.mark.parametrize("backend", ["faiss", "torch", "kdtree"])
def test_pairwise_chamfer_matches_one_pair_at_a_time_and_is_oriented(backend):
    gen, ref = _clouds(5, 64, 0), _clouds(3, 80, 1)  # different point counts across sets
    dense = np.array([[chamfer_distance(g, r) for r in ref] for g in gen])
    for chunk in (1, 4, None):
        np.testing.assert_allclose(pairwise_chamfer(gen, ref, chunk=chunk, backend=backend), dense, rtol=1e-4,
                                   atol=1e-7)
    assert pairwise_chamfer(gen, ref, backend=backend).shape == (5, 3)
    self_block = self_pairwise_chamfer(gen, chunk=3, backend=backend)
    np.testing.assert_allclose(self_block, [[chamfer_distance(a, b) for b in gen] for a in gen], rtol=1e-4,
                               atol=1e-7)
    assert np.all(np.diag(self_block) == 0) and np.allclose(self_block, self_block.T)
    # Far from the origin the float32 expansion would cancel; pairs are centred first.
    far = np.float32(50.0)
    np.testing.assert_allclose(pairwise_chamfer(gen + far, ref + far, backend=backend), dense, rtol=1e-3)


def test_chamfer_backends_agree_with_float64_on_shape_like_clouds_and_auto_choice():
    """faiss (float32, fused search) against the float64 kdtree on surface-like clouds of 2048 points, some
    far apart (large distances) and some overlapping (small ones); the blocks the metrics share."""
    from fullformer.metrics.chamfer import chamfer_blocks, pick_backend

    rng = np.random.default_rng(21)
    v = rng.normal(size=(6, 2048, 3))
    clouds = (v / np.linalg.norm(v, axis=-1, keepdims=True) * rng.uniform(0.1, 0.5, (6, 1, 3))).astype(np.float32)
    clouds[5] += np.float32(3.0)  # one cloud far from the rest
    gen, ref = clouds[:4], clouds[2:]  # two shared clouds: CD 0 between them
    fast = chamfer_blocks(gen, ref, backend="faiss")
    exact = chamfer_blocks(gen, ref, backend="kdtree")
    for k in ("gr", "gg", "rr"):
        np.testing.assert_allclose(fast[k], exact[k], rtol=2e-5, atol=2e-8)  # float32 rounding of ~1e-8
    assert fast["gr"][2, 0] <= 2e-8 and fast["gr"][3, 1] <= 2e-8 and fast["gr"][0, 3] > 8
    assert pick_backend("auto", torch.device("cpu")) == "faiss"
    assert pick_backend("auto", torch.device("cuda")) == "torch"  # a device object only: no GPU needed
    with pytest.raises(ValueError, match="backend must be one of"):
        pick_backend("keops", torch.device("cpu"))
    bad = gen.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        pairwise_chamfer(bad, ref)


# --- MMD / COV / 1-NNA -----------------------------------------------------------------------------------

def test_gen_equal_ref_gives_mmd_0_cov_1_nna_0():
    ref = _clouds(8, 128, 2)
    d_gg, d_rr, d_gr = _all_blocks(ref.copy(), ref)
    assert mmd(d_gr) == pytest.approx(0.0, abs=1e-7)
    assert coverage(d_gr) == 1.0
    nna = one_nna(d_gg, d_rr, d_gr)
    assert nna == {"accuracy": 0.0, "acc_generated": 0.0, "acc_reference": 0.0}


def test_far_shifted_gen_gives_nna_1():
    ref, gen = _clouds(6, 128, 3), _clouds(7, 128, 4) + np.float32(10.0)
    nna = one_nna(*_all_blocks(gen, ref))
    assert nna["accuracy"] == 1.0 and nna["acc_generated"] == 1.0 and nna["acc_reference"] == 1.0


def test_scaling_both_sets_scales_mmd_by_s_squared_only():
    gen, ref = _clouds(6, 128, 5), _clouds(5, 128, 6)
    s = 3.0
    base, scaled = _all_blocks(gen, ref), _all_blocks(gen * s, ref * s)
    assert mmd(scaled[2]) == pytest.approx(s ** 2 * mmd(base[2]), rel=1e-4)
    assert coverage(scaled[2]) == coverage(base[2])
    assert one_nna(*scaled) == one_nna(*base)


def test_hand_built_matrix_catches_swapped_roles():
    # rows = 3 generated clouds, columns = 2 reference clouds
    d_gr = np.array([[1.0, 9.0],
                     [2.0, 8.0],
                     [3.0, 7.0]])
    # MMD: mean over reference of the closest generated = (1 + 7) / 2; swapped roles would give (1+2+3)/3.
    assert mmd(d_gr) == pytest.approx(4.0)
    assert mmd(d_gr.T) == pytest.approx(2.0)
    # COV: nearest reference of every generated cloud is reference 0 -> 1 of 2 covered; swapped would be 2/3.
    assert coverage(d_gr) == pytest.approx(0.5)
    assert coverage(d_gr.T) == pytest.approx(2 / 3)
    # 1-NNA per-set accuracies come out on the right side.
    d_gg = np.array([[0, 0.5, 0.5], [0.5, 0, 0.5], [0.5, 0.5, 0]])  # generated clouds are close to each other
    d_rr = np.array([[0, 100.0], [100.0, 0]])  # reference clouds are far from each other
    nna = one_nna(d_gg, d_rr, d_gr)
    assert nna["acc_generated"] == 1.0 and nna["acc_reference"] == 0.0
    assert nna["accuracy"] == pytest.approx(3 / 5)
    with pytest.raises(ValueError):
        one_nna(d_gg, d_rr, d_gr.T)


# --- JSD -------------------------------------------------------------------------------------------------

def test_jsd_identity_symmetry_and_bound():
    a, b = _clouds(4, 256, 7, spread=0.3), _clouds(5, 256, 8, spread=0.6)
    assert jsd_between_sets(a, a) == pytest.approx(0.0, abs=1e-12)
    assert jsd_between_sets(a, b) == pytest.approx(jsd_between_sets(b, a), rel=1e-12)
    assert 0 < jsd_between_sets(a, b) <= 1
    # Disjoint supports (opposite corners of the sphere grid) -> JSD = 1 (base 2).
    left = np.full((1, 50, 3), -0.2, np.float32)
    right = np.full((1, 50, 3), 0.2, np.float32)
    assert jsd_between_sets(left, right) == pytest.approx(1.0)


# --- EMD -------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("cost", ["euclidean", "squared"])
def test_exact_emd_matches_brute_force_permutations(cost):
    rng = np.random.default_rng(9)
    a, b = rng.random((6, 3)), rng.random((6, 3))
    d = np.linalg.norm(a[:, None] - b[None], axis=-1)
    c = d if cost == "euclidean" else d ** 2
    brute = min(c[np.arange(6), list(p)].mean() for p in itertools.permutations(range(6)))
    assert emd_exact(a, b, cost) == pytest.approx(brute, rel=1e-12)
    assert emd_exact(a, a, cost) == pytest.approx(0.0, abs=1e-12)


def test_exact_emd_equals_the_optimal_assignment_and_workers_change_nothing():
    """The network simplex against scipy's assignment solver (an independent exact method) on shape-like
    clouds; the pairwise matrix in worker processes equals the in-process one; bad input is refused."""
    from scipy.optimize import linear_sum_assignment

    from fullformer.metrics.emd import cost_matrix

    gen, ref = _clouds(3, 200, 22), _clouds(2, 200, 23)
    for cost in ("euclidean", "squared"):
        c = cost_matrix(gen[0].astype(np.float64), ref[1].astype(np.float64), cost)
        rows, cols = linear_sum_assignment(c)
        assert emd_exact(gen[0], ref[1], cost) == pytest.approx(c[rows, cols].mean(), rel=1e-12)
    one = pairwise_emd(gen, ref, method="exact", workers=1)
    assert one.shape == (3, 2) and one[0, 1] == pytest.approx(emd_exact(gen[0], ref[1]), rel=1e-12)
    np.testing.assert_array_equal(pairwise_emd(gen, ref, method="exact", workers=2), one)
    sym = pairwise_emd(gen, gen, method="exact", symmetric=True)
    assert np.all(np.diag(sym) == 0) and np.array_equal(sym, sym.T) and sym[0, 2] == pytest.approx(
        emd_exact(gen[0], gen[2]), rel=1e-12)
    with pytest.raises(ValueError, match="equal size"):
        emd_exact(gen[0], ref[0][:100])
    with pytest.raises(ValueError, match="cost must be one of"):
        emd_exact(gen[0], ref[0], "manhattan")
    with pytest.raises(ValueError, match="method must be one of"):
        pairwise_emd(gen, ref, method="auction")


def test_sinkhorn_emd_is_a_close_upper_bound():
    rng = np.random.default_rng(10)
    a, b = rng.random((64, 3)), rng.random((64, 3)) * 0.8 + 0.1
    exact = emd_exact(a, b)
    approx = emd_sinkhorn(a, b)
    assert exact - 1e-9 <= approx <= 1.05 * exact
    m = pairwise_emd(a[None].repeat(2, 0), b[None].repeat(3, 0), method="sinkhorn")
    assert m.shape == (2, 3) and np.allclose(m, approx, rtol=1e-3)


# --- frames ----------------------------------------------------------------------------------------------

def test_frames_bbox_pm1_is_twice_bbox_unit_and_mmd_4x():
    rng = np.random.default_rng(11)
    cloud = rng.random((100, 3)) * [2.0, 1.0, 0.5] + 7.0
    pm1, unit = normalize_cloud(cloud, "bbox_pm1"), normalize_cloud(cloud, "bbox_unit")
    assert pm1[:, 0].min() == pytest.approx(-1.0) and pm1[:, 0].max() == pytest.approx(1.0)
    assert np.allclose(pm1, 2 * unit)
    assert np.allclose((unit.max(0) + unit.min(0)) / 2, 0, atol=1e-6)
    np.testing.assert_array_equal(normalize_cloud(cloud, "none"), cloud.astype(np.float32))
    gen, ref = _clouds(4, 64, 12), _clouds(4, 64, 13)
    m_unit = mmd(pairwise_chamfer(apply_frame(gen, "bbox_unit"), apply_frame(ref, "bbox_unit")))
    m_pm1 = mmd(pairwise_chamfer(apply_frame(gen, "bbox_pm1"), apply_frame(ref, "bbox_pm1")))
    assert m_pm1 == pytest.approx(4 * m_unit, rel=1e-4)
    with pytest.raises(ValueError, match="unknown frame"):
        normalize_cloud(cloud, "unit_sphere")


# --- interior split on synthetic cars with known interiors ----------------------------------------------

def _labelled_car_cloud(seed, n=2048, **overrides):
    """n area-weighted points of a synthetic car, their per-face truth and the car's interior area share."""
    from fullformer.geometry.interior import sample_surface_seeded
    from fullformer.synth import make_car

    car = make_car(np.random.default_rng([seed, 3]), **overrides)
    pts, face = sample_surface_seeded(car.vertices, car.faces, n, seed)
    return pts.astype(np.float32), car.interior_face_mask()[face], car.interior_area_fraction()


@pytest.mark.parametrize("windows", ["glazed", "open"])
def test_interior_split_of_car_clouds_through_their_dense_cloud(windows):
    """THE interior definition on clouds: a 2048-point cloud split through a dense cloud of the same car
    (labels by nearest dense point) is right point by point, and close to the car's interior area share."""
    from fullformer.metrics.interior import RELIABLE_POINTS

    pts, labels, area_fraction = _labelled_car_cloud(0, has_interior=True, windows=windows)
    dense, dense_labels, _ = _labelled_car_cloud(0, RELIABLE_POINTS, has_interior=True, windows=windows)
    on_dense = interior_mask(dense)
    assert (on_dense == dense_labels).mean() >= 0.95, (on_dense == dense_labels).mean()
    pred = interior_mask(pts, dense=dense)
    assert (pred == labels).mean() >= 0.93 and pred[labels].mean() >= 0.85, ((pred == labels).mean(),
                                                                           pred[labels].mean())
    assert abs(pred.mean() - area_fraction) <= 0.05, (pred.mean(), area_fraction)


def test_interior_split_of_hull_only_car_and_degenerate_clouds():
    dense, labels, area_fraction = _labelled_car_cloud(2, 32768, has_interior=False, windows="glazed")
    assert area_fraction == 0 and not labels.any()
    assert interior_mask(dense).mean() <= 0.02  # wheels in their arches stay exterior
    assert interior_mask(np.zeros((5, 3))).tolist() == [False] * 5  # too few points / no extent: nothing inside
    assert interior_mask(np.ones((100, 3))).sum() == 0 and interior_mask(np.zeros((0, 3))).shape == (0,)
    bad = dense[:100].copy()
    bad[3, 1] = np.inf
    with pytest.raises(ValueError, match="NaN or infinite"):
        interior_mask(bad)


# --- evaluate (library and CLI) --------------------------------------------------------------------------

def _write_set(folder, clouds, fmt):
    from fullformer.meshio import write_ply_points

    folder.mkdir(parents=True, exist_ok=True)
    for i, c in enumerate(clouds):
        if fmt == "ply":
            write_ply_points(folder / f"{i:03d}.ply", c)
        else:
            np.savez(folder / f"{i:03d}.npz", points=c)


def test_resample_cloud_is_seeded_and_sized():
    pts = _clouds(1, 300, 14)[0]
    a = resample_cloud(pts, 128, np.random.default_rng(0))
    b = resample_cloud(pts, 128, np.random.default_rng(0))
    np.testing.assert_array_equal(a, b)
    assert len(np.unique(a, axis=0)) == 128
    up = resample_cloud(pts[:50], 128, np.random.default_rng(0))
    assert up.shape == (128, 3) and np.array_equal(up[:50], pts[:50])


def test_evaluate_folders_known_answers_and_reference_cache(tmp_path):
    ref = _clouds(6, 200, 15)
    _write_set(tmp_path / "ref", ref, "ply")
    _write_set(tmp_path / "same", ref, "npz")
    (tmp_path / "same" / "broken.npz").write_bytes(b"not a zip")  # recorded and skipped
    out = tmp_path / "rep" / "a"
    res = evaluate(tmp_path / "same", tmp_path / "ref", out, n_points=200, interior=False, device="cpu",
                   progress=False)
    m = res["metrics"]
    assert m["MMD-CD"] == pytest.approx(0.0, abs=1e-6) and m["COV-CD"] == 1.0 and m["1-NNA-CD"] == 0.0
    assert m["JSD"] == pytest.approx(0.0, abs=1e-12)
    assert res["frame"] == "none" and res["cd_variant"] == "squared, sum of means"
    assert res["n_generated"] == 6 and res["n_reference"] == 6
    assert len(res["generated"]["failures"]) == 1 and "broken.npz" in res["generated"]["failures"][0]["file"]
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk["metrics"]["COV-CD"] == 1.0
    assert "| this run |" in (out / "metrics.md").read_text()
    cache_file = res["reference_block_cache"]
    assert cache_file and cache_file.startswith(str((tmp_path / "rep" / ".metric_cache").resolve()))
    # Far-shifted generated set of 12 clouds, 3 seeded subsets of the reference size; reference block reused.
    _write_set(tmp_path / "far", np.concatenate([_clouds(12, 300, 16) + np.float32(5.0)]), "npz")
    res2 = evaluate(tmp_path / "far", tmp_path / "ref", tmp_path / "rep" / "b", n_points=200, seeds=3,
                    interior=False, device="cpu", progress=False, emd=True)
    assert res2["reference_block_cache"] == cache_file  # same reference, frame and variant -> same block
    assert res2["metrics"]["1-NNA-CD"] == 1.0 and res2["metrics_std"]["1-NNA-CD"] == 0.0
    assert res2["metrics"]["1-NNA-EMD"] == 1.0 and "exact" in res2["emd_variant"]
    assert res2["subset_size"] == 6 and len(res2["per_seed"]) == 3 and res2["generated"]["resampled"] == 12
    assert " ± " in (tmp_path / "rep" / "b" / "metrics.md").read_text()


def test_sample_folder_with_ply_and_npz_per_stem_counts_each_cloud_once(tmp_path):
    from fullformer.meshio import write_ply_points

    dense, subset = _clouds(2, 3000, 18), _clouds(2, 2048, 19)
    for i in range(2):  # the layout `fullformer sample` writes
        write_ply_points(tmp_path / f"sample_{i:03d}.ply", dense[i])
        np.savez(tmp_path / f"sample_{i:03d}.npz", points=dense[i], points_2048=subset[i])
    loaded = load_cloud_set(tmp_path)
    assert loaded["names"] == ["sample_000", "sample_001"] and loaded["resampled"] == 0
    np.testing.assert_array_equal(loaded["clouds"], subset)


def test_evaluate_reads_a_preprocessing_cache_split(tmp_path):
    from fullformer.data.cache import CacheEntry, entry_path, save_entry, write_splits

    clouds = _clouds(6, 2048, 17)
    ids = [f"{i:032x}" for i in range(6)]
    for mid, c in zip(ids, clouds):
        save_entry(entry_path(tmp_path / "cache", mid), CacheEntry(
            model_id=mid, synset="02958343", preset="test", seed=0, source_sha256="0" * 64,
            frame_center=np.zeros(3), frame_scale=1.0, input_points=c[:10], voxel_resolution=2,
            voxels_packed=np.zeros(1, np.uint8), sigmas=np.array([0.01], np.float32),
            boundary_points=c[None, :5], boundary_udf=np.zeros((1, 5), np.float32), surface_points=c,
            surface_fps=c))
    write_splits(tmp_path / "cache", {"train": ids[:3], "test": ids[3:]})
    loaded = load_cloud_set(tmp_path / "cache", split="test")
    assert loaded["kind"] == "cache" and loaded["names"] == ids[3:]
    np.testing.assert_array_equal(loaded["clouds"], clouds[3:])


def test_cli_evaluate_with_interior_on_synthetic_cars(tmp_path):
    from click.testing import CliRunner

    from fullformer.cli import main

    # generated: npz with a dense cloud and its 2048-point subset (the layout `fullformer sample` writes);
    # reference: dense .ply files (resampled to 2048 for the metrics): the split runs on the dense clouds
    (tmp_path / "g").mkdir()
    truth = {"g": [], "r": []}
    for s in range(3):
        dense, _, share = _labelled_car_cloud(s, 16384, has_interior=s % 2 == 0)
        np.savez(tmp_path / "g" / f"sample_{s:03d}.npz", points=dense, points_2048=dense[:2048])
        truth["g"].append(share)
    ref = []
    for s in range(3):
        dense, _, share = _labelled_car_cloud(s + 10, 16384, has_interior=s % 2 == 0)
        ref.append(dense)
        truth["r"].append(share)
    _write_set(tmp_path / "r", ref, "ply")
    out = tmp_path / "report"
    result = CliRunner().invoke(main, ["evaluate", "--generated", str(tmp_path / "g"), "--reference",
                                       str(tmp_path / "r"), "--frame", "bbox_pm1", "--device", "cpu",
                                       "--out", str(out)])
    assert result.exit_code == 0, result.output
    res = json.loads((out / "metrics.json").read_text())
    m = res["metrics"]
    assert res["frame"] == "bbox_pm1" and 0 <= m["COV-CD"] <= 1 and 0 <= m["1-NNA-CD"] <= 1
    assert m["n_reference_with_interior"] >= 2 and m["MMD-CD-interior"] > 0
    # 2 of 3 cars per set have cabins (14-25 % of their area), the third is hull-only; 16384 dense points
    # are half the density the split is measured right at, hence the tolerance
    assert m["interior_fraction_generated"] == pytest.approx(np.mean(truth["g"]), abs=0.05)
    assert m["interior_fraction_reference"] == pytest.approx(np.mean(truth["r"]), abs=0.05)
    assert res["interior_split_points"] == {"generated": 16384, "reference": 16384}
    assert res["interior_settings"]["method"] == "closing" and not res["interior_failures"]
    # the reference set's split is kept in the metric cache: a second evaluation reads it (same numbers), and a
    # changed reference file is split again
    cached = sorted((tmp_path / ".metric_cache").glob("interior-*.npz"))
    assert len(cached) == 1
    again = CliRunner().invoke(main, ["evaluate", "--generated", str(tmp_path / "g"), "--reference",
                                      str(tmp_path / "r"), "--frame", "bbox_pm1", "--device", "cpu",
                                      "--out", str(tmp_path / "report2")])
    assert again.exit_code == 0, again.output
    assert json.loads((tmp_path / "report2" / "metrics.json").read_text())["metrics"] == m
    assert sorted((tmp_path / ".metric_cache").glob("interior-*.npz")) == cached
    first_ref = sorted((tmp_path / "r").iterdir())[0]
    os.utime(first_ref, ns=(first_ref.stat().st_atime_ns, first_ref.stat().st_mtime_ns + 10**9))
    CliRunner().invoke(main, ["evaluate", "--generated", str(tmp_path / "g"), "--reference", str(tmp_path / "r"),
                              "--frame", "bbox_pm1", "--device", "cpu", "--out", str(tmp_path / "report3")])
    assert len(list((tmp_path / ".metric_cache").glob("interior-*.npz"))) == 2
    bad = CliRunner().invoke(main, ["evaluate", "-g", str(tmp_path), "-r", str(tmp_path / "r"),
                                    "--out", str(tmp_path / "x")])
    assert bad.exit_code != 0 and "no usable point clouds" in bad.output


def test_paper_table_rows():
    rows = {r["dataset"]: r for r in paper_table()}
    assert rows["Full Cars"]["MMD-CD x1e3"] == 0.93 and rows["ShapeNet Cars"]["COV-CD %"] == 29.72
    assert rows["ShapeNet Planes"]["JSD (paper scale)"] == 0.83 and len(paper_table(include_baselines=True)) == 16


def test_interior_method_string_is_built_from_the_constants_in_use():
    from fullformer.geometry.interior import CloudSplat, InteriorParams
    from fullformer.metrics import interior
    from fullformer.metrics.evaluate import EvaluateConfig
    from fullformer.metrics.scores import MIN_INTERIOR_POINTS, interior_method

    text = interior_method(300)
    assert f"{InteriorParams().resolution} voxels" in text and "disk splat" in text
    assert f"subsampled to {interior.RELIABLE_POINTS} points" in text
    assert "resampled to 300 points" in text and f"< {MIN_INTERIOR_POINTS} interior points" in text
    assert "distance to the 7th neighbour" in interior.method_description(splat=CloudSplat(neighbours=7))
    assert EvaluateConfig().interior_points == interior.RELIABLE_POINTS  # one number, written twice


def test_interior_split_in_worker_processes_equals_the_split_in_this_process(tmp_path):
    """interior_masks with workers=2 (one cloud per task, in joblib processes) gives the very masks and counts of
    the in-process split, in the set's order; an unreadable dense cloud is recorded the same way."""
    from fullformer.metrics.cloudsets import load_cloud_set
    from fullformer.metrics.scores import interior_masks

    (tmp_path / "g").mkdir()
    for s in range(3):
        dense, _, _ = _labelled_car_cloud(s, 8192, has_interior=s != 1)
        np.savez(tmp_path / "g" / f"sample_{s:03d}.npz", points=dense, points_2048=dense[:2048])
    cloud_set = load_cloud_set(tmp_path / "g", 2048, 0)
    cloud_set["files"] = [*cloud_set["files"][:2], tmp_path / "gone.npz"]   # its dense cloud cannot be read
    one = interior_masks(cloud_set, 65536, 0, False, "one", workers=1)
    two = interior_masks(cloud_set, 65536, 0, False, "two", workers=2)
    assert all(np.array_equal(a, b) for a, b in zip(one[0], two[0])) and len(two[0]) == 3
    assert one[1].tolist() == two[1].tolist() == [8192, 8192, 2048]
    assert [f["file"] for f in two[2]] == [str(tmp_path / "gone.npz")] and one[2] == two[2]
    assert two[0][0].mean() > 0.1 and two[0][1].mean() < 0.05   # a cabin car and a hull-only car (8192 points)
