"""The documentation: generated pages and blocks are current, the README is a front page, and user-facing text
keeps the wording rules of :mod:`bench.cli.docs.prose` (no process words, no hand-typed measurements).

When a generated page or block is stale: ``make docs-generate`` (``python -m bench.cli.docs``).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import tomllib

from bench.cli import docs
from bench.cli.docs import numbers, prose

ROOT = Path(__file__).resolve().parent.parent
REGENERATE = "stale: regenerate with `make docs-generate` (python -m bench.cli.docs)"


# ------------------------------------------------------------------------------ generated pages and blocks


def test_generated_pages_and_blocks_are_current(tmp_path):
    assert docs.main(["--out", str(tmp_path)]) == 0
    rendered = docs.render(ROOT)
    assert set(docs.PAGES) <= set(rendered)
    stale = [rel for rel, text in rendered.items() if (ROOT / rel).read_text() != text]
    for rel in rendered:  # what --out wrote is what render gives (a file already current is not rewritten)
        if (tmp_path / rel).is_file():
            assert (tmp_path / rel).read_text() == rendered[rel]
    assert stale == [], f"{stale}: {REGENERATE}"


def test_the_readme_teaser_is_what_the_generator_makes_from_the_committed_results():
    readme = (ROOT / "README.md").read_text()
    m = re.search(r"<!-- generated:teaser -->\n(.*?)<!-- end:teaser -->", readme, re.DOTALL)
    assert m, "README.md has no <!-- generated:teaser --> block"
    assert m.group(1).strip() == numbers.teaser(ROOT, "README.md").strip(), REGENERATE


def test_fill_rewrites_only_the_marked_blocks():
    text = "# T\n\nhand 1\n<!-- generated:perf -->\nold\n<!-- end:perf -->\nhand 2\n"
    out = docs.fill(text, ROOT, "docs/explanation/performance.md")
    assert out.startswith("# T\n\nhand 1\n<!-- generated:perf -->\n\n") and out.endswith("<!-- end:perf -->\nhand 2\n")
    assert "old" not in out and "| case |" in out
    assert docs.fill(out, ROOT, "docs/explanation/performance.md") == out  # stable


@pytest.mark.parametrize("text, message", [
    ("<!-- generated:nosuch -->\n<!-- end:nosuch -->\n", "unknown generated block 'nosuch'"),
    ("<!-- generated:perf -->\nno end\n", "has no <!-- end:perf -->"),
])
def test_a_bad_marker_is_an_error(text, message):
    with pytest.raises(docs.StaleMarker, match=message):
        docs.fill(text, ROOT, "x.md")


def test_the_teaser_reads_a_campaign_and_says_so_when_there_is_none(tmp_path):
    assert "No committed campaign yet" in numbers.teaser(tmp_path, "README.md")
    camp = tmp_path / "results" / "campaign"
    (camp / "plots").mkdir(parents=True)
    (camp / "plots" / "aggregate_iqm.png").write_bytes(b"png")
    (camp / "leaderboard.md").write_text(
        "# board\n\n- Budget: 300 environment steps per run; 2 scored seed(s); tasks: A, B; algorithms: x, y, z\n\n"
        "## Aggregates across tasks\n\nwords\n\n| Algorithm | IQM |\n|---|---|\n| x | 0.5 |\n\n"
        "![Aggregate IQM](plots/aggregate_iqm.png)\n\n## Compute cost\n")
    (camp / "findings.md").write_text("# F\n\n## Summary\n\n| claim | verdict |\n|---|---|\n| (1) c | confirmed |\n\n## (1) c\n")
    out = numbers.teaser(tmp_path, "docs/index.md")
    assert "300 environment steps per run; 2 scored seed(s); 2 tasks; 3 algorithms" in out
    assert "| (1) c | confirmed |" in out and "| x | 0.5 |" in out
    assert "![Aggregate IQM](../results/campaign/plots/aggregate_iqm.png)" in out
    assert "[findings](../results/campaign/findings.md)" in out


def test_the_teaser_quotes_the_makefiles_campaign_once_it_has_a_report(tmp_path):
    for name in ("campaign", "campaign-new"):
        (tmp_path / "results" / name).mkdir(parents=True)
        (tmp_path / "results" / name / "findings.md").write_text(f"## Summary\n\n| claim | verdict |\n|---|---|\n| {name} | x |\n")
    (tmp_path / "Makefile").write_text("CAMPAIGN_OUT      ?= results/campaign-new\n")
    assert numbers.campaign(tmp_path) == "results/campaign-new"
    assert "| campaign-new | x |" in numbers.teaser(tmp_path, "README.md")
    (tmp_path / "results" / "campaign-new" / "findings.md").unlink()  # not reported yet: the older one
    assert numbers.campaign(tmp_path) == "results/campaign"


def test_the_make_run_excerpt_keeps_the_first_line_the_summary_and_the_first_table(tmp_path):
    assert "is missing" in numbers.make_run(tmp_path, "README.md")
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "make-run.txt").write_text(
        "2 run(s): 2 to run\nestimate: x\n    done a__s0\n    done b__s0\n    done c__s0\nfinished: 3 done\n"
        "Maximum average return\n┏━┓\n┃ T ┃\n└─┘\nFinal return\n┏━┓\nleaderboard: r/leaderboard.md\n")
    assert numbers.make_run(tmp_path, "README.md").splitlines() == [
        "```text", "$ make run", "2 run(s): 2 to run", "...", "    done b__s0", "    done c__s0", "finished: 3 done",
        "Maximum average return", "┏━┓", "┃ T ┃", "└─┘", "...", "leaderboard: r/leaderboard.md", "```"]


def test_the_cli_page_lists_every_command_and_hides_what_the_parser_hides():
    from bench.cli.parser import build_parser

    page = (ROOT / "docs/reference/cli.md").read_text()
    for name, _, sub in docs.reference.subcommands(build_parser()):
        assert f"## bench {name}\n" in page
        for action in sub._actions:
            if action.option_strings and action.help == "==SUPPRESS==":
                assert f"`{action.option_strings[0]}`" not in page
    assert "`--campaign`" not in page  # make campaign's own flag


# ------------------------------------------------------------------------------------------ the README


def _links(text: str) -> list[str]:
    return [t for t in re.findall(r"\]\(([^)\s]+)\)", prose_free_code(text)) if not re.match(r"^[a-z]+:", t)]


def prose_free_code(text: str) -> str:
    return re.sub(r"^```.*?^```", "", text, flags=re.MULTILINE | re.DOTALL)


def test_the_readme_is_a_front_page():
    text = (ROOT / "README.md").read_text()
    first = re.search(r"^```[^\n]*\n(.*?)^```", text, re.MULTILINE | re.DOTALL)
    assert first and "make run" in first.group(1) and "make test" in first.group(1)
    assert text.index("```") < text.index("\n## ")  # the two commands come first
    assert len(text.splitlines()) <= 200


def test_every_relative_link_of_the_readme_resolves():
    missing = [t for t in _links((ROOT / "README.md").read_text()) if not (ROOT / t.partition("#")[0]).exists()]
    assert missing == []


@pytest.mark.parametrize("target", ["docs/tutorial/first-benchmark.md", "docs/how-to/add-an-algorithm.md",
                                    "docs/how-to/run-on-a-cluster.md", "results/README.md"])
def test_a_newcomer_reaches_the_essentials_in_one_click_from_the_readme(target):
    assert target in _links((ROOT / "README.md").read_text())
    assert (ROOT / target).is_file()


def test_the_citation_file_names_the_package_version():
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert re.search(rf"^version: {re.escape(version)}$", (ROOT / "CITATION.cff").read_text(), re.MULTILINE)


# ------------------------------------------------------------------------------------ the wording rules


@pytest.mark.parametrize("text, rules", [
    ("This was fixed in issue 12.", {"issue number"}),
    ("See issue #7 and Issues 3.", {"issue number"}),
    ("A helper reviewed it.", {"helper"}),
    ("the helper function `parse` does it", set()),
    ("Over two sittings.", {"sitting"}),
    ("Before this stop, it ran.", {"this stop"}),
    ("In one session it ran.", {"session"}),
    ("A database `Session` commits it.", set()),
    ("We ran it; our results.", {"first person"}),
    ("I ran it.", {"first person"}),
    ("The paper's Table I, Type I errors, I/O.", set()),
    ("```bash\nwe run issue 12 # session\n```\n", set()),
    ("<!-- generated:x: a helper -->", set()),
    ("[a link](docs/issue-12/session.md)", set()),
])
def test_the_process_word_rules(text, rules):
    assert {rule for _, rule, _ in prose.process_words(text)} == rules


def test_the_measurement_rule():
    text = ("It took 17 min, 81.2 /s and 1.35× DDPG's time; 23.8 MB.\n"
            "Five seeds of 5,000 steps, 95 % CIs, MMDDPG(8-avg), 300-300 networks, v5.\n"
            "<!-- generated:perf -->\n12.5 s\n<!-- end:perf -->\n`--steps 1500 --warmup 10s`\n")
    assert [m for _, m in prose.typed_measurements(text)] == ["17 min", "81.2 /s", "1.35×", "23.8 MB"]


def test_user_facing_text_has_no_process_words():
    hits = [f"{path.relative_to(ROOT)}:{no}: {rule}: {line[:120]}"
            for path in prose.user_facing_files(ROOT) for no, rule, line in prose.process_words(path.read_text())]
    assert hits == [], "\n".join(hits)


def test_the_cli_help_has_no_process_words():
    hits = [f"{name}: {rule}: {line}" for name, text in prose.cli_help().items()
            for _, rule, line in prose.process_words(text)]
    assert hits == [], "\n".join(hits)


def test_the_readme_and_docs_type_no_measurement_by_hand():
    files = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
    hits = [f"{path.relative_to(ROOT)}:{no}: {number}" for path in files
            for no, number in prose.typed_measurements(path.read_text())]
    assert hits == [], "numbers come from results files through a generated block:\n" + "\n".join(hits)
