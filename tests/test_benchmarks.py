"""Every benchmark script runs in its quick mode the way the README and `make bench` call it (``python
benchmarks/NAME.py --quick`` from the repository root), and what it prints is checked: the rows and keys of
its table and values that are finite and in the range the measured thing allows (a speed-up above 1 where the
script claims one, accuracies in [0, 1], counts that follow from the settings).

In the suite, the scripts whose --quick finishes in well under a minute run in full (``QUICK``); the
pipeline scripts, whose --quick trains models for minutes, run in full only with FULLFORMER_ALL_BENCHMARKS=1
(``make bench`` runs them too) and otherwise in a smaller form or through the functions they call (``SLOW``,
each entry says which).
"""
from __future__ import annotations

import ast
import importlib
import importlib.util
import json
import math
import os
import re
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
import torch
import trimesh

from fullformer.config import load_config
from fullformer.data.preprocess import load_prep_config
from fullformer.extract import DEFAULT_METHOD
from fullformer.fileio import atomic_path
from fullformer.lines import unigram_sequences
from fullformer.meshio import write_ply_points
from fullformer.models.vqudf import VQUDF
from fullformer.runs import GPTConfig, VQUDFConfig

REPO = Path(__file__).resolve().parents[1]
SCRIPTS = sorted((REPO / "benchmarks").glob("*.py"))
PACKAGES = sorted(p.parent.name for p in REPO.glob("*/__init__.py"))  # fullformer, curation, ...
QUICK_LIMIT_S = 600  # a hung script fails instead of stalling the suite; the checks, not this, judge speed
ALL_QUICK = os.environ.get("FULLFORMER_ALL_BENCHMARKS") == "1"
NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


# --- running a script and reading what it printed -----------------------------------------------------------

def run_script(name: str, args: list[str], tmp_path: Path) -> str:
    """stdout of ``python benchmarks/NAME.py ARGS`` run from the repository root (one thread, Agg)."""
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "2"), "MPLBACKEND": "Agg",
           "TMPDIR": str(tmp_path)}
    t0 = time.time()
    try:
        proc = subprocess.run([sys.executable, f"benchmarks/{name}.py", *args], cwd=REPO, env=env,
                              capture_output=True, text=True, timeout=QUICK_LIMIT_S)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{name} {' '.join(args)} ran past {QUICK_LIMIT_S} s")
    print(f"\n{name} {' '.join(args)}: {time.time() - t0:.1f} s")
    assert proc.returncode == 0, f"{name} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    return proc.stdout


def rows_starting(text: str, *firsts: str) -> dict[str, list[str]]:
    """Whitespace-split table lines keyed by their first cell(s): ``rows_starting(out, "torus")``."""
    found = {}
    for line in text.splitlines():
        cells = line.split()
        for first in firsts:
            n = len(first.split())
            if cells[:n] == first.split():
                found.setdefault(first, []).append(cells[n:])
    return found


def num(cell: str) -> float:
    """A printed number ("12.5", "3.1e-04", "45.00%", "38x") as a float (a percentage as a fraction)."""
    m = re.fullmatch(rf"({NUMBER})(%|x)?", cell.strip())
    assert m, f"not a number: {cell!r}"
    value = float(m.group(1)) / (100 if m.group(2) == "%" else 1)
    assert math.isfinite(value), cell
    return value


def json_objects(text: str) -> list[dict]:
    """The JSON objects a script printed (pretty-printed or one per line), in order."""
    decoder, out, i = json.JSONDecoder(), [], 0
    while (i := text.find("{", i)) >= 0:
        try:
            obj, end = decoder.raw_decode(text, i)
        except json.JSONDecodeError:
            i += 1
            continue
        out.append(obj)
        i = end
    return out


def finite_positive(*values) -> None:
    for v in values:
        assert isinstance(v, (int, float)) and math.isfinite(v) and v > 0, values


def _benchmark_module(name: str):
    spec = importlib.util.spec_from_file_location(f"{name}_benchmark", REPO / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# --- what each script must print ----------------------------------------------------------------------------

def check_extraction(out: str, work: Path) -> None:
    """The torus field through the default procedure and NDF's: every point found, within 0.009 of the surface."""
    assert re.search(r"# extraction: 10000 points, torch threads \d+, NDF seeds 20000", out), out
    found = rows_starting(out, "torus")
    assert "torus" in found, f"no torus rows:\n{out}"
    rows = {cells[0]: cells[1:] for cells in found["torus"]}
    assert {DEFAULT_METHOD, "ndf"} <= set(rows), rows
    assert "resample" in rows, rows                               # the reference the "vs resample" column uses
    for method, (points, within, chamfer, vs_resample, dropped, rounds, seconds) in rows.items():
        assert int(points) == 10_000, (method, points)           # an exact field: the whole count is found
        assert num(within) >= 0.99, (method, within)              # points on the surface
        assert 0 < num(chamfer) < 1e-3 and int(dropped) >= 0 and int(rounds) >= 1 and num(seconds) > 0, method
        # the same surface found another way: as close to the resample cloud as either is to the truth
        assert (num(vs_resample) == 0) == (method == "resample") and num(vs_resample) < 2 * num(chamfer), method


def check_metrics(out: str, work: Path) -> None:
    """16 x 16 clouds: the pair count follows from the sizes; every method's row is consistent (ms/pair from
    its total, its ratio to torch.cdist from the two); the exact methods agree with float64 to float32
    precision; the library's backend beats one pair at a time; the JSON holds what was printed."""
    metrics = _benchmark_module("metrics")
    m = re.search(r"for (\d+) generated x (\d+) reference clouds of (\d+) points; (\d+) unique pairs", out)
    assert m and (int(m[1]), int(m[2]), int(m[3])) == (16, 16, 1024), out
    pairs = int(m[4])
    assert pairs == metrics.n_pairs_needed(16, 16) == 16 * 16 + 2 * 120
    saved = json.loads((work / "metrics.json").read_text())
    (run,) = saved["runs"]
    assert run["pairs"] == pairs and set(run["rows"]) == {"faiss", "kdtree", "torch", "tiled", "cdist", "numpy"}
    cdist_ms = run["rows"]["cdist"]["wall_s"] / pairs * 1e3
    for method, row in run["rows"].items():
        line = next(ln for ln in out.splitlines() if ln.strip().startswith(metrics.LABELS[method]))
        wall, ms, cpu_ms, ratio = (num(v) for v in re.findall(NUMBER, line[len(metrics.LABELS[method]) + 2:])[:4])
        assert wall == pytest.approx(row["wall_s"], abs=0.06) and ms == pytest.approx(row["wall_s"] / pairs * 1e3,
                                                                                      rel=0.01, abs=0.001)
        assert ratio == pytest.approx(cdist_ms / (row["wall_s"] / pairs * 1e3), rel=0.05, abs=0.1), method
        assert row["how"] in line and cpu_ms > 0
        if row["max_rel_err"] is not None:                   # checked against float64 on a corner
            assert row["max_rel_err"] < 1e-5, (method, row)
    assert run["fastest"] in ("faiss", "kdtree", "torch", "tiled")
    assert run["rows"][run["fastest"]]["how"] == "measured" and run["fast_s"] == run["rows"][run["fastest"]]["wall_s"]
    speedup = re.search(rf"speed-up vs torch.cdist per pair: ({NUMBER})x; vs numpy per pair: ({NUMBER})x", out)
    assert num(speedup[1]) > 1 and num(speedup[2]) > 1, out    # the fused / blocked path is the point


def check_vqudf(out: str, work: Path) -> None:
    """The cpu-small VQUDF the script says it trained: its parameter count, shapes and a measured speed."""
    (res,) = json_objects(out)
    cfg = load_config(VQUDFConfig, "cpu-small")
    assert res["preset"] == "cpu-small" and res["batch"] == cfg.train.batch_size
    assert (res["input_resolution"], res["grid_size"], res["codebook"], res["n_points"]) == (
        cfg.model.input_resolution, cfg.model.grid_size, cfg.model.quantizer.codebook_size, cfg.data.n_points)
    assert res["params"] == sum(p.numel() for p in VQUDF(cfg.model).parameters())
    finite_positive(res["steps_per_s"])
    assert 50 < res["peak_memory_mb"] < 16_000
    assert res["extract"].startswith("skipped")  # no --run: no trained field to time


def check_gpt_tokens(tokens: dict, n_tokens: int, min_speedup: float = 1.0) -> None:
    """The token table: cached sampling gives the uncached tokens (and is faster, at 512 tokens six-fold); the
    rates follow from the times (printed rounded: cached seconds to 3 decimals, uncached to 2)."""
    model = load_config(GPTConfig, "cpu-small").model
    assert tokens["first_64_tokens_equal"] is True  # the KV cache changes speed, never the samples
    assert (tokens["tokens"], tokens["n_layer"], tokens["n_embd"]) == (n_tokens, model.n_layer, model.n_embd)
    for b in ("b1", "b2"):
        s = tokens[f"cached_{b}_s_per_sequence"]
        finite_positive(s)
        assert tokens[f"cached_{b}_tokens_per_s"] * s == pytest.approx(n_tokens, rel=0.05 + 0.0005 / s)
    assert [int(k) for k in tokens["uncached_step_s_at"]] == [1] + [n_tokens // 8 * i for i in range(1, 9)]
    finite_positive(*tokens["uncached_step_s_at"].values(), tokens["uncached_b1_s_per_sequence"])
    assert tokens["speedup_cached_vs_uncached_b1"] >= min_speedup
    # the speed-up is computed before rounding; the printed times carry their rounding into this ratio (the
    # uncached time to 2 decimals: 0.005 s of a ~0.04 s 64-token sequence on a fast machine is 12%)
    uncached, cached = tokens["uncached_b1_s_per_sequence"], tokens["cached_b1_s_per_sequence"]
    assert tokens["speedup_cached_vs_uncached_b1"] == pytest.approx(
        uncached / cached, rel=0.05 + 0.005 / uncached + 0.0005 / cached, abs=0.1)


def check_gpt(out: str, work: Path) -> None:
    """--quick: the token table at K = 8 (512 tokens) and one shape sampled end to end."""
    tokens, e2e = json_objects(out)
    check_gpt_tokens(tokens, 512)
    assert e2e["shapes"] == 1 and e2e["tokens_per_shape"] == 512 and e2e["points_per_shape"] == 1000
    assert all(0 < n <= 1000 for n in e2e["points_found"]), e2e
    finite_positive(e2e["s_per_shape_end_to_end"], e2e["s_per_shape_tokens"])
    assert e2e["s_per_shape_end_to_end"] >= e2e["s_per_shape_tokens"]


def check_prep(out: str, work: Path) -> None:
    """Both methods on one ~5k-face car: the preset's query count, a speed-up over the NDF way, the targets."""
    m = re.search(r"model: synthetic car, (\d+) faces; preset cpu[-_]small", out)
    assert m and 3000 <= int(m[1]) <= 8000, out
    rows = rows_starting(out, "fullformer preprocess_mesh", "reference (NDF way, trimesh)")
    (ours,), (ref,) = rows["fullformer preprocess_mesh"], rows["reference (NDF way, trimesh)"]
    for cells in (ours, ref):
        finite_positive(*(num(c) for c in cells[:4]))  # wall s, CPU s, UDF wall s, peak RSS MB
        assert 10 < num(cells[3]) < 4000
    queries = int(re.search(r"measured, (\d+) UDF queries", out)[1])
    assert queries == 3 * load_prep_config("cpu-small").n_boundary_per_sigma  # three sigmas
    speedup = num(re.search(rf"speed-up \(CPU, whole model\): ({NUMBER})x", out)[1])
    assert speedup > 1 and num(ref[1]) > num(ours[1])
    assert re.search(r"targets: <= 2 s CPU per model per core -> \w+; >= 20x -> \w+; peak < 2048 MB -> OK", out)


def check_meshing(out: str, work: Path) -> None:
    """One car's exact UDF meshed three ways: close to the truth, and Poisson loses the thin interior parts."""
    rows = {c[0]: c[1:] for c in rows_starting(out, "exact")["exact"]}
    assert {"udf", "bpa"} <= set(rows) and set(rows) <= {"udf", "bpa", "poisson"}, rows
    scores = {}
    for method, cells in rows.items():
        res, chamfer, nc, f05, f1, interior, non_manifold, comps, faces, s, cpu, peak = cells
        assert res == {"udf": "64", "bpa": "-", "poisson": "6"}[method]
        assert 0 < num(chamfer) < 1e-3 and 0.5 < num(nc) <= 1 and 0 <= num(f05) <= num(f1) <= 1
        assert 0 <= num(interior) <= 1 and num(non_manifold) >= 0 and num(comps) >= 1 and num(faces) > 1000
        finite_positive(num(s), num(peak))
        scores[method] = (num(chamfer), num(f1), num(interior))
    assert scores["udf"][1] > 0.9 and scores["bpa"][1] > 0.99         # both close to the true surface
    if "poisson" in scores:
        assert scores["poisson"][2] < scores["bpa"][2]                 # Poisson closes thin parts into blobs


def check_interior(out: str, work: Path) -> None:
    """The interior rule on shapes with known truth, pymeshlab's real hull-only meshes and both backends."""
    res = json_objects(out)[-1]
    acc = {r["variant"]: r for r in res["accuracy"]}
    assert {"rods", "cabin", "hull_arches"} <= set(acc) and len(acc) >= 7, acc
    for name, r in acc.items():
        assert r["new_acc"] >= 0.97 and abs(r["new_ratio"] - r["truth"]) <= 0.03, (name, r)  # the targets
        assert 0 <= r["old_acc"] <= 1 and r["faces"] > 0
        assert name in out  # the printed table has the row
    assert res["auc"]["new"] == 1.0 and res["auc"]["new"] >= res["auc"]["old"]
    real = {r["mesh"]: r for r in res["real"]}
    assert {"bunny.obj", "cow.obj"} <= set(real) and all(r["new_ratio"] <= 0.03 for r in real.values())
    thr = res.get("throughput")
    if thr is None:  # --skip-throughput
        return
    for backend in ("blender", "open3d"):
        assert thr[backend]["models"] == 2 and thr[backend]["errors"] == 0, thr
        finite_positive(thr[backend]["wall_s"], thr[backend]["cpu_s_per_model"])
    assert thr["agreement_same_points"] >= 0.995


def check_render(out: str, work: Path) -> None:
    """Three Blender figures at 320 x 240, each timed, each written."""
    assert re.search(r"Blender \S+ CYCLES, 320 x 240", out), out
    rows = rows_starting(out, "cloud iso", "cloud cutaway", "mesh iso")
    assert len(rows) == 3, rows
    for key, ((count, wall, cpu, render),) in rows.items():
        assert int(count) == (20_000 if key.startswith("cloud") else int(count)) and int(count) > 0
        finite_positive(num(wall), num(render))
        assert num(cpu) >= 0 and num(render) <= num(wall)
    pngs = sorted(work.glob("render/*.png"))
    assert len(pngs) >= 3 and all(p.stat().st_size > 1000 for p in pngs), pngs


GPU_CHECK_SECTIONS = {"VQUDF train": 6, "GPT train": 2, "GPT sample": 1, "extraction": 2, "CD metrics": 1,
                      "torchrun": 1}


def check_gpu_check(out: str, work: Path) -> None:
    """Every section of the GPU table ran (on CPU here) and measured something."""
    table = [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in out.splitlines()
             if ln.startswith("| ") and "---" not in ln]
    head, body = table[0], table[1:]
    col = {name: head.index(name) for name in ("section", "setting", "result", "status")}
    peak_col = next(i for i, name in enumerate(head) if name.startswith("peak memory"))
    counts = {s: sum(r[col["section"]] == s for r in body) for s in GPU_CHECK_SECTIONS}
    assert all(counts[s] >= n for s, n in GPU_CHECK_SECTIONS.items()), (counts, body)  # more sections may come
    for r in body:
        assert r[col["status"]] == "ok", r
        finite_positive(num(r[col["result"]].split()[0]))
        if r[peak_col]:
            assert 10 < num(r[peak_col]) < 100_000, r
    saved = json.loads((work / "gpu_check.json").read_text())
    assert len(saved["rows"] if isinstance(saved, dict) else saved) == len(body)


@dataclass
class Quick:
    """One script: its --quick arguments ({work}: a temporary folder), the check of what it printed, and the
    smaller run the suite makes instead when ``suite`` is given (None: the --quick run is the suite's run)."""
    args: list[str]
    check: Callable[[str, Path], None]
    suite: list[str] | None = None
    needs: tuple[str, ...] = field(default=())  # modules without which the script measures nothing


QUICK = {
    "extraction": Quick(["--quick"], check_extraction),
    "metrics": Quick(["--quick", "--json", "{work}/metrics.json"], check_metrics),
    "vqudf": Quick(["--quick"], check_vqudf),
    # the suite times the token table at K = 4 (64 tokens) in process instead (test_gpt_token_table_...): the
    # 512-token table and the end-to-end shape (a VQUDF trained for it, Blender previews) cost a minute of CPU
    "gpt": Quick(["--quick"], check_gpt, suite=[]),
    "prep": Quick(["--quick"], check_prep),
    # the suite leaves out Poisson (10 of its 20 CPU seconds; tests/test_meshing.py runs it)
    "meshing": Quick(["--quick"], check_meshing, suite=["--quick", "--methods", "udf", "bpa"]),
    # the suite leaves out the Blender throughput (two Blender workers; tests/test_interior.py checks that both
    # backends agree)
    "interior": Quick(["--quick"], check_interior, suite=["--quick", "--skip-throughput"], needs=("bpy",)),
    "render": Quick(["--quick", "--out", "{work}/render"], check_render, needs=("bpy",)),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(QUICK))
def test_quick_benchmark_prints_its_numbers(name, tmp_path):
    spec = QUICK[name]
    args = spec.args if ALL_QUICK or spec.suite is None else spec.suite
    if not args:
        pytest.skip(f"{name}: set FULLFORMER_ALL_BENCHMARKS=1 for its --quick (the suite checks its functions)")
    if any(importlib.util.find_spec(m) is None for m in spec.needs) and (ALL_QUICK or spec.suite is None):
        pytest.skip(f"{', '.join(spec.needs)} not installed: {name} has nothing to measure")
    spec.check(run_script(name, [a.format(work=tmp_path) for a in args], tmp_path), tmp_path)


def test_extraction_decoder_paths_rows_on_the_release_vqudf():
    """`benchmarks/extraction.py --decoder-paths`' rows, on the release VQUDF and a box with a plate inside
    (made here with trimesh): the folded path extracts the grid_sample path's cloud (same UDF to rounding:
    no threshold flips at this size), the thinned and the decoded-default ones clouds of the same surface."""
    import trimesh

    from fullformer.geometry.voxel import voxelize_points
    from fullformer.runs import load_run
    from fullformer.weights import WEIGHTS_DIR

    box, plate = trimesh.creation.box(extents=(0.9, 0.5, 0.4)), trimesh.creation.box(extents=(0.5, 0.3, 0.02))
    surface = np.asarray(trimesh.util.concatenate([box, plate]).sample(20000, seed=0), np.float32)
    model = load_run(WEIGHTS_DIR / "synthetic-cars" / "vqudf.pt", "vqudf").model
    rows = _benchmark_module("extraction").decoder_path_rows(model, voxelize_points(surface, 32), surface, 3000)
    assert [r["path"] for r in rows] == ["grid_sample", "folded", "folded+thin", "decoded"]
    assert all(r["points"] == 3000 and r["seconds"] > 0 for r in rows), rows
    assert rows[1]["to_grid_sample"] < 1e-9 and max(r["to_grid_sample"] for r in rows[2:]) < 5e-3, rows
    assert all(r["to_truth"] < 5e-2 for r in rows), rows


def test_gpt_token_table_at_64_tokens():
    """The GPT benchmark's token table, computed by its own function at K = 4: the same checks as --quick's."""
    gpt = _benchmark_module("gpt")
    # at 64 tokens the cache saves little: its speed-up is not asserted here (the 512-token --quick run does)
    check_gpt_tokens(gpt.bench_tokens("cpu-small", torch.device("cpu"), 2, False, None, grid_size=4), 64,
                     min_speedup=0.0)


def test_no_benchmark_shadows_a_project_package():
    """Run as a script, benchmarks/ is sys.path[0]: benchmarks/curation.py once hid the curation package."""
    assert SCRIPTS
    clashes = [s.name for s in SCRIPTS if s.stem in PACKAGES]
    assert not clashes, f"benchmarks named like project packages {PACKAGES}: {clashes}"


def test_every_benchmark_is_run_by_this_file():
    """A new script gets a check here (QUICK or SLOW), else this fails."""
    assert {s.stem for s in SCRIPTS} == set(QUICK) | set(SLOW), {s.stem for s in SCRIPTS} ^ (set(QUICK) | set(SLOW))


@pytest.mark.parametrize("script", [s for s in SCRIPTS if s.stem not in QUICK], ids=lambda s: s.stem)
def test_benchmark_help_runs_from_the_repo_root(script):
    """The scripts not run above: they start, import the project (not a shadowing file), parse, offer --quick."""
    proc = subprocess.run([sys.executable, str(script.relative_to(REPO)), "--help"], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, f"{script.name} --help failed:\n{proc.stderr[-3000:]}"
    assert "--quick" in proc.stdout, f"{script.name} --help does not offer --quick"


# --- the pipeline scripts: what their --quick prints (run with FULLFORMER_ALL_BENCHMARKS=1) -----------------

def check_farfield(out: str, work: Path, candidates=("ndf", "uniform10"), steps: int = 30, val_every: int = 10):
    """One row per candidate at the step budget; rates are fractions; 'pass' follows the acceptance rule;
    a validation at every ``val_every`` steps."""
    farfield = _benchmark_module("farfield")
    header = ast.literal_eval(re.search(r"# far field: (\{.*\})", out)[1])
    assert header["train"] + header["val"] + header["test"] == header["curated"] <= header["cars"], header
    assert (header["steps"], header["val_every"]) == (steps, val_every)
    rows = rows_starting(out, *candidates)
    assert set(rows) == set(candidates), out
    for name, ((n, train_s, far_max, far_last, share, cd_med, cd_max, rec_far, dropped, passed),) in rows.items():
        assert int(n) == steps and num(train_s) > 0 and int(dropped) >= 0 and passed in ("True", "False")
        rates = [num(c) for c in (far_max, far_last, share, rec_far) if c != "-"]
        assert all(0 <= r <= 1 for r in rates), (name, rates)
        cds = [num(c) for c in (cd_med, cd_max) if c != "-"]
        assert all(c > 0 for c in cds) and (len(cds) < 2 or cds[0] <= cds[1])
        should = far_max != "-" and num(far_max) <= farfield.FAR_LIMIT and cds and cds[1] <= farfield.CD_LIMIT
        assert passed == str(bool(should)), (name, passed)
        series = re.search(rf"^{name}: far_false_rate per validation: (.*)$", out, re.M)[1]
        assert [int(x.split(":")[0]) for x in series.split(", ")] == list(range(val_every, steps + 1, val_every))


def check_inputs(out: str, work: Path) -> None:
    """The four input kinds, each a mean Chamfer (or 'no surface' for a field trained too little to have one)."""
    m = re.search(r"VQUDF cpu-small, (\d+) steps on (\d+) cars, trained here; (\d+) held-out test cars; (\d+) "
                  r"extracted points; .* prep failures (\d+)", out)
    assert m and int(m[3]) >= 1 and int(m[5]) == 0, out
    labels = ("mesh (preprocessed like training)", "10k cloud, own bbox", "3k partial cloud, toolkit frame",
              "3k partial cloud, own bbox")
    for label in labels:
        line = next(ln for ln in out.splitlines() if ln.startswith(label))
        cells = line[len(label):].split()
        assert cells[:2] == ["no", "surface"] or 0 < num(cells[0]) < 1e3, line


def check_completion(out: str, work: Path) -> None:
    """The completion table: every row, Chamfers > 0 (x1e3), fractions and coverages in [0, 1], the goals."""
    table = [ln for ln in out.splitlines() if ln.startswith("| ") and "---" not in ln]
    names = [r.split("|")[1].strip() for r in table]
    assert names == ["measure", "hull CD x1e3 (exterior part vs input hull)", "interior fraction",
                     "interior MMD-CD x1e3", "interior COV-CD", "paired interior CD x1e3 (hull t -> car t)",
                     "diversity CD x1e3 (pairs of completions of one hull)"], names
    cells = {r.split("|")[1].strip(): r.split("|")[2].strip() for r in table[1:]}
    for name, cell in cells.items():
        value = cell.split()[-1] if name.startswith("diversity") else cell.split()[0]
        if value != "n/a":
            v = num(value.rstrip(","))
            assert (0 <= v <= 1) if name in ("interior fraction", "interior COV-CD") else v >= 0, (name, cell)
    assert re.search(r"goals: hull CD within 1.5x VQUDF's: (True|False); interior MMD below both lines: "
                     r"(True|False)", out), out
    res = json.loads((work / "completion" / "results.json").read_text())
    assert res["n_test_hulls"] >= 1 and res["quick"] is True


def check_quality(out: str, work: Path) -> None:
    """The quality report: the generation table with its reference lines and the pictures, from real stages."""
    report = work / "quality" / "quality" / "REPORT.md"
    text = report.read_text()
    for line in ("FullFormer samples", "data line", "floor: unigram tokens"):
        assert line in text, (line, text[:2000])
    result = json.loads((report.parent / "quality.json").read_text())
    assert result, result
    assert (report.parent / "learning_curve.png").stat().st_size > 0 and (report.parent / "samples.png").is_file()


def check_decoder(out: str, work: Path) -> None:
    """One table per cloud size; every line's 1-NNA / COV in %, F-score and recall in [0, 1]."""
    assert re.search(r"# Decoder benchmark: (\d+) training cars vs (\d+) test cars", out), out
    rows = [r.split("|")[1:-1] for r in out.splitlines() if r.startswith("| ") and "---" not in r
            and not r.startswith("| line")]
    assert {"data", "uniform"} <= {r[0].strip() for r in rows}, rows
    for r in rows:
        nna, mmd, cov, interior, f1, recall, chamfer, seconds = [c.strip() for c in r[1:]]
        for pct in (nna, cov):
            assert pct == "-" or 0 <= num(pct) <= 100, r
        for frac in (f1, recall):
            assert frac == "-" or 0 <= num(frac) <= 1, r
        assert mmd == "-" or num(mmd) >= 0


def check_cluster(out: str, work: Path) -> None:
    """Both jobs on one process and on a LocalCluster: every car done both ways, the same outputs, a resume
    that skips every entry."""
    n_cars = int(re.search(r"cluster benchmark: (\d+) synthetic cars, 1 process vs local:\d+", out)[1])
    assert n_cars == 6, out
    for job in ("filter", "sample-udf"):
        runs = re.findall(rf"^{job}\s+(1 process|local:\d+)\s*: (\d+) models in\s+({NUMBER}) s", out, re.M)
        assert len(runs) == 2 and all(int(n) == n_cars and num(s) > 0 for _, n, s in runs), (job, runs)
        assert re.search(rf"^{job}\s+outputs of the two runs identical: True", out, re.M), job
        assert num(re.search(rf"^{job}\s+speed-up local:\d+ / 1 process: ({NUMBER})x", out, re.M)[1]) > 0
    assert re.search(rf"sample-udf re-run with every entry valid: {n_cars} skipped", out), out


def check_vqudf_levers(out: str, work: Path) -> None:
    """Both quick variants trained and scored on the 2 test cars, the continuous one without codes, the
    uniform-subset and exact-UDF extraction rows (a perfect decoder through the extraction is close to the
    uniform ceiling, and far above 60-step models); a second run finds everything done and prints the same
    table."""
    rows = {r[0].strip(): [c.strip() for c in r[1:]] for r in
            (ln.strip("|").split("|") for ln in out.splitlines() if ln.startswith("| ") and "---" not in ln)}
    assert {"base", "continuous"} <= set(rows) and any(k.startswith("mesh-sample") for k in rows), rows
    for name in ("base", "continuous"):
        steps, _, chamfer, f_score, recall, far = rows[name][:6]
        assert int(steps) == 60 and 0 < num(chamfer) < 100 and 0 <= num(f_score) <= 1 and 0 <= num(recall) <= 1
        assert far.endswith("%"), rows[name]
    assert int(rows["base"][7]) > 0 and int(rows["continuous"][7]) == 0     # codes used: none without a quantizer
    uniform = next(v for k, v in rows.items() if k.startswith("mesh-sample"))
    extraction = next(v for k, v in rows.items() if k.startswith("extraction"))
    assert abs(num(extraction[3]) - num(uniform[3])) < 0.1, (extraction, uniform)
    assert num(extraction[3]) > max(num(rows[n][3]) for n in ("base", "continuous"))
    again = subprocess.run([sys.executable, "benchmarks/vqudf_levers.py", "--quick", "--out", str(work / "levers")],
                           cwd=REPO, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    assert not re.search(r"\(\d+\.\d+ s\)", again.stdout), again.stdout   # no car scored twice
    assert [ln for ln in again.stdout.splitlines() if ln.startswith("| ")] == \
        [ln for ln in out.splitlines() if ln.startswith("| ")]


@dataclass
class Slow:
    """A pipeline script: its full --quick (only with FULLFORMER_ALL_BENCHMARKS=1) and what the suite checks
    instead (``instead``: the test below that checks the same numbers through the script's own functions)."""
    args: list[str]
    check: Callable[[str, Path], None]
    instead: str


SLOW = {
    "farfield": Slow(["--quick", "--out", "{work}/farfield"], check_farfield,
                     "test_farfield_candidates_load_and_the_table_follows_the_acceptance_rule"),
    "inputs": Slow(["--quick", "--work", "{work}/inputs"], check_inputs,
                   "tests/test_inputs.py::test_reconstruct_takes_a_cloud_and_says_how_it_was_voxelized"),
    "completion": Slow(["--quick", "--work", "{work}/completion"], check_completion,
                       "test_completion_score_decoder_limit_line_is_zero_for_the_truth_itself"),
    "quality": Slow(["--quick", "--out", "{work}/quality"], check_quality,
                    "test_quality_report_writes_tables_and_pictures (+ --until, EMD subset, unigram floor)"),
    "decoder": Slow(["--quick", "--work", "{work}/quality"], check_decoder,
                    "test_decoder_report_prints_every_line_in_range (runs after quality in the ALL test)"),
    "gpu_check": Slow(["--quick", "--device", "cpu", "--json", "{work}/gpu_check.json"], check_gpu_check,
                      "tests/test_gpu_check.py and tests/test_presets.py run its sections on CPU"),
    "cluster": Slow(["--quick"], check_cluster, "tests/test_cluster.py runs both jobs through a LocalCluster"),
    "vqudf_levers": Slow(["--quick", "--out", "{work}/levers"], check_vqudf_levers,
                         "tests/test_vqudf.py trains each quantizer kind and encoder input a few steps"),
}


@pytest.mark.slow
@pytest.mark.skipif(not ALL_QUICK, reason="set FULLFORMER_ALL_BENCHMARKS=1 (make bench runs these too)")
@pytest.mark.parametrize("name", ["farfield", "inputs", "completion", "quality+decoder", "gpu_check",
                                  "cluster", "vqudf_levers"])
def test_pipeline_benchmark_prints_its_numbers(name, tmp_path):
    for part in name.split("+"):
        spec = SLOW[part]
        out = run_script(part, [a.format(work=tmp_path) for a in spec.args], tmp_path)
        spec.check(out, tmp_path)


def test_farfield_candidates_load_and_the_table_follows_the_acceptance_rule(tmp_path, capsys):
    """Every candidate's overrides are valid cpu-small settings (a renamed key fails here, not after hours);
    the validation series comes from log.csv; the printed table passes the check of the real run."""
    farfield = _benchmark_module("farfield")
    for name, overrides in farfield.CANDIDATES.items():
        load_config(VQUDFConfig, "cpu-small", overrides + ["data.val_far_points=4000", "train.batch_size=2"])
    run = tmp_path / "run"
    run.mkdir()
    (run / "log.csv").write_text("step,split,loss,far_false_rate,far_false_share\n1,train,0.5,,\n"
                                 "10,val,0.4,0.02,0.3\n20,val,0.3,0.001,0.01\n30,val,0.2,0.0005,0.004\n")
    series = farfield.far_series(run)
    assert series == [(10, 0.02, 0.3), (20, 0.001, 0.01), (30, 0.0005, 0.004)]
    row = {"candidate": "uniform10", "steps": 30, "train_s": 12.0, "far_max_after_10pct": 0.02,
           "far_last": 0.0005, "far_share_last": 0.004, "far_series": series, "cd_median": 9e-4, "cd_max": 1e-3,
           "recon_far_rate_max": 0.001, "recon_guard_dropped": 3, "n_test": 1, "pass": False}
    farfield.print_table([row, {**row, "candidate": "ndf", "far_max_after_10pct": 0.002, "pass": True}],
                         {"cars": 20, "curated": 10, "train": 7, "val": 2, "test": 1, "steps": 30, "val_every": 10})
    check_farfield(capsys.readouterr().out, tmp_path)
    farfield.print_table([{**row, "pass": True}], {"cars": 20, "curated": 10, "train": 7, "val": 2, "test": 1,
                                                     "steps": 30, "val_every": 10})
    with pytest.raises(AssertionError):  # a pass above the far-field limit is caught
        check_farfield(capsys.readouterr().out, tmp_path, candidates=("uniform10",))


def test_decoder_report_prints_every_line_in_range():
    """format_report of a result with every line passes the check of the real run; a share above 100% fails."""
    decoder = _benchmark_module("decoder")
    gen = {"1-NNA-CD": 0.56, "MMD-CD": 5.4e-4, "COV-CD": 0.55}
    mean = {"interior_fraction": 0.2, "interior_fraction_truth": 0.21, "f_score": 0.8, "interior_recall": 0.7,
            "chamfer": 6e-4, "seconds": 1.3}
    lines = {name: {"generation": gen, "per_shape_mean": mean} for name in ("data", "uniform", "extraction:even")}
    result = {"n_train": 64, "n_test": 64, "lines": {"4096": lines}}
    check_decoder(decoder.format_report(result), Path("."))
    lines["uniform"] = {"generation": {**gen, "COV-CD": 1.5}, "per_shape_mean": mean}
    with pytest.raises(AssertionError):
        check_decoder(decoder.format_report(result), Path("."))

# --- the pipeline scripts' own functions ----------------------------------------------------------------------

def test_quality_unigram_floor_draws_each_position_from_that_position():
    """The quality benchmark's floor generator: position j of every sequence is some training shape's code at
    position j, and the shapes differ between positions (no copy of one training shape)."""
    train = np.stack([np.arange(512) * 5 + k for k in range(5)])  # 5 shapes x 512 tokens, distinct everywhere
    out = unigram_sequences(train, 3, np.random.default_rng(0))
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


def test_quality_keeps_a_scheduled_presets_own_step_budget():
    """A preset whose learning rate decays runs over its own train.max_steps (the benchmark's large default cap
    would leave the rate high at the end); a constant-rate preset takes the benchmark's cap."""
    from fullformer.runs import GPTConfig, VQUDFConfig

    quality = _benchmark_module("quality")
    assert quality._scheduled_steps(VQUDFConfig, "cpu-fsq-up-long", 100_000) == 15_000
    assert quality._scheduled_steps(VQUDFConfig, "cpu-fsq-up-long", 60) == 60      # --quick's cap stays
    assert quality._scheduled_steps(VQUDFConfig, "cpu-fsq-up", 100_000) == 100_000
    assert quality._scheduled_steps(GPTConfig, "cpu-small", 100_000) == 100_000


def test_completion_benchmark_links_a_cache_without_touching_it(tmp_path):
    """``--vqudf RUN --cache CACHE`` works on hard links of the cache: an entry rewritten by temp file + rename
    in the work copy (as adding a hull input does) leaves the original file as it was."""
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


def test_completion_score_decoder_limit_line_is_zero_for_the_truth_itself(tmp_path):
    """The decoder-limit line scores decoded true cars like completions: handed the true clouds themselves it
    is 0 (MMD and paired CD), and a shifted copy scores above 0. Clouds: a box shell with a small box inside
    (made here with trimesh), each point labelled by the box it was sampled from (the known truth)."""
    completion = _benchmark_module("completion")
    rng = np.random.default_rng(0)
    cars = []
    mask = np.r_[np.zeros(1600, bool), np.ones(448, bool)]  # the seat's points are the interior
    for k in range(3):
        shell = trimesh.creation.box(extents=(0.9, 0.5, 0.4))
        seat = trimesh.creation.box(extents=(0.15, 0.15, 0.1))
        seat.apply_translation((-0.2 + 0.2 * k, 0.0, -0.05))
        pts = np.concatenate([shell.sample(1600, seed=k), seat.sample(448, seed=10 + k)]).astype(np.float32)
        cars.append((pts, mask))
    hulls = [c[:1600] for c, _ in cars]
    comps = [[(c + rng.normal(0, 0.01, c.shape).astype(np.float32), m)] for c, m in cars]
    recon = [h + np.float32([0.01, 0.0, 0.0]) for h in hulls]
    r = completion.score(cars, hulls, recon, comps, cars, n_interior=128, full_recon=cars)
    assert r["interior_fraction_true"] == pytest.approx(448 / 2048)
    assert r["interior_fraction_completion"] == pytest.approx(448 / 2048)
    # the exterior part of a completion is its shell: near the hull it was made from
    assert r["hull_cd_completion"] < 1e-3
    # 0 up to float32 rounding of the squared distances (|x|^2 + |y|^2 - 2xy at |x|^2 ~ 0.1)
    assert r["interior_mmd_vqudf_recon_full"] == pytest.approx(0.0, abs=1e-8)
    assert r["interior_paired_cd_vqudf_recon_full"] == pytest.approx(0.0, abs=1e-8)
    # leave-one-out through the decoder: each car's nearest OTHER decoded car, here the other true cars
    assert r["interior_mmd_other_cars_decoded"] == pytest.approx(r["interior_mmd_other_cars"])
    assert r["interior_mmd_other_cars_decoded"] > 0.0
    shifted = [(c + np.float32([0.0, 0.0, 0.05]), m) for c, m in cars]
    r2 = completion.score(cars, hulls, recon, comps, cars, n_interior=128, full_recon=shifted)
    assert r2["interior_paired_cd_vqudf_recon_full"] > 0.0
    assert "decoder limit" in completion.format_table(r2)
    # the printed table passes the check of the real --quick run
    (tmp_path / "completion").mkdir()
    (tmp_path / "completion" / "results.json").write_text(json.dumps({"n_test_hulls": 3, "quick": True}))
    goals = (f"goals: hull CD within 1.5x VQUDF's: {r['goal_hull_within_1.5x']}; interior MMD below both lines: "
             f"{r['goal_interior_mmd_below_both_lines']}")
    check_completion(completion.format_table(r) + "\n" + goals, tmp_path)


def test_quality_emd_subset_scores_the_first_shapes_exactly(tmp_path):
    """EMD on a subset: the first n shapes of each set, exact assignment; a set against itself has MMD-EMD 0
    and a shifted copy does not."""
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
    quality = _benchmark_module("quality")
    q = tmp_path / "quality"
    rng = np.random.default_rng(0)
    write_ply_points(q / "generation" / "seed_0" / "samples" / "sample_000.ply", rng.normal(size=(300, 3)))
    quality._write_clouds(q / "lines" / "data" / "clouds", [rng.normal(size=(300, 3))])
    metrics = {"MMD-CD": 2e-3, "COV-CD": 0.5, "1-NNA-CD": 0.6, "JSD": 0.05, "interior_fraction_generated": 0.2,
               "interior_fraction_reference": 0.22}
    summaries = {
        "generation": {"mean": metrics, "std": {k: 0.0 for k in metrics},
                       "per_seed": {"0": {**metrics, "MMD-EMD": 0.03, "COV-EMD": 0.4, "1-NNA-EMD": 0.7,
                                          "emd_shapes": 16, "emd_points": 512}}},
        "reference_lines": {"lines": {"data": {**metrics, "1-NNA-CD": 0.5}}, "n_shapes": 64},
        "reconstruction": {"mean": {"chamfer": 5e-4, "f_score": 0.9, "interior_recall": 0.8},
                           "lines": {"uniform": {"chamfer": 3e-4, "f_score": 0.98, "interior_recall": 0.985,
                                                 "interior_fraction": 0.18, "interior_fraction_truth": 0.18}}},
        "curve": {"curve": [{"segment": 1, "step": 100, "1-NNA-CD": 0.8, "COV-CD": 0.3, "MMD-CD": 3e-3}]},
    }
    report = quality.write_quality_report(q, summaries, quality.quality_config(60, 1280, 0, False), 120.0)
    text = report.read_text()
    assert "| data line: training shapes |" in text and "| 2.000 ± 0.000 |" in text
    assert "MMD-EMD 3.000 x10^-2" in text and "first 16 samples" in text
    assert (q / "learning_curve.png").stat().st_size > 0 and (q / "samples.png").stat().st_size > 0
    assert "![samples](samples.png)" in text
    # the reconstruction stands beside its reference line on the same cars
    assert "area-uniform samples of each mesh (the ceiling): Chamfer 0.300 x10^-3; F@1% 0.980" in text
    # 1-NNA 60% vs the data line's 50%: +10.0 points is within 15; interior 0.20 vs 0.22 is -9.1%: met
    assert "(+10.0 points): **met**" in text and "(-9.1%): **met**" in text
    assert "not met" in quality.quality_goals({"1-NNA-CD": 0.75, "interior_fraction_generated": 0.1,
                                               "interior_fraction_reference": 0.2}, {"1-NNA-CD": 0.5})[0]
    goals = quality.quality_goals({"1-NNA-CD": 0.64, "COV-CD": 0.40, "interior_fraction_generated": 0.2,
                                   "interior_fraction_reference": 0.2}, {"1-NNA-CD": 0.5, "COV-CD": 0.55})
    assert "**met**" in goals[0] and "**not met**" in goals[1]   # +14 points of 1-NNA; -15 points of COV


def test_quality_decoder_goals_and_time_table_read_the_stage_records(tmp_path):
    """The VQUDF's acceptance lines (reconstruction line vs the data line, test-split F@1% and interior recall,
    the far field over a run log written here) and the time table (training apart from evaluation)."""
    from fullformer.train.runlog import RunLog, late_validation_max

    quality = _benchmark_module("quality")
    log = RunLog(tmp_path / "log.csv", enabled=True)
    for step, rate in ((100, 0.02), (500, 0.002), (1000, 0.001), (1500, 0.0025)):
        log.add({"step": step, "epoch": 0, "split": "val", "time_s": step / 10, "loss": 0.1, "far_false_rate": rate})
        log.add({"step": step, "epoch": 0, "split": "train", "time_s": step / 10, "loss": 0.2})
    far = late_validation_max(tmp_path, "far_false_rate")
    # the first validation (step 100 of 1500) lies within the first 10% and is left out
    assert far["max"] == pytest.approx(0.0025) and far["at_step"] == 1500 and far["max_gap"] == 500
    assert len(far["rows"]) == 4
    rec = {"f_score": 0.86, "interior_recall": 0.70, "interior_fraction": 0.22, "interior_fraction_truth": 0.185}
    lines = quality.decoder_goals({"1-NNA-CD": 0.60, "interior_fraction_generated": 0.19},
                                  {"1-NNA-CD": 0.50}, 0.20, rec, far)
    assert len(lines) == 6
    assert "(+10.0)" in lines[0] and lines[0].endswith("**met**.")
    assert "(-5.0%)" in lines[1] and "cloud split" in lines[1] and lines[1].endswith("**met**.")
    assert "per-face truth: 0.220 vs 0.185 (+18.9%)" in lines[2] and lines[2].endswith("**not met**.")
    assert "0.860" in lines[3] and lines[3].endswith("**met**.")
    assert "0.700" in lines[4] and lines[4].endswith("**not met**.")
    assert "0.250%" in lines[5] and "step 1500" in lines[5] and lines[5].endswith("**met**.")
    spiky = late_validation_max(tmp_path, "loss")  # any logged validation metric reads the same way
    assert spiky["max"] == pytest.approx(0.1)
    assert quality.decoder_goals({}, {}, None, {}, {**far, "max_gap": 600})[0].endswith("**not met**.")
    summaries = {"train_vqudf": {"seconds": 2400.0}, "encode": {"seconds": 60.0},
                 "curve": {"curve": [{"train_seconds": 300.0, "eval_seconds": 120.0},
                                     {"train_seconds": 300.0, "eval_seconds": 180.0}]},
                 "generation": {"seconds": 240.0}, "reconstruction": {"seconds": 60.0},
                 "reference_lines": {"seconds": 300.0}}
    rows = quality.time_rows(summaries)
    assert "| train_vqudf | 40.0 |" in rows and "| transformer training (2 segments) | 10.0 |" in rows
    assert "| learning curve: sampling + scoring | 5.0 |" in rows
    # evaluation = 300 s of curve sampling + 600 s of the three stages = 15 min
    assert rows[-1].startswith("Evaluation") and "15.0 min" in rows[-1] and rows[-1].endswith("**met**.")
