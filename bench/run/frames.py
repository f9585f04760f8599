"""The run database's long tables as pandas frames, one column per metric (what the reports and ``bench tune``
read): the :class:`Frames` part of :class:`bench.run.storage.Store`."""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING

import sqlalchemy as sa

from bench.run.schema import metrics_table, run_stats_table, runs_table

if TYPE_CHECKING:
    import pandas as pd


class Frames:
    """Frames over a store's ``_read(query, *tables)`` and ``runs(status)``."""

    def _wide_frame(self, table: sa.Table, index: list[str], run_ids: Iterable[str] | None) -> pd.DataFrame:
        """Pivot a long ``(run_id, [step,] name, value)`` table into one column per name, run info joined."""
        import pandas as pd  # here, not at import: a run's worker process writes rows and never needs it

        r = runs_table
        index_cols = [r.c[c] if c in ("algo", "env", "seed") else table.c[c] for c in index]
        query = sa.select(*index_cols, table.c.name, table.c.value).join(r, r.c.id == table.c.run_id)
        if run_ids is not None:
            query = query.where(table.c.run_id.in_(list(run_ids)))
        long = pd.DataFrame(self._read(query, table, r), columns=[*index, "name", "value"])
        if long.empty:
            return pd.DataFrame(columns=index)
        long["value"] = long["value"].astype(float)
        wide = long.pivot(index=index, columns="name", values="value")
        wide = wide[sorted(wide.columns)].reset_index()
        wide.columns.name = None
        sort_by = ["run_id", "step"] if "step" in index else ["run_id"]
        return wide.sort_values(sort_by, kind="stable").reset_index(drop=True)

    def metrics_frame(self, run_ids: Iterable[str] | None = None) -> pd.DataFrame:
        """Columns ``run_id, algo, env, seed, step`` + one float column per metric; sorted by run_id, step."""
        return self._wide_frame(metrics_table, ["run_id", "algo", "env", "seed", "step"], run_ids)

    def run_stats_frame(self, run_ids: Iterable[str] | None = None) -> pd.DataFrame:
        """Columns ``run_id, algo, env, seed`` + one float column per stat name; sorted by run_id."""
        return self._wide_frame(run_stats_table, ["run_id", "algo", "env", "seed"], run_ids)

    def runs_frame(self, status: str | Iterable[str] | None = None) -> pd.DataFrame:
        """One row per run, every ``runs`` column (config/versions as dicts); sorted by id."""
        import pandas as pd

        return pd.DataFrame(self.runs(status), columns=[c.name for c in runs_table.columns])
