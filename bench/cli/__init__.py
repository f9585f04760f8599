"""``bench``: the command line of overbench (DESIGN §4): :func:`main` parses (:mod:`bench.cli.parser`) and calls one
command, grouped by job — :mod:`~bench.cli.run` (list, run, db), :mod:`~bench.cli.report` (leaderboard, plot,
findings, export), :mod:`~bench.cli.measure` (profile, perf), :mod:`~bench.cli.tune` (tune).

Exit codes: 0 success; 1 a run failed or diverged (the others finished); 2 bad input, or a disk found full (one
line on stderr, no traceback; bad input writes nothing).
"""

from __future__ import annotations

import sys

from rich.console import Console

from bench.cli.common import BadInput
from bench.cli.measure import cmd_perf, cmd_profile
from bench.cli.parser import build_parser
from bench.cli.report import cmd_export, cmd_findings, cmd_leaderboard, cmd_plot
from bench.cli.run import cmd_db, cmd_list, cmd_run
from bench.cli.tune import cmd_tune

__all__ = ["COMMANDS", "BadInput", "build_parser", "main"]


COMMANDS = {"list": cmd_list, "run": cmd_run, "leaderboard": cmd_leaderboard, "plot": cmd_plot, "findings": cmd_findings,
            "profile": cmd_profile, "perf": cmd_perf, "tune": cmd_tune, "db": cmd_db,
            "export": cmd_export}


def main(argv: list[str] | None = None) -> int:
    import suites
    from algorithms.config import ConfigError
    from algorithms.registry import UnknownAlgorithm
    from bench.run.engine import BadDatabaseURL, NoSpace

    bad_input = (BadInput, ConfigError, UnknownAlgorithm, BadDatabaseURL, suites.UnknownSuite, suites.UnknownEnv)
    console = Console(width=None if sys.stdout.isatty() else 160)  # a log file gets whole tables, not 80 columns
    try:
        args = build_parser().parse_args(argv)
        return COMMANDS[args.command](args, console)
    except bad_input as exc:
        print(f"bench: error: {exc}", file=sys.stderr)
        return 2
    except NoSpace as exc:  # a full disk mid-command: nothing more is written; the same command continues later
        print(f"bench: error: {exc}; free space and re-run the same command to continue", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("bench: interrupted; re-run the same command (or `bench run --resume`) to continue", file=sys.stderr)
        return 130
