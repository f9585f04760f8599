"""``bench profile`` and ``bench perf``: the speed measurements (written to ``<out>/profile.md``, ``perf.md``)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from rich.console import Console

from bench.cli.common import BadInput, writable_dir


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


def perf_cases(against: str, text: str) -> list[str]:
    """The cases of ``--cases`` for ``--against`` (bad input, with the valid ones, for an unknown peer or case)."""
    from bench.measure import perf

    if against not in perf.PEERS:
        raise BadInput(f"--against {against!r}: unknown peer library (valid: {', '.join(perf.PEERS)})")
    valid = perf.cases_for(against)
    cases = list(valid) if text == "all" else [c.strip().lower() for c in text.split(",") if c.strip()]
    unknown = [c for c in cases if c not in valid]
    if unknown or not cases:
        other = [c for c in unknown if c in perf.ALL_CASES]
        why = f" ({', '.join(other)}: no {against.upper()} counterpart)" if other else ""
        raise BadInput(f"unknown --cases {','.join(unknown) or text!r} for --against {against}{why} "
                       f"(valid: {', '.join(valid)}, all)")
    return cases


def cmd_perf(args, console: Console) -> int:
    import json
    import time

    import suites
    from bench.measure import perf, perf_report
    from bench.run.grid import package_versions
    from bench.run.perf_campaign import campaign_case, campaign_spec
    from bench.run.perf_grid import grid_steps_per_s

    cases = perf_cases(args.against, args.cases)
    env_id = suites.resolve_env_id(args.env)
    if "campaign" in cases:  # the campaign run's config, checked before anything runs
        from algorithms.config import ConfigError

        try:
            campaign_spec("ddpg", env_id, args.steps)
        except ConfigError as exc:
            raise BadInput(f"--cases campaign --steps {args.steps}: {exc}") from None
    writable_dir(args.out)
    if args.peer_venv:
        writable_dir(args.peer_venv, "--peer-venv")
    command = (f"bench perf --against {args.against} --steps {args.steps} --reps {args.reps} --warmup {args.warmup} "
               f"--cases {args.cases}" + (f" --env {args.env}" if env_id != "HalfCheetahBulletEnv-v0" else ""))
    note = Console(stderr=True) if args.json else console
    sbx_python = None
    if args.against == "sbx" and any(c in perf.PEERS["sbx"] for c in cases):
        from bench.measure.perf_sbx import PeerUnavailable, ensure_venv

        try:
            sbx_python = ensure_venv(args.peer_venv, log=note.print)
        except PeerUnavailable as exc:
            print(f"bench: error: {exc}", file=sys.stderr)
            return 1
    t0, load0 = time.perf_counter(), os.getloadavg()[0]
    rows, peak = perf.run_perf(cases, env_id, args.steps, args.reps, args.warmup, log=note.print,
                               grid=grid_steps_per_s, against=args.against, sbx_python=sbx_python,
                               campaign=campaign_case)
    wall = time.perf_counter() - t0
    if args.json:
        for row in rows:
            print(json.dumps(row.to_json()))
    else:
        perf_report.print_table(rows, console, peak)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    path = os.path.join(args.out, "perf.md")
    with open(path, "w") as f:
        f.write(perf_report.render_markdown(rows, command=command, env_id=env_id, steps=args.steps, reps=args.reps,
                                            warmup=args.warmup, peak=peak, wall_s=wall, versions=package_versions(),
                                            loads=(load0, os.getloadavg()[0]), against=args.against))
    note.print(f"written: {path} ({wall:.0f} s)")
    return 0
