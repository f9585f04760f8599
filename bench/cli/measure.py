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
