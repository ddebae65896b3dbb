"""Shared fixtures: a small synthetic ShapeNet-style set (generated once per test session) and the real
meshes that pymeshlab ships."""
from __future__ import annotations

import csv
import os
from pathlib import Path

import pytest

# Keep test runs on 2-core CI machines from oversubscribing threads.
os.environ.setdefault("OMP_NUM_THREADS", "2")


@pytest.fixture(scope="session")
def synth_root(tmp_path_factory) -> Path:
    """16 cars (interior and hull-only, glazed and open), 2 planes, 2 chairs, seed 0."""
    from fullformer.synth import write_synthetic_shapenet

    root = tmp_path_factory.mktemp("synth")
    write_synthetic_shapenet(root, n_cars=16, n_planes=2, n_chairs=2, seed=0, progress=False)
    return root


@pytest.fixture(scope="session")
def synth_labels(synth_root) -> list[dict]:
    with open(synth_root / "synth_labels.csv") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="session")
def pymeshlab_meshes() -> Path:
    """Folder of pymeshlab's real sample meshes (airplane.obj, bunny.obj, cow.obj, bone.ply, ...)."""
    import importlib.util

    spec = importlib.util.find_spec("pymeshlab")
    folder = Path(spec.origin).parent / "tests" / "sample_meshes"
    if not folder.is_dir():
        pytest.fail(f"pymeshlab sample meshes not found at {folder}")
    return folder
