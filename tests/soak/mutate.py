"""Mutation testing of the learner core (not a test: pytest collects only ``test_*.py``).

    nice -n 19 .venv/bin/python tests/soak/mutate.py [--only NAME[,NAME]] [--list] [--jobs 1]

One snapshot of the working tree (tracked and untracked files git does not ignore; not ``.git``, ``.venv``
or ``results/``) is copied to ``<root>/snapshot``. The unmutated snapshot runs the test selection once and
must pass. Then, one mutation at a time, the snapshot is copied to ``<root>/<name>``, one line of one
``algorithms/`` file is changed (the row's original text must occur exactly once, else the row is stale
and the script stops), and the selection runs there with this Python and ``PYTHONPATH`` = that copy
(the package is imported before pytest starts and must come from the copy, not from an editable install).

A mutation is *caught* when a test fails (or the run times out), *survived* when every test passes. One
that breaks ``import algorithms.*`` is caught but flagged *trivial*. Output: a Markdown table (name,
file, result, first failing test) on stdout and in ``<root>/report.md``, then the counts.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

# The learner-core tests, fastest first (``-x`` stops at the first failure). Left out: test_learning.py
# (Pendulum learning runs, many minutes), test_determinism.py but its checkpoint round trip, and the two
# REDQ smoke runs (~30 s each: the REDQ rules have hand-computed tests in test_ensembles.py).
TESTS = ["tests/test_buffer.py", "tests/test_fastpath.py", "tests/test_fastpath_ensembles.py",
         "tests/test_ensembles.py", "tests/test_learners.py", "tests/test_expansion.py",
         "tests/test_steve_reference.py", "tests/test_gaussian_head.py",
         "tests/test_determinism.py::test_checkpoint_round_trip"]
DESELECT = ["tests/test_learners.py::test_smoke_pendulum[redq]", "tests/test_learners.py::test_smoke_pendulum[redq-5-avg]"]
IMPORTS = [f"algorithms.{m}" for m in ("buffer", "backups", "fastmlp", "optim", "quantiles", "networks", "policies",
                                        "learner", "model", "expansion", "trainer")]

# (name, file under algorithms/, original text (must occur exactly once), replacement)
MUTATIONS = [
    # buffer.py: k-step windows, termination vs truncation, wrap-around
    ("buf-discount-not-zeroed", "buffer.py", "discount = np.where(term_last, 0.0, gpow[steps])",
     "discount = gpow[steps]"),
    ("buf-discount-on-truncation", "buffer.py", "discount = np.where(term_last, 0.0, gpow[steps])",
     "discount = np.where(self.truncated[last], 0.0, gpow[steps])"),
    ("buf-gamma-exponent-k-1", "buffer.py", "discount = np.where(term_last, 0.0, gpow[steps])",
     "discount = np.where(term_last, 0.0, gpow[steps - 1])"),
    ("buf-returns-gamma-shift", "buffer.py", "self.reward[rows] * gpow[:n]", "self.reward[rows] * gpow[1:n + 1]"),
    ("buf-window-crosses-truncation", "buffer.py", "            stop |= self.truncated[rows]", "            pass"),
    ("buf-stop-before-terminal", "buffer.py", "stop.argmax(axis=1) + 1, n)", "stop.argmax(axis=1), n)"),
    ("buf-window-past-newest", "buffer.py", "size - t)  # [B], >= 1", "size - t + 1)  # [B], >= 1"),
    ("buf-truncated-bootstraps-reset-obs", "buffer.py", "ended_last = term_last | self.truncated[last]",
     "ended_last = term_last"),
    ("buf-1step-term-trunc-swapped", "buffer.py", "        term = self.terminated[rows]",
     "        term = self.truncated[rows]"),
    ("buf-wraparound-mod-capacity", "buffer.py", "self.pos = (r + 1) % self._R", "self.pos = (r + 1) % self.capacity"),
    ("buf-evict-off-by-one", "buffer.py", "if self.size == self.capacity:", "if self.size > self.capacity:"),
    ("buf-reward-scaled", "buffer.py", "reward = np.asarray(reward, dtype=np.float32).reshape(())",
     "reward = np.asarray(reward, dtype=np.float32).reshape(()) * 0.5"),
    # backups.py: which ks, how they mix, how states pair with their k
    ("bk-avg1-includes-k1", "backups.py", "return tuple(range(2, self.n + 1))", "return tuple(range(1, self.n + 1))"),
    ("bk-mixture-drops-k-n", "backups.py", "return tuple(range(1, self.n + 1))", "return tuple(range(1, self.n))"),
    ("bk-min-mixture-is-max", "backups.py", "return q_hat_BK.min(dim=1).values", "return q_hat_BK.max(dim=1).values"),
    ("bk-column-off-by-one", "backups.py", "first = ks[0] - 1", "first = max(ks[0] - 2, 0)"),
    ("bk-states-paired-transposed", "backups.py", "discount_BK, v.reshape(B, K))", "discount_BK, v.reshape(K, B).T)"),
    # learner.py: critic step, policy delay, REDQ subset, target sync
    ("ln-critic-gradient-sign", "learner.py", "diff_CB = q_CB - target_B", "diff_CB = target_B - q_CB"),
    ("ln-policy-delay-ignored", "learner.py", "actor_updated = (self.updates + 1) % self.cfg.policy_delay == 0",
     "actor_updated = True"),
    ("ln-redq-subset-size+1", "learner.py", "[: self.cfg.target_subset].tolist()",
     "[: self.cfg.target_subset + 1].tolist()"),
    ("ln-polyak-tau-swapped", "learner.py", "polyak(*self._sync, self.cfg.tau)", "polyak(*self._sync, 1 - self.cfg.tau)"),
    # networks.py: target reductions, actor ascent, σ bounds, polyak
    ("nw-log-std-bounds-swapped", "networks.py", "LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0",
     "LOG_STD_MIN, LOG_STD_MAX = 2.0, -20.0"),
    ("nw-clipped-double-q-max", "networks.py", "return q_CB[0] if len(q_CB) == 1 else q_CB.amin(dim=0)",
     "return q_CB[0] if len(q_CB) == 1 else q_CB.amax(dim=0)"),
    ("nw-redq-subset-mean", "networks.py", "return self.target(obs_BO, act_BA, members).amin(dim=0)",
     "return self.target(obs_BO, act_BA, members).mean(dim=0)"),
    ("nw-tqc-drop-per-critic-only", "networks.py", "pooled.shape[1] - self.drop * self.count]",
     "pooled.shape[1] - self.drop]"),
    ("nw-tqc-drops-smallest", "networks.py", ".reshape(z.shape[1], -1).sort(dim=1).values",
     ".reshape(z.shape[1], -1).sort(dim=1, descending=True).values"),
    ("nw-target-is-online-critic", "networks.py", "y = self.targets.run(torch.cat([obs_BO, act_BA], dim=-1), members=members)[0]",
     "y = self.nets.run(torch.cat([obs_BO, act_BA], dim=-1), members=members)[0]"),
    ("nw-actor-gradient-sign", "networks.py", "g = torch.full_like(y, -1.0 / (B * y.shape[-1]))",
     "g = torch.full_like(y, 1.0 / (B * y.shape[-1]))"),
    ("nw-sac-actor-ascends-max", "networks.py", "v_B, which_B = q_CB.min(dim=0)", "v_B, which_B = q_CB.max(dim=0)"),
    ("nw-polyak-direction-swapped", "networks.py", "torch._foreach_lerp_(target_params, params, tau)",
     "torch._foreach_lerp_(params, target_params, tau)"),
    # policies.py: TD3 target action, SAC entropy terms, exploration
    ("po-td3-noise-unclipped", "policies.py", "eps = (torch.randn_like(action_BA) * noise).clamp(-clip, clip)",
     "eps = torch.randn_like(action_BA) * noise"),
    ("po-td3-target-action-unclamped", "policies.py", "return (action_BA + eps).clamp(-1.0, 1.0)",
     "return action_BA + eps"),
    ("po-target-uses-online-actor", "policies.py", "a = self.actor_target.run(next_obs_MO)[0]",
     "a = self.actor.run(next_obs_MO)[0]"),
    ("po-sac-soft-value-sign", "policies.py", "return v - (self.alpha * logp if", "return v + (self.alpha * logp if"),
    ("po-sac-actor-entropy-sign", "policies.py", "torch.full_like(logp_B, 1.0 / B) * alpha",
     "torch.full_like(logp_B, -1.0 / B) * alpha"),
    ("po-alpha-no-target-entropy", "policies.py", "self.alpha_opt.step([-(logp_B + self.target_entropy).mean()])",
     "self.alpha_opt.step([-(logp_B).mean()])"),
    ("po-alpha-gradient-sign", "policies.py", "self.alpha_opt.step([-(logp_B + self.target_entropy).mean()])",
     "self.alpha_opt.step([(logp_B + self.target_entropy).mean()])"),
    ("po-alpha-is-log-alpha", "policies.py", "return self.log_alpha.detach().exp()", "return self.log_alpha.detach()"),
    ("po-explore-no-noise", "policies.py", "a += (self.cfg.act_noise * rng.standard_normal(a.shape))",
     "a += (0.0 * rng.standard_normal(a.shape))"),
    ("po-explore-unclipped", "policies.py", "return np.clip(a, -1.0, 1.0, out=a)", "return a"),
    # fastmlp.py: hand-written backward, SAC's log-prob
    ("fm-tanh-backward", "fastmlp.py", "g = g - g * y * y", "g = g - g * y"),
    ("fm-logp-correction-sign", "fastmlp.py", "- (math.log(2.0) - u - torch.nn.functional.softplus(-2 * u))",
     "+ (math.log(2.0) - u - torch.nn.functional.softplus(-2 * u))"),
    ("fm-logp-grad-through-u-sign", "fastmlp.py", "g_u = g_a * (1 - a * a) + 2 * a * g_logp",
     "g_u = g_a * (1 - a * a) - 2 * a * g_logp"),
    ("fm-log-std-grad-sign", "fastmlp.py", "g_log_std = (g_u * std * eps - g_logp) * inside",
     "g_log_std = (g_u * std * eps + g_logp) * inside"),
    # optim.py: Adam
    ("op-adam-betas-swapped", "optim.py", "beta1=self.betas[0]", "beta1=self.betas[1]"),
    ("op-adam-step-counted-twice", "optim.py", "self._step.add_(1.0)", "self._step.add_(2.0)"),
    ("op-adam-resume-loses-step", "optim.py", "self._step.fill_(float(d[\"step\"]))", "self._step.fill_(0.0)"),
    # quantiles.py: TQC's loss
    ("qt-tau-levels-q-over-Q", "quantiles.py", "tau = ((torch.arange(Q, dtype=torch.float64) + 0.5) / Q)",
     "tau = ((torch.arange(Q, dtype=torch.float64)) / Q)"),
    ("qt-tau-wrong-critic-layout", "quantiles.py", "/ Q).repeat(C)", "/ Q).repeat_interleave(C)"),
    ("qt-huber-kappa", "quantiles.py", "kappa: float = 1.0) -> torch.Tensor:", "kappa: float = 0.5) -> torch.Tensor:"),
    # expansion.py: MVE / STEVE targets (the last three: the review's survivors)
    ("ex-real-termination-ignored", "expansion.py", "alive1 = to_tensor(batch.discount[:, 0]) / gamma",
     "alive1 = torch.ones_like(to_tensor(batch.discount[:, 0]))"),
    ("ex-bootstrap-gamma-exponent", "expansion.py", "boot = (gamma * disc)[:, None, None, None] * alive_KRDB",
     "boot = disc[:, None, None, None] * alive_KRDB"),
    ("ex-continuation-off-by-one", "expansion.py", "* alive_KRDB[:-1] * rewards_HRDB", "* alive_KRDB[1:] * rewards_HRDB"),
    ("ex-continuation-sign", "expansion.py", "cont.append(torch.sigmoid(-c_))", "cont.append(torch.sigmoid(c_))"),
    ("ex-mve-last-is-first", "expansion.py", "means_BK[:, -1] if self.cfg.mve_target", "means_BK[:, 0] if self.cfg.mve_target"),
    ("ex-steve-normalise-wrong-axis", "expansion.py", "w = w / w.sum(0)", "w = w / w.sum(1, keepdim=True)"),
    ("ex-steve-reward-pairing-transposed", "expansion.py",
     "r_, c_ = r.reshape(M, M, B), logit.reshape(M, M, B)",
     "r_, c_ = r.reshape(M, M, B).transpose(0, 1), logit.reshape(M, M, B).transpose(0, 1)"),
    ("ex-steve-weights-1/std", "expansion.py", "w = 1.0 / (var + eps)", "w = 1.0 / (var.sqrt() + eps)"),
    # model.py: the dynamics ensemble
    ("md-predicts-absolute-state", "model.py", "next_obs = obs + self.delta_norm.denormalize(out[..., :O])",
     "next_obs = self.delta_norm.denormalize(out[..., :O])"),
    ("md-running-var-no-cross-term", "model.py", "self.m2 += m2 + delta.square() * self.count * n / total",
     "self.m2 += m2"),
    ("md-termination-label-inverted", "model.py", "            1.0 - t(w.discount[:, 0]))",
     "            t(w.discount[:, 0]))"),
    # trainer.py: the loop
    ("tr-term-trunc-swapped", "trainer.py",
     "self.buffer.add(self.obs, action, float(reward), next_obs, bool(terminated), bool(truncated))",
     "self.buffer.add(self.obs, action, float(reward), next_obs, bool(truncated), bool(terminated))"),
    ("tr-update-every-ignored", "trainer.py", "self.update_block(round(cfg.update_every * cfg.updates_per_step))",
     "self.update_block(round(cfg.updates_per_step))"),
    ("tr-same-batch-every-update", "trainer.py", "block_rows(block, i * B, (i + 1) * B)", "block_rows(block, 0, B)"),
    ("tr-action-scale-halving-lost", "trainer.py", "+ 1.0) * 0.5 * (self.high - self.low)",
     "+ 1.0) * (self.high - self.low)"),
]


def snapshot(dest: Path) -> list[str]:
    """Copy the working tree's tracked + untracked (not ignored) files, but results/, to ``dest``."""
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=REPO, check=True,
                           capture_output=True).stdout.decode().split("\0")
    kept = [f for f in files if f and not f.startswith(("results/", ".venv/", ".git/")) and (REPO / f).is_file()]
    if dest.exists():
        shutil.rmtree(dest)
    for f in kept:
        (dest / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / f, dest / f)
    return kept


def apply(tree: Path, file: str, old: str, new: str) -> None:
    path = tree / "algorithms" / file
    text = path.read_text()
    count = text.count(old)
    if count != 1:
        raise SystemExit(f"stale mutation row: {old!r} occurs {count} times in algorithms/{file} (must be once)")
    path.write_text(text.replace(old, new))


def run_tests(tree: Path, tests: list[str], timeout: float, show: bool = False) -> tuple[str, str, float, str]:
    """(result 'pass' | 'fail' | 'import' | 'timeout', first failing test, seconds, output) of the selection;
    ``show``: print where the package was imported from."""
    env = {**os.environ, "PYTHONPATH": str(tree), "PYTHONDONTWRITEBYTECODE": "1"}
    t0 = time.perf_counter()
    code = (f"import importlib\nfor m in {IMPORTS!r}: importlib.import_module(m)\n"
            "import algorithms; print(algorithms.__file__)")
    probe = subprocess.run([sys.executable, "-c", code], cwd=tree, env=env, capture_output=True, text=True, check=False)
    if probe.returncode != 0:
        return "import", probe.stderr.strip().splitlines()[-1], time.perf_counter() - t0, probe.stderr
    where = Path(probe.stdout.strip()).resolve()
    if tree.resolve() not in where.parents:
        raise SystemExit(f"algorithms imported from {where}, not from the copy {tree}: PYTHONPATH is not honoured")
    if show:
        print(f"  algorithms imported from {where}", file=sys.stderr, flush=True)
    args = [*tests, "-x", "-q", "-p", "no:xdist", "-p", "no:cacheprovider", *[f"--deselect={d}" for d in DESELECT]]
    driver = ("import sys, algorithms, pytest\n"
              f"assert algorithms.__file__.startswith({str(tree.resolve())!r}), algorithms.__file__\n"
              f"sys.exit(pytest.main({args!r}))")
    try:
        proc = subprocess.run([sys.executable, "-c", driver], cwd=tree, env=env, capture_output=True, text=True,
                              timeout=timeout, check=False)
    except subprocess.TimeoutExpired as e:
        return "timeout", f"(over {timeout:.0f} s)", time.perf_counter() - t0, str(e.stdout or "")
    out = proc.stdout + proc.stderr
    seconds = time.perf_counter() - t0
    if proc.returncode == 0:
        return "pass", "", seconds, out
    first = re.search(r"^(?:FAILED|ERROR) (\S+)", out, re.MULTILINE)
    return "fail", first.group(1) if first else f"(pytest exit {proc.returncode})", seconds, out


def one(root: Path, row: tuple, tests: list[str], timeout: float, keep: bool) -> dict:
    name, file, old, new = row
    tree = root / re.sub(r"[^A-Za-z0-9_.+-]", "_", name)
    if tree.exists():
        shutil.rmtree(tree)
    shutil.copytree(root / "snapshot", tree)
    apply(tree, file, old, new)
    result, first, seconds, out = run_tests(tree, tests, timeout)
    (root / "logs").mkdir(exist_ok=True)
    (root / "logs" / f"{tree.name}.log").write_text(out)
    if not keep:
        shutil.rmtree(tree)
    verdict = {"pass": "survived", "fail": "caught", "timeout": "caught", "import": "caught (trivial)"}[result]
    print(f"  {name}: {verdict} in {seconds:.0f} s {first}", file=sys.stderr, flush=True)
    return {"name": name, "file": file, "verdict": verdict, "first": first, "seconds": seconds}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", help="comma-separated mutation names (default: all)")
    p.add_argument("--list", action="store_true", help="print the table and whether each row applies, then exit")
    p.add_argument("--jobs", type=int, default=1, help="mutations run at once (default 1)")
    p.add_argument("--root", default="/tmp/mutate", help="scratch folder (default /tmp/mutate)")
    p.add_argument("--timeout", type=float, default=900, help="seconds per test run before it counts as caught")
    p.add_argument("--keep", action="store_true", help="keep each mutated copy")
    a = p.parse_args(argv)
    names = [m[0] for m in MUTATIONS]
    assert len(set(names)) == len(names), "duplicate mutation names"
    rows = MUTATIONS
    if a.only:
        wanted = a.only.split(",")
        unknown = [w for w in wanted if w not in names]
        if unknown:
            print(f"mutate: unknown mutation {', '.join(unknown)} (valid: --list)", file=sys.stderr)
            return 2
        rows = [m for m in MUTATIONS if m[0] in wanted]
    if a.jobs < 1:
        print("mutate: --jobs must be >= 1", file=sys.stderr)
        return 2
    if a.list:
        for name, file, old, _ in rows:
            count = (REPO / "algorithms" / file).read_text().count(old)
            print(f"{name:38s} {file:13s} {'ok' if count == 1 else f'STALE ({count} occurrences)'}")
        return 0
    root = Path(a.root)
    root.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    kept = snapshot(root / "snapshot")
    tests = [t for t in TESTS if (root / "snapshot" / t.split("::")[0]).is_file()]
    for name, file, old, _ in rows:  # every row must apply before anything runs
        count = (root / "snapshot" / "algorithms" / file).read_text().count(old)
        if count != 1:
            print(f"mutate: stale row {name}: its original text occurs {count} times in algorithms/{file}",
                  file=sys.stderr)
            return 1
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True,
                          check=True).stdout.strip()
    print(f"snapshot of {REPO} at {head} (+ uncommitted changes): {len(kept)} files; tests: {' '.join(tests)}",
          file=sys.stderr, flush=True)
    result, first, seconds, out = run_tests(root / "snapshot", tests, a.timeout, show=True)
    (root / "logs").mkdir(exist_ok=True)
    (root / "logs" / "baseline.log").write_text(out)
    print(f"  baseline (unmutated): {result} in {seconds:.0f} s {first}", file=sys.stderr, flush=True)
    if result != "pass":
        print(f"mutate: the unmutated copy fails ({first}); see {root / 'logs' / 'baseline.log'}", file=sys.stderr)
        return 1
    with concurrent.futures.ThreadPoolExecutor(a.jobs) as pool:
        results = list(pool.map(lambda r: one(root, r, tests, a.timeout, a.keep), rows))
    caught = sum(r["verdict"].startswith("caught") for r in results)
    trivial = sum(r["verdict"] == "caught (trivial)" for r in results)
    lines = ["| mutation | file | result | first failing test |", "|---|---|---|---|"]
    lines += [f"| {r['name']} | algorithms/{r['file']} | {r['verdict']} | {r['first'] or '—'} |" for r in results]
    summary = (f"{len(results)} mutations: {caught} caught ({trivial} trivial), {len(results) - caught} survived; "
               f"baseline {seconds:.0f} s, total {time.perf_counter() - t0:.0f} s (snapshot at {head} + uncommitted "
               f"changes; tests: {' '.join(tests)})")
    lines += ["", summary]
    report = "\n".join(lines) + "\n"
    (root / "report.md").write_text(report)
    print(report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
