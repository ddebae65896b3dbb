"""Fuzz corpus: >= 150 generated bad or odd files in a ShapeNet-style folder, through the interior
filter (both backends) and ``sample-udf``. 0 crashes, 0 hangs, one row per model naming the path and the
reason, the same verdict (and message) from every stage as from the one loader, every valid file accepted."""
from __future__ import annotations

import time

import pytest

from corrupt import write_fuzz_corpus
from fullformer.fileio import read_jsonl
from fullformer.meshio import MeshError, validate_mesh_file

CAR = "02958343"
# Prep and scoring parameters small enough for CI; the verdicts do not depend on them.
TINY_PREP = ["n_input_points=500", "voxel_resolution=16", "n_boundary_per_sigma=300", "n_surface_points=600",
             "n_fps=64"]
FILTER_POINTS = 64
STAGE_BUDGET_S = 300  # a hang (a blocking read, a stuck child) would blow this by far


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    root = tmp_path_factory.mktemp("fuzz") / "shapenet"
    models = write_fuzz_corpus(root, CAR, seed=0)
    truth = {}
    for m in models:  # the one loader's verdict: None (valid) or its message
        try:
            validate_mesh_file(m["path"])
            truth[m["id"]] = None
        except MeshError as exc:
            truth[m["id"]] = str(exc)
    return root, models, truth


def test_corpus_is_large_varied_and_the_loader_gets_the_known_cases_right(corpus):
    root, models, truth = corpus
    assert len(models) >= 150 and len({m["id"] for m in models}) == len(models)
    kinds = " ".join(m["kind"] for m in models)
    for family in ("truncated", "nonfinite_nan", "nonfinite_inf", "huge", "tiny", "index_", "negative", "empty",
                   "random_bytes", "directory", "fifo", "legal_"):
        assert family in kinds, family
    rejected_valid = [m["kind"] for m in models if m["expect"] == "valid" and truth[m["id"]] is not None]
    accepted_invalid = [m["kind"] for m in models if m["expect"] == "invalid" and truth[m["id"]] is None]
    assert not rejected_valid, f"valid files rejected: {rejected_valid}"
    assert not accepted_invalid, f"invalid files accepted: {accepted_invalid}"
    for m in models:
        if truth[m["id"]] is not None:
            assert truth[m["id"]].startswith(str(m["path"]) + ": ")


def _check_rows(rows_by_id: dict, models, truth, stage: str, error_of, same_message):
    report = {"files": len(models), "rejected_valid": [], "accepted_invalid": [], "wrong_message": []}
    for m in models:
        row = rows_by_id.get(m["id"])
        assert row is not None, f"{stage}: no row for {m['kind']} ({m['path']})"
        error = error_of(row)
        if truth[m["id"]] is None and error is not None:
            report["rejected_valid"].append((m["kind"], error))
        elif truth[m["id"]] is not None and error is None:
            report["accepted_invalid"].append(m["kind"])
        elif error is not None and not same_message(error, truth[m["id"]]):
            report["wrong_message"].append((m["kind"], error, truth[m["id"]]))
    return report


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["open3d", "blender"])
def test_filter_gives_the_loaders_verdict_for_every_file(corpus, tmp_path, backend):
    from curation.filter import run_filter
    from fullformer.geometry.interior import InteriorParams

    root, models, truth = corpus
    t0 = time.time()
    summary = run_filter(root, tmp_path / "cur", synset=CAR, backend=backend, n_points=FILTER_POINTS,
                         interior=InteriorParams(resolution=32), timeout_s=60, progress=False)
    seconds = time.time() - t0
    rows = read_jsonl(tmp_path / "cur" / "scores.jsonl")
    assert len(rows) == len(models) == summary["n_models"]  # one row per model, none twice
    by_id = {r["id"]: r for r in rows}
    report = _check_rows(by_id, models, truth, f"filter/{backend}", lambda r: r.get("error"),
                         lambda got, want: got == want)  # the loader's message, verbatim
    print(f"\nfilter/{backend}: {len(models)} files, 0 crashes, 0 hangs, {seconds:.1f} s, "
          f"{sum(t is None for t in truth.values())} valid accepted, rejected valid {len(report['rejected_valid'])}")
    assert report == {"files": len(models), "rejected_valid": [], "accepted_invalid": [], "wrong_message": []}
    assert all(by_id[i]["interior_ratio"] is not None for i, t in truth.items() if t is None)
    assert seconds < STAGE_BUDGET_S


@pytest.mark.slow
def test_sample_udf_gives_the_loaders_verdict_for_every_file(corpus, tmp_path):
    from curation.prep import run_sample_udf
    from fullformer.data.cache import list_entries

    root, models, truth = corpus
    out = tmp_path / "cache"
    t0 = time.time()
    summary = run_sample_udf(root, out, preset="cpu-small", overrides=TINY_PREP, synset=CAR, progress=False)
    seconds = time.time() - t0
    n_bad = sum(t is not None for t in truth.values())
    assert (summary["total"], summary["failed"], summary["done"]) == (len(models), n_bad, len(models) - n_bad)
    errors = read_jsonl(out / "errors.jsonl")
    assert len(errors) == n_bad == len({r["model_id"] for r in errors})  # one row per failed model
    by_id = {r["model_id"]: r for r in errors}
    for r in errors:
        assert r["path"] in r["error"]
    entries = {p.stem for p in list_entries(out)}
    rows = {m["id"]: by_id.get(m["id"], {"error": None}) for m in models}
    report = _check_rows(rows, models, truth, "sample-udf", lambda r: r["error"],
                         lambda got, want: got == f"MeshError: {want}")
    print(f"\nsample-udf: {len(models)} files, 0 crashes, 0 hangs, {seconds:.1f} s, "
          f"{len(entries)} entries, rejected valid {len(report['rejected_valid'])}")
    assert report == {"files": len(models), "rejected_valid": [], "accepted_invalid": [], "wrong_message": []}
    assert entries == {i for i, t in truth.items() if t is None}
    assert seconds < STAGE_BUDGET_S
