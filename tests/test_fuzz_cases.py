"""Every case of the reliability catalogue (tests/fuzz_cases.py) as a test: it passes when the outcome is a
clear error (bad input) or handled (legal input read right, a batch that went on, a re-run after a kill equal
to an uninterrupted run), and fails with the outcome and what was seen otherwise (a traceback, a silent
acceptance, a misleading message, a lost output). Cases that start subprocesses (kills, second writers) are
marked slow."""
from __future__ import annotations

import pytest

from fuzz_cases import CASES, GOOD, Resources, run_case


@pytest.fixture(scope="module")
def resources(tmp_path_factory):
    return Resources(tmp_path_factory.mktemp("reliability-resources"))


def test_the_catalogue_covers_every_class():
    categories = {c.category for c in CASES}
    assert categories == {"mesh", "cloud", "cache", "manifest", "cli", "lock", "disk", "kill", "newcomer"}
    names = " ".join(c.id for c in CASES)
    for needle in ("bom", "cr_only", "quads_vt_vn", "index_overflow", "2gib", "utf16", "two_splits", "sha256_empty",
                   "sha256_number", "id_parent_escape", "count_", "seed_minus_1", "workers_1000", "lr_inf",
                   "points_10_pow_10", "resolution_100000", "read_only", "full", "torn", "second_train",
                   "kill/encode", "kill/publish", "kill/train", "empty_split", "summary_once", "cutaway"):
        assert needle in names, needle
    assert len(CASES) >= 300 and len({c.id for c in CASES}) == len(CASES)


@pytest.mark.parametrize("case", [pytest.param(c, id=c.id, marks=[pytest.mark.slow] if c.slow else [])
                                  for c in CASES])
def test_case(case, resources, tmp_path):
    outcome, detail = run_case(case, resources, tmp_path / "work")
    if outcome == "skipped":
        pytest.skip(detail)
    assert outcome in GOOD, f"{case.id}: {outcome}\n{detail}"
