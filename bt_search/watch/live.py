"""The live view (``bt-search run ... --watch``, docs/traces.md#live-view).

:class:`LiveServer` serves the replay page of :mod:`bt_search.watch.replay` from
127.0.0.1 while the episode runs: ``/`` is the page with the tree and no ticks yet, and
the page polls ``/trace.json?since=N`` for the ticks after its ``N`` (with their pictures
as data URIs, the steps and, once the episode ended, its result and ``"done": true``).
The server only reads the trace folder that the episode's :class:`TraceWriter` writes
(one flushed JSON line per tick), so the episode runs the same with or without it.

:class:`TextWatch` is ``--watch text``: the tree with statuses, redrawn every tick.
"""

from __future__ import annotations

import json
import sys
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any, TextIO
from urllib.parse import parse_qs, urlsplit

from bt_search.watch.replay import replay_html, result_part, tick_entry
from bt_search.watch.trace import TRACE_FILE, Trace

HOST = "127.0.0.1"
POLL_MS = 250  # how often the page asks for new ticks


class LiveTrace:
    """A trace folder read as it grows: complete lines only, each look drawn once."""

    def __init__(self, trace_dir: str | Path) -> None:
        self.dir = Path(trace_dir)
        self.trace: Trace | None = None
        self.entries: list[dict] = []
        self.looks: dict[str, dict] = {}
        self._pos = 0
        self._rest = b""
        self._lock = threading.Lock()

    def refresh(self) -> None:
        """Read the lines written since the last call."""
        with self._lock:
            with open(self.dir / TRACE_FILE, "rb") as fh:
                fh.seek(self._pos)
                chunk = fh.read()
            self._pos += len(chunk)
            *lines, self._rest = (self._rest + chunk).split(b"\n")
            for line in lines:
                if not line.strip():
                    continue
                rec = json.loads(line)
                kind = rec.get("kind")
                if kind == "header":
                    self.trace = Trace(self.dir, rec, [], None)
                elif kind == "tick" and self.trace is not None:
                    self.trace.ticks.append(rec)
                    self.entries.append(tick_entry(self.trace, rec, self.looks))
                elif kind == "end" and self.trace is not None:
                    self.trace.result = rec["result"]

    def page(self) -> str:
        """The live page: the tree, no ticks (the script polls for them)."""
        self.refresh()
        if self.trace is None:
            raise ValueError(f"{self.dir / TRACE_FILE}: no header yet")
        empty = Trace(self.dir, self.trace.header, [], None)
        return replay_html(empty, live={"url": "/trace.json", "interval_ms": POLL_MS})

    def since(self, n: int) -> dict:
        """The ticks after the first ``n``, their looks, the steps and result so far."""
        self.refresh()
        with self._lock:
            new = self.entries[max(0, n) :]
            looks = {t["look"]: self.looks[t["look"]] for t in new if t["look"] is not None}
            result = self.trace.result if self.trace is not None else None
            return {
                "since": n,
                "n_ticks": len(self.entries),
                "ticks": new,
                "looks": looks,
                **result_part(result),
                "done": result is not None,
            }


class _Handler(BaseHTTPRequestHandler):
    live: LiveTrace  # set on the subclass LiveServer makes

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - quiet
        pass

    def _send(self, code: int, body: str, kind: str) -> None:
        data = body.encode("utf-8")
        self.send_response(code)
        self.send_header("Content-Type", kind + "; charset=utf-8")
        self.send_header("Content-Length", str(len(data)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(data)

    def do_GET(self) -> None:  # noqa: N802 - http.server's name
        url = urlsplit(self.path)
        try:
            if url.path in ("/", "/index.html"):
                self._send(200, self.live.page(), "text/html")
            elif url.path == "/trace.json":
                since = parse_qs(url.query).get("since", ["0"])[0]
                n = int(since) if since.isdigit() else 0
                self._send(200, json.dumps(self.live.since(n)), "application/json")
            else:
                self._send(404, "not found\n", "text/plain")
        except (OSError, ValueError) as e:
            self._send(500, f"{type(e).__name__}: {e}\n", "text/plain")


class LiveServer:
    """Serves the live view of ``trace_dir`` on 127.0.0.1:``port`` (0: any free port) in
    a background thread until :meth:`stop`. Use as a context manager."""

    def __init__(self, trace_dir: str | Path, port: int = 0) -> None:
        handler = type("LiveHandler", (_Handler,), {"live": LiveTrace(trace_dir)})
        self.httpd = ThreadingHTTPServer((HOST, port), handler)
        self.httpd.daemon_threads = True
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()

    @property
    def address(self) -> tuple[str, int]:
        host, port = self.httpd.server_address[:2]
        return str(host), int(port)

    @property
    def url(self) -> str:
        host, port = self.address
        return f"http://{host}:{port}/"

    def stop(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join(timeout=5)

    def __enter__(self) -> LiveServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class TextWatch:
    """``--watch text``: after every tick, the tree with each node's status and message
    (:func:`bt_search.language.render.ascii_tree`). On a terminal the screen is cleared
    and redrawn; otherwise each tick's frame is appended."""

    CLEAR = "\x1b[H\x1b[2J"

    def __init__(self, stream: TextIO | None = None) -> None:
        self.stream = stream or sys.stdout
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.ticks = 0

    def on_tick(self, bt: Any, status: Any) -> None:
        from bt_search.language.render import ascii_tree

        self.ticks += 1
        head = f"tick {self.ticks}: {status.value}"
        frame = f"{head}\n{ascii_tree(bt.root, show_status=True)}"
        self.stream.write((self.CLEAR + frame) if self.tty else f"--- {frame}\n")
        self.stream.flush()
