"""The strongest integration test: a shortened `fullformer demo` (preset `ci`) end to end on CPU, then
every artefact of its report, then resume (a second run redoes nothing)."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest
from click.testing import CliRunner

STAGES = ["synth", "filter", "split", "publish", "prep", "train_vqudf", "reconstruct", "encode",
          "train_transformer", "sample", "evaluate"]


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    import torch

    from fullformer.cli import main

    out = tmp_path_factory.mktemp("demo") / "run"
    # one torch thread: the 100-step VQUDF trained on 2 threads came out differently from run to run (the same
    # caches, other tokens), and a weak enough one decodes a sample with no surface; on one thread the run
    # is the same every time
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        result = CliRunner().invoke(main, ["demo", "--out", str(out), "--config", "ci"], catch_exceptions=False)
    finally:
        torch.set_num_threads(threads)
    assert result.exit_code == 0, result.output
    return out, result.output


def test_every_stage_ran_and_left_a_marker(demo_run):
    out, output = demo_run
    for stage in STAGES:
        marker = out / "stages" / f"{stage}.json"
        assert marker.exists(), f"missing marker for {stage}"
        assert f"{stage}: done" in output
    log = (out / "demo.log").read_text()
    assert "train_vqudf" in log and "fullformer.train.loop" in log  # the stages' own logging lands in the file


def test_report_links_existing_pictures_and_the_metric_table(demo_run):
    out, _ = demo_run
    report = (out / "REPORT.md").read_text()
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report)
    assert len(images) >= 5
    for rel in images:
        png = out / rel
        assert png.exists() and png.stat().st_size > 1000, rel
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the histogram, curves of both models, a reconstruction, samples with cut-aways
    assert any("histogram" in r or "interior" in r for r in images)
    assert sum("curve" in r for r in images) >= 2
    assert "MMD-CD" in report and "COV" in report and "1-NNA" in report and "JSD" in report


def test_metrics_and_samples_are_real(demo_run):
    from fullformer.meshio import read_points

    out, _ = demo_run
    metrics = json.loads((out / "report" / "metrics.json").read_text())["metrics"]
    for key in ("MMD-CD", "COV-CD", "1-NNA-CD", "JSD"):
        assert np.isfinite(metrics[key]), key
    assert 0.0 <= metrics["COV-CD"] <= 1.0 and 0.0 <= metrics["1-NNA-CD"] <= 1.0
    clouds = sorted(f for f in (out / "samples").glob("*.ply") if not f.name.endswith(".mesh.ply"))
    assert len(clouds) == 2
    for ply in clouds:
        pts = read_points(ply)
        assert len(pts) > 100 and np.all(np.abs(pts) <= 0.5 + 0.05)
    manifest = json.loads((out / "manifests" / "demo-full-cars" / "manifest.json").read_text())
    assert manifest["models"], "the demo manifest lists the curated cars"


def test_rerun_resumes_without_redoing_stages(demo_run):
    from fullformer.demo import run_demo

    out, _ = demo_run
    # Every output file of every stage (caches, checkpoints, tokens, samples, metrics), not only the markers;
    # the report, the log and the run record are rewritten by design.
    rewritten = {"REPORT.md", "demo.log", "demo_config.json"}

    def snapshot():
        return {str(f.relative_to(out)): f.stat().st_mtime_ns for f in out.rglob("*")
                if f.is_file() and f.name not in rewritten}

    before = snapshot()
    assert any(k.startswith("cache/") for k in before) and any(k.startswith("samples/") for k in before)
    run_demo(out, "ci", progress=False)
    after = snapshot()
    assert after == before, sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))[:10]


def test_failure_names_the_stage_and_keeps_earlier_outputs(demo_run, tmp_path):
    import shutil

    from fullformer.demo import StageError, run_demo

    out, _ = demo_run
    copy = tmp_path / "run"
    shutil.copytree(out, copy)
    for stage in STAGES[STAGES.index("train_transformer"):]:
        (copy / "stages" / f"{stage}.json").unlink()
    for token_file in (copy / "tokens").glob("*.npz"):
        token_file.write_bytes(b"not a token file")  # a corrupt input for the transformer stage
    with pytest.raises(StageError) as info:
        run_demo(copy, "ci", progress=False)
    assert info.value.stage == "train_transformer"
    assert "train_transformer" in str(info.value)
    assert (copy / "stages" / "train_transformer.failed.txt").exists()
    assert (copy / "stages" / "encode.json").exists() and any((copy / "cache").glob("*.npz"))


def test_resuming_with_another_config_is_refused(demo_run):
    from fullformer.demo import run_demo

    out, _ = demo_run
    with pytest.raises(ValueError, match="n_cars"):
        run_demo(out, "ci", overrides=["n_cars=3"], progress=False)
