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
