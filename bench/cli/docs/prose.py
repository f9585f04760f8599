"""The wording rules of user-facing text (README, ``docs/``, ``results/``, CITATION.cff, ``bench --help``):
it speaks of the software, not of how it was made.

* **No process words**: no issue numbers ("issue 12"), no "helper", "session", "sitting" or "this stop",
  and no first person ("I", "we", "our", "us", "my"). Only prose is read: fenced code blocks, inline code,
  link targets and HTML comments are left out, so a database ``Session`` or a path is written as code.
  "Table I", "Type I" and "I/O" are no first person; "helper function" (module, method, class, script) is
  no process word.
* **No hand-typed measurements** (:func:`typed_measurements`): outside generated blocks and code, no number
  with a unit of time, rate, size or a "×" ratio ("17 min", "81.2 /s", "1.35×", "23.8 MB"): such numbers come
  from committed results files through the generator (:mod:`bench.cli.docs.numbers`).
"""

from __future__ import annotations

import re
from pathlib import Path

PROCESS_WORDS: dict[str, re.Pattern] = {
    "issue number": re.compile(r"\bissues? #?\d+", re.IGNORECASE),
    "helper": re.compile(r"\bhelpers?\b(?! (?:functions?|modules?|methods?|class(?:es)?|scripts?)\b)", re.IGNORECASE),
    "session": re.compile(r"\bsessions?\b", re.IGNORECASE),
    "sitting": re.compile(r"\bsittings?\b", re.IGNORECASE),
    "this stop": re.compile(r"\bthis stop\b", re.IGNORECASE),
    "first person": re.compile(r"\b(?:we|We|WE|our|Our|us|my|My)\b|(?<!Table )(?<!Type )\bI\b(?!/)"),
}
MEASUREMENT = re.compile(
    r"(?<![\w.-])\d[\d,]*(?:\.\d+)?(?:\s?(?:ms|s|min|minutes?|h|hours?|CPU-h(?:ours)?|seconds?|days?|GiB|MiB|GB|MB|"
    r"kB|/s|steps/s|updates/s|GFLOP/s|MFLOPs?)(?![\w/])|×)")

_FENCE = re.compile(r"^[ \t]*(```|~~~).*?^[ \t]*\1[ \t]*$", re.MULTILINE | re.DOTALL)
_GENERATED = re.compile(r"<!-- generated:([\w-]+) -->.*?<!-- end:\1 -->", re.DOTALL)


def prose(text: str) -> str:
    """``text`` with code blocks, inline code, HTML comments and link targets blanked (line numbers kept)."""
    blank = lambda m: re.sub(r"[^\n]", " ", m.group(0))
    text = _FENCE.sub(blank, text)
    text = re.sub(r"<!--.*?-->", blank, text, flags=re.DOTALL)
    text = re.sub(r"(`+)(?!`).*?(?<!`)\1(?!`)", blank, text, flags=re.DOTALL)
    return re.sub(r"\]\([^)]*\)", lambda m: "]" + blank(m)[1:], text)


def process_words(text: str) -> list[tuple[int, str, str]]:
    """(line number, rule, the line) for every process word in the prose of ``text``."""
    found = []
    for no, line in enumerate(prose(text).splitlines(), 1):
        found += [(no, rule, line.strip()) for rule, pattern in PROCESS_WORDS.items() if pattern.search(line)]
    return found


def typed_measurements(text: str) -> list[tuple[int, str]]:
    """(line number, the number) for every measurement-like number outside generated blocks and code."""
    text = _GENERATED.sub(lambda m: re.sub(r"[^\n]", " ", m.group(0)), text)
    return [(no, m.group(0)) for no, line in enumerate(prose(text).splitlines(), 1)
            for m in MEASUREMENT.finditer(line)]


def user_facing_files(root: Path) -> list[Path]:
    """README.md, CITATION.cff, every Markdown file under ``docs/`` and ``results/``."""
    files = [root / name for name in ("README.md", "CITATION.cff") if (root / name).is_file()]
    for folder in ("docs", "results"):
        files += sorted((root / folder).rglob("*.md"))
    return files


def cli_help() -> dict[str, str]:
    """``bench --help`` and ``bench <command> --help`` for every command, as argparse prints them."""
    from bench.cli.docs.reference import subcommands
    from bench.cli.parser import build_parser

    parser = build_parser()
    return {"bench --help": parser.format_help(),
            **{f"bench {name} --help": sub.format_help() for name, _, sub in subcommands(parser)}}
