"""``bench``: the command line of overbench (DESIGN §4).

Exit codes: 0 success; 1 a run failed or diverged (the others finished); 2 bad input (one line on
stderr, no traceback, nothing written).
"""

from __future__ import annotations

import argparse
import os
import sys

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
    run.add_argument("--seeds", type=positive_int("--seeds"), default=1, help="seeds 0..K-1 (default 1)")
    run.add_argument("--steps", type=positive_int("--steps"), help="environment steps per run")
    run.add_argument("--eval-every", type=positive_int("--eval-every"), help="steps between evaluations")
    run.add_argument("--workers", type=positive_int("--workers"), default=os.cpu_count() or 1,
                     help="parallel worker processes (default: all cores)")
    run.add_argument("--executor", default="local", choices=["local"],
                     help="where runs execute (ray arrives with its issue)")
    run.add_argument("--db", default=None, help="database URL (default sqlite:///results/overbench.db)")
    run.add_argument("--out", default="results", help="where leaderboards and run checkpoints go")
    run.add_argument("--resume", action="store_true",
                     help="continue unfinished runs (alone: every unfinished run in the database)")
    run.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE", help="override config fields")
    run.add_argument("--no-progress", action="store_true", help="no live view")
    run.add_argument("--no-leaderboard", action="store_true", help="don't print/write the leaderboard")

    lb = sub.add_parser("leaderboard", help="leaderboard tables from the database")
    lb.add_argument("--db", default=None)
    lb.add_argument("--out", default="results")
    lb.add_argument("--format", default="md,csv", help="comma-separated: md, csv")
    return p


def default_db(out: str) -> str:
    return f"sqlite:///{os.path.join(out, 'overbench.db')}"


# -- commands ------------------------------------------------------------------------------------
def cmd_list(args, console: Console) -> int:
    from rich.table import Table

    if args.what == "algos":
        from algorithms import registry

        t = Table(title="Algorithms (any id: ddpg, mddpg-<n>, mmddpg-<n>-{avg,min,avg1}, td3-<n>[-mix], sac-<n>[-mix])")
        for col in ("id", "family", "critics", "backup", "description"):
            t.add_column(col)
        for r in registry.listing():
            t.add_row(r["id"], r["family"], str(r["critics"]), r["backup"], r["description"])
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
    import suites
    from algorithms import registry
    from algorithms.config import apply_overrides
    from bench.runs import make_grid

    if not (args.suite or args.envs):
        raise BadInput("bench run needs --suite or --envs (suites: " + ", ".join(suites.SUITES) + ")")
    if not args.algos:
        raise BadInput("bench run needs --algos (e.g. ddpg,td3 or a set: " + ", ".join(registry.SETS) + ")")
    suite = suites.get_suite(args.suite) if args.suite else None
    envs = [e.strip() for e in args.envs.split(",") if e.strip()] if args.envs else list(suite.env_ids)
    envs = [suites.resolve_env_id(e) for e in envs]
    specs = registry.expand(args.algos, skip_unavailable=True)
    overrides = list(args.set)
    if args.steps:
        overrides.append(f"total_steps={args.steps}")
    if args.eval_every:
        overrides.append(f"eval_every={args.eval_every}")
    algos = [(s.id, apply_overrides(s.config(), overrides)) for s in specs]
    grid = make_grid(algos, envs, list(range(args.seeds)), suite=suite.name if suite else None)
    return grid, args.db or default_db(args.out)


def cmd_run(args, console: Console) -> int:
    from bench import leaderboard
    from bench.executors import LocalExecutor
    from bench.progress import LiveView
    from bench.runs import RunSpec
    from bench.storage import Store

    if args.resume and not (args.suite or args.envs or args.algos):
        db = args.db or default_db(args.out)
        if db.startswith("sqlite:///") and not os.path.exists(db[len("sqlite:///"):]):
            raise BadInput(f"no database at {db} to resume (run `bench run` first or pass --db)")
        store = Store(db)
        grid = [RunSpec(r["id"], r["algo"], r["env"], r["seed"], r["config"], r.get("suite"))
                for r in store.runs(status=("queued", "running", "failed"))]
    else:
        grid, db_url = plan_run(args)
        store = Store(db_url)
        for spec in grid:
            store.upsert_run(spec.run_id, algo=spec.algo, env=spec.env, seed=spec.seed, config=spec.config,
                             total_steps=spec.config["total_steps"], suite=spec.suite)
    status = {r["id"]: r["status"] for r in store.runs()}
    todo = [s for s in grid if status.get(s.run_id) not in ("done", "diverged")]
    skipped = len(grid) - len(todo)
    console.print(f"[bold]{len(grid)} run(s)[/]: {len(todo)} to run, {skipped} already finished "
                  f"(database {store.url})")
    total_steps = sum(s.config["total_steps"] for s in todo)
    with LiveView(len(todo), total_steps, console=console, enabled=not args.no_progress) as view:
        results = LocalExecutor(args.workers).run(todo, store.url, args.out, view.on_event)
    bad = {rid: st for rid, st in results.items() if st != "done"}
    done = sum(1 for st in results.values() if st == "done")
    console.print(f"[bold]finished:[/] {done} done, {len(bad)} failed or diverged")
    for rid, st in bad.items():
        err = (store.get_run(rid) or {}).get("error") or ""
        console.print(f"  [red]{st}[/] {rid}: {err.splitlines()[0] if err else ''}")
    if not args.no_leaderboard:
        paths = leaderboard.write(store, args.out, console=console)
        console.print("leaderboard: " + ", ".join(str(p) for p in paths))
    return 1 if bad else 0


def cmd_leaderboard(args, console: Console) -> int:
    from bench import leaderboard
    from bench.storage import Store

    formats = tuple(f.strip() for f in args.format.split(",") if f.strip())
    unknown = [f for f in formats if f not in ("md", "csv")]
    if unknown or not formats:
        raise BadInput(f"unknown --format {','.join(unknown) or args.format!r} (valid: md, csv)")
    db = args.db or default_db(args.out)
    if db.startswith("sqlite:///") and not os.path.exists(db[len("sqlite:///"):]):
        raise BadInput(f"no database at {db} (run `bench run` first or pass --db)")
    paths = leaderboard.write(Store(db), args.out, formats, console=console)
    console.print("written: " + ", ".join(str(p) for p in paths))
    return 0


COMMANDS = {"list": cmd_list, "run": cmd_run, "leaderboard": cmd_leaderboard}


def main(argv: list[str] | None = None) -> int:
    import suites
    from algorithms.config import ConfigError
    from algorithms.registry import UnknownAlgorithm
    from bench.storage import BadDatabaseURL

    bad_input = (BadInput, ConfigError, UnknownAlgorithm, BadDatabaseURL, suites.UnknownSuite, suites.UnknownEnv)
    console = Console()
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
