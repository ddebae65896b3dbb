"""Every benchmark script runs in its quick mode, the way the README and `make bench` call it
(``python benchmarks/NAME.py --quick`` from the repository root), and prints numbers."""
from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPTS = sorted((REPO / "benchmarks").glob("*.py"))
PACKAGES = sorted(p.parent.name for p in REPO.glob("*/__init__.py"))  # fullformer, curation, ...
QUICK_LIMIT_S = 120  # each script's --quick must finish in < 60 s on 2 idle cores; margin for a loaded CI box
# The suite runs the cheapest quick modes end to end and every script's --help (imports + argument parsing from
# the repository root); FULLFORMER_ALL_BENCHMARKS=1 runs every script's --quick (several minutes; `make bench`).
ALL_QUICK = os.environ.get("FULLFORMER_ALL_BENCHMARKS") == "1"
CHEAP_QUICK = {"extraction", "metrics"}


def test_no_benchmark_shadows_a_project_package():
    """Run as a script, benchmarks/ is sys.path[0]: benchmarks/curation.py once hid the curation package."""
    assert SCRIPTS
    clashes = [s.name for s in SCRIPTS if s.stem in PACKAGES]
    assert not clashes, f"benchmarks named like project packages {PACKAGES}: {clashes}"


@pytest.mark.parametrize("script", SCRIPTS, ids=[s.stem for s in SCRIPTS])
def test_benchmark_help_runs_from_the_repo_root(script):
    """As the README calls them: the script starts, imports the project (not a shadowing file) and parses."""
    proc = subprocess.run([sys.executable, str(script.relative_to(REPO)), "--help"], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, f"{script.name} --help failed:\n{proc.stderr[-3000:]}"
    assert "--quick" in proc.stdout, f"{script.name} --help does not offer --quick"


@pytest.mark.slow
@pytest.mark.parametrize("script", SCRIPTS, ids=[s.stem for s in SCRIPTS])
def test_benchmark_quick_mode_runs_from_the_repo_root(script, tmp_path):
    if not ALL_QUICK and script.stem not in CHEAP_QUICK:
        pytest.skip("set FULLFORMER_ALL_BENCHMARKS=1 to run this script's --quick (make bench runs it)")
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "2"), "MPLBACKEND": "Agg",
           "TMPDIR": str(tmp_path)}
    t0 = time.time()
    try:
        proc = subprocess.run([sys.executable, str(script.relative_to(REPO)), "--quick"], cwd=REPO, env=env,
                              capture_output=True, text=True, timeout=QUICK_LIMIT_S)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{script.name} --quick ran past {QUICK_LIMIT_S} s")
    seconds = time.time() - t0
    print(f"\n{script.name} --quick: {seconds:.1f} s")
    assert proc.returncode == 0, f"{script.name} --quick failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    assert re.search(r"\d", proc.stdout), f"{script.name} --quick printed no numbers"


def _benchmark_module(name: str):
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"{name}_benchmark", REPO / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_quality_unigram_floor_draws_each_position_from_that_position():
    """The quality benchmark's floor generator: position j of every sequence is some training shape's code at
    position j, and the shapes differ between positions (no copy of one training shape)."""
    import numpy as np

    quality = _benchmark_module("quality")
    train = np.stack([np.arange(512) * 5 + k for k in range(5)])  # 5 shapes x 512 tokens, distinct everywhere
    out = quality.unigram_sequences(train, 3, np.random.default_rng(0))
    assert out.shape == (3, 512)
    shape_of = (out - np.arange(512) * 5)  # which training shape each token came from
    assert np.all((shape_of >= 0) & (shape_of < 5))
    assert all(len(set(row.tolist())) > 1 for row in shape_of)


def test_quality_until_stops_after_the_named_stage(tmp_path):
    """``--until synth`` writes the synthetic set and nothing after it; a resumed run goes on from there; a
    name that is not a stage is refused before anything runs."""
    quality = _benchmark_module("quality")
    with pytest.raises(ValueError, match="not a stage.*synth, filter"):
        quality.run_quality(tmp_path / "bad", cars=4, quick=True, until="filtre", progress=False)
    assert not (tmp_path / "bad" / "stages").exists()
    out = tmp_path / "q"
    assert quality.run_quality(out, cars=4, quick=True, until="synth", progress=False) is None
    assert sorted(p.name for p in (out / "stages").iterdir()) == ["synth.json"]
    assert (out / "shapenet" / "synth_labels.csv").is_file()


def test_completion_benchmark_links_a_cache_without_touching_it(tmp_path):
    """``--vqudf RUN --cache CACHE`` works on hard links of the cache: an entry rewritten by temp file + rename
    in the work copy (as adding a hull input does) leaves the original file as it was."""
    from fullformer.fileio import atomic_path

    completion = _benchmark_module("completion")
    src = tmp_path / "cache"
    src.mkdir()
    for name in ("a.npz", "b.npz", "splits.json", ".a.npz.tmp123"):
        (src / name).write_bytes(name.encode())
    ids = completion.link_cache(src, tmp_path / "work" / "cache")
    assert ids == ["a", "b"]  # the temp file of an interrupted write is not an entry and is not linked
    assert not (tmp_path / "work" / "cache" / ".a.npz.tmp123").exists()
    with atomic_path(tmp_path / "work" / "cache" / "a.npz", suffix=".npz") as tmp:
        Path(tmp).write_bytes(b"rewritten")
    assert (src / "a.npz").read_bytes() == b"a.npz"
    assert (tmp_path / "work" / "cache" / "a.npz").read_bytes() == b"rewritten"
    with pytest.raises(SystemExit):  # one without the other is refused by the argument parser
        completion.main(["--vqudf", str(tmp_path / "run")])
    with pytest.raises(SystemExit):  # the decoder-limit line adds to an earlier evaluation, which is not there
        completion.main(["--only-decoder-limit", "--work", str(tmp_path / "work")])


def test_every_project_name_a_benchmark_imports_exists():
    """Benchmarks import most project names inside main(), which --help never reaches: a renamed or deleted
    function (e.g. a private helper folded into a shared one) must fail here, not in a user's hour-long run."""
    import ast
    import importlib

    missing = []
    for script in SCRIPTS:
        for node in ast.walk(ast.parse(script.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in PACKAGES:
                module = importlib.import_module(node.module)
                for alias in node.names:
                    if not hasattr(module, alias.name):
                        try:
                            importlib.import_module(f"{node.module}.{alias.name}")
                        except ImportError:
                            missing.append(f"{script.name}: {node.module}.{alias.name}")
    assert not missing, missing


def test_completion_score_decoder_limit_line_is_zero_for_the_truth_itself():
    """The decoder-limit line scores decoded true cars like completions: handed the true clouds themselves it
    is 0 (MMD and paired CD), and a shifted copy scores above 0. Clouds: a box shell with a small box inside
    (made here with trimesh), so every car has interior points."""
    import numpy as np
    import trimesh

    completion = _benchmark_module("completion")
    rng = np.random.default_rng(0)
    cars = []
    for k in range(3):
        shell = trimesh.creation.box(extents=(0.9, 0.5, 0.4))
        seat = trimesh.creation.box(extents=(0.15, 0.15, 0.1))
        seat.apply_translation((-0.2 + 0.2 * k, 0.0, -0.05))
        pts = np.concatenate([shell.sample(1600, seed=k), seat.sample(448, seed=10 + k)]).astype(np.float32)
        cars.append(pts)
    hulls = [c[:1600] for c in cars]
    comps = [[c + rng.normal(0, 0.01, c.shape).astype(np.float32)] for c in cars]
    recon = [h + np.float32([0.01, 0.0, 0.0]) for h in hulls]
    r = completion.score(cars, hulls, recon, comps, cars, n_interior=128, full_recon=cars)
    assert r["interior_fraction_true"] > 0.05
    assert r["interior_mmd_vqudf_recon_full"] == 0.0 and r["interior_paired_cd_vqudf_recon_full"] == 0.0
    # leave-one-out through the decoder: each car's nearest OTHER decoded car, here the other true cars
    assert r["interior_mmd_other_cars_decoded"] == pytest.approx(r["interior_mmd_other_cars"])
    assert r["interior_mmd_other_cars_decoded"] > 0.0
    shifted = [c + np.float32([0.0, 0.0, 0.05]) for c in cars]
    r2 = completion.score(cars, hulls, recon, comps, cars, n_interior=128, full_recon=shifted)
    assert r2["interior_paired_cd_vqudf_recon_full"] > 0.0
    assert "decoder limit" in completion.format_table(r2)


def test_quality_emd_subset_scores_the_first_shapes_exactly(tmp_path):
    """EMD on a subset: the first n shapes of each set, exact assignment; a set against itself has MMD-EMD 0
    and a shifted copy does not."""
    import numpy as np

    quality = _benchmark_module("quality")
    rng = np.random.default_rng(0)
    clouds = rng.normal(size=(5, 200, 3)).astype(np.float32)
    np.save(tmp_path / "ref.npy", clouds)
    np.save(tmp_path / "shifted.npy", clouds + np.float32(0.5))
    same = quality.score_emd_subset(tmp_path / "ref.npy", tmp_path / "ref.npy", tmp_path / "same", split=None,
                                    n_shapes=3, n_points=64)
    assert same["emd_shapes"] == 3 and same["emd_points"] == 64
    assert same["MMD-EMD"] == 0.0
    moved = quality.score_emd_subset(tmp_path / "shifted.npy", tmp_path / "ref.npy", tmp_path / "moved",
                                     split=None, n_shapes=3, n_points=64)
    assert moved["MMD-EMD"] > 0.1


def test_quality_report_writes_tables_and_pictures(tmp_path):
    """REPORT.md from stage summaries: the generation table with the reference lines, the EMD subset line, the
    learning curve and the samples-next-to-training-shapes grid (both PNGs written)."""
    import numpy as np

    from fullformer.meshio import write_ply_points

    quality = _benchmark_module("quality")
    q = tmp_path / "quality"
    rng = np.random.default_rng(0)
    write_ply_points(q / "generation" / "seed_0" / "samples" / "sample_000.ply", rng.normal(size=(300, 3)))
    quality._write_clouds(q / "lines" / "data" / "clouds", [rng.normal(size=(300, 3))], 64)
    metrics = {"MMD-CD": 2e-3, "COV-CD": 0.5, "1-NNA-CD": 0.6, "JSD": 0.05, "interior_fraction_generated": 0.2,
               "interior_fraction_reference": 0.22}
    summaries = {
        "generation": {"mean": metrics, "std": {k: 0.0 for k in metrics},
                       "per_seed": {"0": {**metrics, "MMD-EMD": 0.03, "COV-EMD": 0.4, "1-NNA-EMD": 0.7,
                                          "emd_shapes": 16, "emd_points": 512}}},
        "reference_lines": {"lines": {"data": {**metrics, "1-NNA-CD": 0.5}}, "n_shapes": 64},
        "reconstruction": {"mean": {"chamfer": 5e-4, "f_score": 0.9, "interior_recall": 0.8}},
        "curve": {"curve": [{"segment": 1, "step": 100, "1-NNA-CD": 0.8, "COV-CD": 0.3, "MMD-CD": 3e-3}]},
    }
    report = quality.write_quality_report(q, summaries, quality.quality_config(60, 1280, 0, False), 120.0)
    text = report.read_text()
    assert "| data line: training shapes |" in text and "| 2.000 ± 0.000 |" in text
    assert "MMD-EMD 3.000 x10^-2" in text and "first 16 samples" in text
    assert (q / "learning_curve.png").stat().st_size > 0 and (q / "samples.png").stat().st_size > 0
    assert "![samples](samples.png)" in text
    # 1-NNA 60% vs the data line's 50%: +10.0 points is within 10; interior 0.20 vs 0.22 is -9.1%: met
    assert "(+10.0 points): **met**" in text and "(-9.1%): **met**" in text
    assert "not met" in quality.quality_goals({"1-NNA-CD": 0.75, "interior_fraction_generated": 0.1,
                                               "interior_fraction_reference": 0.2}, {"1-NNA-CD": 0.5})[0]
