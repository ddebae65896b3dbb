"""Named stages that resume: the runner of the demo and of the benchmarks that build on its pipeline.

A stage is a (name, thunk) pair; :func:`run_stages` runs them in order. A finished stage leaves
``OUT/stages/<name>.json`` with its summary and is skipped on the next run; a failing one leaves
``OUT/stages/<name>.failed.txt`` (the traceback) and raises :class:`StageError` naming it, and everything
earlier stages produced stays on disk.
"""
from __future__ import annotations

import json
import logging
import time
import traceback
from collections.abc import Callable
from pathlib import Path

from ..fileio import write_json_atomic, write_text_atomic

logger = logging.getLogger(__name__)


class StageError(RuntimeError):
    """A stage failed; ``stage`` names it. Earlier stages' outputs are kept."""

    def __init__(self, stage: str, cause: BaseException):
        self.stage = stage
        super().__init__(f"demo stage '{stage}' failed: {type(cause).__name__}: {cause}")


def say(progress: bool, text: str) -> None:
    logger.info(text)
    if progress:
        print(text, flush=True)



def run_stages(out: Path, stages: list[tuple[str, Callable[[], dict]]], progress: bool) -> dict:
    """Run (or resume) named stages in order; returns {stage: summary}.

    A finished stage leaves ``OUT/stages/<name>.json`` and is skipped on the next run; a failing one leaves
    ``OUT/stages/<name>.failed.txt`` (the traceback) and raises :class:`StageError`."""
    (out / "stages").mkdir(parents=True, exist_ok=True)
    summaries = {}
    for i, (name, fn) in enumerate(stages, start=1):
        marker = out / "stages" / f"{name}.json"
        if marker.exists():
            summaries[name] = json.loads(marker.read_text())["summary"]
            logger.info("[%d/%d] %s: done earlier, skipped", i, len(stages), name)
            say(progress, f"[{i}/{len(stages)}] {name}: already done (resume)")
            continue
        say(progress, f"[{i}/{len(stages)}] {name} ...")
        start = time.time()
        try:
            summary = fn()
        except Exception as exc:
            write_text_atomic(out / "stages" / f"{name}.failed.txt", traceback.format_exc())
            raise StageError(name, exc) from exc
        summary = dict(summary or {}, seconds=round(time.time() - start, 2))
        write_json_atomic(marker, {"stage": name, "summary": summary})
        summaries[name] = summary
        say(progress, f"[{i}/{len(stages)}] {name}: done in {summary['seconds']:.1f} s")
    return summaries
