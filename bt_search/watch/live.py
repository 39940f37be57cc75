"""The live view (``bt-search run ... --watch``, docs/traces.md#live-view).

:class:`LiveServer` serves the replay page of :mod:`bt_search.watch.replay` from
127.0.0.1 while the episode runs: ``/`` is the page with the tree and no ticks yet, and
the page polls ``/trace.json?since=N`` for the ticks after its ``N`` (with their pictures
as data URIs, the steps and, once the episode ended, its result and ``"done": true``).
The server only reads the trace folder that the episode's :class:`TraceWriter` writes
(one flushed JSON line per tick), so the episode runs the same with or without it.

:class:`TextWatch` is ``--watch text``: the tree with each tick's statuses, in the
pages' words (``not ticked`` for a node that did not tick).
"""

from __future__ import annotations

import hmac
import json
import secrets
import sys
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any, TextIO
from urllib.parse import parse_qs, urlsplit

import py_trees

from bt_search.run.supervisor import Choice, Supervisor, object_in_region, parse_region
from bt_search.watch.replay import replay_html, result_part, tick_entry
from bt_search.watch.trace import NOT_TICKED, TRACE_FILE, TickRecorder, Trace, tick_statuses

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

    def page(self, choose: bool = False) -> str:
        """The live page: the tree, no ticks (the script polls for them); with ``choose``
        the supervisor's panel (click an object, then Grasp or Push)."""
        self.refresh()
        if self.trace is None:
            raise ValueError(f"{self.dir / TRACE_FILE}: no header yet")
        empty = Trace(self.dir, self.trace.header, [], None)
        live = {"url": "/trace.json", "interval_ms": POLL_MS}
        if choose:
            live["choose"] = "/choose"
        return replay_html(empty, live=live)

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
    supervisor: Supervisor | None = None
    token: str | None = None
    token_required: bool = False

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

    def _allowed(self, given: object) -> bool:
        """The token rule: where it is required (not 127.0.0.1) ``given`` must be the
        token; elsewhere a given token is checked and none is fine."""
        if given is None:
            return not self.token_required
        return isinstance(given, str) and hmac.compare_digest(given, self.token or "")

    def _refuse(self) -> None:
        self._send(403, json.dumps({"error": "bad or missing token"}), "application/json")

    def do_GET(self) -> None:  # noqa: N802 - http.server's name
        url = urlsplit(self.path)
        if not self._allowed(parse_qs(url.query).get("token", [None])[0]):
            self._refuse()  # every path, also one that does not exist
            return
        try:
            if url.path in ("/", "/index.html"):
                self._send(200, self.live.page(self.supervisor is not None), "text/html")
            elif url.path == "/trace.json":
                since = parse_qs(url.query).get("since", ["0"])[0]
                n = int(since) if since.isdigit() else 0
                data = self.live.since(n)
                if self.supervisor is not None:
                    q = self.supervisor.current()
                    data["question"] = q.to_json() if q is not None else None
                self._send(200, json.dumps(data), "application/json")
            else:
                self._send(404, "not found\n", "text/plain")
        except (OSError, ValueError) as e:
            self._send(500, f"{type(e).__name__}: {e}\n", "text/plain")

    def do_POST(self) -> None:  # noqa: N802 - http.server's name
        """``/choose``: JSON ``{"object": ID, "primitive": "grasp"|"push"|"give_up",
        "token": T}``, or ``"region": [u0, v0, u1, v1]`` (pixels of the look) in place of
        the object: the visible mask with the largest overlap with it. 200 taken (with the
        object), 409 no question open, 403 bad token, 400 bad body, 422 a region that
        overlaps no visible object."""
        url = urlsplit(self.path)
        query = parse_qs(url.query).get("token", [None])[0]  # the body may carry it instead
        elsewhere = url.path != "/choose" or self.supervisor is None
        if not self._allowed(query) and (query is not None or elsewhere):
            self._refuse()
            return
        if elsewhere:
            self._send(404, "not found\n", "text/plain")
            return
        try:
            n = int(self.headers.get("Content-Length") or 0)
            body = json.loads(self.rfile.read(min(n, 10_000)) or b"{}")
            if not isinstance(body, dict):
                raise ValueError("the body must be a JSON object")
        except ValueError as e:
            if not self._allowed(query):
                self._refuse()
            else:
                self._send(400, json.dumps({"error": str(e)}), "application/json")
            return
        if not self._allowed(body.get("token", query)):
            self._refuse()
            return
        try:
            choice = self._choice(body)
        except (TypeError, ValueError) as e:
            self._send(400, json.dumps({"error": str(e)}), "application/json")
            return
        except LookupError as e:  # a region on no object, or no question to map it with
            code = 422 if self.supervisor.current() is not None else 409
            self._send(code, json.dumps({"error": e.args[0]}), "application/json")
            return
        if not self.supervisor.offer(choice):
            self._send(409, json.dumps({"error": "no question is open"}), "application/json")
            return
        self._send(200, json.dumps({"ok": True, "object": choice.object}), "application/json")

    def _choice(self, body: dict) -> Choice:
        """The body's choice; a region is mapped to the object it overlaps most in the
        open question's masks (LookupError: no question, or it overlaps none)."""
        prim = str(body.get("primitive"))
        if body.get("region") is None:
            oid = body.get("object")
            return Choice(int(oid) if oid is not None else None, prim)
        if prim not in ("grasp", "push"):
            raise ValueError("a region goes with grasp or push")
        if body.get("object") is not None:
            raise ValueError("give an object or a region, not both")
        region = parse_region(body["region"])
        q = self.supervisor.current()
        if q is None:
            raise LookupError("no question is open")
        oid, _ = object_in_region(q.masks or {}, region)
        if oid is None:
            raise LookupError(f"the region {list(region)} overlaps no visible object")
        return Choice(oid, prim, region=region)


class LiveServer:
    """Serves the live view of ``trace_dir`` on 127.0.0.1:``port`` (0: any free port) in
    a background thread until :meth:`stop`. Use as a context manager.

    With a ``supervisor`` the page gets its choice panel and ``POST /choose`` hands the
    choice to it. A token is made for it, and for any other ``host`` than 127.0.0.1. On
    another host every request (the page, ``/trace.json``, a choice, any path) must carry
    it (``?token=`` in the URL, or ``"token"`` in a choice's body), else 403, and
    :attr:`url` carries it in the query; the page passes it on to its own requests. On
    127.0.0.1 a given token is checked and none is needed: :attr:`url` carries it in the
    fragment (``#token=...``), which the browser never sends, and the page puts it in
    each choice."""

    def __init__(
        self,
        trace_dir: str | Path,
        port: int = 0,
        supervisor: Supervisor | None = None,
        host: str = HOST,
    ) -> None:
        self.host = host
        self.token_required = host != HOST
        made = supervisor is not None or self.token_required
        self.token = secrets.token_urlsafe(16) if made else None
        attrs = {
            "live": LiveTrace(trace_dir),
            "supervisor": supervisor,
            "token": self.token,
            "token_required": self.token_required,
        }
        handler = type("LiveHandler", (_Handler,), attrs)
        self.httpd = ThreadingHTTPServer((host, port), handler)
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
        if self.token_required:
            return f"http://{host}:{port}/?token={self.token}"
        return f"http://{host}:{port}/" + (f"#token={self.token}" if self.token else "")

    def stop(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join(timeout=5)

    def __enter__(self) -> LiveServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class TextWatch:
    """``--watch text``: after every tick, the tree with each node's status and message,
    one node a line, drawn as :func:`bt_search.language.render.ascii_tree` draws it.

    The statuses are the trace's (:func:`bt_search.watch.trace.tick_statuses`): what each
    node returned in this tick, and ``not ticked`` for a node that did not tick in it, the
    words the replay and live pages use. They come from the run's
    :class:`~bt_search.watch.trace.TickRecorder` among the tree's visitors (``bt-search
    run`` always adds one); a tree without one gets this watch's own from its second tick
    on, and its first frame calls every node py_trees left ``INVALID`` not ticked. On a
    terminal the screen is cleared and redrawn; otherwise each tick's frame is appended."""

    CLEAR = "\x1b[H\x1b[2J"

    def __init__(self, stream: TextIO | None = None) -> None:
        self.stream = stream or sys.stdout
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.ticks = 0

    def on_tick(self, bt: Any, status: Any) -> None:
        self.ticks += 1
        frame = f"tick {self.ticks}: {status.value}\n{status_tree(bt.root, self._statuses(bt))}"
        self.stream.write((self.CLEAR + frame) if self.tty else f"--- {frame}\n")
        self.stream.flush()

    @staticmethod
    def _statuses(bt: Any) -> dict[Any, tuple[str, str]]:
        recorder = next((v for v in bt.visitors if isinstance(v, TickRecorder)), None)
        if recorder is not None:
            return tick_statuses(bt.root, recorder)
        bt.visitors.append(TickRecorder())  # for the ticks after this one
        # this tick's from py_trees: nothing had a status before the first tick
        invalid = py_trees.common.Status.INVALID
        return {
            n.id: (NOT_TICKED, "") if n.status == invalid else (n.status.value, n.feedback_message)
            for n in bt.root.iterate()
        }


def status_tree(root: Any, statuses: dict[Any, tuple[str, str]]) -> str:
    """The tree as :func:`~bt_search.language.render.ascii_tree` draws it, each line
    followed by `` [STATUS]`` and `` -- message`` from ``statuses`` (by py_trees uuid)."""
    from bt_search.language.render import node_label

    lines: list[str] = []

    def walk(b: Any, prefix: str, branch: str) -> None:
        st, msg = statuses.get(b.id, (NOT_TICKED, ""))
        lines.append(f"{prefix}{branch}{node_label(b)} [{st}]" + (f" -- {msg}" if msg else ""))
        child_prefix = prefix + {"": "", "|-- ": "|   "}.get(branch, "    ")
        for i, child in enumerate(b.children):
            walk(child, child_prefix, "`-- " if i == len(b.children) - 1 else "|-- ")

    walk(root, "", "")
    return "\n".join(lines) + "\n"
