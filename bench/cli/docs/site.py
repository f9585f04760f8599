"""MkDocs hooks and a griffe extension for the documentation site (``mkdocs.yml`` names this file).

* Every relative link must name a file: one in ``docs/`` must be a page or file of the site, one outside it a
  file of the repository; a link to neither is a warning, so ``mkdocs build --strict`` fails on it (MkDocs's
  own check of such links is turned down to ``info`` in ``mkdocs.yml``: it would flag every link that leaves
  ``docs/``; MkDocs still checks the anchors).
* Links from ``docs/`` to files outside it (``../../results/perf.md``, ``../../algorithms/registry.py``) read
  right on a repository page, where they are relative paths in the repository; MkDocs knows only ``docs/``.
  :func:`on_page_markdown` checks that each such target exists (a missing one is a warning, so
  ``mkdocs build --strict`` fails on it) and points the link at a copy of the file in the site
  (``_repo/<path>``, written by :func:`on_post_build`: a Markdown file rendered as a plain HTML page, with the
  images it shows; a text file as a page of its text; an image as it is), or at ``repo_url`` when the config
  sets one.
* :class:`RstRoles` turns the docstrings' reStructuredText roles (``:class:`Store```, ``:func:`~a.b```)
  into Markdown code spans before mkdocstrings renders them.
"""

from __future__ import annotations

import html
import logging
import os
import re
import shutil
from pathlib import Path

try:
    import griffe
except ImportError:  # only the API pages need it
    griffe = None

log = logging.getLogger("mkdocs.plugins.overbench")
COPY = "_repo"
"""Where the site keeps the repository files that its pages link to."""

_FENCE = re.compile(r"^(```|~~~).*?^\1\s*$", re.MULTILINE | re.DOTALL)
_LINK = re.compile(r"(!?\[[^\]]*\]\()([^)\s]+)(\))")
_linked: set[str] = set()


def _root(config) -> Path:
    return Path(config.config_file_path).resolve().parent


def _rewrite(markdown: str, page, config, files) -> str:
    root, docs = _root(config), Path(config.docs_dir).resolve()
    here = Path(page.file.abs_src_path).resolve().parent

    def one(m: re.Match) -> str:
        target = m.group(2)
        if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith(("#", "/")):
            return m.group(0)
        path, _, anchor = target.partition("#")
        resolved = (here / path).resolve()
        if not path:
            return m.group(0)
        if resolved.is_relative_to(docs):
            if files.get_file_from_path(resolved.relative_to(docs).as_posix()) is None:
                log.warning(f"{page.file.src_uri}: link to '{target}', which is no page or file of the site")
            return m.group(0)
        if not resolved.is_relative_to(root) or not resolved.exists():
            log.warning(f"{page.file.src_uri}: link to '{target}', which is not a file of the repository")
            return m.group(0)
        rel = resolved.relative_to(root).as_posix()
        if config.repo_url:
            kind = "tree" if resolved.is_dir() else "blob"
            url = f"{config.repo_url.rstrip('/')}/{kind}/HEAD/{rel}"
        elif resolved.is_dir():
            log.warning(f"{page.file.src_uri}: link to the folder '{target}': link a file in it (no repo_url)")
            return m.group(0)
        else:
            _linked.add(rel)
            url = os.path.relpath(f"{COPY}/{_copy_name(rel)}", Path(page.file.dest_uri).parent.as_posix())
            url = url.replace(os.sep, "/")
        return f"{m.group(1)}{url}{'#' + anchor if anchor else ''}{m.group(3)}"

    out, last = [], 0
    for fence in _FENCE.finditer(markdown):  # links inside code blocks are text
        out += [_LINK.sub(one, markdown[last:fence.start()]), fence.group(0)]
        last = fence.end()
    out.append(_LINK.sub(one, markdown[last:]))
    return "".join(out)


def on_page_markdown(markdown: str, page, config, files) -> str:
    return _rewrite(markdown, page, config, files)


IMAGES = (".png", ".svg", ".jpg", ".jpeg", ".gif")


def _copy_name(rel: str) -> str:
    """Where the site keeps repository file ``rel`` under ``_repo/``: images as they are, the rest as HTML."""
    return rel if rel.lower().endswith(IMAGES) else rel.removesuffix(".md") + ".html"


def _page(title: str, body: str) -> str:
    return (f"<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>"
            "<style>body{font:15px/1.5 sans-serif;max-width:70em;margin:2em auto;padding:0 1em}"
            "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px}img{max-width:100%}"
            f"pre{{overflow:auto;background:#f6f6f6;padding:1em}}</style></head><body>\n{body}\n</body></html>\n")


def _render(root: Path, site: Path, rel: str) -> None:
    """Write repository file ``rel`` into the site's ``_repo/`` (a Markdown file with the images it embeds)."""
    src, dest = root / rel, site / COPY / _copy_name(rel)
    dest.parent.mkdir(parents=True, exist_ok=True)
    if rel.lower().endswith(IMAGES):
        shutil.copyfile(src, dest)
    elif rel.endswith(".md"):
        import markdown

        body = markdown.markdown(src.read_text(), extensions=["tables", "fenced_code"])
        for image in re.findall(r'<img[^>]*src="([^":]+)"', body):
            found = (src.parent / image).resolve()
            if found.is_file() and found.is_relative_to(root):
                (dest.parent / image).parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(found, dest.parent / image)
        dest.write_text(_page(rel, body))
    else:
        dest.write_text(_page(rel, f"<h1>{html.escape(rel)}</h1>\n<pre>{html.escape(src.read_text())}</pre>"))


def on_post_build(config) -> None:
    root, site = _root(config), Path(config.site_dir)
    for rel in sorted(_linked):
        _render(root, site, rel)
    _linked.clear()


_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|attr|data|obj|exc|const):`~?([^`]+)`")


def _role(m: re.Match) -> str:
    name = m.group(1)
    return f"`{name.rsplit('.', 1)[-1] if m.group(0).split('`')[1].startswith('~') else name}`"


if griffe is not None:
    class RstRoles(griffe.Extension):
        """``:class:`~bench.run.storage.Store``` → ```Store```; other text unchanged."""

        def on_object(self, *, obj, **kwargs) -> None:
            if obj.docstring is not None:
                obj.docstring.value = _ROLE.sub(_role, obj.docstring.value)
