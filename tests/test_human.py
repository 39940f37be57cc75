"""The human supervisor (trees/human.yaml, docs/traces.md#human-supervisor): an episode
whose choices arrive through the live page's ``POST /choose``, as the page's Grasp/Push
buttons send them (the object picked through the label image the page clicks on), the
token rule, the terminal supervisor through stdin, the scripted clicker, and real
clicks in headless Chromium (tests/cdp_pipe.py)."""

from __future__ import annotations

import base64
import json
import subprocess
import sys
import time
import urllib.error
import urllib.request
from urllib.parse import urlsplit

import numpy as np
import py_trees
import pytest
from conftest import ROOT, TREES
from test_live import _get, _url_from

from bt_search.language.loader import load_tree
from bt_search.run.episode import run_episode
from bt_search.run.supervisor import Choice, Question, ScriptedSupervisor, Supervisor, parse_choice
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
    leaf asks again), then q gives up."""
    cmd = CLI + ["run", str(TREE), "--heap-size", "5", "--seed", "1", "--supervisor", "terminal"]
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


def test_a_real_click_in_chromium(tmp_path):
    """The person's part done in headless Chromium: click the target in the bin picture
    (its pixel from the label image), then the Grasp button, until the episode ends."""
    from cdp_pipe import CHROMIUM, Browser

    assert CHROMIUM.exists(), f"{CHROMIUM} is missing: `make` installs it"
    cmd = CLI + ["run", str(TREE), "--heap-size", "5", "--seed", "1", "--json"]
    cmd += ["--watch", "--watch-hold", "3"]  # --supervisor page: the default with --watch
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    browser = None
    clicked = []
    try:
        url, _ = _url_from(proc)
        base = url.split("#")[0]
        browser = Browser(tmp_path / "profile")
        browser.goto(url)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            data = json.loads(_get(base + "trace.json?since=0")[1])
            if data["done"]:
                break
            q = data.get("question")
            shown = browser.eval('document.getElementById("choose").getAttribute("data-open")')
            tick = browser.eval('document.body.getAttribute("data-tick")')
            latest = data["ticks"][-1]["look"] if data["ticks"] else None
            ticks = data["ticks"]
            on_page = ticks[int(tick) - 1]["look"] if tick and int(tick) <= len(ticks) else None
            if q is None or shown != "yes" or latest is None or on_page != latest:
                time.sleep(0.1)  # the page shows the bin the question is about
                continue
            look = data["looks"][latest]
            u, v, _ = _pixel_of(look, q["target_id"])
            r = browser.rect("#binimg")
            x = r["x"] + (u + 0.5) / look["width"] * r["width"]
            y = r["y"] + (v + 0.5) / look["height"] * r["height"]
            browser.click(x, y)
            selected = browser.eval('document.body.getAttribute("data-selected")')
            assert selected == str(q["target_id"]), selected
            browser.click_element("#grasp")
            for _ in range(50):
                if browser.eval('document.body.getAttribute("data-sent")'):
                    break
                time.sleep(0.05)
            if browser.eval('document.body.getAttribute("data-sent")') == "200":
                clicked.append(q["target_id"])
            browser.eval('document.body.removeAttribute("data-sent")')
            time.sleep(0.3)
        out, err = proc.communicate(timeout=15)
    finally:
        if browser is not None:
            browser.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
    assert _steered(proc, out, err, clicked)["steps"][-1]["target"]
