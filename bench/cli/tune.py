"""``bench tune``: an Optuna study on n and the mixing rule (bench/tune), and ``--report`` of a stored one."""

from __future__ import annotations

from pathlib import Path

from rich.console import Console

from bench.cli.common import BadInput, default_db, guard_campaign, writable_dir
from bench.cli.run import check_executor_flags, make_executor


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
    from bench.tune import storage as tstore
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
    kind = tstore.check_storage(args.storage)
    db = args.db or (args.storage if kind in ("sqlite", "postgresql") else default_db(args.out))
    tstore.check_db(db)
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
    from bench.tune import storage as tstore
    from bench.tune import study as tune

    if args.report:
        if not args.study:
            raise BadInput("--report needs --study NAME")
        tstore.check_storage(args.storage)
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
