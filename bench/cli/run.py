"""``bench list``, ``bench run`` (and ``--estimate``) and ``bench db``: the grid, its executor, the run database."""

from __future__ import annotations

import os
import sys

from rich.console import Console

from bench.cli.common import BadInput, default_db, guard_campaign, require_db, writable_dir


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
    algos, notes = [], []
    for s in specs:
        cfg = apply_overrides(s.config(), overrides)
        name = registry.name_for(cfg)  # runs are named by their config, also after --set
        if name != s.id:
            notes.append(f"note: with --set {' '.join(args.set)}, {s.id} is {name}")
        algos.append((name, dataclasses.replace(cfg, algo=name)))
    from bench.run.resources import check_grid_size

    try:
        check_grid_size(len(algos), len(envs), args.seeds or 1)
    except ValueError as exc:
        raise BadInput(f"--seeds {args.seeds or 1}: {exc}") from None
    grid = make_grid(algos, envs, list(range(args.seeds or 1)), suite=suite.name if suite else None)
    from bench.run.engine import sqlite_file

    db = args.db or default_db(args.out)
    if sqlite_file(db) == "":
        raise BadInput(f"--db {db}: an in-memory SQLite database cannot be shared by the worker processes; "
                       "give a file (sqlite:///PATH) or a server URL")
    from bench.run.resources import check_resources
    from bench.run.worker import checkpoint_root

    if not getattr(args, "estimate", False):  # planning a grid for another machine (a cluster) is not refused here
        try:
            # on a Ray cluster (--ray-address) the runs' memory is the nodes', not this machine's: one run must fit
            workers = 1 if getattr(args, "ray_address", None) else args.workers
            check_resources(unfinished(grid, db), workers, args.checkpoint_dir or checkpoint_root(db, args.out),
                            sqlite_file(db))
        except (MemoryError, OSError) as exc:
            raise BadInput(str(exc)) from None
    for line in notes:  # only once every input is good: bad input is one line
        print(line, file=sys.stderr)
    return grid, db


def unfinished(grid: list, db: str) -> list:
    """The runs of ``grid`` the database ``db`` has not finished (read-only; all of them if it does not exist yet):
    a finished run's checkpoint is on disk already, and it will not run again."""
    from bench.run.engine import sqlite_file
    from bench.run.grid import same_runs_by_config
    from bench.run.storage import Store

    path = sqlite_file(db)
    if path is not None and not os.path.isfile(path):
        return grid
    with Store(db, read_only=True) as store:  # another program's database is refused here, untouched
        rows = store.runs()
    finished = {r["id"] for r in rows if r["status"] in ("done", "diverged")}
    return [s for s in same_runs_by_config(grid, rows) if s.run_id not in finished]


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
    from bench.run.engine import NoSpace
    from bench.run.grid import RunSpec, same_runs_by_config
    from bench.run.leases import live_owner
    from bench.run.progress import LiveView
    from bench.run.storage import Store
    from bench.run.worker import checkpoint_root

    check_executor_flags(args)
    if args.tensorboard:
        from bench.measure.tensorboard import TensorBoardMissing, require

        writable_dir(args.tensorboard, "--tensorboard")
        try:
            require()
        except TensorBoardMissing as exc:
            raise BadInput(str(exc)) from None
    if args.calibrate and not args.estimate:
        raise BadInput("--calibrate needs --estimate (it times the grid's algorithms, then prints the estimate)")
    if args.estimate:
        return estimate_run(args, console)
    calibration = calibration_stores(args)  # bad input before anything is written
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
    if args.tensorboard:
        import dataclasses

        grid = [dataclasses.replace(spec, tensorboard=os.path.abspath(args.tensorboard)) for spec in grid]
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
        console.print(estimate(todo, args.workers, store, calibration=calibration).line(), soft_wrap=True)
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
    full = []
    for rid, st in bad.items():
        err = (store.get_run(rid) or {}).get("error") or ""
        console.print(f"  [red]{st}[/] {rid}: {err.splitlines()[0] if err else ''}")
        full += [err.splitlines()[0]] if err.startswith(NoSpace.PREFIX) else []
    if full:  # the disk is full where checkpoints go: later runs cannot be saved either
        raise NoSpace(message=full[0])
    if not args.no_leaderboard:
        from bench.report import leaderboard  # SciPy, matplotlib: only when it is written

        paths = leaderboard.write(store, args.out, console=console)
        console.print("leaderboard: " + ", ".join(str(p) for p in paths))
    return 1 if bad else 0


def estimate_run(args, console: Console) -> int:
    """``bench run --estimate``: the grid's estimated cost (``--calibrate``: measured first); writes no run."""
    from bench.run import estimate
    from bench.run.engine import sqlite_file
    from bench.run.grid import RunSpec, same_runs_by_config
    from bench.run.storage import Store

    if args.resume and not (args.suite or args.envs or args.algos):
        db = args.db or default_db(args.out)
        require_db(db)
        store = Store(db, read_only=True)
        grid = [RunSpec(r["id"], r["algo"], r["env"], r["seed"], r["config"], r.get("suite"))
                for r in store.runs(status=("queued", "running", "failed"))]
    else:
        grid, db = plan_run(args)
        path = sqlite_file(db)
        store = Store(db, read_only=True) if path is None or os.path.exists(path) else None  # creates no database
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
    cost = estimate.estimate(todo, args.workers, store, calibration=calibration_stores(args))
    console.print(cost.line(), soft_wrap=True)
    for line in cost.by_algo_lines():
        console.print(line, soft_wrap=True)
    return 0


def calibration_stores(args) -> list:
    """The ``--calibration-db`` databases, read-only (bad input if one does not exist: checked before any write)."""
    from bench.run.storage import Store

    urls = getattr(args, "calibration_db", None) or []
    for url in urls:
        require_db(url)
    return [Store(url, read_only=True) for url in urls]


def cmd_db(args, console: Console) -> int:
    from bench.run import archive
    from bench.run.engine import sqlite_file

    db = args.db or default_db(args.out)
    path = sqlite_file(db)
    if not path:
        raise BadInput(f"bench db {args.action} works on a SQLite file, not {db}")
    if os.path.exists(path):  # another program's database: refused (read-only check) before anything is written
        from bench.run.storage import Store

        Store(db, read_only=True).close()
    try:
        if args.action == "pack":
            console.print(archive.pack_db(path, force=args.force), soft_wrap=True)
        else:
            console.print(archive.unpack_db(path, force=args.force), soft_wrap=True)
    except archive.ArchiveError as e:
        raise BadInput(str(e)) from None
    except OSError as e:
        raise BadInput(f"cannot {args.action} {path}: {e.strerror or e}") from None
    return 0
