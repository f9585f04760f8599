"""Leaderboards from the run database (the paper's Table I layout plus final return and AUC).

All numbers come from the ``metrics`` table (``eval_return`` at every evaluation). For each
task × algorithm the seeds' learning curves are aligned on the evaluation steps they share:

* **max avg** (paper Table I): max over evaluation points of the seed-averaged return,
  ± the std over seeds (ddof=0) at that point;
* **final**: per seed the mean of the last ``last_k`` evaluations; mean ± std over seeds;
* **AUC**: per seed the area under the learning curve divided by the step span (a mean return
  over training, i.e. learning speed); mean ± std over seeds.
"""

from __future__ import annotations

import datetime as dt
import platform
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from bench import stats

LAST_K = 3


@dataclass
class Cell:
    mean: float
    std: float
    seeds: int

    def text(self, bold: bool = False) -> str:
        s = f"{self.mean:.1f} ± {self.std:.1f}"
        return f"**{s}**" if bold else s


def curves(frame: pd.DataFrame, metric: str = "eval_return") -> dict[tuple[str, str], tuple[np.ndarray, np.ndarray]]:
    """(env, algo) -> (steps [E], curves [seeds, E]) on the evaluation steps all seeds share."""
    out = {}
    if metric not in frame:  # no finished run has logged it (e.g. every run failed)
        return out
    frame = frame.dropna(subset=[metric])
    for (env, algo), group in frame.groupby(["env", "algo"], sort=True):
        wide = group.pivot_table(index="run_id", columns="step", values=metric).dropna(axis=1)
        if wide.shape[1] == 0:
            continue
        out[(env, algo)] = (wide.columns.to_numpy(dtype=np.int64), wide.to_numpy(dtype=np.float64))
    return out


def tables(frame: pd.DataFrame, last_k: int = LAST_K) -> dict[str, dict[tuple[str, str], Cell]]:
    """{'max': ..., 'final': ..., 'auc': ...}, each (env, algo) -> :class:`Cell`."""
    out: dict[str, dict] = {"max": {}, "final": {}, "auc": {}}
    for key, (steps, c) in curves(frame).items():
        m, s, _ = stats.max_of_mean(c)
        out["max"][key] = Cell(m, s, c.shape[0])
        f = stats.final_mean(c, min(last_k, c.shape[1]))
        out["final"][key] = Cell(float(f.mean()), float(f.std()), c.shape[0])
        a = stats.auc(c, steps)
        out["auc"][key] = Cell(float(a.mean()), float(a.std()), c.shape[0])
    return out


def _grid(cells: dict[tuple[str, str], Cell], envs: list[str], algos: list[str]) -> list[list[str]]:
    rows = []
    for env in envs:
        present = [cells[(env, a)].mean for a in algos if (env, a) in cells]
        best = max(present) if present else None
        rows.append([env] + [cells[(env, a)].text(bold=cells[(env, a)].mean == best) if (env, a) in cells else "–"
                             for a in algos])
    return rows


def _md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + [":---:"] * (len(header) - 1)) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


CAPTIONS = {
    "max": "Maximum average return (paper Table I layout): for each task and algorithm, the maximum over "
           "evaluation points of the return averaged over seeds, ± the standard deviation over seeds "
           "(ddof = 0) at that evaluation point. Each evaluation is the mean of {episodes} deterministic "
           "episodes. Best per task in bold.",
    "final": "Final return: per seed, the mean evaluation return of the last {last_k} evaluations; "
             "mean ± std over seeds. Best per task in bold.",
    "auc": "Area under the learning curve divided by the step span (mean evaluation return over training; "
           "higher = learns faster); mean ± std over seeds. Best per task in bold.",
}
TITLES = {"max": "Maximum average return", "final": "Final return", "auc": "Learning speed (AUC)"}


def header(runs: pd.DataFrame, frame: pd.DataFrame) -> dict:
    """Budget and provenance of the runs behind a leaderboard."""
    versions = runs["versions"].dropna().iloc[0] if "versions" in runs and runs["versions"].notna().any() else {}
    configs = runs["config"].dropna().tolist() if "config" in runs else []
    return {
        "steps": sorted({int(s) for s in runs["total_steps"].dropna()}) if len(runs) else [],
        "seeds": int(frame.groupby(["env", "algo"])["seed"].nunique().max()) if len(frame) else 0,
        "tasks": sorted(frame["env"].unique().tolist()) if len(frame) else [],
        "algos": sorted(frame["algo"].unique().tolist()) if len(frame) else [],
        "eval_every": sorted({c.get("eval_every") for c in configs if isinstance(c, dict)}),
        "episodes": sorted({c.get("eval_episodes") for c in configs if isinstance(c, dict)}),
        "hosts": sorted({h for h in runs.get("host", pd.Series(dtype=str)).dropna()}),
        "versions": versions if isinstance(versions, dict) else {},
        "machine": f"{platform.machine()}",
        "date": dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
    }


def render_markdown(frame: pd.DataFrame, runs: pd.DataFrame, last_k: int = LAST_K) -> str:
    t = tables(frame, last_k)
    h = header(runs, frame)
    algos = h["algos"]
    envs = sorted({e for e, _ in t["max"]})
    versions = ", ".join(f"{k} {v}" for k, v in sorted(h["versions"].items()))
    lines = [
        "# overbench leaderboard",
        "",
        f"- Budget: {', '.join(f'{s:,}' for s in h['steps'])} environment steps per run; "
        f"{h['seeds']} seed(s) per task × algorithm; tasks: {', '.join(h['tasks'])}",
        f"- Evaluation every {', '.join(map(str, h['eval_every']))} steps, "
        f"{', '.join(map(str, h['episodes']))} deterministic episodes each; runs with status `done` only",
        f"- Machine: {', '.join(h['hosts']) or 'unknown'} ({h['machine']}); versions: {versions}",
        f"- Generated: {h['date']}",
        "",
    ]
    for key in ("max", "final", "auc"):
        caption = CAPTIONS[key].format(episodes=", ".join(map(str, h["episodes"])), last_k=last_k)
        lines += [f"## {TITLES[key]}", "", caption, "", _md_table(["Task", *algos], _grid(t[key], envs, algos)), ""]
    return "\n".join(lines)


def render_csv(frame: pd.DataFrame, last_k: int = LAST_K) -> str:
    rows = []
    for key, cells in tables(frame, last_k).items():
        for (env, algo), c in sorted(cells.items()):
            rows.append({"table": key, "env": env, "algo": algo, "mean": c.mean, "std": c.std, "seeds": c.seeds})
    return pd.DataFrame(rows, columns=["table", "env", "algo", "mean", "std", "seeds"]).to_csv(index=False)


def print_rich(frame: pd.DataFrame, console, last_k: int = LAST_K) -> None:
    from rich.table import Table

    t = tables(frame, last_k)
    algos = sorted(frame["algo"].unique().tolist()) if len(frame) else []
    envs = sorted({e for e, _ in t["max"]})
    for key in ("max", "final"):
        table = Table(title=f"{TITLES[key]} (mean ± std over seeds)", title_justify="left")
        table.add_column("Task", style="bold")
        for a in algos:
            table.add_column(a, justify="right")
        for row in _grid(t[key], envs, algos):
            table.add_row(*[cell.replace("**", "") if "**" not in cell else f"[bold green]{cell.strip('*')}[/]"
                            for cell in row])
        console.print(table)


def load(store, status: tuple[str, ...] = ("done",)) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(metrics frame, runs frame) restricted to runs with the given status."""
    runs = store.runs_frame(status=list(status))
    frame = store.metrics_frame(run_ids=runs["id"].tolist() if len(runs) else [])
    return frame, runs


def write(store, out: str | Path, formats: tuple[str, ...] = ("md", "csv"), console=None,
          last_k: int = LAST_K) -> list[Path]:
    """Write ``leaderboard.md`` / ``.csv`` under ``out`` (and print with rich); return the paths."""
    frame, runs = load(store)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    if "md" in formats:
        p = out / "leaderboard.md"
        p.write_text(render_markdown(frame, runs, last_k) + "\n")
        paths.append(p)
    if "csv" in formats:
        p = out / "leaderboard.csv"
        p.write_text(render_csv(frame, last_k))
        paths.append(p)
    if console is not None:
        print_rich(frame, console, last_k)
    return paths
