"""What the demo runs (:class:`DemoConfig`, presets ``fullformer/configs/demo/``) and where each stage writes
(:class:`DemoPaths`). The quality and decoder benchmarks use the same layout for their work folders."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

from ..geometry.sampling import EVAL_CLOUD_POINTS


@dataclass
class DemoConfig:
    """What the demo runs. Presets: ``fullformer/configs/demo/{default,ci}.yaml``."""

    preset_dir: ClassVar[str] = "demo"
    seed: int = 0
    n_cars: int = 80
    filter_backend: str = "blender"  # blender | open3d
    filter_points: int = 10000
    filter_min_interior_ratio: float = 0.03  # geometric rule: hulls score <= 0.03 (data_manifests/README.md)
    workers: int = 2
    prep_preset: str = "cpu-small"
    vqudf_preset: str = "cpu-small"
    vqudf_overrides: list[str] = field(default_factory=list)
    gpt_preset: str = "cpu-small"
    gpt_overrides: list[str] = field(default_factory=list)
    vqudf_minutes: float = 5.0
    gpt_minutes: float = 2.5
    vqudf_max_steps: int = 100000
    gpt_max_steps: int = 100000
    n_reconstructions: int = 2
    n_samples: int = 8
    sample_points: int = 20000
    extract_max_rounds: int = 20  # caps extraction on a barely trained field (short runs)
    eval_points: int = EVAL_CLOUD_POINTS
    reference_split: str = "test"
    mesh_resolution: int = 96  # meshes of the first reconstruction and of the samples (0: no meshes)
    figure_engine: str = "auto"  # report figures and sample previews: fullformer.render_blender.RENDER_ENGINES
    figure_size: list[int] = field(default_factory=lambda: [640, 480])  # pixels per view (width, height)


class DemoPaths:
    """Where each stage writes, under OUT."""

    def __init__(self, root):
        self.root = root = Path(root)
        self.shapenet = root / "shapenet"
        self.curation = root / "curation"
        self.manifests = root / "manifests"
        self.manifest = self.manifests / "demo-full-cars" / "manifest.json"
        self.cache = root / "cache"
        self.vqudf = root / "runs" / "vqudf"
        self.recon = root / "reconstructions"
        self.tokens = root / "tokens"
        self.gpt = root / "runs" / "transformer"
        self.samples = root / "samples"
        self.report = root / "report"
