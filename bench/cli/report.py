"""``bench leaderboard``, ``bench plot``, ``bench findings`` and ``bench export``: the reading commands (they open the database
read-only: nothing in it is created or changed)."""

from __future__ import annotations

import os
from pathlib import Path

from rich.console import Console

from bench.cli.common import BadInput, default_db, guard_campaign, require_db, writable_dir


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
    paths = leaderboard.write(Store(db, read_only=True), args.out, formats, console=console, normalise=args.normalise)
    console.print("written: " + ", ".join(str(p) for p in paths))
    return 0


def cmd_plot(args, console: Console) -> int:
    from bench.report import plots
    from bench.run.storage import Store

    db = args.db or default_db(os.path.dirname(os.path.normpath(args.out)) or ".")  # results/plots -> results
    require_db(db)
    writable_dir(args.out)
    paths = plots.write(Store(db, read_only=True), args.out, normalise=args.normalise)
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
    algos = [s.id for s in registry.expand(args.plan_algos)]
    return Plan(tasks=tasks, algos=algos, seeds=plan_seeds(args.plan_seeds, algos))


def plan_seeds(text: str, algos: list[str]) -> int | dict[str, int]:
    """``--plan-seeds``: ``K`` for every planned algorithm, or ``ALGO=K,...`` (ids or sets) naming each of them."""
    from algorithms import registry

    def count(value: str) -> int:
        try:
            k = int(value)
        except ValueError:
            k = 0
        if k < 1:
            raise BadInput(f"--plan-seeds must be a positive integer (or ALGO=K,...), got {value!r}")
        return k

    if "=" not in text:
        return count(text)
    seeds: dict[str, int] = {}
    for part in (p for p in text.split(",") if p.strip()):
        name, _, k = part.partition("=")
        seeds |= {s.id: count(k.strip()) for s in registry.expand(name.strip())}
    missing, extra = [a for a in algos if a not in seeds], [a for a in seeds if a not in algos]
    if missing:
        raise BadInput(f"--plan-seeds gives no seeds for {', '.join(missing)} (--plan-algos: {', '.join(algos)})")
    if extra:
        raise BadInput(f"--plan-seeds names {', '.join(extra)}, not in --plan-algos ({', '.join(algos)})")
    return seeds


def cmd_findings(args, console: Console) -> int:
    from bench.report import findings
    from bench.run.storage import Store

    db = args.db or default_db(args.out)
    require_db(db)
    writable_dir(args.out)
    if args.readme:
        writable_dir(str(Path(args.readme).parent) or ".", "--readme")
    plan = findings_plan(args)
    from bench.run.archive import packed_path
    from bench.run.engine import sqlite_file
    from bench.run.worker import _safe_url

    file = sqlite_file(db)
    packed = packed_path(file).name if file and packed_path(file).exists() else None  # a committed campaign
    path, report = findings.write(Store(db, read_only=True), args.out, _safe_url(db), packed)
    for f in [] if args.readme else report.findings:  # with --readme, the report's verdicts instead
        console.print(f"({f.number}) {f.claim}: [bold]{f.verdict_text}[/]", soft_wrap=True)
    written = [str(path)]
    if args.readme:  # the report: README, figures/, PROVENANCE.md and the open data beside the database
        from bench.report import campaign_report

        files, verdicts = campaign_report.write(report, Store(db, read_only=True), Path(args.readme), Path(args.out),
                                                path, plan)
        for v in verdicts:
            console.print(f"claim {v.key}: {v.claim}: [bold]{v.word}[/]", soft_wrap=True)
        written += [str(f) for f in files[:3]] + [f"{len(files) - 3} figure(s) in {Path(args.out) / 'figures'}"]
    console.print("written: " + ", ".join(written))
    return 0


def cmd_export(args, console: Console) -> int:
    from bench.measure.tensorboard import TensorBoardMissing
    from bench.report.tensorboard import export
    from bench.run.storage import Store

    db = args.db or default_db(args.out)
    require_db(db)
    store = Store(db, read_only=True)
    ids = [r.strip() for r in args.runs.split(",") if r.strip()] if args.runs else None
    if ids is not None:
        known = {r["id"] for r in store.runs()}
        missing = [r for r in ids if r not in known]
        if missing:
            raise BadInput(f"--runs: no run {missing[0]!r} in {db} (the runs table of that database lists them)")
    writable_dir(args.dir, "DIR")
    guard_campaign(args.dir, campaign=False)  # event files are not part of a committed campaign
    try:
        written = export(store, args.dir, ids)
    except TensorBoardMissing as exc:
        raise BadInput(str(exc)) from None
    console.print(f"written: {len(written)} run(s), {sum(written.values()):,} scalars in {args.dir} "
                  f"(view: tensorboard --logdir {args.dir})")
    return 0
