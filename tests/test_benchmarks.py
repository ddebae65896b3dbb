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


def test_no_benchmark_shadows_a_project_package():
    """Run as a script, benchmarks/ is sys.path[0]: benchmarks/curation.py once hid the curation package."""
    assert SCRIPTS
    clashes = [s.name for s in SCRIPTS if s.stem in PACKAGES]
    assert not clashes, f"benchmarks named like project packages {PACKAGES}: {clashes}"


@pytest.mark.parametrize("script", SCRIPTS, ids=[s.stem for s in SCRIPTS])
def test_every_benchmark_has_a_quick_mode(script):
    assert "--quick" in script.read_text(), f"{script.name} has no --quick mode"


@pytest.mark.slow
@pytest.mark.parametrize("script", SCRIPTS, ids=[s.stem for s in SCRIPTS])
def test_benchmark_quick_mode_runs_from_the_repo_root(script, tmp_path):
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
