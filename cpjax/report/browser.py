"""Open a page in headless Chromium and report what a reader's browser saw: console and
network errors, the images and tables, and a screenshot.

It drives Chromium through chromedriver's W3C WebDriver endpoint with the standard
library alone (urllib): a fresh chromedriver on a free local port, a fresh empty profile,
every network request sent to a dead proxy (so a page that needs the network logs an
error instead of loading it), the browser's log at level ALL. Debian:
``apt-get install chromium chromium-driver``.
"""

from __future__ import annotations

import base64
import contextlib
import dataclasses
import json
import os
import shutil
import socket
import subprocess
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

CHROMIUM = ("chromium", "chromium-browser", "google-chrome")
FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--hide-scrollbars",
    "--proxy-server=127.0.0.1:9",  # nothing listens there: no request leaves the machine
)
# what the page holds, read in the page once it has loaded
PAGE_SCRIPT = """
const imgs = Array.from(document.images).map(i => ({
  kind: i.src.slice(0, 15), complete: i.complete, width: i.naturalWidth, height: i.naturalHeight,
  url: i.src.startsWith('data:') ? null : i.src,
}));
const tables = Array.from(document.querySelectorAll('table')).map(
  t => Array.from(t.rows).map(r => Array.from(r.cells).map(c => c.innerText.trim())));
return {
  title: document.title,
  ready: document.readyState,
  images: imgs,
  svgs: document.querySelectorAll('svg').length,
  tables: tables,
  text: document.body.innerText,
  height: document.documentElement.scrollHeight,
  resources: performance.getEntriesByType('resource').map(e => e.name),
};
"""


class BrowserMissing(RuntimeError):
    """No Chromium or chromedriver on this machine (the message says which)."""


def find_browser() -> tuple[str, str]:
    """(chromium, chromedriver) paths; raises BrowserMissing naming what is missing."""
    chromium = next((p for p in map(shutil.which, CHROMIUM) if p), None)
    driver = shutil.which("chromedriver")
    if not chromium or not driver:
        missing = [n for n, p in (("chromium", chromium), ("chromedriver", driver)) if not p]
        raise BrowserMissing(
            f"{' and '.join(missing)} not found on PATH (Debian: apt-get install -y chromium "
            "chromium-driver)."
        )
    return chromium, driver


@dataclasses.dataclass
class PageCheck:
    """What the browser saw.

    Attributes:
      log: the browser's log entries (level, source, message); errors: those at level
        SEVERE (console errors, failed loads, refused network requests).
      images: per <img>: kind (the start of its src), complete, natural width and height,
        and url (its absolute URL; None for a data URI).
      svgs: how many <svg> elements. tables: every table's cells' texts, row by row.
      text: the page's visible text. resources: URLs the page fetched (a self-contained
        page fetches none; a report page its linked images, file: URLs of its results
        folder). height: the page's full height in CSS pixels.
      screenshot: the PNG written, or None.
    """

    title: str
    log: list[dict[str, Any]]
    images: list[dict[str, Any]]
    svgs: int
    tables: list[list[list[str]]]
    text: str
    resources: list[str]
    height: int
    screenshot: Path | None

    @property
    def errors(self) -> list[dict[str, Any]]:
        return [e for e in self.log if e.get("level") == "SEVERE"]

    @property
    def broken_images(self) -> list[dict[str, Any]]:
        return [i for i in self.images if not (i["complete"] and i["width"] > 0)]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Driver:
    def __init__(self, port: int, timeout: float):
        self.base, self.timeout = f"http://127.0.0.1:{port}", timeout

    def __call__(self, method: str, path: str, body: Any = None) -> Any:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(
            self.base + path,
            data=data,
            method=method,
            headers={"Content-Type": "application/json"},
        )
        try:
            with urllib.request.urlopen(req, timeout=self.timeout) as f:
                return json.loads(f.read())["value"]
        except urllib.error.HTTPError as e:
            detail = e.read().decode(errors="replace")[:500]
            raise RuntimeError(f"chromedriver {method} {path}: {e.code} {detail}") from None

    def wait_ready(self, proc: subprocess.Popen) -> None:
        end = time.monotonic() + self.timeout
        while time.monotonic() < end:
            if proc.poll() is not None:
                raise RuntimeError(f"chromedriver exited at start (code {proc.returncode}).")
            with contextlib.suppress(OSError, ValueError, KeyError, RuntimeError):
                if self("GET", "/status").get("ready"):
                    return
            time.sleep(0.1)
        raise RuntimeError(f"chromedriver not ready after {self.timeout:.0f} s.")


def check_page(
    page: str | Path,
    screenshot: str | Path | None = None,
    width: int = 1280,
    height: int = 1000,
    full_page: bool = False,
    timeout: float = 60.0,
) -> PageCheck:
    """Load ``page`` (a local HTML file) in headless Chromium and report what it saw.

    Args:
      screenshot: write a PNG of the page there: the first ``height`` CSS pixels of a
        ``width`` wide window, or the whole page with ``full_page``.
      timeout: seconds for chromedriver to start and for each command.
    Raises BrowserMissing without Chromium or chromedriver.
    """
    chromium, driver_bin = find_browser()
    page = Path(page).resolve()
    if not page.is_file():
        raise FileNotFoundError(f"no page at {page}")
    port = _free_port()
    with tempfile.TemporaryDirectory(prefix="cpjax-chromium-") as profile:
        proc = subprocess.Popen(
            [driver_bin, f"--port={port}", "--log-level=OFF"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env={**os.environ, "HOME": profile},
        )
        try:
            drive = _Driver(port, timeout)
            drive.wait_ready(proc)
            args = [*FLAGS, f"--user-data-dir={profile}/data", f"--window-size={width},{height}"]
            caps = {
                "browserName": "chrome",
                "goog:chromeOptions": {"binary": chromium, "args": args},
                "goog:loggingPrefs": {"browser": "ALL"},
            }
            sid = drive("POST", "/session", {"capabilities": {"alwaysMatch": caps}})["sessionId"]
            try:
                return _inspect(drive, sid, page, screenshot, width, height, full_page)
            finally:
                with contextlib.suppress(OSError, RuntimeError):
                    drive("DELETE", f"/session/{sid}")
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _inspect(drive, sid, page: Path, screenshot, width: int, height: int, full_page: bool):
    drive("POST", f"/session/{sid}/url", {"url": page.as_uri()})
    info = drive("POST", f"/session/{sid}/execute/sync", {"script": PAGE_SCRIPT, "args": []})
    log = drive("POST", f"/session/{sid}/se/log", {"type": "browser"})
    shot = None
    if screenshot is not None:
        # a clip of the page itself: exactly width × height CSS pixels (a headless window
        # keeps part of its size for browser UI), or the whole page
        tall = info["height"] if full_page else height
        params = {
            "captureBeyondViewport": True,
            "clip": {"x": 0, "y": 0, "width": width, "height": tall, "scale": 1},
        }
        data = drive(
            "POST",
            f"/session/{sid}/goog/cdp/execute",
            {"cmd": "Page.captureScreenshot", "params": params},
        )["data"]
        shot = Path(screenshot)
        from cpjax.io import atomic_write_bytes

        atomic_write_bytes(shot, base64.b64decode(data))
    return PageCheck(
        title=info["title"],
        log=log,
        images=info["images"],
        svgs=info["svgs"],
        tables=info["tables"],
        text=info["text"],
        resources=info["resources"],
        height=int(info["height"]),
        screenshot=shot,
    )
