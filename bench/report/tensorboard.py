"""``bench export tensorboard``: every stored run's metrics rows as TensorBoard event files.

Reads a store it is given (any database ``bench`` writes: SQLite or PostgreSQL, a committed campaign's
unpacked copy included) and writes ``<out>/<run_id>/`` per run with :class:`bench.measure.tensorboard.RunScalars`,
the same tags ``bench run --tensorboard`` writes live. A directory that exists is replaced, so an export
run twice gives the same scalars, not doubled curves.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

from bench.measure.tensorboard import RunScalars, require, run_dir


def export(store, out: str | Path, run_ids: list[str] | None = None) -> dict[str, int]:
    """Write the runs' metrics (all runs, or ``run_ids``) under ``out``; returns run id -> scalars written."""
    require()  # a missing package is one line before anything is read or written
    frame = store.metrics_frame(run_ids)
    written: dict[str, int] = {}
    if frame.empty:
        return written
    skip = {"run_id", "algo", "env", "seed", "step"}
    names = [c for c in frame.columns if c not in skip]
    for run_id, rows in frame.groupby("run_id", sort=True):
        target = run_dir(out, run_id)
        if target.exists():
            shutil.rmtree(target)
        with RunScalars(out, run_id) as scalars:
            count = 0
            for record in rows[["step", *names]].to_dict("records"):
                values = {n: record[n] for n in names if record[n] is not None and not math.isnan(record[n])}
                count += scalars.write(int(record["step"]), values)
        written[run_id] = count
    return written
