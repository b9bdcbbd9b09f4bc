"""Headless Chromium for the page tests: load a page from disk and give back the rendered DOM.
The tests skip (saying why) only where no Chromium can be had; .ci/run installs Debian's."""
from __future__ import annotations

import shutil
import subprocess
from html.parser import HTMLParser

import pytest

CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "chrome")


def chromium():
    for name in CANDIDATES:
        path = shutil.which(name)
        if path:
            return path
    pytest.skip("no Chromium on this machine (`apt-get install chromium`; .ci/run installs it)")


def dump_dom(path) -> str:
    out = subprocess.run([chromium(), "--headless", "--no-sandbox", "--disable-gpu",
                          "--disable-dev-shm-usage", "--no-first-run", "--dump-dom",
                          f"file://{path}"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "<body" in out.stdout, out.stderr[-2000:]
    return out.stdout


def dump_url(url, scripts=True, budget_ms=2500) -> str:
    """An http page as rendered after `budget_ms` of (virtual) time: its scripts have run."""
    args = [chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
            "--no-first-run", f"--virtual-time-budget={budget_ms}", "--dump-dom", url]
    if not scripts:
        args.insert(-2, "--disable-javascript")
    out = subprocess.run(args, capture_output=True, text=True, timeout=90)
    assert out.returncode == 0 and "<body" in out.stdout, out.stderr[-2000:]
    return out.stdout


class Dom(HTMLParser):
    """Elements of a rendered page as (tag, attrs, text) with the text they contain."""

    def __init__(self, text):
        super().__init__()
        self.elements = []
        self._open = []
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        el = [tag, dict(attrs), ""]
        self.elements.append(el)
        if tag not in ("br", "img", "meta", "input", "hr", "link", "col", "path", "use"):
            self._open.append(el)

    def handle_endtag(self, tag):
        for i in range(len(self._open) - 1, -1, -1):
            if self._open[i][0] == tag:
                del self._open[i:]
                break

    def handle_data(self, data):
        for el in self._open:
            el[2] += data

    def find(self, tag=None, cls=None, **attrs):
        out = []
        for t, a, text in self.elements:
            if tag and t != tag:
                continue
            if cls and cls not in (a.get("class") or "").split():
                continue
            if any(a.get(k.replace("_", "-")) != v for k, v in attrs.items()):
                continue
            out.append((t, a, text))
        return out
