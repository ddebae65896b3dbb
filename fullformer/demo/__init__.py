"""The demo: the whole pipeline on a small synthetic set (:mod:`.pipeline`), its config and folder layout
(:mod:`.config`), the resumable stage runner the benchmarks reuse (:mod:`.stages`) and REPORT.md
(:mod:`.report`)."""
from .config import DemoConfig, DemoPaths
from .pipeline import pipeline_stages, run_demo
from .stages import StageError, run_stages

__all__ = ["DemoConfig", "DemoPaths", "StageError", "pipeline_stages", "run_demo", "run_stages"]
