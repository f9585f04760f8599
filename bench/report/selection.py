"""Which runs a claim uses: one run count per algorithm and the tasks that have it (the estimates of
:mod:`bench.report.verdicts`, for :mod:`bench.report.claims`).

A bootstrap over tasks needs a score matrix ``[runs, tasks]``: one run count ``n`` for every task it uses. A
partial campaign leaves cells with fewer runs, so :func:`choose` picks the count(s) and the task set by one
rule, for one algorithm (:func:`matrix`) or two compared per task (:func:`paired`, where it picks ``(n_x, n_y)``
and the tasks together, so the result does not depend on which algorithm is named first):

1. prefer counts above :data:`~bench.report.model.FEW_CI` (= 3; with fewer runs per task every verdict is
   "inconclusive", so a decisive matrix on fewer tasks beats an inconclusive one on more);
2. then the most runs covered: tasks × Σ counts (``n`` × tasks for one algorithm, tasks × (n_x + n_y) for two);
3. then the most tasks (so ``{A: 2, B: 1}`` is used at 1 run on A and B, not at 2 on A alone);
4. then the larger smallest count, then the task names (sorted, the alphabetically first set), a
   deterministic tie-break that does not depend on the order of the algorithms.

Each task used is cut to its first ``n`` seeds (seed order); the others are returned as left out with their
run counts. Counts above ``max_runs`` (a campaign's planned seeds, when known) count as ``max_runs``, so a
task run beyond the plan does not push out a task complete by it. Several runs of one (algo, task, seed)
count once: the one with the largest ``run_id`` (ids carry no time order: a deterministic choice).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from bench.report.model import FEW_CI


@dataclass
class Selection:
    """The runs of one algorithm a claim uses."""

    algo: str
    values: np.ndarray
    """``[runs, tasks]``: per-run values, runs in seed order, columns in the order of ``tasks``."""
    tasks: list[str]
    seeds: dict[str, list[int]] = field(default_factory=dict)
    """task -> seeds of the runs used (``runs`` of them on every task)."""
    left_out: dict[str, int] = field(default_factory=dict)
    """task -> this algorithm's run count there, for every task considered but not used (0: none)."""

    @property
    def runs(self) -> int:
        """Runs per task used."""
        return int(self.values.shape[0])


def dedupe(values: pd.DataFrame) -> pd.DataFrame:
    """``values`` with one row per (algo, env, seed): the one with the largest ``run_id`` (else the last)."""
    if "run_id" in values:
        values = values.sort_values("run_id", kind="stable")
    return values.drop_duplicates(["algo", "env", "seed"], keep="last")


def choose(counts: list[dict[str, int]], max_runs: int | None = None) -> tuple[tuple[int, ...], list[str]]:
    """The run count per side and the tasks used, by the rule of the module docstring.

    ``counts``: per side (one or two algorithms) task -> run count, all sides over the same tasks (sorted
    in the result). Returns ``((n_1, ...), tasks)``; ``((), [])`` without tasks."""
    if not counts or not counts[0]:
        return (), []
    tasks = sorted(counts[0])
    if any(sorted(c) != tasks for c in counts):
        raise ValueError("choose: every side needs a count for the same tasks")
    capped = [{t: min(c[t], max_runs) if max_runs else c[t] for t in tasks} for c in counts]
    best, best_key = ((), []), None
    for ns in itertools.product(*[sorted({k for k in c.values() if k > 0}) for c in capped]):
        used = [t for t in tasks if all(c[t] >= n for c, n in zip(capped, ns))]
        if not used:
            continue
        key = (-(min(ns) > FEW_CI), -len(used) * sum(ns), -len(used), -min(ns), used)
        if best_key is None or key < best_key:
            best, best_key = (tuple(ns), used), key
    return best


def _runs(values: pd.DataFrame, algo: str) -> dict[str, pd.DataFrame]:
    mine = dedupe(values[values["algo"] == algo])
    return {t: g.sort_values("seed") for t, g in mine.groupby("env")}


def _cut(algo: str, per_task: dict[str, pd.DataFrame], n: int, used: list[str], considered: list[str]) -> Selection:
    m = (np.stack([per_task[t]["value"].to_numpy(dtype=float)[:n] for t in used], axis=1) if used
         else np.zeros((0, 0)))
    return Selection(algo, m, used, {t: per_task[t]["seed"].astype(int).tolist()[:n] for t in used},
                     {t: len(per_task.get(t, ())) for t in considered if t not in used})


def matrix(values: pd.DataFrame, algo: str, tasks: list[str] | None = None, max_runs: int | None = None) -> Selection:
    """``algo``'s runs in ``values`` (``algo, env, seed, value`` rows) as a :class:`Selection`.

    Tasks considered: ``tasks`` (those where ``algo`` has no values are left out, count 0), by default every
    task where it has values; the tasks used come back sorted."""
    per_task = _runs(values, algo)
    considered = sorted(per_task) if tasks is None else list(tasks)
    ns, used = choose([{t: len(per_task.get(t, ())) for t in considered}], max_runs)
    return _cut(algo, per_task, ns[0] if used else 0, used, considered)


def paired(values: pd.DataFrame, x: str, y: str, max_runs: int | None = None) -> tuple[Selection, Selection]:
    """``x``'s and ``y``'s runs on the same tasks, for per-task comparisons: ``(n_x, n_y)`` and the tasks chosen
    together among the tasks both have (tasks only one has are left out, the other's count 0).
    ``paired(v, y, x)`` is ``paired(v, x, y)`` swapped."""
    px, py = _runs(values, x), _runs(values, y)
    shared = sorted(set(px) & set(py))
    ns, used = choose([{t: len(px[t]) for t in shared}, {t: len(py[t]) for t in shared}], max_runs)
    ns = ns if used else (0, 0)
    considered = sorted(set(px) | set(py))
    return _cut(x, px, ns[0], used, considered), _cut(y, py, ns[1], used, considered)
