"""The ``bench`` argument parser: every command's flags, their defaults and help (DESIGN §4)."""

from __future__ import annotations

import argparse
import os

from bench.cli.common import BadInput


class Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, no usage block
        raise BadInput(message)


INT64_MAX = 2**63 - 1
"""The largest integer a flag takes (the run database stores 64-bit integers)."""


def positive_int(name: str):
    def parse(text: str) -> int:
        try:
            value = int(float(text)) if float(text).is_integer() else None
        except (ValueError, OverflowError):
            value = None
        if value is None or value < 1:
            raise argparse.ArgumentTypeError(f"{name} must be a positive integer, got {text!r}")
        if value > INT64_MAX:
            raise argparse.ArgumentTypeError(f"{name} {text}: at most {INT64_MAX:,} (a 64-bit integer)")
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
    run.add_argument("--tensorboard", default=None, metavar="DIR",
                     help="also write each run's metrics live as TensorBoard scalars, one folder per run id "
                          "(pip install -e '.[tensorboard]'; `bench export tensorboard` does it for a stored database)")
    run.add_argument("--no-leaderboard", action="store_true", help="don't print/write the leaderboard")
    run.add_argument("--estimate", action="store_true",
                     help="print the grid's estimated CPU-hours and wall time on --workers, run nothing, exit 0")
    run.add_argument("--calibrate", action="store_true",
                     help="with --estimate: first time a short run of each algorithm × task of the grid and store "
                          "the speeds in bench/run/speeds.json")
    run.add_argument("--calibration-db", nargs="+", default=[], metavar="URL",
                     help="more run databases whose finished runs (any budget) the estimate calibrates from, besides "
                          "--db's")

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

    fi = sub.add_parser("findings", help="the paper's claims checked against the run database (a verdict table with bootstrap CIs)")
    fi.add_argument("--db", default=None, help="database URL (default sqlite:///<out>/overbench.db)")
    fi.add_argument("--out", default="results", help="where findings.md goes (default results/)")
    fi.add_argument("--readme", default=None, metavar="PATH",
                    help="also write the report there (e.g. results/README.md), and beside the database in "
                         "--out its figures/, PROVENANCE.md and the open data series.csv.gz")
    fi.add_argument("--plan-suites", default=None, metavar="SUITES",
                    help="with --readme: the campaign's planned suites (comma-separated); the README then "
                         "counts scored runs against the plan (needs --plan-algos and --plan-seeds)")
    fi.add_argument("--plan-algos", default=None, metavar="ALGOS", help="the planned algorithm ids or sets")
    fi.add_argument("--plan-seeds", default=None, metavar="K",
                    help="the planned seeds per task: K, or per algorithm ALGO=K,... (e.g. ddpg=10,sac=5)")

    from bench.measure.profile import DEFAULT_ALGOS, DEFAULT_ENV

    pr = sub.add_parser("profile", help="FP/BP per critic update (paper Table II), FLOPs, ms per phase")
    pr.add_argument("--algos", default=DEFAULT_ALGOS, help=f"comma-separated ids or sets (default {DEFAULT_ALGOS})")
    pr.add_argument("--env", default=DEFAULT_ENV, help=f"gymnasium id (default {DEFAULT_ENV})")
    pr.add_argument("--updates", type=positive_int("--updates"), default=500, help="timed updates (default 500)")
    pr.add_argument("--warmup", type=positive_int("--warmup"), default=1000,
                    help="random-action env steps before the first update (default 1000)")
    pr.add_argument("--out", default="results", help="where profile.md goes (default results/)")
    pr.add_argument("--json", action="store_true", help="one JSON object per algorithm on stdout")

    pf = sub.add_parser("perf", help="training throughput against SB3 or SBX, side by side")
    pf.add_argument("--against", default="sb3", help="peer library: sb3 (Stable-Baselines3) or sbx (Stable Baselines "
                                                     "Jax, in its own virtual environment, created on first use)")
    pf.add_argument("--steps", type=positive_int("--steps"), default=2000,
                    help="timed env steps per measurement (campaign: the run's steps)")
    pf.add_argument("--reps", type=positive_int("--reps"), default=2, help="interleaved repetitions (median)")
    pf.add_argument("--warmup", type=positive_int("--warmup"), default=1000, help="random steps before timing")
    pf.add_argument("--cases", default="all", help="comma-separated: ddpg, td3, sac, mddpg-8, mmddpg-8-avg, "
                                                   "tqc (sbx only), mve, steve (cost vs overbench ddpg), limit, "
                                                   "grid, memory, campaign, or all")
    pf.add_argument("--env", default="HalfCheetahBulletEnv-v0", help="gymnasium id (default HalfCheetahBulletEnv-v0)")
    pf.add_argument("--out", default="results", help="where perf.md goes (default results/)")
    pf.add_argument("--peer-venv", help="the SBX virtual environment (default ~/.cache/overbench/sbx-venv; "
                                        "created there on first use)")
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
                    help="study summaries go to <out>/studies/<study>/, run checkpoints to <out>/runs/ "
                         "(or --checkpoint-dir)")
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

    ex = sub.add_parser("export", help="write a run database's metrics in another format (tensorboard)")
    ex.add_argument("format", choices=["tensorboard"], help="tensorboard: event files, one folder per run id")
    ex.add_argument("dir", help="folder to write into (created; a run's folder there is replaced)")
    ex.add_argument("--db", default=None, help="database URL (default sqlite:///<out>/overbench.db)")
    ex.add_argument("--out", default="results", help="folder of the default database (default results/)")
    ex.add_argument("--runs", default=None, metavar="ID[,ID…]", help="only these run ids (default: every run)")
    return p
