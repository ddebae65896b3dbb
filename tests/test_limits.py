"""Bounds checked before any work (fullformer.limits): sizes against memory, seeds, workers, rates."""
from __future__ import annotations

import math
import os
from pathlib import Path

import pytest

from fullformer import limits

GIB = 1 << 30


def test_available_memory_is_what_the_system_says():
    avail = limits.available_memory_bytes()
    if not Path("/proc/meminfo").exists():
        pytest.skip("no /proc/meminfo")
    total = next(int(line.split()[1]) * 1024 for line in Path("/proc/meminfo").read_text().splitlines()
                 if line.startswith("MemTotal:"))
    assert isinstance(avail, int) and 0 < avail <= total


@pytest.mark.parametrize("value, needle", [
    (10 ** 10, "too large"), (1e10, "not an integer"), (True, "not an integer"), (-1, "out of range"),
    (0, "out of range"), ("100", "not an integer")])
def test_point_counts_that_cannot_be_used_are_refused_naming_option_value_and_limit(value, needle):
    with pytest.raises(ValueError, match=needle) as info:
        limits.check_point_count(value, "--points", available=8 * GIB)
    assert str(info.value).startswith(f"--points={value!r}")
    if needle == "too large":  # the need, what is available, and how many would fit
        assert "1.82 TiB" in str(info.value) and "8 GiB" in str(info.value)
        assert f"at most {8 * GIB // limits.BYTES_PER_EXTRACTED_POINT:,} points fit" in str(info.value)


def test_point_counts_that_fit_pass_and_the_bound_follows_the_memory():
    n = 8 * GIB // limits.BYTES_PER_EXTRACTED_POINT
    assert limits.check_point_count(n, available=8 * GIB) == n
    with pytest.raises(ValueError):
        limits.check_point_count(n + 1, available=8 * GIB)
    assert limits.check_point_count(100_000) == 100_000  # the default sample size fits any machine


def test_grid_resolution_is_bounded_by_memory():
    assert limits.check_grid_resolution(128, available=GIB) == 128
    with pytest.raises(ValueError, match=r"--mesh-resolution=100000 is too large.*at most 406 nodes per axis fit"):
        limits.check_grid_resolution(100_000, available=GIB)
    with pytest.raises(ValueError, match="out of range"):
        limits.check_grid_resolution(1)


@pytest.mark.parametrize("seed, ok", [(0, True), (2 ** 32 - 1, True), (-1, False), (2 ** 32, False),
                                      (1.0, False), (False, False)])
def test_seeds_are_32_bit(seed, ok):
    if ok:
        assert limits.check_seed(seed, "--seed") == seed
    else:
        with pytest.raises(ValueError, match=r"--seed="):
            limits.check_seed(seed, "--seed")


def test_workers_are_bounded_by_the_cores():
    top = limits.WORKERS_PER_CORE * (os.cpu_count() or 1)
    for ok in (-1, 1, top):
        assert limits.check_workers(ok) == ok
    for bad in (0, -2, top + 1, 10 ** 6, 2.0):
        with pytest.raises(ValueError, match=r"--workers=.*(out of range|not an integer)") as info:
            limits.check_workers(bad)
        assert "-1 for one per core" in str(info.value)


@pytest.mark.parametrize("value", [math.inf, -math.inf, math.nan, 0.0, -1e-4, "1e-4", None])
def test_rates_must_be_finite_and_positive(value):
    with pytest.raises(ValueError, match="train.lr="):
        limits.check_finite_positive(value, "train.lr")
    assert limits.check_finite_positive(1e-4, "train.lr") == 1e-4
