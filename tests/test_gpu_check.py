"""benchmarks/gpu_check.py finishes in one go: a section past its limit is a TIMEOUT row and the next section
still runs, the total limit turns the rest into SKIPPED rows, the training-loop section trains, and the table
(markdown) and raw rows (JSON) are written. On CPU with --quick sizes (the GPU run is the same command)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SCRIPT = "benchmarks/gpu_check.py"


def _run(args: list[str], timeout: int = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, SCRIPT, "--quick", "--device", "cpu", *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)


def _rows(out: Path) -> dict:
    record = json.loads((out / "gpu_check.json").read_text())
    return {r["name"]: r for r in record["rows"]}


def test_a_hanging_section_times_out_and_the_next_one_still_runs(tmp_path):
    out = tmp_path / "check"
    proc = _run(["--hang-first", "--only", "hang", "extraction", "--section-limit", "15", "--out", str(out)])
    assert proc.returncode == 1, proc.stderr[-3000:]  # not every section ok: the TIMEOUT row
    rows = _rows(out)
    assert list(rows) == ["hang", "extraction"]
    assert rows["hang"]["status"].startswith("TIMEOUT: stopped after") and "limit 15 s" in rows["hang"]["status"]
    assert rows["extraction"]["status"] == "ok" and rows["extraction"]["value"] > 0
    table = (out / "gpu_check.md").read_text()
    assert "| hang | hang |" in table and "TIMEOUT" in table and "| ok |" in table
    assert table.strip() in proc.stdout


def test_the_training_loop_section_trains_the_preset_for_the_given_seconds(tmp_path):
    out = tmp_path / "check"
    proc = _run(["--only", "train loop", "--train-seconds", "3", "--vqudf-preset", "cpu-small", "--out", str(out)])
    assert proc.returncode == 0, proc.stderr[-3000:]
    train = _rows(out)["train loop cpu-small"]
    assert train["status"] == "ok" and train["value"] > 0 and train["unit"] == "steps/s", train
    assert "cpu-small, 16^3" in train["setting"] and "steps in" in train["setting"]


def test_the_total_limit_skips_what_it_leaves_no_time_for(tmp_path):
    out = tmp_path / "check"
    proc = _run(["--hang-first", "--only", "hang", "CD metrics", "--section-limit", "300", "--total-limit", "15",
                 "--out", str(out)], timeout=120)
    assert proc.returncode == 1
    rows = _rows(out)
    assert rows["hang"]["status"].startswith("TIMEOUT") and "total limit of 15 s" in rows["hang"]["status"]
    assert rows["CD metrics"]["status"].startswith("SKIPPED: total limit")
