"""Headless Chromium driven through the DevTools protocol over ``--remote-debugging-pipe``
(the browser reads commands on fd 3 and writes replies on fd 4, NUL-separated JSON), so a
test can click in a page without Playwright or Selenium."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import selectors
import subprocess
import time
from pathlib import Path

CHROMIUM = Path("/usr/bin/chromium")


class Browser:
    """One headless Chromium with one page; :meth:`eval` and :meth:`click` act on it."""

    def __init__(self, profile: Path, timeout: float = 15.0) -> None:
        self.timeout = timeout
        to_browser, from_us = os.pipe()
        to_us, from_browser = os.pipe()
        # above 10, so that putting them on fds 3 and 4 in the child cannot clobber one
        src_in = fcntl.fcntl(to_browser, fcntl.F_DUPFD, 10)
        src_out = fcntl.fcntl(from_browser, fcntl.F_DUPFD, 10)
        os.close(to_browser)
        os.close(from_browser)

        def on_fds_3_and_4() -> None:
            os.dup2(src_in, 3)
            os.dup2(src_out, 4)

        cmd = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run"]
        cmd += ["--disable-background-networking", "--disable-component-update"]
        cmd += ["--disable-sync", f"--user-data-dir={profile}", "--remote-debugging-pipe"]
        self.proc = subprocess.Popen(
            [*cmd, "about:blank"], preexec_fn=on_fds_3_and_4, pass_fds=(3, 4, src_in, src_out),
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        os.close(src_in)
        os.close(src_out)
        self.w = os.fdopen(from_us, "wb", buffering=0)
        self.r = os.fdopen(to_us, "rb", buffering=0)
        self.sel = selectors.DefaultSelector()
        self.sel.register(self.r, selectors.EVENT_READ)
        self.n, self.buf, self.session = 0, b"", None
        target = self.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        attached = self.send("Target.attachToTarget", {"targetId": target, "flatten": True})
        self.session = attached["sessionId"]

    def send(self, method: str, params: dict | None = None) -> dict:
        self.n += 1
        msg = {"id": self.n, "method": method, "params": params or {}}
        if self.session is not None:
            msg["sessionId"] = self.session
        self.w.write(json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + self.timeout
        while True:
            while b"\0" not in self.buf:
                if not self.sel.select(max(0.0, deadline - time.monotonic())):
                    raise TimeoutError(f"no reply to {method}")
                chunk = self.r.read(1 << 16)
                if not chunk:
                    raise RuntimeError("chromium closed the pipe")
                self.buf += chunk
            line, self.buf = self.buf.split(b"\0", 1)
            reply = json.loads(line)
            if reply.get("id") == self.n:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})

    def goto(self, url: str) -> None:
        self.send("Page.navigate", {"url": url})

    def eval(self, expression: str) -> object:
        res = self.send("Runtime.evaluate", {"expression": expression, "returnByValue": True})
        return res.get("result", {}).get("value")

    def click(self, x: float, y: float) -> None:
        for kind in ("mousePressed", "mouseReleased"):
            ev = {"type": kind, "x": x, "y": y, "button": "left", "clickCount": 1}
            self.send("Input.dispatchMouseEvent", ev)

    def rect(self, selector: str) -> dict:
        """The element's box in the viewport, after scrolling it into view."""
        el = f"document.querySelector({json.dumps(selector)})"
        self.eval(f'{el}.scrollIntoView({{block: "center"}})')
        return json.loads(self.eval(f"JSON.stringify({el}.getBoundingClientRect())"))

    def click_element(self, selector: str) -> None:
        r = self.rect(selector)
        self.click(r["x"] + r["width"] / 2, r["y"] + r["height"] / 2)

    def close(self) -> None:
        with contextlib.suppress(RuntimeError, TimeoutError, OSError):
            self.send("Browser.close")
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5)
        self.w.close()
        self.r.close()
