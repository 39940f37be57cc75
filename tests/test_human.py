"""The human supervisor (trees/human.yaml, docs/traces.md#human-supervisor): an episode
whose choices arrive through the live page's ``POST /choose``, as the page's Grasp/Push
buttons send them (the object picked through the label image the page clicks on), the
token rule, the terminal supervisor through stdin, the scripted clicker, real clicks in
headless Chromium (tests/cdp_pipe.py), a region drawn by a real drag there and posted
directly, and a bench with the scripted clicker."""

from __future__ import annotations

import base64
import json
import subprocess
import sys
import time
import urllib.error
import urllib.request
from functools import partial
from urllib.parse import urlsplit

import numpy as np
import py_trees
import pytest
from conftest import ROOT, TREES
from test_live import _get, _url_from

from bt_search.language.loader import load_tree
from bt_search.run.episode import run_episode
from bt_search.run.supervisor import (
    Choice,
    Question,
    ScriptedSupervisor,
    Supervisor,
    object_in_region,
    parse_choice,
    parse_region,
)
from bt_search.watch.live import LiveServer

TREE = TREES / "human.yaml"
CLI = [sys.executable, "-m", "bt_search.cli"]


@pytest.fixture(autouse=True)
def clear_blackboard():
    yield
    py_trees.blackboard.Blackboard.clear()


def _post(url: str, body: dict) -> tuple[int, dict]:
    req = urllib.request.Request(
        url, json.dumps(body).encode(), {"Content-Type": "application/json"}, method="POST"
    )
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def _pixel_of(look: dict, object_id: int) -> tuple[int, int, np.ndarray]:
    """A pixel (u, v) of ``object_id`` in a look's label image (row-major bytes, 255: no
    object), and the label image."""
    labels = np.frombuffer(base64.b64decode(look["labels"]), np.uint8)
    labels = labels.reshape(look["height"], look["width"])
    vs, us = np.nonzero(labels == object_id)
    return int(us[len(us) // 2]), int(vs[len(vs) // 2]), labels


def _click(data: dict, looks: dict, object_id: int) -> int:
    """What the page's click handler finds at a pixel of ``object_id`` in the latest
    tick's picture."""
    u, v, labels = _pixel_of(looks[data["ticks"][-1]["look"]], object_id)
    return int(labels[v, u])


def _steered(proc: subprocess.Popen, out: str, err: str, chosen: list[int]) -> dict:
    """The run's result, after checking that it succeeded with the objects chosen."""
    assert proc.returncode == 0, err
    result = json.loads(out)
    assert chosen and result["success"], (chosen, result)
    assert [s["object"] for s in result["steps"]] == chosen[: len(result["steps"])]
    return result


def test_page_supervisor_drives_an_episode(tmp_path):
    trace = tmp_path / "t"
    cmd = CLI + ["run", str(TREE), "--heap-size", "5", "--seed", "1", "--trace", str(trace)]
    cmd += ["--watch", "--supervisor", "page", "--json", "--watch-hold", "2"]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        url, _ = _url_from(proc)
        parts = urlsplit(url)
        assert parts.hostname == "127.0.0.1"
        token = parts.fragment.removeprefix("token=")
        base = url.split("#")[0]
        page = _get(base)[1].decode()
        for needle in ('id="grasp"', 'id="push"', 'id="giveup"', 'img.addEventListener("click"',
                       '"choose":"/choose"', "body.token = TOKEN"):  # fmt: skip
            assert needle in page, needle
        looks: dict = {}
        sent = []
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            data = json.loads(_get(base + "trace.json?since=0")[1])
            looks.update(data["looks"])
            if data["done"]:
                break
            q = data.get("question")
            if q is None or not data["ticks"]:
                time.sleep(0.05)
                continue
            if not sent:  # first: a wrong token is refused, and the question stays open
                assert _post(base + "choose", {"object": 0, "primitive": "grasp",
                                               "token": "wrong"})[0] == 403  # fmt: skip
            oid = _click(data, looks, q["target_id"])
            assert oid == q["target_id"] and oid in q["visible"]
            code, _ = _post(base + "choose", {"object": oid, "primitive": "grasp", "token": token})
            assert code in (200, 409)  # 409: the tree took an earlier answer meanwhile
            if code == 200:
                sent.append(oid)
            time.sleep(0.1)
        out, err = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
    assert _steered(proc, out, err, sent)["steps"][-1]["target"]


def test_choose_token_rule(tmp_path):
    """On 127.0.0.1 a given token is checked and a missing one is fine; where the token is
    required (another host) a missing one is refused. No open question: 409."""
    (tmp_path / "trace.jsonl").write_text("")
    sup = Supervisor(name="page")
    with LiveServer(tmp_path, supervisor=sup) as server:
        base = server.url.split("#")[0]
        assert server.url.endswith("#token=" + server.token)
        assert _post(base + "choose", {"object": 1, "primitive": "grasp"})[0] == 409
        sup.ask(Question(visible={1: 100}, target_id=1))
        assert _post(base + "choose", {"object": 1, "primitive": "grasp", "token": "x"})[0] == 403
        assert _post(base + "choose", {"object": 1, "primitive": "jump"})[0] == 400
        assert _post(base + "choose", {"object": 1, "primitive": "push"})[0] == 200
        assert sup.poll() == Choice(1, "push")
        server.httpd.RequestHandlerClass.token_required = True  # as on --host 0.0.0.0
        sup.ask(Question(visible={1: 100}, target_id=1))
        assert _post(base + "choose", {"object": 1, "primitive": "grasp"})[0] == 403
        good = {"object": 1, "primitive": "grasp", "token": server.token}
        assert _post(base + "choose", good)[0] == 200
        assert sup.poll() == Choice(1, "grasp")


def test_terminal_supervisor_through_stdin():
    """Typed-ahead answers: a push on object 0, an id that is not visible (rejected, so the
    leaf asks again), then q gives up (on a heap of the convex set, whose target is 4)."""
    cmd = CLI + ["run", str(TREE), "--heap-size", "5", "--seed", "1", "--objects", "convex"]
    cmd += ["--supervisor", "terminal"]
    done = subprocess.run(
        cmd + ["--json"], cwd=ROOT, input="0 push\n99 grasp\nq\n", capture_output=True,
        text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert [(s["primitive"], s["object"]) for s in result["steps"]] == [("push", 0)]
    assert not result["success"] and result["failure_mode"] == "no_action"
    assert "gave up" in result["failure_message"]
    assert "supervisor: visible objects: 0, 1, 2, 3, 4 (target)" in done.stderr
    assert "not possible: object 99 is not visible" in done.stderr


def test_parse_choice():
    assert parse_choice("3 push") == Choice(3, "push")
    assert parse_choice(" 7 ") == Choice(7, "grasp")
    assert parse_choice("2 p") == Choice(2, "push")
    assert parse_choice("q") == Choice(None, "give_up")
    for bad in ("", "x grasp", "3 poke"):
        with pytest.raises(ValueError):
            parse_choice(bad)


def test_scripted_rule():
    q = Question(visible={1: 50, 2: 300, 3: 100}, target_id=None)
    assert ScriptedSupervisor.decide(q) == Choice(2, "grasp")
    q = Question(visible={1: 50, 2: 300}, target_id=1, last_step=(1, "suction", "dropped"))
    assert ScriptedSupervisor.decide(q) == Choice(1, "push")
    tried = {Choice(1, "push"), Choice(1, "grasp")}
    assert ScriptedSupervisor.decide(q, tried) == Choice(2, "grasp")
    assert ScriptedSupervisor.decide(Question(visible={}, target_id=None)).primitive == "give_up"


def test_scripted_episode_in_process(backend, planner):
    heap = backend.generate_heap(5, seed=1)
    tree = load_tree(TREE)
    sup = ScriptedSupervisor()
    r = run_episode(tree, backend, heap, 1, planner=planner, services={"supervisor": sup})
    assert r.success and r.steps[-1].target


def test_without_a_supervisor_the_leaf_fails(backend, planner):
    heap = backend.generate_heap(5, seed=1)
    r = run_episode(load_tree(TREE), backend, heap, 1, planner=planner)
    assert not r.success and "no supervisor service" in r.failure_message


def _xy(rect: dict, look: dict, u: float, v: float) -> tuple[float, float]:
    """The viewport point of the centre of pixel (u, v) of ``look`` in the picture ``rect``."""
    return (
        rect["x"] + (u + 0.5) / look["width"] * rect["width"],
        rect["y"] + (v + 0.5) / look["height"] * rect["height"],
    )


def _steer_in_chromium(tmp_path, select, extra: tuple = (), seconds: float = 20) -> tuple:
    """Run trees/human.yaml on the 5-object heap of seed 1 with the live page, open it in
    headless Chromium and, for each question, once the page shows the bin it is about,
    call ``select(browser, question, look, xy)`` (``xy(u, v)``: the viewport point of a
    pixel of the look) and press Grasp. Returns the result (after :func:`_steered`) and
    what the page said of each choice taken."""
    from cdp_pipe import CHROMIUM, Browser

    assert CHROMIUM.exists(), f"{CHROMIUM} is missing: `make` installs it"
    cmd = CLI + ["run", str(TREE), "--heap-size", "5", "--seed", "1", "--json"]
    cmd += ["--watch", "--watch-hold", "3", *extra]  # --supervisor page: the default
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    browser = None
    chosen, said = [], []
    attr = 'document.body.getAttribute("{}")'.format
    try:
        url, _ = _url_from(proc)
        base = url.split("#")[0]
        browser = Browser(tmp_path / "profile")
        browser.goto(url)
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            data = json.loads(_get(base + "trace.json?since=0")[1])
            if data["done"]:
                break
            q = data.get("question")
            shown = browser.eval('document.getElementById("choose").getAttribute("data-open")')
            tick = browser.eval(attr("data-tick"))
            ticks = data["ticks"]
            latest = ticks[-1]["look"] if ticks else None
            on_page = ticks[int(tick) - 1]["look"] if tick and int(tick) <= len(ticks) else None
            if q is None or shown != "yes" or latest is None or on_page != latest:
                time.sleep(0.1)  # the page shows the bin the question is about
                continue
            look = data["looks"][latest]
            select(browser, q, look, partial(_xy, browser.rect("#binimg"), look))
            browser.click_element("#grasp")
            for _ in range(50):
                if browser.eval(attr("data-sent")):
                    break
                time.sleep(0.05)
            if browser.eval(attr("data-sent")) == "200":
                chosen.append(q["target_id"])
                said.append(browser.eval('document.getElementById("sent").textContent'))
            browser.eval('document.body.removeAttribute("data-sent")')
            time.sleep(0.3)
        out, err = proc.communicate(timeout=15)
    finally:
        if browser is not None:
            browser.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
    return _steered(proc, out, err, chosen), said


def test_a_real_click_in_chromium(tmp_path):
    """The person's part done in headless Chromium: click the target in the bin picture
    (its pixel from the label image), then the Grasp button, until the episode ends."""

    def click(browser, q: dict, look: dict, xy) -> None:
        u, v, _ = _pixel_of(look, q["target_id"])
        browser.click(*xy(u, v))
        selected = browser.eval('document.body.getAttribute("data-selected")')
        assert selected == str(q["target_id"]), selected

    result, _ = _steer_in_chromium(tmp_path, click)
    assert result["steps"][-1]["target"]


def _masks(**boxes: tuple[int, int, int, int]) -> dict[int, np.ndarray]:
    """Boolean 20 x 30 masks, ``o3=(u0, v0, u1, v1)``: object 3 on that box (ends included)."""
    out = {}
    for name, (u0, v0, u1, v1) in boxes.items():
        m = np.zeros((20, 30), bool)
        m[v0 : v1 + 1, u0 : u1 + 1] = True
        out[int(name[1:])] = m
    return out


def test_object_in_region():
    masks = _masks(o1=(0, 0, 9, 9), o2=(10, 0, 29, 19), o5=(0, 12, 4, 19))
    # 10 columns of object 1 (rows 0-1) and 3 of object 2: object 1
    assert object_in_region(masks, (0, 0, 12, 1)) == (1, {1: 20, 2: 6})
    assert object_in_region(masks, (8, 5, 11, 5)) == (1, {1: 2, 2: 2})  # a tie: smaller id
    assert object_in_region(masks, (5, 10, 9, 11))[0] is None  # between the masks
    assert object_in_region(masks, (-50, 15, 2, 99)) == (5, {5: 15})  # clipped to the image
    assert object_in_region(masks, (40, 0, 60, 5))[0] is None  # off the image
    assert object_in_region(masks, (-9, -9, -1, -1))[0] is None
    assert parse_region([12, 9.7, 3, 1]) == (3, 1, 12, 9)  # any two corners
    for bad in ([1, 2, 3], "1,2,3,4", [1, 2, 3, None], [1, 2, 3, float("nan")], [1, 2, True, 4]):
        with pytest.raises(ValueError):
            parse_region(bad)


def test_choose_a_region_over_http(tmp_path):
    """POST /choose with a region: the object with the largest overlap is taken (and
    named in the answer); a region on no object is 422 and leaves the question open."""
    (tmp_path / "trace.jsonl").write_text("")
    sup = Supervisor(name="page")
    masks = _masks(o1=(0, 0, 9, 9), o2=(10, 0, 29, 19))
    with LiveServer(tmp_path, supervisor=sup) as server:
        base = server.url.split("#")[0] + "choose"
        body = {"region": [5, 0, 14, 3], "primitive": "push", "token": server.token}
        assert _post(base, body)[0] == 409  # no question open
        sup.ask(Question(visible={1: 100, 2: 400}, target_id=2, masks=masks))
        code, answer = _post(base, body | {"region": [0, 12, 9, 19]})  # the gap under 1
        assert code == 422 and "overlaps no visible object" in answer["error"], answer
        assert sup.current() is not None and sup.poll() is None  # still open, nothing taken
        for bad in ({"region": [1, 2]}, {"region": [0, 0, 5, 5], "object": 1},
                    {"region": [0, 0, 5, 5], "primitive": "give_up"}):  # fmt: skip
            assert _post(base, body | bad)[0] == 400, bad
        code, answer = _post(base, body | {"region": [14, 3, 5, 0]})  # 5x4 of 1, 5x4 of 2
        assert code == 200 and answer == {"ok": True, "object": 1}
        choice = sup.poll()
        assert choice == Choice(1, "push") and choice.region == (5, 0, 14, 3)


def _drag(browser, x0: float, y0: float, x1: float, y1: float, steps: int = 6) -> None:
    """A real drag: the left button pressed at (x0, y0), moved, released at (x1, y1)."""
    press = {"button": "left", "clickCount": 1}
    browser.send("Input.dispatchMouseEvent", {"type": "mousePressed", "x": x0, "y": y0, **press})
    for i in range(1, steps + 1):
        x, y = x0 + (x1 - x0) * i / steps, y0 + (y1 - y0) * i / steps
        ev = {"type": "mouseMoved", "x": x, "y": y, "button": "left", "buttons": 1}
        browser.send("Input.dispatchMouseEvent", ev)
    browser.send("Input.dispatchMouseEvent", {"type": "mouseReleased", "x": x1, "y": y1, **press})


def _inner_box(labels: np.ndarray, object_id: int, half: int) -> tuple[int, int, int, int]:
    """A (2 half + 1)-pixel square (u0, v0, u1, v1) wholly inside ``object_id``'s mask, or
    the largest that fits around its most inner pixel."""
    import cv2

    mask = (labels == object_id).astype(np.uint8)
    inner = cv2.distanceTransform(np.pad(mask, 1), cv2.DIST_C, 3)[1:-1, 1:-1]
    v, u = np.unravel_index(int(np.argmax(inner)), inner.shape)
    h = int(min(half, max(0, inner[v, u] - 1)))
    return int(u - h), int(v - h), int(u + h), int(v + h)


def _empty_box(labels: np.ndarray, size: int = 6) -> tuple[int, int, int, int]:
    """A ``size``-pixel square with no object in it, the one nearest the picture's centre
    (its top edge lies under the page's sticky header once the picture is scrolled to)."""
    import cv2

    free = (labels == 255).astype(np.uint8)
    inner = cv2.distanceTransform(np.pad(free, 1), cv2.DIST_C, 3)[1:-1, 1:-1]
    vs, us = np.nonzero(inner > size)
    assert len(us), "no free square"
    h, w = labels.shape
    k = int(np.argmin((us - w / 2) ** 2 + (vs - h / 2) ** 2))
    return int(us[k]), int(vs[k]), int(us[k]) + size - 1, int(vs[k]) + size - 1


def test_a_drawn_region_in_chromium(tmp_path):
    """The person drags rectangles on the bin picture in headless Chromium: one over no
    object is refused on the page (no choice can be sent), one inside the target selects
    it, and Grasp sends the region, which the tree maps to the target, until the episode
    ends."""
    from bt_search.watch.trace import load_trace

    attr = 'document.body.getAttribute("{}")'.format
    refused = []

    def drag(browser, q: dict, look: dict, xy) -> None:
        labels = _pixel_of(look, q["target_id"])[2]
        if not refused:  # first a region on no object: refused, with the reason shown
            u0, v0, u1, v1 = _empty_box(labels)
            _drag(browser, *xy(u0, v0), *xy(u1, v1))
            assert browser.eval(attr("data-refused")) == f"{u0},{v0},{u1},{v1}"
            text = browser.eval('document.getElementById("selected").textContent')
            assert "overlaps no object" in text, text
            assert browser.eval('document.getElementById("grasp").disabled') is True
            assert browser.eval('document.getElementById("regionbox").className') == "refused"
            refused.append(text)
        u0, v0, u1, v1 = _inner_box(labels, q["target_id"], 3)
        _drag(browser, *xy(u1, v1), *xy(u0, v0))  # corner to corner, either way
        assert browser.eval(attr("data-region")) == f"{u0},{v0},{u1},{v1}"
        assert browser.eval(attr("data-selected")) == str(q["target_id"])

    trace = tmp_path / "t"
    result, said = _steer_in_chromium(tmp_path, drag, ("--trace", str(trace)), seconds=25)
    assert refused and result["steps"][-1]["target"]
    assert all("(the largest overlap with the region)" in s for s in said), said
    messages = [n["message"] for t in load_trace(trace).ticks for n in t["nodes"].values()]
    assert any("(largest overlap with region [" in m for m in messages)


def test_bench_with_a_scripted_supervisor(tmp_path, capsys):
    """A bench of trees/human.yaml on 2 heaps of the convex set (where the clicker
    succeeds on both) with the scripted clicker: every episode is the one ``run
    --supervisor script:...`` gives on that heap; page and terminal (and no supervisor at
    all) are one-line usage errors."""
    from bt_search.cli import main
    from bt_search.study.datasets import heap_seed
    from bt_search.study.results import RESULTS, read_results

    script = "script:largest_visible_target_first"
    out = tmp_path / "bench"
    args = ["bench", str(TREE), "--heap-size", "5", "--count", "2", "--seed", "1"]
    args += ["--objects", "convex"]
    assert main(args + ["--workers", "1", "--supervisor", script, "--out", str(out),
                        "--trace-first", "1"]) == 0  # fmt: skip
    err = capsys.readouterr().err
    assert "differs" not in err and "no result record" not in err
    records = sorted(read_results(out / RESULTS), key=lambda r: r["index"])
    assert [r["index"] for r in records] == [0, 1] and all("error" not in r for r in records)
    for r in records:
        seed = heap_seed(1, r["index"])
        assert main(["run", str(TREE), "--heap-size", "5", "--seed", str(seed),
                     "--objects", "convex", "--supervisor", script, "--json"]) == 0  # fmt: skip
        alone = json.loads(capsys.readouterr().out)
        assert r["success"] and r["n_actions"] >= 1
        assert r["steps"] == alone["steps"] and r["success"] == alone["success"]
    for bad, says in ((["--supervisor", "page"], "a bench takes script:RULE only"),
                      (["--supervisor", "terminal"], "a bench takes script:RULE only"),
                      (["--supervisor", "script:nope"], "unknown script 'nope'"),
                      ([], "has human_select: give --supervisor script:RULE")):  # fmt: skip
        assert main(args + bad + ["--out", str(tmp_path / "no")]) == 2
        err = capsys.readouterr().err.strip()
        assert says in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "no").exists()
