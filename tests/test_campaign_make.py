"""The Makefile's campaign targets with a stub ``bench``: the parts, their order and budgets, the saver that packs
(and commits) while a block runs, the exit statuses, part c's wait for a and b; and ``make -n campaign``."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
STUB = r"""#!/bin/sh
echo "$*" >> "$LOG"
case "$*" in
  "db pack"*) mkdir -p "$OUT/shards"; n=$(ls "$OUT/shards" | wc -l); echo "$n" > "$OUT/shards/s$n.jsonl.xz"; exit 0;;
  "db unpack"*) exit 0;;
  *--estimate*) if [ -n "$DONE" ]; then echo "estimate: nothing to run"; else echo "estimate: 3 run(s) to run"; fi
                exit 0;;
esac
n=$(grep -c -v -e '--estimate' -e '^db ' "$LOG")
[ -z "$SLEEP" ] || sleep "$SLEEP"
code=$(sed -n "${n}p" "$CODES"); exit ${code:-0}
"""


def _make(tmp_path, target, codes=(), cwd=ROOT, out=None, **env_and_vars):
    """(status, logged bench calls) of ``make TARGET`` with the stub as bench; ``codes``: the n-th grid run's exit."""
    if shutil.which("make") is None:
        pytest.skip("no make on this machine")
    venv, out = tmp_path / "venv", out or tmp_path / "out"
    venv.mkdir(exist_ok=True)
    (venv / ".overbench-installed").touch()
    stub = tmp_path / "bench"
    stub.write_text(STUB)
    stub.chmod(0o755)
    log, codes_file = tmp_path / "log", tmp_path / "codes"
    log.write_text("")
    codes_file.write_text("".join(f"{c}\n" for c in codes))
    env = {k: v for k, v in env_and_vars.items() if k.isupper() and not k.startswith("CAMPAIGN")}
    variables = [f"{k}={v}" for k, v in env_and_vars.items() if k.startswith("CAMPAIGN")]
    r = subprocess.run(["make", "-s", target, f"VENV={venv}", f"BENCH={stub}", f"CAMPAIGN_OUT={out}",
                        "CAMPAIGN_CALIBRATION=", *variables], check=False, cwd=cwd, capture_output=True, text=True,
                       timeout=120,
                       env={**os.environ, "LOG": str(log), "CODES": str(codes_file), "OUT": str(out), **env})
    status = re.search(r"Error (\d+)", r.stderr)
    return (int(status.group(1)) if r.returncode and status else r.returncode), log.read_text().splitlines(), r


def _kinds(calls):
    return ["estimate" if "--estimate" in c else " ".join(c.split()[:2]) if c.startswith("db") else "run"
            for c in calls]


def test_campaign_runs_its_parts_in_blocks_and_packs_after_each(tmp_path):
    rc, calls, r = _make(tmp_path, "campaign")
    assert rc == 0, r.stdout + r.stderr
    assert _kinds(calls) == ["estimate", "run", "db pack", "run", "db pack", "estimate", "run", "db pack"]
    runs = [c for c in calls if _kinds([c]) == ["run"]]
    assert [re.search(r"--algos (\S+)", c).group(1) for c in runs] == ["ddpg,mmddpg-8-avg,td3"] * 2 + ["mddpg-5,sac"]
    assert [re.search(r"--seeds (\d+)", c).group(1) for c in runs] == ["5", "10", "5"]  # seeds 0-4 of all, then 5-9
    for c in runs:
        assert "--suite pybullet --algos" in c and "--steps 100000 --eval-every 5000" in c and "--campaign" in c
        assert "start_steps=10000" in c and "eval_episodes=10" in c and "hidden=300,300" in c
        assert "batch_size=100" in c and "update_every=50" in c and "instrument_every=1" in c
    assert (tmp_path / "out" / "CAMPAIGN").is_file()  # the marker: ad-hoc bench run refuses the folder
    rc, calls, _ = _make(tmp_path, "campaign")  # shards there now (a fresh clone): merged into the working copy first
    assert rc == 0 and calls[0].startswith("db unpack --db sqlite:///") and _kinds(calls)[1] == "estimate"


def test_a_failed_run_goes_on_bad_input_and_interrupts_stop(tmp_path):
    rc, calls, _ = _make(tmp_path, "campaign", codes=[0, 1, 0])  # a run of part a's second block failed
    assert rc == 1 and _kinds(calls).count("run") == 3 and calls[-1].startswith("db pack")
    rc, calls, _ = _make(tmp_path, "campaign", codes=[2])
    assert rc == 2 and _kinds(calls) == ["db unpack", "estimate", "run", "db pack"]  # packed what finished, then stop
    rc, calls, _ = _make(tmp_path, "campaign-part-b", codes=[130])
    assert rc == 130 and _kinds(calls)[-2:] == ["run", "db pack"]


def test_part_c_waits_for_parts_a_and_b(tmp_path):
    rc, calls, r = _make(tmp_path, "campaign-part-c")
    assert rc == 1 and "waits for part a" in r.stdout and "waits for part b" in r.stdout
    assert _kinds(calls) == ["estimate", "estimate"]  # a's and b's: runs left, so nothing of c runs
    rc, calls, _ = _make(tmp_path, "campaign-part-c", DONE="1")
    runs = [c for c in calls if _kinds([c]) == ["run"]]
    assert rc == 0 and len(runs) == 1 and "--algos mmddpg-8-min,steve,tqc" in runs[0] and "--seeds 5" in runs[0]
    assert "start_steps" not in runs[0]  # each learner at its own default protocol


def test_the_saver_packs_and_commits_new_shards_while_a_block_runs(tmp_path):
    repo = tmp_path / "repo"
    repo.mkdir()
    shutil.copy(ROOT / "Makefile", repo / "Makefile")
    shutil.copy(ROOT / "pyproject.toml", repo / "pyproject.toml")  # the install stamp's prerequisite
    for args in (["init", "-q"], ["config", "user.email", "t@t"], ["config", "user.name", "t"],
                 ["add", "Makefile"], ["commit", "-q", "-m", "start"]):
        subprocess.run(["git", *args], cwd=repo, check=True, capture_output=True)
    rc, calls, r = _make(tmp_path, "campaign-part-b", cwd=repo, out=repo / "results" / "c", SLEEP="12",
                         CAMPAIGN_COMMIT="1", CAMPAIGN_COMMIT_EVERY="5")
    assert rc == 0, r.stdout + r.stderr
    assert _kinds(calls)[:2] == ["estimate", "run"] and _kinds(calls).count("db pack") >= 2  # during and after
    log = subprocess.run(["git", "log", "--format=%s", "--name-status"], cwd=repo, capture_output=True, text=True,
                         check=True).stdout
    commits = [line for line in log.splitlines() if line.startswith("campaign: part b")]
    assert len(commits) >= 2 and "1 new shard(s)" in commits[-1]
    changed = [line.split("\t") for line in log.splitlines() if "\t" in line]
    assert changed and all(status == "A" for status, _ in changed)  # only files added: nothing rewritten
    assert {Path(p).name for _, p in changed} >= {"CAMPAIGN", "s0.jsonl.xz", "s1.jsonl.xz"}


def test_make_n_campaign_is_the_planned_campaign():
    r = subprocess.run(["make", "-n", "campaign"], check=False, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    text = r.stdout
    assert text.index("part a:") < text.index("part b:") and "part c" not in text  # c is optional
    assert "--out results/campaign-100k --campaign" in text
    assert "--calibration-db sqlite:///results/campaign/overbench.db" in text
    assert "git commit" in text and 'if [ "0" = 1 ]' in text  # committing only with CAMPAIGN_COMMIT=1
    estimate = subprocess.run(["make", "-n", "campaign-estimate"], check=False, cwd=ROOT, capture_output=True,
                              text=True, timeout=60).stdout
    assert estimate.count("--estimate") == 3 and "mmddpg-8-min,steve,tqc" in estimate
