"""The report model: runs → groups → cells → aggregates, the one thing every table and figure reads.

:func:`load` reads every run of the database, whatever its status, and splits them into
:class:`Group` s of one **setting** each: the config fields that are not remedy axes (budget,
evaluation schedule, batch size, …) and differ from the run's preset. Runs are compared only
within a group (a 300-step ddpg never shares a row with a 600-step td3); a database with one
setting gives one group with an empty label.

Inside a group, per task × algorithm, every run is counted (done / diverged / failed / unfinished)
and the *scored* runs are the finished and the diverged ones. A diverged run keeps its logged
evaluations; from its divergence on, its learning curve is the task's random-policy score
(measured by overbench, :mod:`bench.measure.reference`), or its last logged evaluation when no
random score is stored (``Group.notes`` says which). Failed and unfinished runs are counted, not
scored: they are harness failures or work in progress, not outcomes of the algorithm.

The seeds' learning curves are aligned on the evaluation steps they share:

* **max avg** (paper Table I): max over evaluation points of the seed-averaged return,
  ± the std over seeds (ddof=0) at that point;
* **final**: per seed the mean of the last ``last_k`` evaluations; mean ± std over seeds;
* **AUC**: per seed the area under the learning curve divided by the step span (a mean return
  over training, i.e. learning speed); mean ± std over seeds;
* **aggregates** across tasks: :mod:`bench.report.aggregate`.

Every number is a deterministic function of the database, so a rebuild reproduces the files byte
for byte except the ``- Generated:`` line. Rendering lives in :mod:`bench.report.leaderboard` and
:mod:`bench.report.plots`.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import platform
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from algorithms import registry
from algorithms.config import OBSERVATION_FIELDS, REMEDY_FIELDS, Config, ConfigError
from bench.report import stats

LAST_K = 3
BASELINE = "ddpg"
BOOT_REPS = 2000
BOOT_SEED = 0
CONFIDENCE = 0.95
FEW_RUNS = 5
"""Below this many runs per task, percentile bootstrap CIs understate the uncertainty (said in the output)."""
FEW_CI = 3
"""A CI from this many runs per task or fewer is labelled as such wherever it is printed."""


@dataclass
class Cell:
    mean: float
    std: float
    seeds: int
    diverged: int = 0
    """How many of the ``seeds`` scored runs diverged (their curves are filled, see the module doc)."""
    at_step: int | None = None
    """Maximum cells: the evaluation step of the maximum (the first evaluation attaining it)."""
    first_step: int | None = None
    """Maximum cells with several evaluations: the first one's step (a maximum there is before most learning)."""

    def text(self, bold: bool = False) -> str:
        s = f"{self.mean:.1f} ± {self.std:.1f}"
        s = f"**{s}**" if bold else s
        return s + (f" ({self.diverged}/{self.seeds} diverged)" if self.diverged else "")


@dataclass
class Interval:
    """A point estimate with a bootstrap CI; ``degenerate`` when there was nothing to resample."""

    point: float
    lo: float
    hi: float
    degenerate: bool
    runs: int = 0
    """Runs per task behind the interval; with ≤ :data:`FEW_CI` the text says so."""

    def text(self, bold: bool = False) -> str:
        p = f"**{self.point:.3f}**" if bold else f"{self.point:.3f}"
        if self.degenerate:
            return f"{p} (no CI)"
        few = f" (CI from {self.runs} run(s) per task)" if self.runs <= FEW_CI else ""
        return f"{p} [{self.lo:.3f}, {self.hi:.3f}]{few}"


def curves(frame: pd.DataFrame, metric: str = "eval_return") -> dict[tuple[str, str], tuple[np.ndarray, np.ndarray]]:
    """(env, algo) -> (steps [E], curves [seeds, E]) on the evaluation steps all seeds share.

    Rows of ``curves`` follow the seeds in increasing order.
    """
    out = {}
    if metric not in frame:  # no finished run has logged it (e.g. every run failed)
        return out
    frame = frame.dropna(subset=[metric])
    for (env, algo), group in frame.groupby(["env", "algo"], sort=True):
        wide = group.pivot_table(index=["seed", "run_id"], columns="step", values=metric).dropna(axis=1)
        if wide.shape[1] == 0:
            continue
        out[(env, algo)] = (wide.columns.to_numpy(dtype=np.int64), wide.to_numpy(dtype=np.float64))
    return out


def tables(frame: pd.DataFrame, last_k: int = LAST_K, diverged: set[str] | frozenset = frozenset()
           ) -> dict[str, dict[tuple[str, str], Cell]]:
    """{'max': ..., 'final': ..., 'auc': ...}, each (env, algo) -> :class:`Cell`; ``diverged`` = run ids
    of diverged runs (counted per cell)."""
    out: dict[str, dict] = {"max": {}, "final": {}, "auc": {}}
    members = frame.groupby(["env", "algo"])["run_id"].unique().to_dict() if len(frame) else {}
    for key, (steps, c) in curves(frame).items():
        d = len(set(members.get(key, ())) & set(diverged))
        m, s, best = stats.max_of_mean(c)
        out["max"][key] = Cell(m, s, c.shape[0], d, at_step=int(steps[best]),
                               first_step=int(steps[0]) if len(steps) > 1 else None)
        f = stats.final_mean(c, min(last_k, c.shape[1]))
        out["final"][key] = Cell(float(f.mean()), float(f.std()), c.shape[0], d)
        a = stats.auc(c, steps)
        out["auc"][key] = Cell(float(a.mean()), float(a.std()), c.shape[0], d)
    return out


def final_k(frame: pd.DataFrame, last_k: int = LAST_K) -> list[int]:
    """The numbers of evaluations the 'final' score averages, over the table's cells (≤ ``last_k``)."""
    return sorted({min(last_k, c.shape[1]) for _, c in curves(frame).values()})


def compute_frame(store, run_ids=None) -> pd.DataFrame | None:
    """``bench.measure.compute.compute_columns`` (env, algo, flops_per_env_step, ms_per_env_step) of ``run_ids``."""
    from bench.measure.compute import compute_columns

    df = compute_columns(store, run_ids=run_ids)
    return df if df is not None and len(df) else None


def header(runs: pd.DataFrame, frame: pd.DataFrame) -> dict:
    """Budget and provenance of the runs behind a leaderboard (all from the database except ``date``)."""
    configs = runs["config"].dropna().tolist() if "config" in runs else []
    scored = runs[runs["status"].isin(["done", "diverged"])] if "status" in runs else runs
    versions: dict[str, set] = {}
    for v in scored["versions"].dropna() if "versions" in scored else []:
        for k, ver in (v.items() if isinstance(v, dict) else []):
            versions.setdefault(k, set()).add(str(ver))
    return {
        "steps": sorted({int(s) for s in runs["total_steps"].dropna()}) if len(runs) else [],
        "seeds": sorted({int(n) for n in frame.groupby(["env", "algo"])["seed"].nunique()}) if len(frame)
        else [],
        "tasks": sorted(frame["env"].unique().tolist()) if len(frame) else [],
        "algos": sorted(frame["algo"].unique().tolist()) if len(frame) else [],
        "runs": len(runs),
        "status": {k: int(v) for k, v in runs["status"].value_counts().sort_index().items()} if len(runs) else {},
        "eval_every": sorted({c.get("eval_every") for c in configs if isinstance(c, dict)}, key=str),
        "episodes": sorted({c.get("eval_episodes") for c in configs if isinstance(c, dict)}, key=str),
        "hosts": sorted({h for h in scored.get("host", pd.Series(dtype=str)).dropna()}),
        "versions": {k: "/".join(sorted(v)) for k, v in sorted(versions.items())},
        "date": dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "built_on": f"{platform.system()} {platform.machine()}",
    }


@dataclass
class Group:
    """Runs of one setting: the unit every table, aggregate and figure is built from."""

    label: str
    """The fields that tell this group from the others (``total_steps=300``); '' when there is one group."""
    setting: dict
    """Non-remedy config fields these runs share that differ from their presets (seed aside)."""
    runs: pd.DataFrame
    """Every run of this setting, whatever its status (the ``runs`` table's columns)."""
    frame: pd.DataFrame
    """Metrics rows of the scored runs (done and diverged; diverged curves filled, ``filled`` = 1)."""
    counts: dict[tuple[str, str], dict[str, int]]
    """(env, algo) -> {done, diverged, failed, unfinished}."""
    notes: list[str] = field(default_factory=list)
    """What the reader must know: diverged runs and how they are scored, failed runs, renamed runs."""
    random: dict[str, float] = field(default_factory=dict)
    """env -> random-policy score (from the database), where stored."""

    @property
    def key(self) -> str:
        """A name for this setting that does not move when other settings come and go (figure folders)."""
        return "setting-" + hashlib.sha1(_json(self.setting).encode()).hexdigest()[:8]

    @property
    def diverged_ids(self) -> set[str]:
        return set(self.runs.loc[self.runs["status"] == "diverged", "id"]) if len(self.runs) else set()


STATUS_GROUPS = {"done": "done", "diverged": "diverged", "failed": "failed", "queued": "unfinished",
                 "running": "unfinished"}
COUNT_KEYS = ("done", "diverged", "failed", "unfinished")


def _json(value) -> str:
    return json.dumps(value, sort_keys=True, default=str)  # tuples and lists alike


def setting_of(config: dict, algo: str) -> dict:
    """The fields of ``config`` that differ from the preset ``algo`` names, other than remedy axes, the
    seed and fields that only change what is measured (:data:`~algorithms.config.OBSERVATION_FIELDS`)."""
    preset = _preset(algo)
    skip = set(REMEDY_FIELDS) | set(OBSERVATION_FIELDS) | {"seed", "algo"}
    return {k: v for k, v in sorted(config.items()) if k not in skip and _json(v) != _json(preset.get(k))}


def _preset(algo: str) -> dict:
    try:
        return registry.parse(algo).config().to_dict()
    except (registry.UnknownAlgorithm, ConfigError):
        return Config().to_dict()


def _name_of(config: dict, recorded: str) -> str:
    """The name a run's config gives it (:func:`algorithms.registry.name_for`; fields the stored config
    lacks are the recorded preset's); ``recorded`` if the config is unreadable."""
    try:
        return registry.name_for(Config.from_dict({**_preset(recorded), **config}))
    except (ConfigError, TypeError, ValueError):
        return recorded


def eval_steps(config: dict) -> list[int]:
    """The evaluation steps a run of ``config`` logs: every ``eval_every`` steps and at the end."""
    total, every = int(config["total_steps"]), int(config["eval_every"])
    return sorted(set(range(every, total + 1, every)) | {total})


def _labels(settings: list[dict]) -> list[str]:
    """Per setting, the fields in which the settings differ (``field=value``, or ``field=preset``)."""
    if len(settings) < 2:
        return [""] * len(settings)
    keys = sorted({k for s in settings for k in s if len({_json(t.get(k)) for t in settings}) > 1})
    return [", ".join(f"{k}={s.get(k, 'preset')}" for k in keys) for s in settings]


def _fill_diverged(frame: pd.DataFrame, run: dict, random: float | None) -> tuple[pd.DataFrame, str]:
    """Rows that complete a diverged run's curve, and the sentence that says how it is scored."""
    mine = frame[frame["run_id"] == run["id"]].dropna(subset=["eval_return"]) if len(frame) else frame
    logged = set(mine["step"].astype(int)) if len(mine) else set()
    missing = [s for s in eval_steps(run["config"]) if s not in logged]
    what = f"{run['algo']} on {run['env']} (seed {run['seed']}) diverged at step {run['step']:,}"
    error = (run.get("error") or "").split("\n")[0].removeprefix(f"diverged at step {run['step']}: ")
    what += f" ({error})" if error else ""
    if len(mine):
        last = mine.sort_values("step").iloc[-1]
        what += f"; last evaluation {last['eval_return']:.1f} at step {int(last['step']):,}"
    if random is not None:
        fill, how = random, f"the task's random-policy score {random:.1f}"
    elif len(mine):
        fill, how = float(last["eval_return"]), "its last evaluation (no random-policy score stored)"
    else:
        return frame.iloc[0:0], what + "; no evaluation and no random-policy score: not scored"
    rows = pd.DataFrame({"run_id": run["id"], "algo": run["algo"], "env": run["env"], "seed": run["seed"],
                         "step": missing, "eval_return": fill, "filled": 1.0})
    return rows, what + (f"; scored as {how} at the {len(missing)} evaluation(s) after it" if missing else "")


def _fill_missing(frame: pd.DataFrame, random: dict[str, float]) -> tuple[pd.DataFrame, list[str]]:
    """Logged evaluations whose return is missing (NaN) are scored like a divergence, and said so.

    Dropping them would cut that step from every seed of the cell; instead the gap is filled with the
    task's random-policy score (the run's previous evaluation where none is stored) and flagged.
    """
    if not len(frame) or "eval_return" not in frame or not frame["eval_return"].isna().any():
        return frame, []
    frame = frame.sort_values(["run_id", "step"], kind="stable").copy()
    gaps = frame["eval_return"].isna()
    previous = frame.groupby("run_id")["eval_return"].ffill()
    notes = []
    if "filled" not in frame:
        frame["filled"] = np.nan
    for i in frame.index[gaps]:
        r = frame.loc[i]
        value = random.get(r["env"], previous.loc[i])
        how = ("the task's random-policy score" if r["env"] in random else "its previous evaluation")
        if pd.isna(value):
            how, value = "nothing (no random-policy score, no earlier evaluation): the step stays out", np.nan
        frame.loc[i, ["eval_return", "filled"]] = [value, 1.0]
        notes.append(f"{r['algo']} on {r['env']} (seed {int(r['seed'])}): the evaluation at step {int(r['step']):,} "
                     f"is missing (NaN); scored as {how}" + ("" if pd.isna(value) else f" {value:.1f}"))
    return frame, notes


def _one_run_per_config(runs: pd.DataFrame) -> tuple[pd.DataFrame, list[str]]:
    """Runs with the same name, env and full config (seed included) under different ids (an older id scheme)
    are one run: keep the most advanced (done first, then the latest finished) and name the others."""
    rank = {"done": 0, "diverged": 1, "failed": 2, "running": 3, "queued": 4}
    key = [_json([{k: v for k, v in c.items() if k != "algo"}, a, e, int(s)])
           for c, a, e, s in zip(runs["config"], runs["algo"], runs["env"], runs["seed"])]
    ordered = runs.assign(dup_key=key, dup_rank=runs["status"].map(rank).fillna(5)).sort_values(
        ["dup_key", "dup_rank", "finished"], ascending=[True, True, False], na_position="last", kind="stable")
    first = ~ordered["dup_key"].duplicated()
    keep_id = dict(zip(ordered.loc[first, "dup_key"], ordered.loc[first, "id"]))
    notes = [f"run {keep_id[r.dup_key]} also stands in the database as run {r.id} (same config and seed, another id): "
             "counted once" for r in ordered[~first].itertuples()]
    kept = ordered[first].drop(columns=["dup_key", "dup_rank"]).sort_values("id", kind="stable").reset_index(drop=True)
    return kept, notes


def load(store, ensure_random: bool = True) -> list[Group]:
    """Every run of ``store`` as :class:`Group` s of one setting each, largest first.

    With ``ensure_random`` (default), the random-policy score of every task that has none is measured
    and stored first (:func:`bench.measure.reference.ensure_random_scores`): diverged runs are scored
    with it, whatever the aggregates' normalisation. A setting that changes the episode time limit
    (``max_episode_steps``) uses no random score (it was measured at the registered limit, as the
    published references were): its diverged runs keep their last evaluation and its tasks are not
    reference-normalised.
    """
    runs = store.runs_frame()
    if ensure_random and len(runs):
        from bench.measure.reference import ensure_random_scores

        ensure_random_scores(store, runs["env"].unique())
    random = {env: r["value"] for env, r in store.reference_scores("random").items()}
    if not len(runs):
        return [Group("", {}, runs, store.metrics_frame(run_ids=[]), {}, random=random)]
    renamed = []
    names = [_name_of(c, a) for c, a in zip(runs["config"], runs["algo"])]
    for rid, recorded, name in zip(runs["id"], runs["algo"], names):
        if name != recorded:
            renamed.append(f"run {rid} was recorded as {recorded} but its config is {name}: shown as {name}")
    runs = runs.assign(algo=names)
    runs, duplicates = _one_run_per_config(runs)
    renamed += duplicates
    runs["_setting"] = [_json(setting_of(c, a)) for c, a in zip(runs["config"], runs["algo"])]
    order = runs.groupby("_setting")["id"].size().sort_values(ascending=False, kind="stable").index.tolist()
    settings = [json.loads(k) for k in order]
    metrics = store.metrics_frame(run_ids=runs.loc[runs["status"].isin(["done", "diverged"]), "id"].tolist())
    if len(metrics):
        metrics = metrics.drop(columns="algo").merge(runs[["id", "algo"]].rename(columns={"id": "run_id"}),
                                                     on="run_id")
    groups = []
    for key, setting, label in zip(order, settings, _labels(settings)):
        mine = runs[runs["_setting"] == key].drop(columns="_setting").reset_index(drop=True)
        counts: dict[tuple[str, str], dict[str, int]] = {}
        for r in mine.itertuples():
            c = counts.setdefault((r.env, r.algo), dict.fromkeys(COUNT_KEYS, 0))
            c[STATUS_GROUPS.get(r.status, "unfinished")] += 1
        scored = mine[mine["status"].isin(["done", "diverged"])]
        frame = metrics[metrics["run_id"].isin(scored["id"])] if len(metrics) else metrics
        notes = [n for n in renamed if n.split()[1] in set(mine["id"])]
        mine_random = random
        if setting.get("max_episode_steps"):
            mine_random = {}
            notes.append(f"these runs use max_episode_steps={setting['max_episode_steps']}: the random-policy scores "
                         "and published references assume the registered time limit, so they are not used here "
                         "(diverged runs keep their last evaluation; no reference normalisation)")
        frame, missing = _fill_missing(frame, mine_random)
        notes += missing
        fills = []
        for run in mine[mine["status"] == "diverged"].to_dict("records"):
            rows, note = _fill_diverged(frame, run, mine_random.get(run["env"]))
            fills.append(rows)
            notes.append(note)
        for run in mine[mine["status"] == "failed"].to_dict("records"):
            error = (run.get("error") or "").split("\n")[0]
            notes.append(f"{run['algo']} on {run['env']} (seed {run['seed']}) failed at step {run['step']:,}: "
                         f"{error or 'no message'} (not scored)")
        if fills and any(len(f) for f in fills):
            frame = pd.concat([frame, *[f for f in fills if len(f)]], ignore_index=True)
            frame = frame.sort_values(["run_id", "step"], kind="stable").reset_index(drop=True)
        groups.append(Group(label, setting, mine, frame.reset_index(drop=True), counts, notes, mine_random))
    return groups
