"""Headless Chromium with software WebGL (SwiftShader), driven over the DevTools protocol (a websocket,
through tornado's client), and a local web server for an export folder.

No browser-driver package: :func:`chromium` starts the browser with ``--remote-debugging-port=0``, reads
the port it chose from ``DevToolsActivePort`` and talks JSON to the page target (``Runtime.evaluate``,
``Page.captureScreenshot``), collecting console errors and exceptions as they arrive.
"""
from __future__ import annotations

import asyncio
import base64
import contextlib
import functools
import json
import os
import shutil
import subprocess
import tempfile
import threading
import time
import urllib.request
from http.server import SimpleHTTPRequestHandler

#: executables tried in order (``PRT_CHROMIUM`` first when set)
CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")

#: software WebGL2 in headless Chromium: ANGLE on SwiftShader (newer Chromium refuses SwiftShader WebGL
#: without --enable-unsafe-swiftshader)
FLAGS = ("--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--ignore-gpu-blocklist", "--no-first-run", "--no-default-browser-check", "--disable-extensions",
         "--force-device-scale-factor=1", "--hide-scrollbars", "--mute-audio", "--disable-background-networking",
         "--disable-component-update", "--disable-sync")

#: seconds to wait for the browser to open its DevTools port
START_TIMEOUT_S = 30.0


def find_chromium() -> str | None:
    """Path of a Chromium executable (``PRT_CHROMIUM``, else the first of :data:`CANDIDATES` on PATH), or None."""
    env = os.environ.get("PRT_CHROMIUM")
    if env:
        return env if shutil.which(env) else None
    for name in CANDIDATES:
        p = shutil.which(name)
        if p:
            return p
    return None


class _Quiet(SimpleHTTPRequestHandler):
    def log_message(self, *args):  # noqa: D401 - no request log on stderr
        pass


@contextlib.contextmanager
def serve(directory):
    """A web server for ``directory`` on 127.0.0.1 (a free port) in a thread; yields its base URL."""
    from http.server import ThreadingHTTPServer

    httpd = ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(_Quiet, directory=os.fspath(directory)))
    t = threading.Thread(target=httpd.serve_forever, daemon=True)
    t.start()
    try:
        yield f"http://127.0.0.1:{httpd.server_address[1]}/"
    finally:
        httpd.shutdown()
        httpd.server_close()


class Page:
    """One page target over the DevTools protocol (synchronous calls on a private event loop)."""

    def __init__(self, ws_url: str):
        from tornado.websocket import websocket_connect

        self.loop = asyncio.new_event_loop()
        async def connect():  # inside the loop, so tornado's future belongs to it
            return await websocket_connect(ws_url, max_message_size=256 << 20)

        self.conn = self.loop.run_until_complete(connect())
        self.events: list = []
        self._id = 0

    async def _call(self, method, params, timeout):
        self._id += 1
        mid = self._id
        await self.conn.write_message(json.dumps({"id": mid, "method": method, "params": params}))
        while True:
            msg = await asyncio.wait_for(self.conn.read_message(), timeout)
            if msg is None:
                raise RuntimeError(f"DevTools connection closed during {method}")
            d = json.loads(msg)
            if d.get("id") == mid:
                if "error" in d:
                    raise RuntimeError(f"{method}: {d['error'].get('message')}")
                return d.get("result", {})
            self.events.append(d)

    def call(self, method: str, timeout: float = 60.0, **params) -> dict:
        return self.loop.run_until_complete(self._call(method, params, timeout))

    def evaluate(self, expression: str, timeout: float = 60.0):
        """The value of a JavaScript expression (promises awaited, returned by value)."""
        r = self.call("Runtime.evaluate", timeout=timeout, expression=expression, awaitPromise=True,
                      returnByValue=True)
        if "exceptionDetails" in r:
            ex = r["exceptionDetails"]
            raise RuntimeError(f"page: {ex.get('exception', {}).get('description') or ex.get('text')}")
        return r.get("result", {}).get("value")

    def drain(self, seconds: float = 0.0) -> None:
        """Collect events that arrive within ``seconds``."""
        async def read():
            with contextlib.suppress(asyncio.TimeoutError):
                while True:
                    msg = await asyncio.wait_for(self.conn.read_message(), seconds)
                    if msg is None:
                        return
                    self.events.append(json.loads(msg))
        if seconds > 0:
            self.loop.run_until_complete(read())

    def goto(self, url: str, timeout: float = 60.0) -> None:
        """Navigate and wait for the load event."""
        self.call("Page.navigate", url=url)
        t0 = time.monotonic()
        while self.evaluate("document.readyState + ' ' + location.href") != f"complete {url}":
            if time.monotonic() - t0 > timeout:
                raise RuntimeError(f"{url}: not loaded in {timeout:.0f} s")
            time.sleep(0.05)

    def console_errors(self) -> list:
        """Console errors, failed loads and uncaught exceptions seen so far (one line each)."""
        out = []
        for e in self.events:
            m, p = e.get("method"), e.get("params", {})
            if m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
                out.append(" ".join(str(a.get("value", a.get("description", ""))) for a in p.get("args", [])))
            elif m == "Runtime.exceptionThrown":
                d = p.get("exceptionDetails", {})
                out.append(d.get("exception", {}).get("description") or d.get("text", "exception"))
            elif m == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
                out.append(p["entry"].get("text", "") + " " + p["entry"].get("url", ""))
        return out

    def screenshot(self, clip=None) -> bytes:
        """PNG bytes of the viewport, or of ``clip = (x, y, width, height)`` in CSS pixels."""
        kw = {"format": "png"}
        if clip is not None:
            x, y, w, h = clip
            kw["clip"] = {"x": float(x), "y": float(y), "width": float(w), "height": float(h), "scale": 1}
        return base64.b64decode(self.call("Page.captureScreenshot", **kw)["data"])

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.conn.close()
        with contextlib.suppress(Exception):
            self.loop.close()


@contextlib.contextmanager
def chromium(width: int = 1400, height: int = 1000, executable: str | None = None):
    """Start headless Chromium (software WebGL) with a ``width x height`` window; yields a :class:`Page`.
    Raises RuntimeError when no Chromium is found or it does not start."""
    exe = executable or find_chromium()
    if exe is None:
        raise RuntimeError("no chromium found (PATH: " + ", ".join(CANDIDATES) + "; or set PRT_CHROMIUM)")
    tmp = tempfile.mkdtemp(prefix="prt-chromium-")
    log = open(os.path.join(tmp, "stderr.log"), "wb")
    proc = subprocess.Popen([exe, *FLAGS, "--remote-debugging-port=0", f"--user-data-dir={tmp}/profile",
                             f"--window-size={int(width)},{int(height)}", "about:blank"],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=log)
    page = None
    try:
        port_file = os.path.join(tmp, "profile", "DevToolsActivePort")
        t0 = time.monotonic()
        while not (os.path.exists(port_file) and open(port_file).read().count("\n") >= 1):
            if proc.poll() is not None or time.monotonic() - t0 > START_TIMEOUT_S:
                log.flush()
                tail = open(os.path.join(tmp, "stderr.log"), errors="replace").read()[-600:]
                raise RuntimeError(f"{exe} did not start (exit {proc.poll()}): {tail}")
            time.sleep(0.05)
        port = int(open(port_file).read().split()[0])
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
            targets = json.load(r)
        ws = next(t["webSocketDebuggerUrl"] for t in targets if t.get("type") == "page")
        page = Page(ws)
        for domain in ("Runtime", "Log", "Page"):
            page.call(f"{domain}.enable")
        page.call("Emulation.setDeviceMetricsOverride", width=int(width), height=int(height), deviceScaleFactor=1,
                  mobile=False)
        yield page
    finally:
        if page is not None:
            page.close()
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
        log.close()
        shutil.rmtree(tmp, ignore_errors=True)
