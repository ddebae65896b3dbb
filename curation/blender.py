"""Run ``blender_scripts/*.py`` in child processes: the bpy module or a ``blender`` binary, with timeouts and
crash recovery.

One child handles a whole batch of models (Blender start-up costs ~0.6 s, so it is paid once per batch).
The child reports through a JSONL file: ``{"event": "start", "id"}`` before each model and one result row
after it (see ``blender_scripts/score_interior.py``). The parent polls that file, so it always knows which
model the child is working on:

- a model that takes longer than ``timeout_s`` -> the child is killed, that model becomes an error row
  ("timed out"), and a fresh child carries on with the rest of the batch;
- a child that dies (segfault, os._exit, OOM kill) -> the model it had started becomes an error row
  ("Blender crashed") with the tail of the child's log, and the rest of the batch is retried;
- a child that dies before starting any model (Blender broken) is retried once, then every remaining
  model of the batch gets the error, so the run still finishes.

Only the culprit ever becomes an error row; results already written are never redone. The child dies with
the process that started it (Linux), so a killed batch worker -- a joblib process or a Dask worker, each of
which starts its own children -- leaves no Blender behind.
"""
from __future__ import annotations

import ctypes
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

logger = logging.getLogger(__name__)

SCRIPTS_DIR = Path(__file__).resolve().parent.parent / "blender_scripts"
SCORE_SCRIPT = SCRIPTS_DIR / "score_interior.py"


# How Blender is found and started has one home (the renderer needs it too, and fullformer cannot import curation).
from fullformer.render_blender import BlenderNotFound, blender_command, find_blender  # noqa: E402,F401


def blender_version(prefer: str = "auto") -> str | None:
    """Blender's version string (e.g. "5.0.1") without starting Blender when the bpy module is installed."""
    try:
        kind, binary = find_blender(prefer)
    except BlenderNotFound:
        return None
    if kind == "module":
        from importlib import metadata

        try:
            return metadata.version("bpy")
        except metadata.PackageNotFoundError:
            return None
    try:
        out = subprocess.run([binary, "--version"], capture_output=True, text=True, timeout=60).stdout
        return out.split()[1] if out.startswith("Blender") else None
    except Exception:
        return None


def _exit_with_parent() -> None:
    """In the Blender child, before exec (Linux): SIGKILL when the process that started it dies, so a batch
    worker that is killed (a Dask worker, a joblib process) leaves no Blender running on. Elsewhere a no-op."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # 1 = PR_SET_PDEATHSIG


def _read_events(path: Path, offset: int) -> tuple[list[dict], int]:
    """New complete JSON lines of ``path`` from byte ``offset`` -> (events, new offset)."""
    try:
        with open(path, "rb") as fh:
            fh.seek(offset)
            data = fh.read()
    except FileNotFoundError:
        return [], offset
    end = data.rfind(b"\n") + 1  # a line still being written stays for the next poll
    events = []
    for line in data[:end].splitlines():
        if line.strip():
            try:
                events.append(json.loads(line))
            except json.JSONDecodeError:
                logger.warning("%s: unreadable line %r skipped", path, line[:200])
    return events, offset + end


def _log_tail(path: Path, n_chars: int = 600) -> str:
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return ""
    lines = [ln for ln in text.splitlines() if not ln.startswith("OBJ import of")]
    return " | ".join(lines)[-n_chars:]


def error_row(model: dict, reason: str, backend: str = "blender") -> dict:
    return {"id": model["id"], "backend": backend, "blender_version": None, "n_points": 0, "n_interior": 0,
            "interior_ratio": None, "faces": None, "parts": None, "bbox": None, "seconds": None,
            "error": reason}


def run_script_batch(models: list[dict], params: dict, timeout_s: float = 120.0, startup_timeout_s: float = 120.0,
                     work_dir=None, script: Path = SCORE_SCRIPT, prefer: str = "auto",
                     poll_s: float = 0.02) -> list[dict]:
    """Score ``models`` ([{"id", "path"}]) with ``script`` in Blender child processes.

    Returns one row per model, in input order: the script's result row (minus its "event" key), or an
    error row for a model whose child timed out or crashed. ``timeout_s`` limits one model;
    ``startup_timeout_s`` limits Blender's start-up before the first model. The child's results file and
    log live in ``work_dir`` (a temporary folder when None) and are removed when the batch is done.
    """
    if not models:
        return []
    own_tmp = work_dir is None
    work = Path(tempfile.mkdtemp(prefix="blender-batch-") if own_tmp else work_dir)
    work.mkdir(parents=True, exist_ok=True)
    tag = f"{os.getpid()}-{time.monotonic_ns()}"
    job_path, results_path, log_path = (work / f"{tag}.job.json", work / f"{tag}.results.jsonl",
                                        work / f"{tag}.log")
    rows: dict[str, dict] = {}
    pending = list(models)
    empty_starts = 0
    try:
        while pending:
            job_path.write_text(json.dumps({"models": pending, "params": params}))
            offset = results_path.stat().st_size if results_path.exists() else 0
            cmd = blender_command(script, ["--job", str(job_path), "--out", str(results_path)], prefer)
            with open(log_path, "ab") as log:
                proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                        preexec_fn=_exit_with_parent)
            current, started_any, timed_out = None, False, False
            last_event = time.monotonic()
            while True:
                rc = proc.poll()
                events, offset = _read_events(results_path, offset)
                for ev in events:
                    last_event = time.monotonic()
                    if ev.get("event") == "start":
                        current, started_any = ev["id"], True
                    elif ev.get("event") == "result":
                        ev = dict(ev)
                        ev.pop("event")
                        rows[ev["id"]] = ev
                        current = None
                if rc is not None:
                    break
                limit = timeout_s if started_any else startup_timeout_s
                if time.monotonic() - last_event > limit:
                    timed_out = True
                    proc.kill()
                    proc.wait()
                    events, offset = _read_events(results_path, offset)
                    for ev in events:  # a row finished just before the kill still counts
                        if ev.get("event") == "result" and ev["id"] not in rows:
                            ev = dict(ev)
                            ev.pop("event")
                            rows[ev["id"]] = ev
                            if ev["id"] == current:
                                current = None
                    break
                time.sleep(poll_s)
            pending = [m for m in pending if m["id"] not in rows]
            if not pending:
                break
            by_id = {m["id"]: m for m in pending}
            if current is not None and current in by_id:
                if timed_out:
                    reason = f"{by_id[current]['path']}: Blender timed out after {timeout_s:g} s on this model"
                else:
                    reason = (f"{by_id[current]['path']}: Blender crashed (exit code {proc.returncode}) on this "
                              f"model; log: {_log_tail(log_path)}")
                logger.warning("%s", reason)
                rows[current] = error_row(by_id[current], reason)
                pending = [m for m in pending if m["id"] != current]
                empty_starts = 0
            elif not started_any:
                empty_starts += 1
                if empty_starts >= 2:  # Blender itself does not start: fail the batch, not the run
                    what = f"timed out after {startup_timeout_s:g} s" if timed_out else \
                        f"exited with code {proc.returncode}"
                    reason = f"Blender failed to start ({what}); log: {_log_tail(log_path)}"
                    logger.error("%s", reason)
                    for m in pending:
                        rows[m["id"]] = error_row(m, f"{m['path']}: {reason}")
                    pending = []
            else:
                # Died between models (after a result, before the next start): just carry on.
                logger.warning("Blender exited with code %s between models; restarting", proc.returncode)
    finally:
        if own_tmp:
            shutil.rmtree(work, ignore_errors=True)
        else:
            for p in (job_path, results_path, log_path):
                p.unlink(missing_ok=True)
    return [rows[m["id"]] for m in models]
