"""A corpus of broken mesh files, shared by the loader, curation and preprocessing tests."""
from __future__ import annotations

from pathlib import Path

import numpy as np

GOOD_OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"


def write_corrupt_corpus(folder) -> dict[str, Path]:
    """Write one broken file per failure kind; returns {kind: path}. 'directory' is a folder named like a
    mesh file."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cases = {
        "truncated": GOOD_OBJ[: GOOD_OBJ.index("f 1 3 4") + 4],  # cut inside a face line
        "random_bytes": np.random.default_rng(0).integers(0, 256, 2048, dtype=np.uint8).tobytes(),
        "nan_vertex": GOOD_OBJ.replace("v 1 0 0", "v nan 0 0"),
        "index_out_of_range": GOOD_OBJ + "f 1 2 99\n",
        "empty": "",
        "zero_area": "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n",
    }
    out = {}
    for kind, content in cases.items():
        path = folder / kind / "model_normalized.obj"
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content)
        out[kind] = path
    directory = folder / "directory" / "model_normalized.obj"
    directory.mkdir(parents=True, exist_ok=True)
    out["directory"] = directory
    return out
