"""Discovery of models in a ShapeNetCore v2 style folder: ``DIR/<synset>/<id>/models/model_normalized.obj``.

Only the layout is checked here (cheap, no file is opened); whether a file is a usable mesh is decided by
``fullformer.meshio.load_mesh`` when it is scored.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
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
        if not child.is_dir():
            continue
        path = child / MODEL_RELPATH
        if not path.exists():
            logger.warning("%s: no %s, skipped", child, MODEL_RELPATH)
            continue
        models.append(ModelRef(synset=synset, id=child.name, path=path))
    return models
