"""``bench tune``: an Optuna study on n and the mixing rule (bench/tune), and ``--report`` of a stored one."""

from __future__ import annotations

from pathlib import Path

from rich.console import Console

from bench.cli.common import BadInput, default_db, guard_campaign, writable_dir
from bench.cli.parser import INT64_MAX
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
    from bench.run.engine import sqlite_file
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
    if not 0 <= args.retry_failed <= INT64_MAX:
        raise BadInput(f"--retry-failed {args.retry_failed}: expected an integer from 0 to {INT64_MAX:,}")
    if args.study is not None:
        tstore.check_study_name(args.study)
    from bench.run.resources import check_grid_size

    try:
        check_grid_size(1, 1, args.seeds)
    except ValueError as exc:
        raise BadInput(f"--seeds {args.seeds}: {exc}") from None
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
    _check_resources(args, plan)
    return plan


def _check_resources(args, plan) -> None:
    """Bad input unless a trial's largest runs fit in memory at once and every trial's checkpoints and rows fit on
    disk (:func:`bench.run.resources.check_resources`)."""
    from bench.run.engine import sqlite_file
    from bench.run.resources import check_resources

    specs = _largest_trial_runs(plan)
    if not specs:
        return
    workers = 1 if args.ray_address else min(args.workers, plan.seeds)
    try:
        check_resources(specs, workers, args.checkpoint_dir or plan.out, sqlite_file(plan.db), copies=plan.trials)
    except (MemoryError, OSError) as exc:
        raise BadInput(str(exc)) from None


def _largest_trial_runs(plan) -> list:
    """The runs (seeds 0..K-1) of the study's largest trial configs: n at HI, ranges at their high end, every
    combination of the listed choices (configs no trial can have are left out: such a trial fails alone)."""
    import dataclasses
    import itertools

    from algorithms import registry
    from bench.run.grid import make_grid
    from bench.tune.space import BadTuneInput, effective_mixture, trial_config

    space = plan.space
    fixed = {"n": space.n_high, "mixture": effective_mixture(space.n_high, space.mixtures[0])}
    lists = []
    for p in space.params:
        if p.kind == "choice":
            lists.append([(p.name, c) for c in p.choices])
        else:
            fixed[p.name] = int(p.high) if p.kind == "int" else p.high
    combos = list(itertools.islice(itertools.product(*lists), 256))
    specs = []
    for combo in combos:
        try:
            cfg = trial_config(plan.base, {**fixed, **dict(combo)})
        except BadTuneInput:
            continue
        name = registry.name_for(cfg)
        specs += make_grid([(name, dataclasses.replace(cfg, algo=name))], [plan.env], list(range(plan.seeds)))
    return specs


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
        tstore.check_study_name(args.study)
        tstore.check_storage(args.storage, write=False)
        writable_dir(args.out)
        out_dir = Path(args.out) / "studies" / args.study
        paths = report.write(tune.load_existing(args.study, args.storage), out_dir)
        console.print(f"written: {len(paths)} file(s) in {out_dir}")
        return 0
    check_executor_flags(args)
    plan = _tune_plan(args)
    from bench.run.storage import Store

    executor = make_executor(args)

    tstore.check_not_foreign(plan.storage)  # another program's database: refused before anything is written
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
