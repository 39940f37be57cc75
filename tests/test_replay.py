"""The replay page (``bt-search replay``, docs/traces.md#replay) opened in a real headless
Chromium (Debian's ``chromium``, which ``make`` installs): the DOM after the page's
script ran shows, at the tick that ``#tick=N`` selects, each node's status as the trace
recorded it; a screenshot is a real picture; the page fetches nothing from the network;
each action is drawn where it acts (projected through the look's camera model)."""

from __future__ import annotations

import json
import re
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import pytest
from conftest import TREES

from bt_search.cli import main
from bt_search.watch.trace import NOT_TICKED, load_trace

CHROMIUM = Path("/usr/bin/chromium")
TREE = TREES / "largest_first_push.yaml"
# five objects of the convex set (heap 1 of test_traces.py's dataset): grasp, grasp, push,
# grasp; 5 ticks
SEED = "457190280"
OBJECTS = ["--objects", "convex"]
ROOT_ID = "largest_first_push.yaml:10:3"
EXTRACTED_ID = "largest_first_push.yaml:11:7"
PLAN_GRASP_ID = "largest_first_push.yaml:24:19"
PUSH_BRANCH_ID = "largest_first_push.yaml:26:19"
PLAN_PUSH_ID = "largest_first_push.yaml:26:69"


@pytest.fixture(scope="module")
def page(tmp_path_factory) -> tuple[Path, Path]:
    """(trace folder, replay page) of one traced episode."""
    tmp = tmp_path_factory.mktemp("replay")
    trace, html = tmp / "t", tmp / "episode.html"
    args = ["run", str(TREE), "--heap-size", "5", "--seed", SEED, *OBJECTS]
    assert main([*args, "--trace", str(trace)]) == 0
    assert main(["replay", str(trace), "-o", str(html)]) == 0
    return trace, html


def _chromium(tmp: Path, url: str, *extra: str) -> str:
    assert CHROMIUM.exists(), (
        f"{CHROMIUM} is missing: `make` installs it (apt-get install chromium)"
    )
    cmd = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic"]
    cmd += ["--no-first-run", "--disable-background-networking", "--disable-component-update"]
    cmd += ["--disable-sync", f"--user-data-dir={tmp}", "--virtual-time-budget=3000", *extra, url]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=True)
    return done.stdout


class _Nodes(HTMLParser):
    """``data-node-id`` -> ``data-status`` of every element that has both."""

    def __init__(self) -> None:
        super().__init__()
        self.status: dict[str, str] = {}
        self.tick: str | None = None

    def handle_starttag(self, tag: str, attrs: list) -> None:
        a = dict(attrs)
        if "data-node-id" in a:
            self.status[a["data-node-id"]] = a.get("data-status")
        if tag == "body":
            self.tick = a.get("data-tick")


def _statuses(html: Path, tick: int, tmp: Path) -> _Nodes:
    p = _Nodes()
    p.feed(_chromium(tmp, f"{html.resolve().as_uri()}#tick={tick}", "--dump-dom"))
    return p


def test_statuses_at_a_tick_are_the_traces(page, tmp_path):
    trace_dir, html = page
    t = load_trace(trace_dir)
    assert len(t.ticks) == 5 and t.result["success"]
    ids = [n["id"] for n in t.nodes]
    for tick in (2, 3, 5):
        dom = _statuses(html, tick, tmp_path / f"profile{tick}")
        assert dom.tick == str(tick)
        assert list(dom.status) == ids  # every node drawn, in tree order
        assert dom.status == {i: s["status"] for i, s in t.ticks[tick - 1]["nodes"].items()}
        if tick == len(t.ticks):  # the last tick: only the root and target_extracted ticked
            ticked = {i for i, s in dom.status.items() if s != NOT_TICKED}
            assert ticked == {ROOT_ID, EXTRACTED_ID}
            assert dom.status[ROOT_ID] == "SUCCESS"
        elif tick == 3:  # the push: no grasp, plan_push chose it
            assert t.ticks[tick - 1]["chooser"]["id"] == PLAN_PUSH_ID
            assert dom.status[PLAN_GRASP_ID] == "FAILURE"
            assert dom.status[PLAN_PUSH_ID] == "SUCCESS"
        else:  # a grasp tick: plan_grasp chose the action, the push branch never ticked
            assert t.ticks[tick - 1]["chooser"]["id"] == PLAN_GRASP_ID
            assert dom.status[PLAN_GRASP_ID] == "SUCCESS"
            assert dom.status[PUSH_BRANCH_ID] == NOT_TICKED
            assert dom.status[EXTRACTED_ID] == "FAILURE"


def test_screenshot_is_a_picture(page, tmp_path):
    import cv2

    _, html = page
    png = tmp_path / "shot.png"
    url = f"{html.resolve().as_uri()}#tick=1"
    _chromium(tmp_path / "profile", url, "--window-size=1400,900", f"--screenshot={png}")
    img = cv2.imread(str(png))
    assert img is not None and img.shape[:2] == (900, 1400)
    # not a blank page: many colours (the bin picture, the status colours)
    assert len({tuple(px) for px in img[::7, ::7].reshape(-1, 3)}) > 200


def test_page_is_self_contained(page):
    text = page[1].read_text()
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:)?//""", text, re.I)
    assert not re.search(r"<(link|iframe)\b|<script[^>]*\bsrc\s*=|@import|url\(\s*['\"]?http", text)
    assert "data:image/png;base64," in text
    assert 'type="application/json"' in text


def test_replay_of_no_trace_is_a_usage_error(tmp_path, capsys):
    assert main(["replay", str(tmp_path), "-o", str(tmp_path / "x.html")]) == 2
    assert "no trace.jsonl" in capsys.readouterr().err


def test_bench_report_links_the_traced_episodes(tmp_path):
    out = tmp_path / "bench"
    args = ["bench", str(TREE), "--heap-size", "5", "--count", "1", "--seed", "2"]
    assert main(args + ["--workers", "1", "--trace-first", "1", "--out", str(out)]) == 0
    name = "largest_first_push-generated-5-1-2-0"
    link = f"- [{name}](traces/{name}.html): SUCCESS in 1 action"
    for _ in range(2):  # the run, then `bench --report` rebuilding it: one list, linked
        md = (out / "summary.md").read_text()
        assert md.count("## Traced episodes") == 1 and link in md
        assert (out / "traces" / f"{name}.html").read_text().startswith("<!DOCTYPE html>")
        assert main(["bench", "--report", str(out)]) == 0


def test_keys_step_and_clicks_fold(page, tmp_path):
    """A copy of the page with a script that presses keys and clicks (the page as
    written, plus events): Left from tick 3 is tick 2, Home tick 1, Right tick 2; a click
    on a composite's row folds its subtree."""
    _, html = page
    press = "".join(
        f'document.dispatchEvent(new KeyboardEvent("keydown", {{key: "{k}"}}));'
        for k in ("ArrowLeft", "Home", "ArrowRight")
    )
    click = f"document.querySelector('[data-node-id=\"{PUSH_BRANCH_ID}\"] > .row').click();"
    copy = tmp_path / "events.html"
    copy.write_text(html.read_text().replace("</body>", f"<script>{press}{click}</script></body>"))
    dom = _chromium(tmp_path / "profile", f"{copy.as_uri()}#tick=3", "--dump-dom")
    assert re.search(r'<body[^>]*data-tick="2"', dom)
    folded = re.search(rf'<div class="([^"]*)" data-node-id="{re.escape(PUSH_BRANCH_ID)}"', dom)
    assert folded and "collapsed" in folded.group(1).split()


def test_hover_names_the_object_under_the_mouse(page, tmp_path):
    """The mouse over the target's centre (in a copy of the page, once the picture has
    loaded) makes the picture's tooltip name it; the corner shows no object."""
    trace_dir, html = page
    t = load_trace(trace_dir)
    target = t.ticks[0]["observation"]["target_id"]
    move = (
        'window.addEventListener("load", function () {'
        'const D = JSON.parse(document.getElementById("trace-data").textContent);'
        f'const c = D.looks["1"].centres["{target}"];'
        'const img = document.getElementById("binimg"), r = img.getBoundingClientRect();'
        "const at = function (u, v) { img.dispatchEvent(new MouseEvent('mousemove', {"
        "clientX: r.left + (u + 0.5) * D.scale, clientY: r.top + (v + 0.5) * D.scale}));"
        "return img.title; };"
        'document.body.setAttribute("data-hover", at(c[0], c[1]) + "|" + at(0, 0));'
        "});"
    )
    copy = tmp_path / "hover.html"
    copy.write_text(html.read_text().replace("</body>", f"<script>{move}</script></body>"))
    dom = _chromium(tmp_path / "profile", f"{copy.as_uri()}#tick=1", "--dump-dom")
    hover = re.search(r'data-hover="([^"]*)"', dom)
    assert hover and hover.group(1) == f"object {target} (target)|no object"


class _Marks(HTMLParser):
    """The SVG elements the page drew over the bin picture: (tag, attributes)."""

    def __init__(self) -> None:
        super().__init__()
        self.found: list[tuple[str, dict]] = []
        self._inside = False

    def handle_starttag(self, tag: str, attrs: list) -> None:
        a = dict(attrs)
        if a.get("id") == "overlay":
            self._inside = True
        elif self._inside and tag in ("circle", "line", "polyline", "text"):
            self.found.append((tag, a))

    def handle_endtag(self, tag: str) -> None:
        if tag == "svg":
            self._inside = False


def _on(labels, p, object_id: int, r: int = 1) -> bool:
    """Whether ``object_id`` is within ``r`` pixels of the point ``p`` (u, v)."""
    u, v = round(p[0]), round(p[1])
    return bool((labels[max(0, v - r) : v + r + 1, max(0, u - r) : u + r + 1] == object_id).any())


def test_actions_are_drawn_where_they_act(page, tmp_path):
    """Each tick's action, projected through its look's camera model, lands on the object
    it acts on in the look's label image (the suction cup and the jaws' centre on it, the
    push's path across it), and the page draws it there in Chromium."""
    import numpy as np

    from bt_search.watch.replay import SCALE, page_data

    trace_dir, html = page
    t = load_trace(trace_dir)
    ticks = {}
    for entry, rec in zip(page_data(t)["ticks"], t.ticks, strict=True):
        a, m = rec["action"], entry["marks"]
        if a is None:
            assert m is None
            continue
        assert m["kind"] == a["primitive"]
        labels = t.image(rec["tick"], "labels")
        if m["kind"] == "suction":
            assert _on(labels, m["point"], a["object"]), m
        elif m["kind"] == "parallel_jaw":
            (u1, v1), (u2, v2) = m["jaws"]
            assert _on(labels, ((u1 + u2) / 2, (v1 + v2) / 2), a["object"]), m
            assert 5 < np.hypot(u2 - u1, v2 - v1) < 60  # a jaw opening of a few cm
        else:
            path = np.linspace(m["start"], m["end"], 50)
            assert any(_on(labels, p, a["object"], 0) for p in path), m
        ticks.setdefault(m["kind"], (rec["tick"], m))
    assert set(ticks) == {"suction", "parallel_jaw", "push"}

    def at(p) -> tuple[float, float]:
        return (p[0] + 0.5) * SCALE, (p[1] + 0.5) * SCALE

    for kind, (tick, m) in ticks.items():
        dom = _Marks()
        dom.feed(_chromium(tmp_path / f"p{tick}", f"{html.resolve().as_uri()}#tick={tick}",
                           "--dump-dom"))  # fmt: skip
        drawn = {a.get("class"): (tag, a) for tag, a in dom.found}
        if kind == "suction":
            x, y = at(m["point"])
            cup = drawn["cup"][1]
            assert float(cup["cx"]) == pytest.approx(x) and float(cup["cy"]) == pytest.approx(y)
        else:
            start, end = m["jaws"] if kind == "parallel_jaw" else (m["start"], m["end"])
            line = drawn["jaws" if kind == "parallel_jaw" else "push"][1]
            got = [float(line[k]) for k in ("x1", "y1", "x2", "y2")]
            assert got == pytest.approx([*at(start), *at(end)])
            assert ("finger" if kind == "parallel_jaw" else "push-head") in drawn
        assert not any(tag == "text" for tag, _ in dom.found)  # no cross and label: v2 draws


def test_a_version_1_trace_marks_the_object(page, tmp_path):
    """A version 1 trace has no camera model: the page marks the acted-on object with a
    cross, as before."""
    import json
    import shutil

    from bt_search.watch.replay import page_data, write_replay
    from bt_search.watch.trace import TRACE_FILE

    trace_dir, _ = page
    old = tmp_path / "v1"
    shutil.copytree(trace_dir, old)
    lines = [json.loads(x) for x in (old / TRACE_FILE).read_text().splitlines()]
    lines[0]["version"] = 1
    for rec in lines[1:]:
        (rec.get("observation") or {}).pop("camera", None)
    (old / TRACE_FILE).write_text("".join(json.dumps(x) + "\n" for x in lines))
    assert all(e["marks"] is None for e in page_data(load_trace(old))["ticks"])
    html = write_replay(old, tmp_path / "v1.html")
    dom = _Marks()
    dom.feed(_chromium(tmp_path / "profile", f"{html.as_uri()}#tick=1", "--dump-dom"))
    assert [tag for tag, _ in dom.found] == ["circle", "line", "line", "text"]
    assert not any(a.get("class") for _, a in dom.found)


def test_page_files_ship_and_are_what_the_page_runs(page):
    """The page's skeleton, CSS and script are package data of ``bt_search.watch``
    (``page/replay.html``, ``.css``, ``.js``; the wheel carries them, pyproject.toml), and
    a page written from a trace is that skeleton with the CSS, the script, the title and
    the data filled in whole: its ``<style>`` is replay.css, its code ``<script>`` is
    replay.js, and no placeholder is left."""
    from importlib import resources

    from bt_search.watch.replay import PAGE_FILES, page_data

    folder = resources.files("bt_search.watch") / "page"
    files = {name: (folder / name).read_text(encoding="utf-8") for name in PAGE_FILES}
    skeleton, css, js = (files[f"replay.{x}"] for x in ("html", "css", "js"))
    assert "function buildNode(n)" in js and "function drawBlackboard(t)" in js
    assert "</script" not in js.lower() and "</style" not in css.lower()  # would end them
    trace_dir, html = page
    text = html.read_text(encoding="utf-8")
    # the page is the skeleton with each @NAME@ filled: the rest of it, byte for byte
    chunks = re.split(r"@(TITLE|CSS|JS|DATA)@", skeleton)
    names = chunks[1::2]
    assert names == ["TITLE", "CSS", "TITLE", "DATA", "JS"]
    pattern = "(.*?)".join(re.escape(c) for c in chunks[::2])
    m = re.fullmatch(pattern, text, re.S)
    assert m, "the page is not the skeleton filled in"
    filled = dict(zip(names, m.groups(), strict=False))
    assert m.group(1) == m.group(3) == "largest_first_push: episode replay"
    assert filled["CSS"] == css and filled["JS"] == js
    assert "<" not in filled["DATA"]  # every "<" of the data written as \u003c
    assert json.loads(filled["DATA"]) == json.loads(json.dumps(page_data(load_trace(trace_dir))))
    script = re.findall(r"<script>(.*?)</script>", text, re.S)
    assert script == ["\n" + js]  # the one code script: replay.js after the skeleton's newline
    leftovers = r"@[A-Z]+@|\{[A-Za-z_]\w*\}|%\(\w+\)[sd]|\{\{|\}\}"  # @X@, {x}, %(x)s, {{ }}
    assert not re.search(leftovers, script[0]) and not re.search(leftovers, filled["CSS"])


# -- image-only perception: the depth view, the tree's masks, the planner's candidates ------
IMAGE_RUN = ["--heap-size", "5", "--seed", "3", "--objects", "convex", "--perception", "image"]
IMAGE_RUN += ["--split", "test"]  # test_mask_ids.py's episode: two grasps, on mask 3 each


@pytest.fixture(scope="module")
def image_page(tmp_path_factory) -> tuple[Path, Path]:
    """(trace folder, replay page) of a real ``bt-search run --perception image``."""
    tmp = tmp_path_factory.mktemp("image")
    trace, html = tmp / "t", tmp / "episode.html"
    assert main(["run", str(TREE), *IMAGE_RUN, "--trace", str(trace)]) == 0
    assert main(["replay", str(trace), "-o", str(html)]) == 0
    return trace, html


class _Drawn(HTMLParser):
    """What the page drew over the bin (each overlay element: tag, attributes, text),
    the bin picture's ``src``, the body's attributes and the candidates table's cells."""

    def __init__(self) -> None:
        super().__init__()
        self.found: list[tuple[str, dict, str]] = []
        self.body: dict = {}
        self.src = ""
        self.cells: list[str] = []
        self._inside = self._table = self._cell = False

    def handle_starttag(self, tag: str, attrs: list) -> None:
        a = dict(attrs)
        if tag == "body":
            self.body = a
        elif a.get("id") == "binimg":
            self.src = a.get("src") or ""
        elif a.get("id") == "overlay":
            self._inside = True
        elif a.get("id") == "candidates":
            self._table = True
        elif self._inside:
            self.found.append((tag, a, ""))
        elif self._table and tag == "td":
            self._cell = True
            self.cells.append("")

    def handle_data(self, data: str) -> None:
        if self._inside and self.found:
            tag, a, text = self.found[-1]
            self.found[-1] = (tag, a, text + data)
        elif self._cell:
            self.cells[-1] += data

    def handle_endtag(self, tag: str) -> None:
        if tag == "svg":
            self._inside = False
        elif tag == "table":
            self._table = False
        elif tag == "td":
            self._cell = False

    def of(self, cls: str) -> list[tuple[str, dict, str]]:
        return [f for f in self.found if f[1].get("class") == cls]


def _drawn(tmp: Path, url: str) -> _Drawn:
    d = _Drawn()
    d.feed(_chromium(tmp, url, "--dump-dom"))
    return d


def _picture(src: str):
    import base64

    import cv2
    import numpy as np

    assert src.startswith("data:image/png;base64,")
    raw = np.frombuffer(base64.b64decode(src.split(",", 1)[1]), np.uint8)
    return cv2.cvtColor(cv2.imdecode(raw, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def test_an_image_page_shows_the_depth_the_masks_and_the_candidates(image_page, tmp_path):
    """``#tick=1&view=depth`` on an image-only trace: the bin shows the depth the tree saw
    (not blank: many greys), each of the look's masks tinted and outlined in its id's
    colour and labelled ``mask N`` with the trace's mask ids, and the image planner's
    scored candidates as marks with their qualities, the trace's, each plan's best first;
    the blackboard lists them. The colour view draws the same ids and candidates."""
    import numpy as np

    from bt_search.watch.pictures import mask_colour
    from bt_search.watch.replay import SCALE, page_data

    trace_dir, html = image_page
    t = load_trace(trace_dir)
    data = page_data(t)
    look = data["looks"]["1"]
    labels = t.image(1, "labels")
    ids = sorted(int(i) for i in np.unique(labels) if i != 255)
    assert ids == sorted(m["id"] for m in t.ticks[0]["blackboard"]["masks"] if m["area"])
    plans = t.candidates(1)
    assert plans and look["ids"] == "mask"
    want = sorted(
        (p["mask"], p["policy"], rank, f"{g['quality']:.2f}")
        for p in plans
        for rank, g in enumerate(p["grasps"])
    )
    base = html.resolve().as_uri()
    for view in ("depth", "colour"):
        dom = _drawn(tmp_path / view, f"{base}#tick=1" + ("&view=depth" if view == "depth" else ""))
        assert dom.body.get("data-view") == view and dom.body.get("data-tick") == "1"
        # the tree's masks, named by their ids in the trace
        named = dom.of("mask-id")
        assert sorted(int(a["data-mask"]) for _, a, _ in named) == ids
        assert all(text == f"mask {a['data-mask']}" for _, a, text in named)
        # the candidates: a mark and its quality each, those of the trace
        marks, texts = dom.of("candidate"), dom.of("candidate-q")
        key = lambda a: (int(a["data-mask"]), a["data-policy"], int(a["data-rank"]))  # noqa: E731
        assert sorted((*key(a), text) for _, a, text in texts) == want
        assert sorted(key(a) for _, a, _ in marks) == [w[:3] for w in want]
        for tag, a, _ in marks:
            grasp = data["ticks"][0]["candidates"]
            m = next(p for p in grasp if (p["mask"], p["policy"]) == key(a)[:2])
            m = m["grasps"][key(a)[2]]["marks"]
            if tag == "circle":
                x, y = ((m["point"][0] + 0.5) * SCALE, (m["point"][1] + 0.5) * SCALE)
                assert (float(a["cx"]), float(a["cy"])) == pytest.approx((x, y))
            else:
                assert tag == "line" and m["kind"] == "parallel_jaw"
        assert dom.cells and dom.cells[0] == str(plans[0]["mask"])
        picture = _picture(dom.src)
        assert picture.shape == (look["height"] * SCALE, look["width"] * SCALE, 3)
        if view == "colour":
            assert dom.src == look["image"]
            continue
        assert dom.src != look["image"]
        colours = {tuple(int(c) for c in px) for px in picture.reshape(-1, 3)}
        assert len({c for c in colours if c[0] == c[1] == c[2]}) > 50  # the depth's greys
        for mid in ids:  # each mask outlined in its id's colour (RGB of pictures' BGR)
            assert tuple(mask_colour(mid)[::-1]) in colours, mid
        inside = np.repeat(np.repeat(labels == ids[0], SCALE, 0), SCALE, 1)
        assert len({tuple(px) for px in picture[inside]}) > 5  # tinted depth, not a flat fill


def test_an_image_page_names_masks_where_it_names_ids(image_page, tmp_path):
    """The mouse over a mask says ``mask N``; an image-mode action is "on mask M (object
    O)"; and without a camera model (a version 1 copy) the cross marks the mask the
    action names (``look.centres`` is keyed by mask ids), not the object's id."""
    import shutil

    from bt_search.watch.replay import SCALE, page_data, write_replay
    from bt_search.watch.trace import TRACE_FILE

    trace_dir, html = image_page
    t = load_trace(trace_dir)
    first = next(r for r in t.ticks if r["action"] is not None)
    a = first["action"]
    assert a["mask"] != a["object"]  # the two ids differ here, so the test can tell
    centre = page_data(t)["looks"][str(first["observation"]["index"])]["centres"][str(a["mask"])]
    x, y = (centre[0] + 0.5) * SCALE, (centre[1] + 0.5) * SCALE
    move = (
        'window.addEventListener("load", function () {'
        'const img = document.getElementById("binimg"), r = img.getBoundingClientRect();'
        "img.dispatchEvent(new MouseEvent('mousemove', {"
        f"clientX: r.left + {x}, clientY: r.top + {y}"
        "}));"
        'document.body.setAttribute("data-hover", img.title);'
        'document.body.setAttribute("data-caption", document.getElementById("caption")'
        ".textContent);});"
    )
    copy = tmp_path / "hover.html"
    copy.write_text(html.read_text().replace("</body>", f"<script>{move}</script></body>"))
    dom = _drawn(tmp_path / "p1", f"{copy.as_uri()}#tick={first['tick']}")
    assert dom.body["data-hover"].startswith(f"mask {a['mask']}")
    assert f"on mask {a['mask']} (object {a['object']})" in dom.body["data-caption"]

    old = tmp_path / "v1"
    shutil.copytree(trace_dir, old)
    lines = [json.loads(x) for x in (old / TRACE_FILE).read_text().splitlines()]
    lines[0]["version"] = 1
    for rec in lines[1:]:
        (rec.get("observation") or {}).pop("camera", None)
    (old / TRACE_FILE).write_text("".join(json.dumps(x) + "\n" for x in lines))
    v1 = write_replay(old, tmp_path / "v1.html")
    dom = _drawn(tmp_path / "p2", f"{v1.as_uri()}#tick={first['tick']}")
    cross = [f for f in dom.found if f[0] == "circle" and not f[1].get("class")]
    assert len(cross) == 1 and not dom.of("candidate")  # no camera: no candidates drawn
    assert (float(cross[0][1]["cx"]), float(cross[0][1]["cy"])) == pytest.approx((x, y))


def test_the_live_view_serves_the_image_pipeline(image_page):
    """The live view's ``/trace.json`` (``LiveTrace.since``) carries what the replay page
    has: each tick's candidates and each look's depth."""
    from bt_search.watch.live import LiveTrace
    from bt_search.watch.replay import page_data

    trace_dir, _ = image_page
    data = page_data(load_trace(trace_dir))
    live = LiveTrace(trace_dir).since(0)
    assert live["ticks"] == data["ticks"] and live["looks"] == data["looks"]
    assert any(t["candidates"] for t in live["ticks"])
    assert all(
        look["depth"].startswith("data:image/png;base64,") for look in live["looks"].values()
    )
