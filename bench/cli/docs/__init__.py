"""The documentation's generated parts: whole reference pages and marked blocks inside hand-written pages.

    python -m bench.cli.docs            regenerate them in place (``make docs-generate``)
    python -m bench.cli.docs --check    list the stale ones and exit 1 (what the tests run)
    python -m bench.cli.docs --out DIR  write the generated files under DIR instead (same relative paths)

A **page** (``PAGES``) is written whole from the code: the CLI from the argparse parser, the config fields from
the ``Config`` dataclass, the algorithm presets from the registry, the suites. A **block** sits between two
marker comments in any Markdown file of the README or ``docs/``::

    <!-- generated:teaser -->
    … replaced on every regeneration …
    <!-- end:teaser -->

and is rendered by ``BLOCKS[name](root, page)`` from committed results files (:mod:`bench.cli.docs.numbers`),
so that every number the documentation quotes comes from a results file, never from a hand.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable
from pathlib import Path

from bench.cli.docs import numbers, reference

ROOT = Path(__file__).resolve().parents[3]
"""The repository root (this file is ``bench/cli/docs/__init__.py``)."""

PAGES: dict[str, Callable[[], str]] = {
    "docs/reference/cli.md": reference.cli_page,
    "docs/reference/config.md": reference.config_page,
    "docs/reference/algorithms.md": reference.algorithms_page,
    "docs/reference/suites.md": reference.suites_page,
}
BLOCKS: dict[str, Callable[[Path, str], str]] = {
    "teaser": numbers.teaser,
    "verdict-rule": numbers.verdict_rule,
    "make-run": numbers.make_run,
    "perf": numbers.perf,
    "perf-limit": numbers.perf_limit,
    "perf-sb3": numbers.perf_sb3,
    "profile": numbers.profile,
    "compute-cost": numbers.compute_cost,
    "schema": reference.schema_block,
}
MARKED = ("README.md", "docs")
"""Where blocks are looked for: these files, and every ``*.md`` under these folders."""

_BLOCK = re.compile(r"(<!-- generated:(?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- end:(?P=name) -->)", re.DOTALL)


class StaleMarker(ValueError):
    """A marker that names no block, or an opening marker without its end."""


def fill(text: str, root: Path, page: str) -> str:
    """``text`` with every marked block re-rendered; raise :class:`StaleMarker` for an unknown name or an
    unclosed block."""
    opened = re.findall(r"<!-- generated:([\w-]+) -->", text)
    closed = {m["name"] for m in _BLOCK.finditer(text)}
    for name in opened:
        if name not in BLOCKS:
            raise StaleMarker(f"{page}: unknown generated block {name!r} (known: {', '.join(BLOCKS)})")
        if name not in closed:
            raise StaleMarker(f"{page}: <!-- generated:{name} --> has no <!-- end:{name} -->")
    return _BLOCK.sub(lambda m: f"{m.group(1)}\n{BLOCKS[m['name']](root, page).strip()}\n\n{m.group(4)}", text)


def marked_files(root: Path) -> list[str]:
    found = []
    for rel in MARKED:
        path = root / rel
        found += [path] if path.is_file() else sorted(path.rglob("*.md")) if path.is_dir() else []
    return [p.relative_to(root).as_posix() for p in found]


def render(root: Path = ROOT) -> dict[str, str]:
    """Every generated file's text as it should be: ``{relative path: text}`` (pages, and the files with
    blocks; a file without a block is left out)."""
    out = {rel: make() for rel, make in PAGES.items()}
    for rel in marked_files(root):
        if rel in out:
            continue
        text = (root / rel).read_text()
        if "<!-- generated:" in text:
            out[rel] = fill(text, root, rel)
    return out


def stale(root: Path = ROOT) -> list[str]:
    """The generated files whose committed text differs from :func:`render`'s."""
    return [rel for rel, text in render(root).items()
            if not (root / rel).is_file() or (root / rel).read_text() != text]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.cli.docs", description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true", help="list stale generated files, exit 1 if any")
    p.add_argument("--out", type=Path, help="write the generated files under this folder instead")
    p.add_argument("--root", type=Path, default=ROOT, help="the repository root (default: this checkout)")
    args = p.parse_args(argv)
    try:
        if args.check:
            old = stale(args.root)
            for rel in old:
                print(f"stale: {rel} (regenerate: make docs-generate)", file=sys.stderr)
            return 1 if old else 0
        target = args.out or args.root
        for rel, text in render(args.root).items():
            path = target / rel
            if not path.is_file() or path.read_text() != text:
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(text)
                print(f"wrote {path}")
    except StaleMarker as exc:
        print(f"docs: error: {exc}", file=sys.stderr)
        return 2
    return 0
