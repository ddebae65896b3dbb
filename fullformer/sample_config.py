"""The settings of `fullformer sample` / `complete` and their defaults, in a module without torch: the CLI
reads its option defaults from here at start-up (:mod:`fullformer.sample` does the work)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from .render_blender import DEFAULT_ENGINE


@dataclass
class SampleConfig:
    """The settings of a sampling run and their defaults: :func:`sample_shapes` takes them as keyword arguments
    (:func:`fullformer.complete.complete_hull` the sampling ones), and the `fullformer sample` / `complete`
    options read their defaults from here."""

    seed: int = 0                   # sample i draws from the random stream (seed, i)
    n_points: int = 100_000         # dense cloud size per shape
    batch_size: int = 8             # shapes per batch of token sampling
    temperature: float = 1.0
    top_k: Optional[int] = None     # keep the k most likely codes; None (or 0): no top-k filter
    top_p: Optional[float] = None   # nucleus: smallest set with probability >= p; None (or 1): no nucleus filter
    device: str = "auto"            # auto | cpu | cuda | cuda:N
    amp: str = "auto"               # token sampling on CUDA: auto | off | bf16 | fp16 (CPU: fp32)
    extraction: str = "even"        # dense cloud procedure, one of fullformer.extract.METHODS (a test checks)
    mesh: Optional[str] = None      # also a mesh per sample: one of fullformer.mesh.MESH_METHODS
    mesh_resolution: Optional[int] = None  # grid nodes per axis for mesh "udf" (None: by device)
    preview_engine: str = DEFAULT_ENGINE  # PNG previews: one of fullformer.render_blender.PREVIEW_ENGINES
