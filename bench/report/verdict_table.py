"""The report's verdict table: one row per claim of the paper, each judged only where it is testable.

Every statement is computed by :mod:`bench.report.claims` (its estimators and the verdict rule of
:mod:`bench.report.verdicts`), on the inputs cut to the tasks where the claim is testable: the tasks where every
learner it names has learned (:mod:`bench.report.learned`). The verdict of a claim is one of :data:`WORDS`:

* *confirmed* / *contradicted*: the 95 % CI lies wholly on the paper's side / wholly on the other side of the
  claim's value (the rule's "not confirmed": the data say the opposite);
* *inconclusive*: neither (or 3 or fewer runs per task);
* *not testable here*: no task where the learners it names have learned, or no runs of them; and the exact
  Table II counts, which hold by construction (they count what the code does; they are not a measurement).

A claim about several learners (the backups "within each algorithm") has one :class:`Part` per learner; a part
that is not testable is left out of the verdict and named. Claims 3–6 are the paper's headline comparisons of
MMDDPG(8-avg); the other multi-step learners' comparisons are secondary parts, shown beside them, not judged.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import pandas as pd

from bench.report import claims
from bench.report.claims import _is_multistep
from bench.report.learned import Learned, testable
from bench.report.report_tables import ordered
from bench.report.verdicts import (
    CONFIRMED,
    INCONCLUSIVE,
    NO_DATA,
    NOT_CONFIRMED,
    Finding,
    Row,
    check,
    combine,
    poi_ci,
)

WORDS = ("confirmed", "contradicted", "inconclusive", "not testable here")
CONFIRMED_W, CONTRADICTED, INCONCLUSIVE_W, NOT_TESTABLE = WORDS
_WORD = {CONFIRMED: CONFIRMED_W, NOT_CONFIRMED: CONTRADICTED, INCONCLUSIVE: INCONCLUSIVE_W, NO_DATA: NOT_TESTABLE}
HEADLINE = "mmddpg-8-avg"


def word(verdict: str) -> str:
    """The report's word for a verdict of :mod:`bench.report.verdicts`."""
    return _WORD[verdict]


@dataclass
class Part:
    """One subject of a claim (a learner, or a learner against another) on the tasks where it is testable."""

    subject: str
    rows: list[Row]
    """The checked statements, pooled over the tested tasks; the first is the one the table prints."""
    tasks: list[str]
    untested: dict[str, str]
    """task -> why the claim is not testable there."""
    per_task: dict[str, Row] = field(default_factory=dict)
    """tested task -> the printed statement on that task alone."""
    primary: bool = True

    @property
    def effect(self) -> Row | None:
        return self.rows[0] if self.rows else None

    @property
    def word(self) -> str:
        return word(combine([r.verdict for r in self.rows])) if self.tasks and self.rows else NOT_TESTABLE


@dataclass
class Verdict:
    """One claim: its parts, its verdict word and what the table says beside it."""

    key: str
    claim: str
    source: str
    measure: str
    figure: str
    parts: list[Part]
    learning: bool = True
    """The learned condition applies (not to compute claims)."""
    by_construction: bool = False

    @property
    def judged(self) -> list[Row]:
        return [r for p in self.parts if p.primary and p.word != NOT_TESTABLE for r in p.rows]

    @property
    def word(self) -> str:
        rows = self.judged
        if self.by_construction:
            return CONTRADICTED if any(r.verdict == NOT_CONFIRMED for r in rows) else NOT_TESTABLE
        return word(combine([r.verdict for r in rows])) if rows else NOT_TESTABLE

    @property
    def borderline(self) -> bool:
        """Whether another bootstrap seed changes the verdict (:class:`~bench.report.verdicts.Finding`'s check)."""
        if self.by_construction or not self.judged:
            return False
        f = Finding(0, self.claim, self.judged, combine([r.verdict for r in self.judged]))
        return f.verdict_text != f.verdict

    @property
    def note(self) -> str:
        if self.by_construction and self.word == NOT_TESTABLE and self.judged:
            return "holds by construction"
        return ""


@dataclass
class Inputs:
    """What every claim reads: the scored runs' metrics, final returns and run stats, and who learned where."""

    frame: pd.DataFrame
    finals: pd.DataFrame
    run_stats: pd.DataFrame
    algos: list[str]
    cells: dict[tuple[str, str], Learned]
    tasks: list[str]

    def on(self, tasks: list[str]) -> Inputs:
        def cut(df: pd.DataFrame) -> pd.DataFrame:
            return df[df["env"].isin(tasks)] if len(df) and "env" in df else df

        return Inputs(cut(self.frame), cut(self.finals), cut(self.run_stats), self.algos, self.cells, tasks)


Compute = Callable[[Inputs], list[Row]]


def part(inp: Inputs, subject: str, algos: list[str], compute: Compute, primary: bool = True,
         learning: bool = True) -> Part:
    """``compute`` (inputs -> statements) pooled over the tasks where ``algos`` have learned, and per task."""
    have = [t for t in inp.tasks if all((t, a) in inp.cells for a in algos)]
    if learning:
        ok, why = testable(inp.cells, algos, inp.tasks)
    else:
        ok, why = have, {t: "no runs of " + ", ".join(a for a in algos if (t, a) not in inp.cells)
                         for t in inp.tasks if t not in have}
    rows = compute(inp.on(ok) if learning else inp) if ok else []  # compute claims pool runs over tasks
    p = Part(subject, rows, ok, why, primary=primary)
    if rows and learning:
        for t in ok:
            alone = compute(inp.on([t]))
            if alone:
                p.per_task[t] = alone[0]
    return p


def _picked(fn: Callable[[Inputs], Finding], keep: Callable[[Row], bool]) -> Compute:
    return lambda inp: [r for r in fn(inp).rows if keep(r)]


def _within(inp: Inputs) -> list[str]:
    return ordered(a for a in inp.algos if a == "ddpg" or _is_multistep(a))


def _returns_against(x: str, y: str) -> Compute:
    return lambda inp: [check(f"P({x} > {y}) on final return", poi_ci(inp.finals, x, y, "final"), 0.5, ">")]


def build(inp: Inputs, table2: Callable[[str], tuple[int, int] | None]) -> list[Verdict]:
    """The verdict table's claims, in the paper's order."""
    a = inp.algos
    multi = [x for x in _within(inp) if _is_multistep(x)]
    others = [x for x in multi if x != HEADLINE]
    out = []
    found: dict[tuple, Finding] = {}

    def once(key: tuple, fn: Callable[[Inputs], Finding]) -> Callable[[Inputs], Finding]:
        """``fn`` computed once per key and task set (claims 1 and 2, 3 and 4, 7 and 8 share their findings)."""
        def call(i: Inputs) -> Finding:
            if (*key, *i.tasks) not in found:
                found[(*key, *i.tasks)] = fn(i)
            return found[(*key, *i.tasks)]

        return call

    def gaps(keep):
        return lambda L: _picked(once(("gaps", L), lambda i: claims.claim_backup_gaps(i.frame, [L])), keep)

    not_grow, grow = gaps(lambda r: "decrease with k" not in r.what), gaps(lambda r: "decrease with k" in r.what)
    out.append(Verdict("1", "Multi-step backups are smaller than the 1-step backup",
                       "Sec. V-A, Fig. 2, observation (1)", "Q̂⁽¹⁾ − Q̂⁽ᵏ⁾ > 0 for every logged k (shown: k = 2), mean over training",
                       "claim_backup_gaps", [part(inp, L, [L], not_grow(L)) for L in _within(inp)]))
    out.append(Verdict("2", "The larger the step k, the smaller the backup", "Sec. V-A, Fig. 2, observation (2)",
                       "gap at the largest k − gap at k = 2 > 0", "claim_backup_gaps",
                       [part(inp, L, [L], grow(L)) for L in _within(inp)]))

    def q_bias(L, what):
        return _picked(once(("q", L), lambda i: claims.claim_q_and_bias(i.frame, ["ddpg", L])),
                       lambda r: what in r.what)

    for key, what, claim, measure, fig in (
            ("3", "average Q", "MMDDPG(8-avg) overestimates less than DDPG: a lower average Q",
             "P(DDPG > MMDDPG(8-avg)) on the average Q over training > 0.5", "curves_q"),
            ("4", "bias Q − G", ("MMDDPG(8-avg) overestimates less than DDPG: a smaller bias Q − G against "
                                 "Monte-Carlo returns"),
             "P(DDPG > MMDDPG(8-avg)) on Q − G over training > 0.5", "curves_bias")):
        parts = [part(inp, f"ddpg vs {L}", ["ddpg", L], q_bias(L, what), primary=L == HEADLINE)
                 for L in [HEADLINE, *others] if L in a and "ddpg" in a]
        out.append(Verdict(key, claim, "Abstract; Sec. V-A, Fig. 1", measure, fig, parts))
    beats = [part(inp, f"{L} vs ddpg", [L, "ddpg"], _returns_against(L, "ddpg"), primary=L == HEADLINE)
             for L in [HEADLINE, *others] if L in a and "ddpg" in a]
    out.append(Verdict("5", "MMDDPG(8-avg) beats DDPG in return", "Sec. V-B, Fig. 3, Table I",
                       "P(MMDDPG(8-avg) > DDPG) on final return > 0.5", "curves_return", beats))
    td3 = [part(inp, f"{HEADLINE} vs td3", [HEADLINE, "td3"], _picked(
        lambda i: claims.claim_returns(i.finals, [HEADLINE, "td3"]), lambda r: "> td3" in r.what))] \
        if HEADLINE in a and "td3" in a else []
    out.append(Verdict("6", "MMDDPG(8-avg) is comparable to TD3 in return", "Sec. V-B, Table I",
                       "P(MMDDPG(8-avg) > TD3) on final return: CI not below 0.5, lower end ≥ 0.3",
                       "curves_return", td3))

    def expansion(L, what):
        return _picked(once(("expansion", L), lambda i: claims.claim_expansion(i.frame, [L])),
                       lambda r: what in r.what)

    out.append(Verdict("7", "Offline multi-step expansion underestimates the online expansion early in training",
                       "Sec. VI, Fig. 4", "online − offline k-step expansion at the learner's largest k, first "
                       "third of training > 0", "claim_expansion",
                       [part(inp, L, [L], expansion(L, "online − offline")) for L in multi]))
    out.append(Verdict("8", "… and that gap shrinks as training goes on", "Sec. VI, Fig. 4",
                       "gap in the first third − gap in the last third > 0", "claim_expansion",
                       [part(inp, L, [L], expansion(L, "(shrinks)")) for L in multi]))
    counted = [x for x in a if table2(x) is not None]
    exact = _picked(lambda i: claims.claim_compute(i.run_stats, counted, table2), lambda r: r.direction == "=")
    out.append(Verdict("9", "Forward and backward passes per critic update as in Table II", "Sec. VI, Table II",
                       "FP/BP per critic update counted in every run = Table II", "claim_compute",
                       [part(inp, ", ".join(counted), counted, exact, learning=False)] if counted else [],
                       learning=False, by_construction=True))

    def timing(L):
        return _picked(lambda i: claims.claim_compute(i.run_stats, [L, "td3"], table2),
                       lambda r: "ms per" in r.what)

    timed = [L for L in multi if "td3" in a and timing(L)(inp)]
    out.append(Verdict("10", "MDDPG(n) takes less time per update than TD3, MMDDPG(n ≥ 4) more", "Sec. VI",
                       "mean ms per update − TD3's (wall clock on the machine that ran the run)", "claim_compute",
                       [part(inp, f"{L} vs td3", [L, "td3"], timing(L), learning=False) for L in timed],
                       learning=False))

    def no_benefit(x, y):
        return _picked(lambda i: claims.claim_others(i.frame, i.finals, i.run_stats, [x, y]), lambda r: True)

    pairs = [(x, y) for x in ("mve", "steve") for y in (HEADLINE, "td3") if x in a and y in a]
    out.append(Verdict("11", "MVE and STEVE give no significant benefit over MMDDPG(8-avg) and TD3",
                       "Sec. VI, Table I", "P(MVE or STEVE > it) on final return: CI not above 0.5, upper end ≤ 0.7",
                       "claim_model_expansion",
                       [part(inp, f"{x} vs {y}", [x, y], no_benefit(x, y)) for x, y in pairs]))
    return out
