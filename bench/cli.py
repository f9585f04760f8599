"""``bench``: the command line of overbench (DESIGN §4).

Exit codes: 0 success; 1 a run failed or diverged (the others finished); 2 bad input (one line on
stderr, no traceback, nothing written).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from rich.console import Console


class BadInput(ValueError):
    """Bad command-line input: reported as one line, exit code 2."""


class Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, no usage block
        raise BadInput(message)


def positive_int(name: str):
    def parse(text: str) -> int:
        try:
            value = int(float(text)) if float(text).is_integer() else None
        except ValueError:
            value = None
        if value is None or value < 1:
            raise argparse.ArgumentTypeError(f"{name} must be a positive integer, got {text!r}")
        return value
    parse.__name__ = name
    return parse


def build_parser() -> Parser:
    p = Parser(prog="bench", description="overbench: compare remedies for value overestimation in deep RL")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)

    ls = sub.add_parser("list", help="list algorithms, suites or config fields")
    ls.add_argument("what", nargs="?", default="algos", choices=["algos", "suites", "config"])

    run = sub.add_parser("run", help="run algorithms × tasks × seeds")
    run.add_argument("--suite", help="suite name (bench list suites)")
    run.add_argument("--algos", help="comma-separated algorithm ids or sets (paper, all)")
    run.add_argument("--envs", help="comma-separated gymnasium ids (replace the suite's tasks)")
    run.add_argument("--seeds", type=positive_int("--seeds"), default=None, help="seeds 0..K-1 (default 1)")
    run.add_argument("--steps", type=positive_int("--steps"), help="environment steps per run")
    run.add_argument("--eval-every", type=positive_int("--eval-every"), help="steps between evaluations")
    run.add_argument("--workers", type=positive_int("--workers"), default=os.cpu_count() or 1,
                     help="parallel worker processes (default: all cores)")
    run.add_argument("--executor", default="local", choices=["local", "ray"],
                     help="where runs execute: local processes (default) or Ray tasks (pip install 'overbench[ray]')")
    run.add_argument("--ray-address", default=None, metavar="ADDR",
                     help="--executor ray: the cluster (auto or host:port; default: start a local one)")
    run.add_argument("--checkpoint-dir", default=None, metavar="PATH",
                     help="where run checkpoints go (default beside a SQLite --db, else --out; on a cluster: a "
                          "folder every node shares)")
    run.add_argument("--gpus-per-run", type=float, default=0.0, metavar="F",
                     help="--executor ray: GPUs each run's task reserves (default 0; the learners compute on the CPU)")
    run.add_argument("--db", default=None, help="database URL (default sqlite:///<out>/overbench.db)")
    run.add_argument("--out", default="results", help="where leaderboards and run checkpoints go (default results/)")
    run.add_argument("--resume", action="store_true",
                     help="continue unfinished runs (alone: every unfinished run in the database, as configured)")
    run.add_argument("--campaign", action="store_true", help=argparse.SUPPRESS)  # `make campaign` only
    run.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE", help="override config fields")
    run.add_argument("--no-progress", action="store_true", help="no live view")
    run.add_argument("--no-leaderboard", action="store_true", help="don't print/write the leaderboard")
    run.add_argument("--estimate", action="store_true",
                     help="print the grid's estimated CPU-hours and wall time on --workers, run nothing, exit 0")
    run.add_argument("--calibrate", action="store_true",
                     help="with --estimate: first time a short run of each algorithm × task of the grid and store "
                          "the speeds in bench/run/speeds.json")

    lb = sub.add_parser("leaderboard", help="leaderboard tables from the database")
    lb.add_argument("--db", default=None, help="database URL (default sqlite:///<out>/overbench.db)")
    lb.add_argument("--out", default="results", help="where leaderboard.md/.csv go (default results/)")
    lb.add_argument("--format", default="md,csv", help="comma-separated: md, csv")
    lb.add_argument("--normalise", default="reference", choices=["reference", "minmax"],
                    help="aggregate scores: per-task random and published reference scores (default), or "
                         "min-max over the table's algorithms")

    pl = sub.add_parser("plot", help="learning-curve and aggregate figures from the database")
    pl.add_argument("--db", default=None, help="database URL (default: overbench.db in the parent of --out)")
    pl.add_argument("--out", default="results/plots", help="directory for PNG and SVG files")
    pl.add_argument("--normalise", default="reference", choices=["reference", "minmax"],
                    help="aggregate scores as in `bench leaderboard --normalise`")

    fi = sub.add_parser("findings", help="the paper's claims (1)-(6) checked against the run database")
    fi.add_argument("--db", default=None, help="database URL (default sqlite:///<out>/overbench.db)")
    fi.add_argument("--out", default="results", help="where findings.md goes (default results/)")
    fi.add_argument("--readme", default=None, metavar="PATH",
                    help="also write the results README there (e.g. results/README.md)")
    fi.add_argument("--plan-suites", default=None, metavar="SUITES",
                    help="with --readme: the campaign's planned suites (comma-separated); the README then "
                         "counts scored runs against the plan (needs --plan-algos and --plan-seeds)")
    fi.add_argument("--plan-algos", default=None, metavar="ALGOS", help="the planned algorithm ids or sets")
    fi.add_argument("--plan-seeds", default=None, type=positive_int("--plan-seeds"), metavar="K",
                    help="the planned seeds per task")

    from bench.measure.profile import DEFAULT_ALGOS, DEFAULT_ENV

    pr = sub.add_parser("profile", help="FP/BP per critic update (paper Table II), FLOPs, ms per phase")
    pr.add_argument("--algos", default=DEFAULT_ALGOS, help=f"comma-separated ids or sets (default {DEFAULT_ALGOS})")
    pr.add_argument("--env", default=DEFAULT_ENV, help=f"gymnasium id (default {DEFAULT_ENV})")
    pr.add_argument("--updates", type=positive_int("--updates"), default=500, help="timed updates (default 500)")
    pr.add_argument("--warmup", type=positive_int("--warmup"), default=1000,
                    help="random-action env steps before the first update (default 1000)")
    pr.add_argument("--out", default="results", help="where profile.md goes (default results/)")
    pr.add_argument("--json", action="store_true", help="one JSON object per algorithm on stdout")

    pf = sub.add_parser("perf", help="training throughput against SB3, side by side (issue 10)")
    pf.add_argument("--against", default="sb3", help="baseline library (only sb3)")
    pf.add_argument("--steps", type=positive_int("--steps"), default=2000, help="timed env steps per measurement")
    pf.add_argument("--reps", type=positive_int("--reps"), default=2, help="interleaved repetitions (median)")
    pf.add_argument("--warmup", type=positive_int("--warmup"), default=1000, help="random steps before timing")
    pf.add_argument("--cases", default="all", help="comma-separated: ddpg, td3, sac, mddpg-8, mmddpg-8-avg, "
                                                   "mve, steve (cost vs overbench ddpg), limit, grid, memory, or all")
    pf.add_argument("--env", default="HalfCheetahBulletEnv-v0", help="gymnasium id (default HalfCheetahBulletEnv-v0)")
    pf.add_argument("--out", default="results", help="where perf.md goes (default results/)")
    pf.add_argument("--json", action="store_true", help="one JSON object per case on stdout")

    from bench.tune import DEFAULT_STORAGE, OBJECTIVES, PRUNERS, SAMPLERS

    tu = sub.add_parser("tune", help="Optuna study on the step size n and the mixture rule")
    tu.add_argument("--env", help="gymnasium id (e.g. HopperBulletEnv-v0)")
    tu.add_argument("--algo", help="family that takes the backup axis: ddpg (mddpg, mmddpg), td3, sac, redq, tqc")
    tu.add_argument("--trials", type=positive_int("--trials"),
                    help="finished (complete or pruned) trials the study should hold; a re-run continues to it")
    tu.add_argument("--n", default="1:16", help="step size range LO:HI (default 1:16)")
    tu.add_argument("--mix", default="fixed,avg,min,avg1",
                    help="mixture rules to search: fixed (n-step), avg, min, avg1 (default all four)")
    tu.add_argument("--space", nargs="+", default=[], metavar="KEY=RANGE",
                    help="more of the space: key=low:high[:log] or key=a,b,c (any config field)")
    tu.add_argument("--steps", type=positive_int("--steps"), default=100_000,
                    help="environment steps per run (default 100000)")
    tu.add_argument("--eval-every", type=positive_int("--eval-every"), default=5_000,
                    help="steps between evaluations, each one reported to the pruner (default 5000)")
    tu.add_argument("--seeds", type=positive_int("--seeds"), default=2,
                    help="seeds per trial, K >= 2; the objective is their mean (default 2)")
    tu.add_argument("--objective", default="final", choices=OBJECTIVES,
                    help="final: mean of the last 3 evaluations (default); auc: normalised area under the curve")
    tu.add_argument("--sampler", default="tpe", choices=SAMPLERS, help="default tpe (seeded)")
    tu.add_argument("--pruner", default="median", choices=PRUNERS, help="default median")
    tu.add_argument("--storage", default=DEFAULT_STORAGE,
                    help=f"Optuna storage: an RDB URL (default {DEFAULT_STORAGE}) or journal:PATH / PATH.log")
    tu.add_argument("--study", help="study name (default <algo>-<env>); the same name resumes the study")
    tu.add_argument("--db", default=None,
                    help="run database URL (default: the --storage URL when it is SQLite or PostgreSQL, "
                         "else <out>/overbench.db)")
    tu.add_argument("--out", default="results",
                    help="study summaries go to <out>/studies/<study>/ (run checkpoints: beside a SQLite --db, else <out>/runs/)")
    tu.add_argument("--workers", type=positive_int("--workers"), default=os.cpu_count() or 1,
                    help="parallel run processes for a trial's seeds (default: all cores)")
    tu.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE", help="override config fields of every trial")
    tu.add_argument("--executor", default="local", choices=["local", "ray"],
                    help="where a trial's runs execute: local processes (default) or Ray tasks")
    tu.add_argument("--ray-address", default=None, metavar="ADDR",
                    help="--executor ray: the cluster (auto or host:port; default: start a local one)")
    tu.add_argument("--checkpoint-dir", default=None, metavar="PATH",
                    help="where run checkpoints go (default --out; on a cluster: a folder every node shares)")
    tu.add_argument("--gpus-per-run", type=float, default=0.0, metavar="F",
                    help="--executor ray: GPUs each run's task reserves (default 0; the learners compute on the CPU)")
    tu.add_argument("--retry-failed", type=int, default=0, metavar="R",
                    help="re-enqueue a trial whose process died, up to R times (default 0)")
    tu.add_argument("--heartbeat", type=positive_int("--heartbeat"), default=10,
                    help="seconds between trial heartbeats; a trial silent for 3x this is failed (default 10)")
    tu.add_argument("--report", action="store_true", help="only rebuild the summary of --study from storage")

    db = sub.add_parser("db", help="pack a SQLite run database into <file>.xz (how a campaign is committed), or back")
    db.add_argument("action", choices=["pack", "unpack"])
    db.add_argument("--db", default=None, help="SQLite database URL (default sqlite:///<out>/overbench.db)")
    db.add_argument("--out", default="results", help="folder of the default database (default results/)")
    db.add_argument("--force", action="store_true",
                    help="replace the target even if it holds runs the source lacks (default: refuse)")
    return p


def default_db(out: str) -> str:
    return f"sqlite:///{os.path.join(out, 'overbench.db')}"


def require_db(db: str) -> None:
    """Bad input unless ``db`` names a database that exists (reading commands create nothing)."""
    from bench.run.storage import sqlite_file

    path = sqlite_file(db)
    if path is not None and (not path or not os.path.exists(path)):
        from bench.run.archive import packed_path

        if path and packed_path(path).is_file():
            raise BadInput(f"no database at {db}, but its packed copy is beside it: "
                           f"`bench db unpack --db {db}` first")
        raise BadInput(f"no database at {db} (run `bench run` first or pass --db)")


def writable_dir(path: str, flag: str = "--out") -> str:
    """Bad input unless ``path`` is, or can be created as, a writable directory (creates nothing)."""
    p = Path(path).absolute()
    existing = next(q for q in (p, *p.parents) if q.exists())
    if not existing.is_dir():
        where = "is a file" if existing == p else f"is inside a file ({existing})"
        raise BadInput(f"cannot use {flag} {path}: it {where}")
    if not os.access(existing, os.W_OK):
        raise BadInput(f"cannot use {flag} {path}: {existing} is not writable")
    return path


CAMPAIGN_MARKER = "CAMPAIGN"
"""A folder holding this file is the committed campaign: only `make campaign` (``--campaign``) adds runs."""


def guard_campaign(out: str, campaign: bool, db: str | None = None) -> None:
    """Bad input if ``out`` or the SQLite file of ``db`` lies in (or under) the committed campaign's folder."""
    from bench.run.storage import sqlite_file

    if campaign:
        return
    places = [Path(out)]
    path = sqlite_file(db) if db else None
    if path:
        places.append(Path(path).parent)
    for place in places:
        for folder in (place.absolute(), *place.absolute().parents):
            marker = folder / CAMPAIGN_MARKER
            if marker.exists():
                raise BadInput(f"{place} is inside the committed campaign ({marker}); only `make campaign` adds "
                               "runs there (use another --out/--db, e.g. the default results/)")


# -- commands ------------------------------------------------------------------------------------
def cmd_list(args, console: Console) -> int:
    from rich.table import Table

    if args.what == "algos":
        from algorithms import registry

        t = Table(title="Algorithms (any id: ddpg, mddpg-<n>, mmddpg-<n>-{avg,min,avg1}, "
                        "{td3,sac,redq,tqc}-<n>[-mix])")
        for col in ("id", "family", "critics", "target", "backup", "description"):
            t.add_column(col)
        for r in registry.listing():
            t.add_row(r["id"], r["family"], str(r["critics"]), r["target"], r["backup"], r["description"])
        console.print(t)
        for name, members in registry.SETS.items():
            console.print(f"[bold]{name}[/] = {', '.join(members)}")
    elif args.what == "suites":
        import suites

        t = Table(title="Suites")
        for col in ("suite", "env_id", "obs_dim", "act_dim", "max_episode_steps"):
            t.add_column(col)
        for r in suites.describe_suites():
            t.add_row(*(str(r[c]) for c in ("suite", "env_id", "obs_dim", "act_dim", "max_episode_steps")))
        console.print(t)
    else:
        import dataclasses

        from algorithms.config import Config, field_docs

        docs = field_docs()
        t = Table(title="Config fields (override with --set key=value)")
        for col in ("field", "default", "meaning"):
            t.add_column(col)
        for f in dataclasses.fields(Config):
            t.add_row(f.name, repr(getattr(Config(), f.name)), docs.get(f.name, ""))
        console.print(t)
    return 0


def plan_run(args) -> tuple[list, str]:
    """Validate every input and expand the grid; raise on bad input, write nothing."""
    import dataclasses

    import suites
    from algorithms import registry
    from algorithms.config import apply_overrides
    from bench.run.grid import make_grid

    if not (args.suite or args.envs):
        raise BadInput("bench run needs --suite or --envs (suites: " + ", ".join(suites.SUITES) + ")")
    if not args.algos:
        raise BadInput("bench run needs --algos (e.g. ddpg,td3 or a set: " + ", ".join(registry.SETS) + ")")
    suite = suites.get_suite(args.suite) if args.suite else None
    envs = [e.strip() for e in args.envs.split(",") if e.strip()] if args.envs else list(suite.env_ids)
    if not envs:
        raise BadInput(f"--envs {args.envs!r} names no env (e.g. --envs HopperBulletEnv-v0,Pendulum-v1)")
    envs = [suites.resolve_env_id(e) for e in dict.fromkeys(envs)]
    specs = registry.expand(args.algos)
    overrides = list(args.set)
    if args.steps:
        overrides.append(f"total_steps={args.steps}")
    if args.eval_every:
        overrides.append(f"eval_every={args.eval_every}")
    algos = []
    for s in specs:
        cfg = apply_overrides(s.config(), overrides)
        name = registry.name_for(cfg)  # runs are named by their config, also after --set
        if name != s.id:
            print(f"note: with --set {' '.join(args.set)}, {s.id} is {name}", file=sys.stderr)
        algos.append((name, dataclasses.replace(cfg, algo=name)))
    grid = make_grid(algos, envs, list(range(args.seeds or 1)), suite=suite.name if suite else None)
    from bench.run.storage import sqlite_file

    db = args.db or default_db(args.out)
    if sqlite_file(db) == "":
        raise BadInput(f"--db {db}: an in-memory SQLite database cannot be shared by the worker processes; "
                       "give a file (sqlite:///PATH) or a server URL")
    from bench.run.grid import check_resources
    from bench.run.worker import checkpoint_root

    if getattr(args, "estimate", False):  # planning a grid for another machine (a cluster) is not refused here
        return grid, db
    try:
        # on a Ray cluster (--ray-address) the runs' memory is the nodes', not this machine's: one run must fit
        workers = 1 if getattr(args, "ray_address", None) else args.workers
        check_resources(grid, workers, args.checkpoint_dir or checkpoint_root(db, args.out))
    except (MemoryError, OSError) as exc:
        raise BadInput(str(exc)) from None
    return grid, db


def check_executor_flags(args) -> None:
    if args.ray_address and args.executor != "ray":
        raise BadInput("--ray-address needs --executor ray")
    gpus = getattr(args, "gpus_per_run", 0.0)
    if not gpus >= 0 or gpus == float("inf"):
        raise BadInput(f"--gpus-per-run {gpus:g}: expected a number >= 0 (GPUs each run's Ray task reserves)")
    if gpus and args.executor != "ray":
        raise BadInput("--gpus-per-run needs --executor ray (the local executor places nothing on GPUs)")


def make_executor(args):
    """The executor of ``--executor`` (Ray: joined here, so an unreachable cluster is bad input, nothing written)."""
    from bench.run.executors import make_executor as make
    from bench.run.ray_executor import RayUnavailable

    check_executor_flags(args)
    if args.checkpoint_dir:
        writable_dir(args.checkpoint_dir, "--checkpoint-dir")
    try:
        return make(args.executor, args.workers, args.ray_address, args.checkpoint_dir, args.gpus_per_run)
    except RayUnavailable as exc:
        raise BadInput(str(exc)) from None


def cmd_run(args, console: Console) -> int:
    from bench.run.grid import RunSpec, same_runs_by_config
    from bench.run.leases import live_owner
    from bench.run.progress import LiveView
    from bench.run.storage import Store
    from bench.run.worker import checkpoint_root

    check_executor_flags(args)
    if args.calibrate and not args.estimate:
        raise BadInput("--calibrate needs --estimate (it times the grid's algorithms, then prints the estimate)")
    if args.estimate:
        return estimate_run(args, console)
    if args.resume and not (args.suite or args.envs or args.algos):
        given = [flag for flag, value in (("--steps", args.steps), ("--eval-every", args.eval_every),
                                          ("--set", args.set), ("--seeds", args.seeds)) if value]
        if given:
            raise BadInput(f"--resume alone continues every unfinished run as it was configured; {', '.join(given)} "
                           "cannot be applied to it (name the grid with --suite/--envs and --algos to change them)")
        db = args.db or default_db(args.out)
        require_db(db)
        writable_dir(args.out)
        guard_campaign(args.out, args.campaign, db)
        executor = make_executor(args)
        store = Store(db)
        grid = [RunSpec(r["id"], r["algo"], r["env"], r["seed"], r["config"], r.get("suite"))
                for r in store.runs(status=("queued", "running", "failed"))]
    else:
        grid, db_url = plan_run(args)
        writable_dir(args.out)
        guard_campaign(args.out, args.campaign, db_url)
        executor = make_executor(args)
        store = Store(db_url)
        grid = same_runs_by_config(grid, store.runs())
        for spec in grid:
            store.upsert_run(spec.run_id, algo=spec.algo, env=spec.env, seed=spec.seed, config=spec.config,
                             total_steps=spec.config["total_steps"], suite=spec.suite)
    rows = {r["id"]: r for r in store.runs()}
    finished = [s for s in grid if rows.get(s.run_id, {}).get("status") in ("done", "diverged")]
    held = [s for s in grid if s not in finished and live_owner(rows.get(s.run_id, {}))]  # not submitted at all
    todo = [s for s in grid if s not in finished and s not in held]
    console.print(f"[bold]{len(grid)} run(s)[/]: {len(todo)} to run, {len(finished)} already finished"
                  + (f", {len(held)} being run by another process" if held else "") + f" (database {store.url})")
    for spec in held:
        console.print(f"  [yellow]held[/] {spec.run_id} by {rows[spec.run_id]['owner']} (skipped; its lease is live)")
    total_steps = sum(s.config["total_steps"] for s in todo)
    from bench.run.estimate import estimate

    try:
        console.print(estimate(todo, args.workers, store).line(), soft_wrap=True)
    except Exception as exc:  # noqa: BLE001 - an estimate that cannot be made never stops the grid
        console.print(f"estimate: not available ({type(exc).__name__}: {exc})", soft_wrap=True)
    results = {}
    if todo:
        with LiveView(len(todo), total_steps, console=console, enabled=not args.no_progress) as view:
            root = args.checkpoint_dir or checkpoint_root(store.url, args.out)
            results = executor.run(todo, store.url, str(root), view.on_event)
    bad = {rid: st for rid, st in results.items() if st not in ("done", "held")}
    done = sum(1 for st in results.values() if st == "done")
    console.print(f"[bold]finished:[/] {done} done, {len(bad)} failed or diverged")
    for rid, st in bad.items():
        err = (store.get_run(rid) or {}).get("error") or ""
        console.print(f"  [red]{st}[/] {rid}: {err.splitlines()[0] if err else ''}")
    if not args.no_leaderboard:
        from bench.report import leaderboard  # SciPy, matplotlib: only when it is written

        paths = leaderboard.write(store, args.out, console=console)
        console.print("leaderboard: " + ", ".join(str(p) for p in paths))
    return 1 if bad else 0


def estimate_run(args, console: Console) -> int:
    """``bench run --estimate``: the grid's estimated cost (``--calibrate``: measured first); writes no run."""
    from bench.run import estimate
    from bench.run.grid import RunSpec, same_runs_by_config
    from bench.run.storage import Store, sqlite_file

    if args.resume and not (args.suite or args.envs or args.algos):
        db = args.db or default_db(args.out)
        require_db(db)
        store = Store(db)
        grid = [RunSpec(r["id"], r["algo"], r["env"], r["seed"], r["config"], r.get("suite"))
                for r in store.runs(status=("queued", "running", "failed"))]
    else:
        grid, db = plan_run(args)
        path = sqlite_file(db)
        store = Store(db) if path is None or os.path.exists(path) else None  # creates no database
        if store is not None:
            grid = same_runs_by_config(grid, store.runs())
    rows = {r["id"]: r for r in store.runs()} if store is not None else {}
    todo = [s for s in grid if rows.get(s.run_id, {}).get("status") not in ("done", "diverged")]
    if args.calibrate:
        pairs = {estimate.speed_key(s.algo, s.env, s.config): (s.algo, s.env, s.config) for s in todo}
        console.print(f"calibrating {len(pairs)} algorithm × task pair(s): {estimate.CALIBRATION_WARMUP} random and "
                      f"{estimate.CALIBRATION_STEPS} training steps each, one process each")
        estimate.calibrate(list(pairs.values()), log=console.print)
        console.print(f"written: {estimate.SPEEDS_FILE}")
    console.print(f"{len(grid)} run(s) in the grid, {len(grid) - len(todo)} already finished", soft_wrap=True)
    cost = estimate.estimate(todo, args.workers, store)
    console.print(cost.line(), soft_wrap=True)
    for line in cost.by_algo_lines():
        console.print(line, soft_wrap=True)
    return 0


def cmd_leaderboard(args, console: Console) -> int:
    from bench.report import leaderboard
    from bench.run.storage import Store

    formats = tuple(f.strip() for f in args.format.split(",") if f.strip())
    unknown = [f for f in formats if f not in ("md", "csv")]
    if unknown or not formats:
        raise BadInput(f"unknown --format {','.join(unknown) or args.format!r} (valid: md, csv)")
    db = args.db or default_db(args.out)
    require_db(db)
    writable_dir(args.out)
    paths = leaderboard.write(Store(db), args.out, formats, console=console, normalise=args.normalise)
    console.print("written: " + ", ".join(str(p) for p in paths))
    return 0


def cmd_plot(args, console: Console) -> int:
    from bench.report import plots
    from bench.run.storage import Store

    db = args.db or default_db(os.path.dirname(os.path.normpath(args.out)) or ".")  # results/plots -> results
    require_db(db)
    writable_dir(args.out)
    paths = plots.write(Store(db), args.out, normalise=args.normalise)
    console.print(f"written: {len(paths)} file(s) in {args.out}")
    return 0


def findings_plan(args):
    """The --plan-* flags as a :class:`bench.report.readme.Plan`, or None; bad input raises."""
    given = [f for f in ("plan_suites", "plan_algos", "plan_seeds") if getattr(args, f) is not None]
    if not given:
        return None
    if len(given) < 3 or not args.readme:
        raise BadInput("--plan-suites, --plan-algos and --plan-seeds go together, with --readme")
    import suites
    from algorithms import registry
    from bench.report.readme import Plan

    names = dict.fromkeys(n.strip() for n in args.plan_suites.split(",") if n.strip())
    tasks = list(dict.fromkeys(e for name in names for e in suites.get_suite(name).env_ids))
    if not tasks:
        raise BadInput(f"--plan-suites {args.plan_suites!r} names no suite (suites: {', '.join(suites.SUITES)})")
    return Plan(tasks=tasks, algos=[s.id for s in registry.expand(args.plan_algos)], seeds=args.plan_seeds)


def cmd_findings(args, console: Console) -> int:
    from bench.report import findings
    from bench.report import readme as results_readme
    from bench.run.storage import Store

    db = args.db or default_db(args.out)
    require_db(db)
    writable_dir(args.out)
    if args.readme:
        writable_dir(str(Path(args.readme).parent) or ".", "--readme")
    plan = findings_plan(args)
    from bench.run.archive import packed_path
    from bench.run.storage import sqlite_file
    from bench.run.worker import _safe_url

    file = sqlite_file(db)
    packed = packed_path(file).name if file and packed_path(file).exists() else None  # a committed campaign
    path, report = findings.write(Store(db), args.out, _safe_url(db), packed)
    for f in report.findings:
        console.print(f"({f.number}) {f.claim}: [bold]{f.verdict_text}[/]", soft_wrap=True)
    written = [str(path)]
    if args.readme:
        readme = Path(args.readme)
        readme.parent.mkdir(parents=True, exist_ok=True)
        readme.write_text(results_readme.render_readme(report, readme, Path(args.out), path, plan))
        written.append(str(readme))
    console.print("written: " + ", ".join(written))
    return 0


def cmd_profile(args, console: Console) -> int:
    import json
    import time

    from bench.measure import profile

    specs, skipped, env_id = profile.plan(args.algos, args.env)
    writable_dir(args.out)  # before minutes of profiling
    command = f"bench profile --algos {args.algos} --env {args.env} --updates {args.updates}"
    if args.warmup != 1000:
        command += f" --warmup {args.warmup}"
    note = Console(stderr=True, width=None if sys.stderr.isatty() else 160) if args.json else console
    for algo in skipped:
        note.print(f"{algo}: not implemented yet (skipped)")
    t0 = time.perf_counter()

    def on_result(result) -> None:
        note.print(f"profiled {result.algo}: {result.totals['ms_per_update']:.2f} ms / update")

    results, peak = profile.run_profile(specs, env_id, args.updates, args.warmup, on_result=on_result)
    wall = time.perf_counter() - t0
    if args.json:
        for result in results:
            print(json.dumps(result.to_json()), flush=True)
    else:
        profile.print_tables(results, console, peak)
    Path(args.out).mkdir(parents=True, exist_ok=True)  # checked writable before profiling
    path = os.path.join(args.out, "profile.md")
    with open(path, "w") as f:
        f.write(profile.render_markdown(results, command=command, env_id=env_id, updates=args.updates,
                                        warmup=args.warmup, peak=peak, skipped=skipped, wall_s=wall))
    note.print(f"written: {path} ({wall:.0f} s)")
    return 0


def cmd_perf(args, console: Console) -> int:
    import json
    import time

    import suites
    from bench.measure import perf
    from bench.run.grid import package_versions
    from bench.run.perf_grid import grid_steps_per_s

    if args.against != "sb3":
        raise BadInput(f"--against {args.against!r}: only sb3 is supported")
    cases = list(perf.ALL_CASES) if args.cases == "all" else [c.strip().lower() for c in args.cases.split(",") if c.strip()]
    unknown = [c for c in cases if c not in perf.ALL_CASES]
    if unknown or not cases:
        raise BadInput(f"unknown --cases {','.join(unknown) or args.cases!r} (valid: {', '.join(perf.ALL_CASES)}, all)")
    env_id = suites.resolve_env_id(args.env)
    writable_dir(args.out)
    command = (f"bench perf --against sb3 --steps {args.steps} --reps {args.reps} --warmup {args.warmup} "
               f"--cases {args.cases}" + (f" --env {args.env}" if env_id != "HalfCheetahBulletEnv-v0" else ""))
    note = Console(stderr=True) if args.json else console
    t0, load0 = time.perf_counter(), os.getloadavg()[0]
    rows, peak = perf.run_perf(cases, env_id, args.steps, args.reps, args.warmup, log=note.print,
                               grid=grid_steps_per_s)
    wall = time.perf_counter() - t0
    if args.json:
        for row in rows:
            print(json.dumps(row.to_json()))
    else:
        perf.print_table(rows, console, peak)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    path = os.path.join(args.out, "perf.md")
    with open(path, "w") as f:
        f.write(perf.render_markdown(rows, command=command, env_id=env_id, steps=args.steps, reps=args.reps,
                                     warmup=args.warmup, peak=peak, wall_s=wall, versions=package_versions(),
                                     loads=(load0, os.getloadavg()[0])))
    note.print(f"written: {path} ({wall:.0f} s)")
    return 0


def cmd_tune(args, console: Console) -> int:
    from bench.tune.space import BadTuneInput

    try:
        return _tune(args, console)
    except BadTuneInput as exc:
        raise BadInput(str(exc)) from None


def _tune_plan(args):
    """Validate every input of ``bench tune`` (raise on bad input, write nothing)."""
    import suites
    from bench.run.storage import sqlite_file
    from bench.tune import study as tune
    from bench.tune.space import Space, parse_family

    for flag, value in (("--env", args.env), ("--algo", args.algo), ("--trials", args.trials)):
        if value is None:
            raise BadInput(f"bench tune needs {flag} (or --report --study NAME)")
    family = parse_family(args.algo)
    env = suites.resolve_env_id(args.env)
    if args.seeds < 2:
        raise BadInput(f"--seeds {args.seeds}: a trial averages K >= 2 seeds")
    if args.retry_failed < 0:
        raise BadInput("--retry-failed must be >= 0")
    kind = tune.check_storage(args.storage)
    db = args.db or (args.storage if kind in ("sqlite", "postgresql") else default_db(args.out))
    tune.check_db(db)
    if sqlite_file(db) == "":
        raise BadInput(f"--db {db}: an in-memory SQLite database cannot be shared by the worker processes")
    writable_dir(args.out)
    guard_campaign(args.out, False, getattr(args, "db", None))
    plan = tune.Plan(study=args.study or f"{family}-{env}", env=env, family=family, trials=args.trials,
                     steps=args.steps, seeds=args.seeds, eval_every=args.eval_every, overrides=list(args.set),
                     objective=args.objective, sampler=args.sampler, pruner=args.pruner, storage=args.storage,
                     db=db, out=args.out, workers=args.workers, retries=args.retry_failed,
                     heartbeat=args.heartbeat, command=_tune_command(args))
    plan.space = Space.parse(args.n, args.mix, args.space, plan.base)
    if args.sampler == "grid":
        plan.space.grid()  # bad input unless every dimension is a finite list
        size = plan.space.grid_size()
        if args.trials > size:  # the grid sampler would stop early, and add repeats on every re-run
            dims = " × ".join(f"{len(v)} {k}" for k, v in plan.space.grid().items())
            raise BadInput(f"--sampler grid: the grid has {size} point(s) ({dims}); give --trials {size} or fewer")
    return plan


def _tune_command(args) -> str:
    """The study's command line, every flag spelled out (stored with the study, shown in its summary)."""
    import shlex

    parts = ["bench", "tune"]
    for flag in ("env", "algo", "trials", "n", "mix", "steps", "eval_every", "seeds", "objective", "sampler",
                 "pruner", "storage", "study", "workers"):
        if getattr(args, flag) is not None:
            parts += [f"--{flag.replace('_', '-')}", str(getattr(args, flag))]
    for flag in ("space", "set"):
        if getattr(args, flag):
            parts += [f"--{flag}", *getattr(args, flag)]
    return shlex.join(parts)


def _tune(args, console: Console) -> int:
    from bench.tune import report
    from bench.tune import study as tune

    if args.report:
        if not args.study:
            raise BadInput("--report needs --study NAME")
        tune.check_storage(args.storage)
        writable_dir(args.out)
        out_dir = Path(args.out) / "studies" / args.study
        paths = report.write(tune.load_existing(args.study, args.storage), out_dir)
        console.print(f"written: {len(paths)} file(s) in {out_dir}")
        return 0
    check_executor_flags(args)
    plan = _tune_plan(args)
    from bench.run.storage import Store

    executor = make_executor(args)

    store = Store(plan.db)  # a run database that cannot be opened is bad input before the study storage is made
    study = tune.load_or_create(plan)
    have = tune.counts(study)
    console.print(f"[bold]study {plan.study}[/] ({plan.storage}): {sum(have.values())} trial(s) stored "
                  f"{dict(sorted(have.items())) or ''}; runs in {store.url}")
    made = tune.optimize(plan, study, store, executor, echo=console.print)
    out_dir = Path(plan.out) / "studies" / plan.study
    paths = report.write(study, out_dir)
    best = report.best_trial(study)
    stale = made.pop("STALE", 0)
    waiting = made.pop("WAITING", 0)
    done = ", ".join(f"{v} {k.lower()}" for k, v in sorted(made.items())) or "nothing to do"
    if stale:
        done += f" ({stale} trial(s) of a dead process marked failed)"
    if waiting:
        done += (f" ({waiting} retried trial(s) left waiting: the study holds its {plan.trials} finished "
                 "trials; a re-run with a larger --trials runs them first)")
    console.print(f"[bold]finished:[/] {done}"
                  + (f"; best trial {best.number}: {best.value:.1f} ({best.params})" if best else ""))
    console.print(f"summary: {out_dir}/README.md ({len(paths)} files)")
    return 1 if made.get("FAIL") else 0


def cmd_db(args, console: Console) -> int:
    from bench.run import archive
    from bench.run.storage import sqlite_file

    db = args.db or default_db(args.out)
    path = sqlite_file(db)
    if not path:
        raise BadInput(f"bench db {args.action} works on a SQLite file, not {db}")
    try:
        if args.action == "pack":
            written = archive.pack(path, force=args.force)
            console.print(f"written: {written} ({written.stat().st_size / 1e6:.2f} MB)")
        else:
            console.print(archive.unpack(path, force=args.force)[1])
    except archive.ArchiveError as e:
        raise BadInput(str(e)) from None
    except OSError as e:
        raise BadInput(f"cannot {args.action} {path}: {e.strerror or e}") from None
    return 0


COMMANDS = {"list": cmd_list, "run": cmd_run, "leaderboard": cmd_leaderboard, "plot": cmd_plot, "findings": cmd_findings,
            "profile": cmd_profile, "perf": cmd_perf, "tune": cmd_tune, "db": cmd_db}


def main(argv: list[str] | None = None) -> int:
    import suites
    from algorithms.config import ConfigError
    from algorithms.registry import UnknownAlgorithm
    from bench.run.storage import BadDatabaseURL

    bad_input = (BadInput, ConfigError, UnknownAlgorithm, BadDatabaseURL, suites.UnknownSuite, suites.UnknownEnv)
    console = Console(width=None if sys.stdout.isatty() else 160)  # a log file gets whole tables, not 80 columns
    try:
        args = build_parser().parse_args(argv)
        return COMMANDS[args.command](args, console)
    except bad_input as exc:
        print(f"bench: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("bench: interrupted; re-run the same command (or `bench run --resume`) to continue", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
