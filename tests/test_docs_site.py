"""The documentation site: ``mkdocs build --strict`` (warnings are errors, so a broken link or reference fails
the build), then three pages opened in headless Chromium over the DevTools protocol: each renders its title, no
console error appears, and every internal link on it resolves (the page or file exists, and so does the anchor).

Needs the docs extra (``pip install -e '.[docs]'``) and Debian's ``chromium``; ``make test`` installs both.
Skipped, with the reason, where either is missing. The screenshots go to ``$OVERBENCH_DOCS_SCREENSHOTS`` when
that is set.
"""

from __future__ import annotations

import functools
import html.parser
import http.server
import json
import os
import shutil
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path
from urllib.parse import urldefrag, urljoin, urlparse

import pytest

from bench.cli.docs import prose

pytestmark = pytest.mark.xdist_group("docs-site")  # `make test` runs on 2 workers: one site build, one worker
ROOT = Path(__file__).resolve().parent.parent
PAGES = ["index.html", "reference/cli.html", "explanation/remedies.html"]
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--remote-debugging-port=0", "--window-size=1280,900"]


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    pytest.importorskip("mkdocs", reason="the docs extra is not installed (pip install -e '.[docs]'; make test does)")
    pytest.importorskip("material", reason="the docs extra is not installed (pip install -e '.[docs]')")
    out = tmp_path_factory.mktemp("site")
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(out)],
                          cwd=ROOT, capture_output=True, text=True, check=False, env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
                          timeout=300)
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{proc.stdout}\n{proc.stderr}"
    return out


@pytest.fixture(scope="module")
def server(site):
    handler = functools.partial(_QuietHandler, directory=str(site))
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}/"
    httpd.shutdown()
    httpd.server_close()


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


def _chromium() -> str | None:
    return next((p for p in map(shutil.which, ("chromium", "chromium-browser")) if p), None)


class Browser:
    """Headless Chromium driven over the DevTools protocol (one websocket per page)."""

    def __init__(self, binary: str, profile: Path):
        self.proc = subprocess.Popen([binary, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "about:blank"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        port_file = profile / "DevToolsActivePort"
        deadline = time.monotonic() + 30
        while not (port_file.is_file() and port_file.read_text().strip()):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"chromium did not start (exit code {self.proc.poll()})")
            time.sleep(0.1)
        self.port = int(port_file.read_text().split()[0])

    def open(self, url: str, timeout: float = 30) -> dict:
        """Load ``url``; return its title, first heading, links, console errors and a PNG screenshot."""
        from websockets.sync.client import connect

        req = urllib.request.Request(f"http://127.0.0.1:{self.port}/json/new?about:blank", method="PUT")
        target = json.load(urllib.request.urlopen(req, timeout=10))
        errors: list[str] = []
        with connect(target["webSocketDebuggerUrl"], max_size=2**26, open_timeout=10) as ws:
            ids = iter(range(1, 10**6))

            def call(method: str, **params) -> dict:
                my = next(ids)
                ws.send(json.dumps({"id": my, "method": method, "params": params}))
                while True:
                    msg = json.loads(ws.recv(timeout=timeout))
                    if msg.get("id") == my:
                        if "error" in msg:
                            raise RuntimeError(f"{method}: {msg['error']}")
                        return msg.get("result", {})
                    event(msg)

            loaded = []

            def event(msg: dict) -> None:
                method, params = msg.get("method"), msg.get("params", {})
                if method == "Page.loadEventFired":
                    loaded.append(True)
                elif method == "Runtime.consoleAPICalled" and params.get("type") in ("error", "assert"):
                    errors.append(" ".join(str(a.get("value", a.get("description", ""))) for a in params["args"]))
                elif method == "Runtime.exceptionThrown":
                    errors.append(params["exceptionDetails"].get("exception", {}).get("description")
                                  or params["exceptionDetails"].get("text", "exception"))
                elif method == "Log.entryAdded" and params["entry"]["level"] == "error":
                    errors.append(f"{params['entry'].get('text')} {params['entry'].get('url', '')}".strip())

            for domain in ("Page", "Runtime", "Log"):
                call(f"{domain}.enable")
            call("Page.navigate", url=url)
            deadline = time.monotonic() + timeout
            while not loaded:
                if time.monotonic() > deadline:
                    raise TimeoutError(f"{url} did not load")
                event(json.loads(ws.recv(timeout=timeout)))
            settle = time.monotonic() + 1.0  # late errors: the search worker, deferred scripts
            while time.monotonic() < settle:
                try:
                    event(json.loads(ws.recv(timeout=max(0.01, settle - time.monotonic()))))
                except TimeoutError:
                    break
            script = ("JSON.stringify({title: document.title, h1: (document.querySelector('article h1, h1')"
                      " || {}).textContent || '', links: [...document.querySelectorAll('a[href]')].map(a => a.href)})")
            page = json.loads(call("Runtime.evaluate", expression=script, returnByValue=True)["result"]["value"])
            page["screenshot"] = call("Page.captureScreenshot", format="png")["data"]
        urllib.request.urlopen(f"http://127.0.0.1:{self.port}/json/close/{target['id']}", timeout=10).read()
        page["errors"] = errors
        return page

    def close(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    binary = _chromium()
    if binary is None:
        pytest.skip("no chromium on PATH (Debian: apt-get install chromium; make test installs it as root)")
    pytest.importorskip("websockets", reason="the docs extra is not installed (pip install -e '.[docs]')")
    b = Browser(binary, tmp_path_factory.mktemp("chromium-profile"))
    yield b
    b.close()


def test_the_site_builds_with_warnings_as_errors(site):
    assert (site / "index.html").is_file()
    for page in PAGES:
        assert (site / page).is_file(), page


def _resolves(url: str, server: str, cache: dict) -> str | None:
    """None when ``url`` (of the site) answers 200 and has the anchor it names, else what is wrong."""
    base, fragment = urldefrag(url)
    if base not in cache:
        try:
            with urllib.request.urlopen(base, timeout=10) as r:
                cache[base] = (r.status, r.read().decode("utf-8", "replace"))
        except urllib.error.HTTPError as exc:
            cache[base] = (exc.code, "")
    status, body = cache[base]
    if status != 200:
        return f"HTTP {status}"
    if fragment and base.endswith(".html") and f'id="{fragment}"' not in body and f"id={fragment}" not in body:
        return f"no anchor #{fragment}"
    return None


@pytest.mark.parametrize("page", PAGES)
def test_a_page_renders_its_title_without_console_errors_and_its_links_resolve(page, site, server, browser):
    seen = browser.open(urljoin(server, page))
    if os.environ.get("OVERBENCH_DOCS_SCREENSHOTS"):
        import base64

        folder = Path(os.environ["OVERBENCH_DOCS_SCREENSHOTS"])
        folder.mkdir(parents=True, exist_ok=True)
        (folder / (page.replace("/", "_").removesuffix(".html") + ".png")).write_bytes(
            base64.b64decode(seen["screenshot"]))
    source = (ROOT / "docs" / page.removesuffix(".html")).with_suffix(".md").read_text()
    heading = next(line for line in source.splitlines() if line.startswith("# ")).removeprefix("# ").strip()
    assert seen["h1"].replace("¶", "").strip() == heading, f"{page}: heading {seen['h1']!r}, not {heading!r}"
    assert seen["title"] == "overbench" or seen["title"].endswith(" - overbench"), seen["title"]
    assert seen["errors"] == [], f"{page}: console errors: {seen['errors']}"
    internal = sorted({u for u in seen["links"] if urlparse(u).netloc == urlparse(server).netloc})
    assert len(internal) > 10, f"{page}: only {len(internal)} internal links (no navigation rendered?)"
    cache: dict = {}
    broken = [f"{u}: {why}" for u in internal if (why := _resolves(u, server, cache))]
    assert broken == [], f"{page}: broken internal links:\n" + "\n".join(broken)


class _Text(html.parser.HTMLParser):
    """The visible prose of a page: everything but code, scripts and styles."""

    SKIP = frozenset({"code", "pre", "script", "style"})

    def __init__(self):
        super().__init__()
        self.depth, self.parts = 0, []

    def handle_starttag(self, tag, attrs):
        self.depth += tag in self.SKIP

    def handle_endtag(self, tag):
        self.depth -= tag in self.SKIP and self.depth > 0

    def handle_data(self, data):
        if not self.depth:
            self.parts.append(data)


def test_the_site_text_has_no_process_words(site):
    """Every built page, the API pages made from docstrings included."""
    hits = []
    for path in sorted(site.rglob("*.html")):
        if "_repo" in path.parts:
            continue  # copies of repository files, checked as the files themselves
        text = _Text()
        text.feed(path.read_text())
        hits += [f"{path.relative_to(site)}: {rule}: {line[:120]}"
                 for _, rule, line in prose.process_words("\n".join(text.parts))]
    assert hits == [], "\n".join(hits)
