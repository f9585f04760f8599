"""The open data: every scored run's series as one long table, for re-analysis without overbench.

``series.csv.gz`` (gzip-compressed CSV, UTF-8, a header line) has the columns :data:`COLUMNS`:

* one row per metric a run logged at an evaluation (``step`` = environment steps then): the learning curve
  (``eval_return``), the overestimation instruments (``q_mean``, ``bias_mean``, ``diag_gap_<k>``,
  ``exp_gap_<k>``, …) and the timing and FLOP series, exactly the run database's ``metrics`` rows;
* one row per run-level statistic (``step`` empty): the compute instrument's totals, e.g.
  ``fp_per_critic_update``, ``ms_per_update``, ``wall_s`` (the database's ``run_stats`` rows).

``value`` is the stored float, written so it reads back exactly (Python's shortest round-trip form; empty for a
missing value). Rows are sorted by run, then step (run-level rows last), then metric. Only scored runs (done or
diverged) are written; a diverged run's rows stop at its divergence (the report's scoring of what follows is
the report's, not data). ``algo`` is the name the report gives the run (its config's registry name).

The file is a pure function of the database: gzip with no file name and modification time 0, so the same
database gives the same bytes.
"""

from __future__ import annotations

import csv
import gzip
import io
import math
from pathlib import Path

import sqlalchemy as sa

# the three tables it reads, by name (a report reads a store it is given and imports nothing of bench.run)
runs_table = sa.table("runs", *map(sa.column, ("id", "algo", "env", "seed", "status")))
metrics_table = sa.table("metrics", *map(sa.column, ("run_id", "step", "name", "value")))
run_stats_table = sa.table("run_stats", *map(sa.column, ("run_id", "name", "value")))

COLUMNS = ("run_id", "algo", "task", "seed", "step", "metric", "value")
NAME = "series.csv.gz"
SCORED = ("done", "diverged")


def rows(store, names: dict[str, str] | None = None) -> list[tuple]:
    """The table's rows (``step`` None for run-level statistics), sorted; ``names``: run id -> algo name."""
    r, m, s = runs_table, metrics_table, run_stats_table
    scored = r.c.status.in_(SCORED)
    out = []
    with store.engine.connect() as conn:
        series = conn.execute(sa.select(m.c.run_id, r.c.algo, r.c.env, r.c.seed, m.c.step, m.c.name, m.c.value)
                              .join(r, r.c.id == m.c.run_id).where(scored)).all()
        totals = conn.execute(sa.select(s.c.run_id, r.c.algo, r.c.env, r.c.seed, s.c.name, s.c.value)
                              .join(r, r.c.id == s.c.run_id).where(scored)).all()
    names = names or {}
    for rid, algo, env, seed, step, name, value in series:
        out.append((rid, names.get(rid, algo), env, int(seed), int(step), name, value))
    for rid, algo, env, seed, name, value in totals:
        out.append((rid, names.get(rid, algo), env, int(seed), None, name, value))
    out.sort(key=lambda x: (x[0], x[4] is None, x[4] or 0, x[5]))
    return out


def _value(v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    return repr(float(v))


def write(store, path: str | Path, names: dict[str, str] | None = None) -> tuple[Path, int]:
    """Write the table to ``path`` (gzip'd CSV, deterministic); return the path and the number of rows."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    table = rows(store, names)
    text = io.StringIO()
    w = csv.writer(text, lineterminator="\n")
    w.writerow(COLUMNS)
    for rid, algo, task, seed, step, metric, value in table:
        w.writerow((rid, algo, task, seed, "" if step is None else step, metric, _value(value)))
    with open(path, "wb") as f, gzip.GzipFile(filename="", mode="wb", fileobj=f, mtime=0, compresslevel=9) as z:
        z.write(text.getvalue().encode())
    return path, len(table)


def read(path: str | Path):
    """The table as a pandas frame (``step`` nullable integer, ``value`` float with NaN for missing)."""
    import pandas as pd

    frame = pd.read_csv(path, dtype={"run_id": str, "algo": str, "task": str, "metric": str})
    frame["step"] = frame["step"].astype("Int64")
    return frame
