"""Writing generated models in ShapeNetCore v2's layout.

``<root>/<synset>/<model_id>/models/model_normalized.{obj,mtl,json}`` plus ``<root>/synth_labels.csv``, and
``model_normalized.truth.json``: which faces are interior by construction (:func:`truth_json`,
:func:`read_face_truth`).
Every file is written atomically (temp file + ``os.replace``) and byte-deterministically (fixed float
formatting, no timestamps).

OBJ layout: header comment, ``mtllib model_normalized.mtl``, all ``v x y z`` lines (``%.6f``), then one
block per part: ``o <part>``, ``g <part>``, ``usemtl <material>``, ``f a b c`` lines (1-based, no
texture/normal indices).
"""
from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from ..fileio import write_text_atomic
from .model import SynthModel

#: CSV columns; the first nine are the documented contract, the rest are extra diagnostics.
LABEL_COLUMNS = [
    "synset", "id", "family", "variant", "has_interior", "seat_rows", "interior_area_fraction", "windows",
    "n_faces", "body_style", "n_vertices", "n_parts", "dropped_faces", "duplicated_faces", "flipped_faces",
]


def obj_text(model: SynthModel, header: str = "") -> str:
    """The OBJ file as a string (vertices must already be rounded; see ``model.finalize``)."""
    out = io.StringIO()
    if header:
        out.write("".join(f"# {line}\n" for line in header.splitlines()))
    out.write("mtllib model_normalized.mtl\n")
    V = model.vertices
    out.write(("v %.6f %.6f %.6f\n" * len(V)) % tuple(V.ravel().tolist()))
    order = np.argsort(model.face_part, kind="stable")
    fp = model.face_part[order]
    F = model.faces[order] + 1
    starts = np.flatnonzero(np.r_[True, fp[1:] != fp[:-1]]) if len(fp) else np.zeros(0, int)
    ends = np.r_[starts[1:], len(fp)]
    for s, e in zip(starts.tolist(), ends.tolist()):
        pid = int(fp[s])
        name = model.part_names[pid]
        out.write(f"o {name}\ng {name}\nusemtl {model.part_materials[pid]}\n")
        out.write(("f %d %d %d\n" * (e - s)) % tuple(F[s:e].ravel().tolist()))
    return out.getvalue()


def mtl_text(model: SynthModel) -> str:
    """The MTL file for the materials the model's parts use (in first-use order)."""
    lines = ["# fullformer.synth materials"]
    used = list(dict.fromkeys(model.part_materials))
    for name in used:
        m = model.materials[name]
        r, g, b = m["Kd"]
        lines += [
            "",
            f"newmtl {name}",
            "Ka 0.000000 0.000000 0.000000",
            f"Kd {r:.6f} {g:.6f} {b:.6f}",
            "Ks 0.200000 0.200000 0.200000",
            "Ns 50.000000",
            f"d {m.get('d', 1.0):.6f}",
            "illum 2",
        ]
    return "\n".join(lines) + "\n"


def json_meta(model: SynthModel, model_id: str) -> dict:
    """ShapeNet v2 ``model_normalized.json``: id, numVertices and the bbox / centroid of the vertices."""
    V = model.vertices
    return {
        "id": model_id,
        "numVertices": len(V),
        "min": [float(x) for x in V.min(axis=0)],
        "max": [float(x) for x in V.max(axis=0)],
        "centroid": [round(float(x), 9) + 0.0 for x in V.mean(axis=0)],
    }


def truth_json(model: SynthModel, model_id: str) -> dict:
    """Per-part truth in the OBJ's face order: {"id", "n_faces", "parts": [{"name", "first_face", "n_faces",
    "interior"}]} (faces are written grouped by part, in part order; see :func:`obj_text`)."""
    counts = np.bincount(model.face_part, minlength=len(model.part_names)) if len(model.part_names) else []
    parts, first = [], 0
    for pid, name in enumerate(model.part_names):
        n = int(counts[pid])
        if n:
            parts.append({"name": name, "first_face": first, "n_faces": n,
                          "interior": bool(model.is_interior_part[pid])})
        first += n
    return {"id": model_id, "n_faces": int(model.n_faces), "parts": parts}


def read_face_truth(obj_path) -> np.ndarray:
    """(F,) bool per face of ``model_normalized.obj`` in file order: True = interior by construction.

    Reads the ``model_normalized.truth.json`` next to it; raises FileNotFoundError naming the file."""
    path = Path(obj_path).with_suffix(".truth.json")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no truth file (only fullformer.synth output has one)")
    meta = json.loads(path.read_text())
    truth = np.zeros(int(meta["n_faces"]), dtype=bool)
    for part in meta["parts"]:
        truth[part["first_face"]:part["first_face"] + part["n_faces"]] = part["interior"]
    return truth


def model_dir(root, synset: str, model_id: str) -> Path:
    return Path(root) / synset / model_id / "models"


def write_model(root, synset: str, model_id: str, model: SynthModel) -> Path:
    """Write OBJ + MTL + JSON for one model; returns the OBJ path."""
    d = model_dir(root, synset, model_id)
    d.mkdir(parents=True, exist_ok=True)
    lab = model.labels
    header = (f"fullformer.synth procedural model {model_id}\n"
              f"family={lab.get('family')} variant={lab.get('variant')} synset={synset}")
    write_text_atomic(d / "model_normalized.mtl", mtl_text(model))
    write_text_atomic(d / "model_normalized.json", json.dumps(json_meta(model, model_id), indent=1) + "\n")
    write_text_atomic(d / "model_normalized.truth.json", json.dumps(truth_json(model, model_id)) + "\n")
    obj = d / "model_normalized.obj"
    write_text_atomic(obj, obj_text(model, header))
    return obj


def label_row(synset: str, model_id: str, model: SynthModel) -> dict:
    lab = model.labels
    row = {k: lab.get(k, "") for k in LABEL_COLUMNS}
    row.update(synset=synset, id=model_id)
    row["interior_area_fraction"] = f"{float(lab.get('interior_area_fraction', 0.0)):.9f}"
    return row


def write_labels_csv(path, rows: list[dict]) -> Path:
    """Write the sidecar CSV (columns :data:`LABEL_COLUMNS`) atomically."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=LABEL_COLUMNS, lineterminator="\n", extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    write_text_atomic(path, buf.getvalue())
    return Path(path)
