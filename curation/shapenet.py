"""Discovery of models: a ShapeNetCore v2 style folder (``DIR/<synset>/<id>/models/model_normalized.obj``) or
any tree of mesh files (``--input-dir``). Either way a model is one :class:`ModelRef` (id, path), and a
:class:`ModelSource` says where the models came from (recorded in curation.json, prep_summary.json, manifests).

Only the layout is checked here (cheap, no file is opened); whether a file is a usable mesh is decided by
``fullformer.meshio.load_mesh`` when it is scored. A path that is a dangling symlink is kept, so scoring
records it as an error row instead of dropping it silently.

Ids in an input folder come from the path relative to it, without the suffix, with every character outside
``[A-Za-z0-9._-]`` replaced by ``_`` and folder separators by ``__`` (``cars/Sedan 1.obj`` ->
``cars__Sedan_1``); a name that is still taken (``a b.obj`` and ``a_b.obj``) gets ``-`` and 8 hex digits of the
sha1 of its relative path, in sorted order of the relative paths, so ids do not depend on the file system's
listing order. :func:`write_id_map` writes ``<out>/input_ids.json`` (id -> relative path).
"""
from __future__ import annotations

import hashlib
import logging
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

logger = logging.getLogger(__name__)

CAR_SYNSET = "02958343"
MODEL_RELPATH = Path("models") / "model_normalized.obj"


@dataclass(frozen=True)
class ModelRef:
    """One model of a ShapeNet-style folder. ``path`` is ``DIR/<synset>/<id>/models/model_normalized.obj``."""

    synset: str
    id: str
    path: Path
    relpath: str | None = field(default=None, compare=False)  # input-dir models: path relative to the folder

    def as_job(self) -> dict:
        return {"id": self.id, "path": str(self.path)}


def model_path(shapenet_dir, synset: str, model_id: str) -> Path:
    """Where a model's mesh lives (whether or not it exists)."""
    return Path(shapenet_dir) / synset / model_id / MODEL_RELPATH


def discover_models(shapenet_dir, synset: str = CAR_SYNSET) -> list[ModelRef]:
    """All models of ``synset``, sorted by id.

    A model folder without ``models/model_normalized.obj`` is logged and skipped (nothing to score); a
    path that exists but is not a regular file (e.g. a directory with that name) is kept, so scoring
    records it as an error row. Raises FileNotFoundError when the synset folder does not exist.
    """
    synset_dir = Path(shapenet_dir) / synset
    if not synset_dir.is_dir():
        raise FileNotFoundError(f"{synset_dir}: no such synset folder (expected DIR/<synset>/<id>/{MODEL_RELPATH})")
    models = []
    for child in sorted(synset_dir.iterdir()):
        if child.name.startswith("."):
            continue
        if child.is_symlink() and not child.exists():
            # A dangling model folder: keep it so it gets an error row naming the broken link.
            models.append(ModelRef(synset=synset, id=child.name, path=child / MODEL_RELPATH))
            continue
        if not child.is_dir():
            continue
        path = child / MODEL_RELPATH
        if not path.exists() and not path.is_symlink():
            logger.warning("%s: no %s, skipped", child, MODEL_RELPATH)
            continue
        models.append(ModelRef(synset=synset, id=child.name, path=path))
    if not models:
        logger.warning("%s: no models (no <id>/%s below it)", synset_dir, MODEL_RELPATH)
    return models


# --- any folder of meshes --------------------------------------------------------------------------------

INPUT_ID_MAP = "input_ids.json"
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]")


def safe_id(relpath: str) -> str:
    """A file-name-safe model id from a relative mesh path (see the module docstring)."""
    stem = str(Path(relpath).with_suffix("")).replace(os.sep, "/")
    parts = [_UNSAFE.sub("_", part) for part in stem.split("/")]
    model_id = "__".join(p.strip(".") or "_" for p in parts)  # no leading dots: ids become file names
    return model_id[:200]


def discover_input_dir(input_dir, synset: str = "custom", suffixes=None) -> list[ModelRef]:
    """Every mesh file under ``input_dir`` (any depth; suffixes the mesh loader reads), sorted by id.

    Hidden files and folders are skipped; folder symlinks are not followed (no loops); a dangling file
    symlink with a mesh suffix is kept (it becomes an error row). ``synset`` labels all of them (cache entries
    and exports group by it). Raises FileNotFoundError when ``input_dir`` is not a folder.
    """
    from fullformer.meshio import SUPPORTED_SUFFIXES

    suffixes = tuple(s.lower() for s in (suffixes or SUPPORTED_SUFFIXES))
    root = Path(input_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such input folder of meshes")
    rels = []
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        for name in filenames:
            if name.startswith(".") or Path(name).suffix.lower() not in suffixes:
                continue
            rels.append(os.path.relpath(os.path.join(dirpath, name), root))
    taken: set[str] = set()
    models = []
    for rel in sorted(rels):
        model_id = safe_id(rel)
        if model_id in taken:
            model_id = f"{model_id}-{hashlib.sha1(rel.encode()).hexdigest()[:8]}"
        taken.add(model_id)
        models.append(ModelRef(synset=synset, id=model_id, path=root / rel, relpath=rel.replace(os.sep, "/")))
    if not models:
        logger.warning("%s: no mesh files (%s) below it", root, ", ".join(suffixes))
    return sorted(models, key=lambda m: m.id)


def write_id_map(out_dir, source: "ModelSource", models: list[ModelRef]) -> Path | None:
    """``out_dir/input_ids.json``: {"input_dir", "ids": {id: relative path}} for an input-dir source."""
    if source.kind != "input_dir":
        return None
    from fullformer.fileio import write_json_atomic

    path = Path(out_dir) / INPUT_ID_MAP
    write_json_atomic(path, {"input_dir": str(source.root), "synset": source.synset,
                             "ids": {m.id: m.relpath for m in models}})
    return path


@dataclass(frozen=True)
class ModelSource:
    """Where models come from: ``kind`` "shapenet" (``root/<synset>/<id>/models/model_normalized.obj``) or
    "input_dir" (any tree of mesh files under ``root``; ``synset`` is then only a label)."""

    kind: str
    root: Path
    synset: str

    def discover(self) -> list[ModelRef]:
        if self.kind == "shapenet":
            return discover_models(self.root, self.synset)
        return discover_input_dir(self.root, self.synset)

    def resolver(self):
        """-> a function model id (e.g. a manifest's) -> mesh path, whether or not the file exists (a missing
        one becomes an error row downstream). An input folder is listed once, here."""
        if self.kind == "shapenet":
            return lambda model_id: model_path(self.root, self.synset, model_id)
        index = {m.id: m.path for m in discover_input_dir(self.root, self.synset)}
        return lambda model_id: index.get(model_id, self.root / f"{model_id} (id not found in {self.root})")

    def record(self) -> dict:
        """What manifests and summaries store about the source."""
        return {"kind": self.kind, "dir": str(self.root), "synset": self.synset}


def model_source(shapenet_dir=None, input_dir=None, synset: str | None = None) -> ModelSource:
    """Exactly one of ``shapenet_dir`` / ``input_dir`` -> a :class:`ModelSource` (synset defaults: cars for
    ShapeNet, "custom" for an input folder)."""
    if (shapenet_dir is None) == (input_dir is None):
        raise ValueError("give exactly one of --shapenet-dir and --input-dir")
    if shapenet_dir is not None:
        return ModelSource("shapenet", Path(shapenet_dir), synset or CAR_SYNSET)
    return ModelSource("input_dir", Path(input_dir), synset or "custom")
