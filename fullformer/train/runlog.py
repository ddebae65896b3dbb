"""The run log of a training run: ``RUN/log.csv`` and the ``RUN/curves.png`` drawn from it.

log.csv has one row per logged event: columns ``step, epoch, split, time_s`` and then every metric any row
has carried (split ``train``: means over ``train.log_every`` steps; ``val``: a validation; ``epoch``: what
the task reports at an epoch's end). A new metric column rewrites the file; other rows are appended. On
resume the rows of steps after the checkpoint (the interrupted tail) are dropped, and a row written again for
the same (step, epoch, split) replaces the old one. Used by :func:`fullformer.train.loop.run_training`.
"""
from __future__ import annotations

import csv
import itertools
import math
from pathlib import Path

from ..fileio import atomic_path


class RunLog:
    """log.csv rows (step, epoch, split, time_s, metrics...); a new metric column rewrites the file."""

    FIXED = ["step", "epoch", "split", "time_s"]

    def __init__(self, path: Path, enabled: bool):
        self.path, self.enabled = Path(path), enabled
        self.rows: list[dict] = []
        self.columns = list(self.FIXED)
        self._resumed: dict[tuple, int] = {}  # (step, epoch, split) of rows read back by load_until -> index

    def load_until(self, step: int) -> None:
        """Resume: keep the rows of steps <= ``step`` (later rows came from the interrupted tail)."""
        if not self.path.exists():
            return
        with open(self.path, newline="") as fh:
            for row in csv.DictReader(fh):
                try:
                    if int(row["step"]) > step:
                        continue
                except (KeyError, ValueError):
                    continue  # a torn last line
                self.rows.append({k: v for k, v in row.items() if v not in ("", None)})
        for i, row in enumerate(self.rows):
            self._resumed[self._key(row)] = i
            for k in row:
                if k not in self.columns:
                    self.columns.append(k)
        if self.enabled:
            self._rewrite()

    @staticmethod
    def _key(row: dict) -> tuple:
        return str(row.get("step")), str(row.get("epoch")), str(row.get("split"))

    def add(self, row: dict) -> None:
        # A row the interrupted run wrote after its last checkpoint at the same step (e.g. the epoch-end row
        # that follows a checkpoint on an epoch's last batch) is written again on resume: replace, not repeat.
        old = self._resumed.pop(self._key(row), None)
        if old is not None:
            self.rows[old] = row
            if self.enabled:
                self.columns += [k for k in row if k not in self.columns]
                self._rewrite()
            return
        self.rows.append(row)
        if not self.enabled:
            return
        new = [k for k in row if k not in self.columns]
        if new or not self.path.exists():
            self.columns += new
            self._rewrite()
        else:
            with open(self.path, "a", newline="") as fh:
                csv.DictWriter(fh, fieldnames=self.columns, restval="").writerow(row)

    def _rewrite(self) -> None:
        with atomic_path(self.path) as tmp:
            with open(tmp, "w", newline="") as fh:
                w = csv.DictWriter(fh, fieldnames=self.columns, restval="")
                w.writeheader()
                w.writerows(self.rows)

    @classmethod
    def read(cls, path: Path) -> RunLog:
        """A finished or running run's log.csv, read only (every row; a torn last line is skipped)."""
        log = cls(path, enabled=False)
        log.load_until(2 ** 62)
        return log

    def series(self, key: str, split: str) -> tuple[list, list]:
        xs, ys = [], []
        for r in self.rows:
            if r.get("split") == split and r.get(key) not in (None, ""):
                try:
                    xs.append(int(r["step"]))
                    ys.append(float(r[key]))
                except ValueError:
                    pass
        return xs, ys


def late_validation_max(run_dir, key: str = "far_false_rate", after_fraction: float = 0.1) -> dict:
    """A run's validations of ``key`` (``RUN/log.csv``) -> ``max`` (the largest value after the first
    ``after_fraction`` of the logged steps; NaN without one), ``at_step``, ``max_gap`` (the most steps between
    two validations, None with fewer than two) and ``rows`` [(step, value)]. The far field's bar reads this
    with ``far_false_rate`` (:mod:`fullformer.farfield`)."""
    steps, values = RunLog.read(Path(run_dir) / "log.csv").series(key, "val")
    late = [(s, v) for s, v in zip(steps, values) if s > after_fraction * max(steps)] if steps else []
    at_step, worst = max(late, key=lambda sv: sv[1]) if late else (None, math.nan)
    unique = sorted(set(steps))
    gaps = [b - a for a, b in itertools.pairwise(unique)]
    return {"max": float(worst), "at_step": at_step, "max_gap": max(gaps) if gaps else None,
            "rows": list(zip(steps, values))}


def plot_curves(log: RunLog, path: Path, curve_keys=()) -> None:
    """curves.png: loss (train, val) and each task curve (from any split) against the step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [k for k in curve_keys if any(k in r for r in log.rows)]
    fig, axes = plt.subplots(1 + len(keys), 1, figsize=(7, 2.6 * (1 + len(keys))), squeeze=False)
    ax = axes[0, 0]
    for split in ("train", "val"):
        xs, ys = log.series("loss", split)
        if xs:
            ax.plot(xs, ys, label=split, marker="." if split == "val" else None)
    ax.set_ylabel("loss")
    if any(y > 0 for r in log.rows for y in [_as_float(r.get("loss"))] if y is not None):
        ax.set_yscale("log")
    ax.legend()
    for i, key in enumerate(keys, start=1):
        ax = axes[i, 0]
        for split in ("train", "val", "epoch"):
            xs, ys = log.series(key, split)
            if xs:
                ax.plot(xs, ys, label=split, marker="." if split != "train" else None)
        ax.set_ylabel(key)
        ax.legend()
    axes[-1, 0].set_xlabel("step")
    fig.subplots_adjust(left=0.14, right=0.97, top=0.97, bottom=0.08, hspace=0.35)  # tight_layout costs seconds
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)


def _as_float(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def round_metrics(d: dict) -> dict:
    """Metric values rounded for a log row (non-numbers and non-finite values pass unchanged)."""
    # 7 significant digits keep log.csv readable and still compare runs step by step
    return {k: (float(f"{float(v):.7g}") if isinstance(v, (int, float)) and math.isfinite(float(v)) else v)
            for k, v in d.items()}
