"""A small Chrome DevTools Protocol client: open a page in headless Chromium, collect its
console errors and uncaught exceptions, list its images, save a screenshot."""

from __future__ import annotations

import base64
import json
import shutil
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path

NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable", "chrome")
_IMAGES = """JSON.stringify(Array.from(document.images).map(i => ({
  figure: i.closest('figure') ? i.closest('figure').id : null,
  loaded: i.complete && i.naturalWidth > 0, width: i.naturalWidth})))"""


def find_browser() -> str | None:
    return next((p for p in map(shutil.which, NAMES) if p), None)


class _Page:
    def __init__(self, ws):
        self.ws, self.n, self.events = ws, 0, []

    def call(self, method, timeout=60.0, **params):
        self.n += 1
        self.ws.send(json.dumps({"id": self.n, "method": method, "params": params}))
        end = time.monotonic() + timeout
        while True:
            msg = json.loads(self.ws.recv(timeout=max(end - time.monotonic(), 0.01)))
            if msg.get("id") == self.n:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            self.events.append(msg)

    def wait_event(self, name, timeout=60.0):
        end = time.monotonic() + timeout
        while not any(e.get("method") == name for e in self.events):
            self.events.append(json.loads(self.ws.recv(timeout=max(end - time.monotonic(),
                                                                   0.01))))


def console_errors(events) -> list[str]:
    """Console errors, uncaught exceptions and error log entries (e.g. a failed load)."""
    out = []
    for e in events:
        m, p = e.get("method"), e.get("params", {})
        if m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
            out.append("console: " + " ".join(str(a.get("value", a.get("description", "")))
                                              for a in p.get("args", [])))
        elif m == "Runtime.exceptionThrown":
            d = p.get("exceptionDetails", {})
            out.append("exception: " + str(d.get("exception", {}).get("description",
                                                                      d.get("text"))))
        elif m == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
            out.append("log: " + p["entry"].get("text", ""))
    return out


def open_page(browser: str, path, screenshot=None, size=(1200, 1000), timeout=60.0) -> dict:
    """Load ``path`` from disk; return {'errors': [...], 'images': [...], 'title': str}."""
    from websockets.sync.client import connect

    url = Path(path).resolve().as_uri()
    # Chromium's helper processes may still write into the profile after the browser has
    # exited: a leftover file there is no test failure.
    with tempfile.TemporaryDirectory(ignore_cleanup_errors=True) as profile:
        proc = subprocess.Popen(
            [browser, "--headless", "--disable-gpu", "--no-sandbox", "--no-first-run",
             "--remote-debugging-port=0", f"--user-data-dir={profile}",
             f"--window-size={size[0]},{size[1]}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            port_file = Path(profile) / "DevToolsActivePort"
            end = time.monotonic() + timeout
            while not (port_file.is_file() and port_file.read_text().count("\n") >= 1):
                if proc.poll() is not None or time.monotonic() > end:
                    raise RuntimeError(f"{browser} did not start (exit {proc.poll()})")
                time.sleep(0.1)
            port = port_file.read_text().split()[0]
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list") as r:
                target = next(t for t in json.load(r) if t["type"] == "page")
            with connect(target["webSocketDebuggerUrl"], max_size=None,
                         open_timeout=timeout) as ws:
                page = _Page(ws)
                for domain in ("Runtime", "Log", "Page"):
                    page.call(f"{domain}.enable")
                page.call("Page.navigate", url=url)
                page.wait_event("Page.loadEventFired", timeout)
                res = page.call("Runtime.evaluate", expression=_IMAGES, returnByValue=True)
                images = json.loads(res["result"]["value"])
                title = page.call("Runtime.evaluate", expression="document.title",
                                  returnByValue=True)["result"]["value"]
                if screenshot is not None:
                    shot = page.call("Page.captureScreenshot", format="png")
                    Path(screenshot).write_bytes(base64.b64decode(shot["data"]))
                time.sleep(0.2)  # late console messages
                try:
                    while True:
                        page.events.append(json.loads(ws.recv(timeout=0.2)))
                except TimeoutError:
                    pass
                return {"errors": console_errors(page.events), "images": images,
                        "title": title}
        finally:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:  # pragma: no cover
                proc.kill()
