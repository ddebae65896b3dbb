"""THE dataset manifest: schema, publish, load, verify.

A published dataset is a folder ``data_manifests/<name>/`` with

- ``manifest.json`` (schema below), ``train.txt``, ``val.txt``, ``test.txt`` (one id per line, sorted),
- ``DATASHEET.md`` (counts, parameters, how to rebuild and verify) and ``interior_ratio_hist.png``.

manifest.json, ``schema_version`` 1::

    {"schema_version": 1, "name": str, "created_utc": str,
     "source": {"dataset": "ShapeNetCore v2 layout", "synset": "02958343",
                "path_template": "{synset}/{id}/models/model_normalized.obj"},
     "curation": {"scoring": {backend, n_points, seed, method, precheck, synset, and every field of
                              fullformer.geometry.interior.InteriorParams (resolution, closing_radius,
                              pocket_depth, min_cavity_radius, margin, window_radius, min_enclosed_lines)},
                  "blender_version": str | null, "selection": {"rule", ...}, "split": {"seed", "rule"}},
     "counts": {"scored", "errors", "selected", "train", "val", "test"},
     "interior_ratio_histogram": {"bin_edges": [...], "scored": [...], "selected": [...]},
     "provenance": {...},
     "models": [{"id", "split", "interior_ratio", "n_points", "n_interior", "faces", "sha256"}, ...]}

``models`` holds the selected models only, sorted by id; ``sha256`` is the digest of the model's
``model_normalized.obj``, so :func:`verify` proves that a local ShapeNet copy holds exactly these files.
Other modules read manifests through :func:`load_manifest` / :func:`manifest_split_ids` only, so publish,
verify and prep refuse the same malformed manifests (:func:`check_manifest`: ids listed twice or in two
splits, counts that disagree, empty or malformed checksums, ids that are not plain path components).
"""
from __future__ import annotations

import json
import logging
import os
import re
import shutil
from pathlib import Path

import numpy as np

from fullformer.fileio import atomic_path, read_jsonl, write_json_atomic, write_text_atomic
from fullformer.meshio import file_sha256
from fullformer.provenance import provenance
from fullformer.runlock import run_lock

from .shapenet import model_path
from .split import SPLITS, read_id_list, write_id_list

logger = logging.getLogger(__name__)

SCHEMA_VERSION = 1
PATH_TEMPLATE = "{synset}/{id}/models/model_normalized.obj"
MODEL_KEYS = ("id", "split", "interior_ratio", "n_points", "n_interior", "faces", "sha256")
HIST_BINS = np.linspace(0.0, 1.0, 51)
HIST_NAME = "interior_ratio_hist.png"


class ManifestError(ValueError):
    """A manifest file is missing, unreadable or does not follow the schema (message names file + problem)."""


# Ids from a manifest become path components, so they are checked before any path is built: ShapeNet's forms
# (8-digit synsets, 32-hex model ids) and the ids of other sources (``curation.shapenet.safe_id``, synset
# label "custom") pass; anything with a separator, a leading dot ("..") or other characters is refused.
SAFE_ID_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,199}")


def _check_safe(value, what: str, where) -> str:
    if not isinstance(value, str) or not SAFE_ID_RE.fullmatch(value):
        raise ManifestError(f"{where}: {what} {value!r} is not a plain id (ShapeNet's form, or letters, digits, "
                            "'_', '-', '.' not leading, no path separators); refusing to build a path from it")
    return value


def check_synset(synset, where) -> str:
    """``synset`` if it is a safe path component (ShapeNet: 8 digits), else ManifestError naming ``where``."""
    return _check_safe(synset, "synset", where)


def check_model_id(model_id, where) -> str:
    """``model_id`` if it is a safe path component (ShapeNet: 32 hex digits), else ManifestError."""
    return _check_safe(model_id, "model id", where)


# ----------------------------------------------------------------------------- reading
def _manifest_file(path) -> Path:
    path = Path(path)
    return path / "manifest.json" if path.is_dir() else path


SHA256_RE = re.compile(r"[0-9a-f]{64}")
COUNTED_KEYS = ("selected", *SPLITS)  # counts that must agree with the models list


def load_manifest(path) -> dict:
    """Read and check a manifest (``manifest.json`` or its folder). Adds ``splits``: {split: [ids]}.

    Every check of :func:`check_manifest` applies: `verify`, prep and publish (before it writes) refuse the
    same manifests for the same reasons."""
    path = _manifest_file(path)
    if not path.is_file():
        raise ManifestError(f"{path}: no such manifest")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ManifestError(f"{path}: not a JSON manifest ({exc})") from exc
    if not isinstance(manifest, dict):
        raise ManifestError(f"{path}: not a manifest (the top level is a {type(manifest).__name__}, not an object)")
    manifest["splits"] = check_manifest(manifest, path)
    return manifest


def check_manifest(manifest: dict, where) -> dict:
    """Raise ManifestError (naming ``where``, the entry and the reason) unless ``manifest`` follows the schema:
    the schema version, the top-level keys, a plain synset, and per model: every key, a plain id (no path can
    be built outside the dataset from it), one of the splits, numeric scores, a 64-hex-digit sha256 (an empty
    or malformed one would switch prep's change check off); no id listed twice (also not in two splits); and
    ``counts`` agreeing with the list. Returns {split: sorted ids}."""
    version = manifest.get("schema_version")
    if version != SCHEMA_VERSION:
        raise ManifestError(f"{where}: schema_version {version!r} not supported (this toolkit reads {SCHEMA_VERSION})")
    for key in ("name", "source", "curation", "counts", "models"):
        if key not in manifest:
            raise ManifestError(f"{where}: missing key {key!r}")
    if not isinstance(manifest["source"], dict) or not isinstance(manifest["models"], list):
        raise ManifestError(f"{where}: 'source' must be an object and 'models' a list")
    if not isinstance(manifest["counts"], dict):
        raise ManifestError(f"{where}: 'counts' must be an object, got {manifest['counts']!r}")
    if manifest["source"].get("synset") is not None:
        check_synset(manifest["source"]["synset"], f"{where}: source")
    first_seen: dict[str, tuple[int, str]] = {}
    for i, model in enumerate(manifest["models"]):
        if not isinstance(model, dict):
            raise ManifestError(f"{where}: models[{i}] is not an object")
        missing = [k for k in MODEL_KEYS if k not in model]
        if missing:
            raise ManifestError(f"{where}: models[{i}] lacks {missing}")
        check_model_id(model["id"], f"{where}: models[{i}]")
        if model["split"] not in SPLITS:
            raise ManifestError(f"{where}: models[{i}] ({model['id']}) has split {model['split']!r} "
                                f"(allowed: {', '.join(SPLITS)})")
        if model["id"] in first_seen:
            j, split = first_seen[model["id"]]
            if split != model["split"]:
                raise ManifestError(f"{where}: model {model['id']} is in two splits ({split} at models[{j}], "
                                    f"{model['split']} at models[{i}]); a model belongs to one split")
            raise ManifestError(f"{where}: model {model['id']} is listed twice (models[{j}] and models[{i}])")
        first_seen[model["id"]] = (i, model["split"])
        sha = model["sha256"]
        if not isinstance(sha, str) or not SHA256_RE.fullmatch(sha):
            why = "empty" if sha in ("", None) else "not 64 lowercase hex digits"
            raise ManifestError(f"{where}: models[{i}] ({model['id']}) has sha256 {sha!r} ({why}); every model "
                                "needs the sha256 of its file, or a changed file would go unnoticed")
        for key in ("interior_ratio", "n_points", "n_interior", "faces"):
            value = model[key]
            if isinstance(value, bool) or not isinstance(value, (int, float)) or value != value or value < 0:
                raise ManifestError(f"{where}: models[{i}] ({model['id']}) has {key} {value!r} (a number >= 0)")
    splits = {s: sorted(m["id"] for m in manifest["models"] if m["split"] == s) for s in SPLITS}
    actual = {"selected": len(manifest["models"]), **{s: len(splits[s]) for s in SPLITS}}
    counts = manifest["counts"]
    wrong = [f"{k}={counts.get(k)!r} but the models list has {actual[k]}" for k in COUNTED_KEYS
             if counts.get(k) != actual[k] or isinstance(counts.get(k), bool)]
    if wrong:
        raise ManifestError(f"{where}: counts disagree with the models list ({'; '.join(wrong)})")
    return splits


def manifest_split_ids(manifest_path, split: str) -> list[str]:
    """Sorted ids of one split: train | val | test | all."""
    manifest = load_manifest(manifest_path)
    if split == "all":
        return sorted(m["id"] for m in manifest["models"])
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS + ('all',)}, got {split!r}")
    return manifest["splits"][split]


# ----------------------------------------------------------------------------- publishing
def publish(curation_dir, shapenet_dir, name: str, manifests_root="data_manifests") -> Path:
    """Write ``manifests_root/name/`` from a curation folder (filter + split outputs). Returns manifest.json.

    Needs ``curation_dir/{scores.jsonl, selected.txt, curation.json, train.txt, val.txt, test.txt}``; the
    split lists must partition selected.txt (no id twice, none in two lists, every id a plain id). Hashes
    every selected ``model_normalized.obj`` in ``shapenet_dir``.

    One writer: the dataset folder is locked while publishing (:func:`fullformer.runlock.run_lock`; a second
    publish into it is refused naming the first). Kill-safe: every file is first written into
    ``NAME/.publish/`` and then moved into place, ``manifest.json`` last, so a killed publish leaves the
    previous dataset (or none) and a re-run finishes it; the manifest is checked (:func:`check_manifest`)
    before anything is moved.
    """
    curation_dir = Path(curation_dir)
    for needed in ("scores.jsonl", "selected.txt", "curation.json", "train.txt", "val.txt", "test.txt"):
        if not (curation_dir / needed).is_file():
            step = "split" if needed.endswith(("train.txt", "val.txt", "test.txt")) else "filter"
            raise FileNotFoundError(f"{curation_dir / needed}: missing (run `fullformer-curate {step}` first)")
    if not name or not SAFE_ID_RE.fullmatch(name):
        raise ValueError(f"bad dataset name {name!r} (a plain folder name: letters, digits, '_', '-', '.' not "
                         "leading)")
    try:
        meta = json.loads((curation_dir / "curation.json").read_text())
        scoring = meta["scoring"]
        synset = scoring["synset"]
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise ValueError(f"{curation_dir / 'curation.json'}: not a curation record ({type(exc).__name__}: {exc}); "
                         "re-run `fullformer-curate filter`") from exc
    check_synset(synset, curation_dir / "curation.json")
    latest = {r["id"]: r for r in read_jsonl(curation_dir / "scores.jsonl")}
    selected = _read_checked_ids(curation_dir / "selected.txt")
    splits = {s: _read_checked_ids(curation_dir / f"{s}.txt") for s in SPLITS}
    split_of: dict[str, str] = {}
    for s in SPLITS:
        for i in splits[s]:
            if i in split_of:
                raise ValueError(f"{curation_dir}: {i} is in {split_of[i]}.txt and {s}.txt; a model belongs to one "
                                 "split (re-run `fullformer-curate split`)")
            split_of[i] = s
    if set(split_of) != set(selected):
        unplaced, unselected = sorted(set(selected) - set(split_of)), sorted(set(split_of) - set(selected))
        raise ValueError(f"{curation_dir}: train/val/test.txt do not partition selected.txt ({len(unplaced)} selected "
                         f"ids in no split, e.g. {unplaced[:2]}; {len(unselected)} split ids not selected, e.g. "
                         f"{unselected[:2]}); re-run `fullformer-curate split`")
    split_meta = {}
    if (curation_dir / "split.json").is_file():
        sj = json.loads((curation_dir / "split.json").read_text())
        split_meta = {"seed": sj.get("seed"), "rule": sj.get("rule")}

    out = Path(manifests_root) / name
    with run_lock(out, "fullformer-curate publish"):
        models = []
        for model_id in sorted(selected):
            row = latest.get(model_id)
            if row is None or row.get("error"):
                raise ValueError(f"{curation_dir}: selected id {model_id} has no valid score row")
            path = model_path(shapenet_dir, synset, model_id)
            if not path.is_file():
                raise FileNotFoundError(f"{path}: selected model missing from {shapenet_dir}")
            models.append({"id": model_id, "split": split_of[model_id], "interior_ratio": row["interior_ratio"],
                           "n_points": row["n_points"], "n_interior": row["n_interior"], "faces": row["faces"],
                           "sha256": file_sha256(path)})

        scored = [r for r in latest.values() if r.get("error") is None and r.get("interior_ratio") is not None]
        ratios_all = np.array([r["interior_ratio"] for r in scored], dtype=float)
        ratios_sel = np.array([m["interior_ratio"] for m in models], dtype=float)
        histogram = {"bin_edges": [round(float(e), 4) for e in HIST_BINS],
                     "scored": np.histogram(ratios_all, HIST_BINS)[0].tolist(),
                     "selected": np.histogram(ratios_sel, HIST_BINS)[0].tolist()}
        counts = {"scored": len(latest), "errors": sum(1 for r in latest.values() if r.get("error")),
                  "selected": len(models), **{s: len(splits[s]) for s in SPLITS}}
        manifest = {
            "schema_version": SCHEMA_VERSION, "name": name,
            "created_utc": None,  # filled from provenance below
            "source": {"dataset": "ShapeNetCore v2 layout", "synset": synset, "path_template": PATH_TEMPLATE},
            "curation": {"scoring": scoring, "blender_version": meta.get("blender_version"),
                         "selection": meta.get("selection"), "split": split_meta},
            "counts": counts, "interior_ratio_histogram": histogram,
            "provenance": provenance(None, scoring_provenance={k: meta.get(k) for k in ("created_utc", "versions")}),
            "models": models,
        }
        manifest["created_utc"] = manifest["provenance"]["created_utc"]
        check_manifest(manifest, out / "manifest.json")  # what verify and prep will demand of it

        stage = out / STAGE_DIR
        shutil.rmtree(stage, ignore_errors=True)  # left by a killed publish
        for s in SPLITS:
            write_id_list(stage / f"{s}.txt", sorted(splits[s]))
        _plot_histogram(stage / HIST_NAME, ratios_all, ratios_sel, meta.get("selection") or {}, name)
        write_text_atomic(stage / "DATASHEET.md", _datasheet(manifest))
        write_json_atomic(stage / "manifest.json", manifest)
        for f in [*(f"{s}.txt" for s in SPLITS), HIST_NAME, "DATASHEET.md", "manifest.json"]:  # manifest last
            os.replace(stage / f, out / f)
        stage.rmdir()
    logger.info("published %s: %d models (%s)", out, len(models), counts)
    return out / "manifest.json"


STAGE_DIR = ".publish"  # inside the dataset folder: where a publish writes before moving files into place


def _read_checked_ids(path: Path) -> list[str]:
    """Ids of a curation id list, each a plain id (no path can escape the dataset), none twice."""
    ids = read_id_list(path)
    seen = set()
    for lineno, i in enumerate(ids, 1):
        check_model_id(i, f"{path}: id {lineno}")
        if i in seen:
            raise ValueError(f"{path}: {i} is listed twice (re-run `fullformer-curate split` / `filter`)")
        seen.add(i)
    return ids


def _plot_histogram(path: Path, ratios_all, ratios_sel, selection: dict, name: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.2), dpi=90)
    ax.hist(ratios_all, bins=HIST_BINS, color="#bbbbbb", label=f"scored ({len(ratios_all)})")
    ax.hist(ratios_sel, bins=HIST_BINS, color="#2a6fb0", label=f"selected ({len(ratios_sel)})")
    threshold = selection.get("min_interior_ratio", selection.get("min_selected_ratio"))
    if threshold is not None:
        ax.axvline(threshold, color="#c0392b", ls="--", lw=1, label=f"threshold {threshold:.3g}")
    ax.set_xlabel("interior_ratio (share of surface samples inside the shell)")
    ax.set_ylabel("models")
    ax.set_title(f"{name}: interior ratios")
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp)
    plt.close(fig)


def _datasheet(m: dict) -> str:
    sc, c = m["curation"]["scoring"], m["counts"]
    sel = m["curation"]["selection"] or {}
    rule = (f"top {sel['target_count']} interior ratios (ties by id)" if sel.get("rule") == "target_count"
            else f"interior_ratio >= {sel.get('min_interior_ratio')}")
    select_flag = (f"--target-count {sel['target_count']}" if sel.get("rule") == "target_count"
                   else f"--min-interior-ratio {sel.get('min_interior_ratio')}")
    split = m["curation"].get("split") or {}
    v = m["provenance"].get("versions", {})
    return f"""# Datasheet: {m['name']}

Generated by `fullformer-curate publish` on {m['created_utc']} (schema version {m['schema_version']}).

## Contents
- Source: {m['source']['dataset']}, synset `{m['source']['synset']}`, files `{m['source']['path_template']}`.
- Models scored: {c['scored']} ({c['errors']} error rows: unreadable or failed files, never selected).
- Selected: **{c['selected']}** -> train **{c['train']}** / val **{c['val']}** / test **{c['test']}**.
- `manifest.json` lists every selected model with its split, interior ratio, sample counts, face count and
  the sha256 of its `model_normalized.obj`; `train.txt`, `val.txt`, `test.txt` hold the same split.

![interior ratio histogram]({HIST_NAME})

## How the models were chosen
Each model's surface was sampled with {sc['n_points']} area-weighted points (seed {sc['seed']}). A point
counts as *interior* when it is not on the outer shell (method `{sc.get('method')}`,
fullformer/geometry/interior.py: surface splat at {sc.get('resolution')} voxels along the longest side, closing
of the free space with a ball of radius {sc.get('closing_radius')} x bbox diagonal flood-filled from outside,
pockets up to {sc.get('pocket_depth')} x diagonal deep count as outside, cavities must hold a ball of
{sc.get('min_cavity_radius')} x diagonal, margin {sc.get('margin')} voxels; rooms behind openings narrower than a
ball of {sc.get('window_radius')} x diagonal count as cavities when enclosed along {sc.get('min_enclosed_lines')} of
13 lines). `interior_ratio` is the
interior share of the samples. Backend: **{sc['backend']}** (Blender {m['curation'].get('blender_version')}).
Selection: {rule}. Split: seeded shuffle (seed {split.get('seed')}), val = int(0.2 n), test = int(0.1 n),
train = the rest.

## Rebuild and verify
```
fullformer-curate filter --shapenet-dir SHAPENET --out cur --synset {sc['synset']} --backend {sc['backend']} \\
    --points {sc['n_points']} --resolution {sc.get('resolution')} --closing-radius {sc.get('closing_radius')} \\
    --pocket-depth {sc.get('pocket_depth')} --min-cavity-radius {sc.get('min_cavity_radius')} --margin {sc.get('margin')} \\
    --window-radius {sc.get('window_radius')} --min-enclosed-lines {sc.get('min_enclosed_lines')} \\
    --seed {sc['seed']} {select_flag} --workers 2
fullformer-curate split --selected cur/selected.txt --out cur --seed {split.get('seed')}
fullformer-curate verify --manifest data_manifests/{m['name']}/manifest.json --shapenet-dir SHAPENET
```
`verify` exits non-zero and lists missing or changed files when the local copy differs.

## Versions
python {v.get('python')}, numpy {v.get('numpy')}, open3d {v.get('open3d')}, bpy {v.get('bpy')},
fullformer {v.get('fullformer')} (git {v.get('git_commit')}).

## Known limits
- A cabin behind an opening wider than 2 x closing radius (glass-less windows) counts as outside (data_manifests/README.md).
- The ratio measures surface area inside the shell, not the number or kind of interior parts.
"""


# ----------------------------------------------------------------------------- verification
def verify(manifest_path, shapenet_dir, strict: bool = False) -> dict:
    """Check a ShapeNet copy against a manifest.

    Returns {"ok", "n_models", "n_verified", "missing": [{"id", "path"}], "changed": [{"id", "path",
    "expected", "actual"}], "extra": [{"id", "path"}], "split_lists": [problems with train/val/test.txt
    next to the manifest]}. ``extra`` lists model folders under the synset that the manifest does not list
    (a warning; with ``strict`` they make ``ok`` False).
    """
    manifest_file = _manifest_file(manifest_path)
    manifest = load_manifest(manifest_file)
    synset = manifest["source"]["synset"]
    missing, changed = [], []
    for model in manifest["models"]:
        path = model_path(shapenet_dir, synset, model["id"])
        if not path.is_file():
            missing.append({"id": model["id"], "path": str(path)})
            continue
        actual = file_sha256(path)
        if actual != model["sha256"]:
            changed.append({"id": model["id"], "path": str(path), "expected": model["sha256"], "actual": actual})
    split_problems = []
    for s in SPLITS:
        listed = manifest_file.parent / f"{s}.txt"
        if listed.is_file() and sorted(read_id_list(listed)) != manifest["splits"][s]:
            split_problems.append(f"{listed} differs from the manifest's {s} split")
    listed = {m["id"] for m in manifest["models"]}
    synset_dir = Path(shapenet_dir) / synset
    extra = [{"id": child.name, "path": str(child)} for child in sorted(synset_dir.iterdir())
             if child.name not in listed and (child.is_dir() or child.is_symlink())] if synset_dir.is_dir() else []
    n = len(manifest["models"])
    report = {"ok": not (missing or changed or split_problems or (strict and extra)), "manifest": str(manifest_file),
              "shapenet_dir": str(shapenet_dir), "n_models": n, "n_verified": n - len(missing) - len(changed),
              "missing": missing, "changed": changed, "extra": extra, "strict": bool(strict),
              "split_lists": split_problems}
    if extra:
        logger.warning("%s: %d model folder(s) the manifest does not list (e.g. %s)", synset_dir, len(extra),
                       extra[0]["path"])
    logger.info("verify %s: %d ok, %d missing, %d changed, %d extra", manifest_file, report["n_verified"],
                len(missing), len(changed), len(extra))
    return report
