"""The live view (``bt-search run --watch``, docs/traces.md#live-view): a real run in a
subprocess serves the page on 127.0.0.1 only; its JSON endpoint gives the trace's ticks
(growing to the episode's), the page in headless Chromium polls it and shows the latest
tick's statuses, the server stops by itself after ``--watch-hold``. Served on another
address than 127.0.0.1, every endpoint needs the token, and the page passes it on.
``--watch text`` prints the tree with the statuses of every tick."""

from __future__ import annotations

import json
import re
import selectors
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path
from urllib.parse import urlsplit

import pytest
from conftest import ROOT
from test_replay import OBJECTS, SEED, TREE, _chromium, _Nodes

from bt_search.cli import main
from bt_search.watch.live import LiveServer
from bt_search.watch.trace import NOT_TICKED, load_trace

HOLD = 5  # seconds the server keeps serving after the episode
TICK_PAUSE = 0.3  # seconds the subprocess waits after writing each tick, to watch it grow
# `bt-search` with every trace tick followed by a pause (the episode itself is ~0.1 s)
SLOW_CLI = (
    "import sys, time\n"
    "from bt_search.watch import trace\n"
    "write = trace.TraceWriter.on_tick\n"
    "def on_tick(self, bt, status):\n"
    "    write(self, bt, status)\n"
    f"    time.sleep({TICK_PAUSE})\n"
    "trace.TraceWriter.on_tick = on_tick\n"
    "from bt_search.cli import main\n"
    "sys.exit(main(sys.argv[1:]))\n"
)


def _get(url: str) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=5) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def _url_from(proc: subprocess.Popen, timeout: float = 30.0) -> tuple[str, list[str]]:
    """The live view's URL from the run's stderr (the lines read so far too)."""
    sel = selectors.DefaultSelector()
    sel.register(proc.stderr, selectors.EVENT_READ)
    lines: list[str] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if sel.select(timeout=0.5):
            line = proc.stderr.readline()
            if not line:
                break
            lines.append(line)
            if line.startswith("live view: http://"):
                return line.split()[-1], lines
    raise AssertionError(f"no live view URL on stderr: {lines}")


def _listening(port: int) -> list[str]:
    """The local addresses (hex, as /proc/net/tcp writes them) that listen on ``port``."""
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        p = Path(table)
        if not p.exists():
            continue
        for row in p.read_text().splitlines()[1:]:
            local, state = row.split()[1], row.split()[3]
            addr, hexport = local.split(":")
            if state == "0A" and int(hexport, 16) == port:  # 0A: LISTEN
                out.append(addr)
    return out


def test_live_page_follows_the_episode(tmp_path):
    trace_dir = tmp_path / "t"
    cmd = [sys.executable, "-c", SLOW_CLI, "run", str(TREE), "--heap-size", "5"]
    cmd += ["--seed", SEED, *OBJECTS, "--trace", str(trace_dir)]
    cmd += ["--watch", "--watch-hold", str(HOLD)]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        url, _ = _url_from(proc)
        parts = urlsplit(url)
        assert parts.hostname == "127.0.0.1"
        listening = _listening(parts.port)
        if Path("/proc/net/tcp").exists():
            assert listening == ["0100007F"], listening  # 127.0.0.1, nothing else

        counts, deadline = [], time.monotonic() + 20
        while time.monotonic() < deadline:
            code, body = _get(url + "trace.json?since=0")
            assert code == 200
            live = json.loads(body)
            counts.append(live["n_ticks"])
            if live["done"]:
                break
            time.sleep(0.05)
        assert live["done"] and live["result"]["success"]
        assert counts == sorted(counts)  # the tick count grows, seen on the way...
        assert counts[0] < 5 and len(set(counts)) >= 3, counts

        t = load_trace(trace_dir)  # ...to the episode's, with the trace's statuses
        assert counts[-1] == len(t.ticks) == len(live["ticks"]) == 5
        for got, rec in zip(live["ticks"], t.ticks, strict=True):
            assert got["tick"] == rec["tick"] and got["status"] == rec["status"]
            assert got["nodes"] == rec["nodes"]
            assert got["look"] is None or got["look"] in live["looks"]
        later = json.loads(_get(url + "trace.json?since=3")[1])
        assert [x["tick"] for x in later["ticks"]] == [4, 5]
        assert _get(url + "nothing")[0] == 404

        # the page starts with no ticks and polls for them
        page = _get(url)[1].decode()
        assert '"ticks":[]' in page and '"live":' in page
        dom = _Nodes()
        dom.feed(_chromium(tmp_path / "profile", url, "--dump-dom"))
        assert dom.tick == "5"
        last = t.ticks[-1]["nodes"]
        assert dom.status == {n["id"]: last.get(n["id"], {}).get("status", NOT_TICKED)
                              for n in t.nodes}  # fmt: skip
        assert dom.status[t.nodes[0]["id"]] == "SUCCESS"

        rc = proc.wait(timeout=HOLD + 20)  # the server stops by itself
        assert rc == 0, proc.stderr.read()
        assert "SUCCESS in 4 actions" in proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)


def test_watch_text_prints_every_tick(tmp_path, capsys):
    trace_dir = tmp_path / "t"
    args = ["run", str(TREE), "--heap-size", "5", "--seed", SEED, *OBJECTS]
    assert main([*args, "--trace", str(trace_dir), "--watch", "text"]) == 0
    out = capsys.readouterr().out
    t = load_trace(trace_dir)
    assert out.count("--- tick ") == len(t.ticks) == 5  # not a terminal: appended frames
    assert "\x1b[" not in out
    frames = out.split("--- tick ")[1:]
    assert frames[-1].splitlines()[0] == "5: SUCCESS"
    # every tick, every node: the status and message the trace (and so the pages) give,
    # "not ticked" for a node that did not tick (issue 19: not py_trees' INVALID)
    words = "|".join(["SUCCESS", "FAILURE", "RUNNING", "INVALID", NOT_TICKED])
    line_re = re.compile(rf" \[({words})\](?: -- (.*))?$")
    for frame, rec in zip(frames, t.ticks, strict=True):
        lines = frame.rstrip("\n").splitlines()
        assert lines[0] == f"{rec['tick']}: {rec['status']}"
        if rec is not t.ticks[-1]:  # (after the last frame: the run's summary)
            assert len(lines) == 1 + len(t.nodes)  # pre-order, one node a line
        for line, node in zip(lines[1:], t.nodes, strict=False):
            assert node["name"] in line
            want = rec["nodes"][node["id"]]
            got = line_re.search(line)
            assert got and got.groups() == (want["status"], want["message"] or None), (line, want)
    assert "[INVALID]" not in out and f"[{NOT_TICKED}]" in frames[-1]
    # the live server on that trace, in this process: 127.0.0.1 only, stops on exit
    with LiveServer(trace_dir) as server:
        assert server.address[0] == "127.0.0.1"
        body = json.loads(_get(server.url + "trace.json")[1])
        assert body["n_ticks"] == 5 and body["done"]
    assert not server.thread.is_alive()


@pytest.mark.parametrize("bad", [["--watch", "nope"], ["--port", "-1"]])
def test_watch_arguments(bad, capsys):
    with pytest.raises(SystemExit):
        main(["run", str(TREE), *bad])


def test_watch_text_on_a_terminal_redraws():
    import io

    import py_trees

    from bt_search.watch.live import TextWatch

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    root = py_trees.composites.Sequence("root", memory=False)
    root.add_child(py_trees.behaviours.Success("done"))
    bt = py_trees.trees.BehaviourTree(root)
    stream = Tty()
    watch = TextWatch(stream)
    for _ in range(2):
        bt.tick()
        watch.on_tick(bt, root.status)
    frames = stream.getvalue().split(TextWatch.CLEAR)
    assert frames[0] == "" and len(frames) == 3  # clear, then the whole tree, each tick
    assert frames[2].startswith("tick 2: SUCCESS\n") and "[SUCCESS]" in frames[2]
    # a tree without a tick recorder: its first frame already says "not ticked", not
    # py_trees' INVALID, for a node that never ticked
    root = py_trees.composites.Selector("root", memory=False)
    root.add_children([py_trees.behaviours.Success("first"), py_trees.behaviours.Failure("second")])
    bt = py_trees.trees.BehaviourTree(root)
    stream = io.StringIO()
    watch = TextWatch(stream)
    for _ in range(2):
        bt.tick()
        watch.on_tick(bt, root.status)
    frames = stream.getvalue().split("--- ")[1:]
    for frame in frames:
        assert frame.rstrip("\n").splitlines()[1:] == [
            'selector "root" [SUCCESS]',
            '|-- Success "first" [SUCCESS] -- success',
            f'`-- Failure "second" [{NOT_TICKED}]',
        ], frame


def _post(url: str, body: bytes) -> int:
    req = urllib.request.Request(url, body, {"Content-Type": "application/json"}, method="POST")
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status
    except urllib.error.HTTPError as e:
        return e.code


@pytest.mark.parametrize("with_supervisor", [True, False])
def test_token_on_every_endpoint_off_localhost(tmp_path, with_supervisor):
    """On 127.0.0.2 (not 127.0.0.1: as with --host) the page, /trace.json, a choice and a
    path that does not exist all answer 403 without the token or with a wrong one; the
    URL carries it in the query, and the page in headless Chromium passes it on to its
    own requests (it reads the trace to its end)."""
    from bt_search.run.supervisor import Question, Supervisor
    from bt_search.watch.trace import FORMAT, VERSION

    tree = {"name": "t", "file": "t.yaml", "params": {}, "nodes": []}
    header = {"kind": "header", "format": FORMAT, "version": VERSION, "tree": tree}
    end = {"kind": "end", "ticks": 0, "result": {"success": False, "n_actions": 0}}
    (tmp_path / "trace.jsonl").write_text(json.dumps(header) + "\n" + json.dumps(end) + "\n")
    sup = Supervisor(name="page") if with_supervisor else None
    with LiveServer(tmp_path, supervisor=sup, host="127.0.0.2") as server:
        token = server.token
        assert token and server.url == f"http://127.0.0.2:{server.address[1]}/?token={token}"
        base = server.url.split("?")[0]
        for path in ("", "index.html", "trace.json?since=0", "nothing", "images/obs_001.png"):
            sep = "&" if "?" in path else "?"
            assert _get(base + path)[0] == 403, path
            assert _get(f"{base}{path}{sep}token=wrong")[0] == 403, path
            code = _get(f"{base}{path}{sep}token={token}")[0]
            assert code == (404 if path.startswith(("nothing", "images")) else 200), path
        good = json.dumps({"object": 1, "primitive": "grasp"}).encode()
        with_token = json.dumps({"object": 1, "primitive": "grasp", "token": token}).encode()
        for body in (good, b"not json", json.dumps({"token": "wrong"}).encode()):
            assert _post(base + "choose", body) == 403
        assert _post(base + "choose?token=wrong", with_token) == 403
        assert _post(base + "nothing", good) == 403
        if with_supervisor:
            sup.ask(Question(visible={1: 100}, target_id=1))
            assert _post(base + "choose", with_token) == 200  # the token in the body
            sup.ask(Question(visible={1: 100}, target_id=1))
            assert _post(base + "choose?token=" + token, good) == 200  # or in the query
        else:
            assert _post(base + "choose?token=" + token, good) == 404
        dom = _chromium(tmp_path / "profile", server.url, "--dump-dom")
        assert re.search(r'<body[^>]*data-live="done"', dom), dom[:500]
