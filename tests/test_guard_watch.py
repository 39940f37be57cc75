"""The watch pages and ``--watch text`` (issue 23, issue 19 section 5): a trace's strings
cannot break out of the replay page's script, the page's data round-trips, and
``--watch text`` names each node's status in the pages' words."""

from __future__ import annotations

import html
import json
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
from test_replay import _chromium

from bt_search.watch.replay import page_data, write_replay
from bt_search.watch.trace import FORMAT, NO_LABEL, VERSION, load_trace

# a string a trace may carry (a user leaf's message, a tree's name): it tries to end the
# data script and run its own, and to turn the end of the page's own script into text
EVIL = '</script><script>document.body.setAttribute("data-pwned", "1")</script><!--<script>'


def _trace(tmp: Path) -> Path:
    """A trace of one tick of a two-node tree whose name, leaf message and blackboard
    carry EVIL (no observation: no images needed)."""
    nodes = [
        {"id": "t.yaml:1:1", "name": "root", "type": "sequence", "class": "Sequence",
         "parent": None, "children": ["t.yaml:2:3"]},
        {"id": "t.yaml:2:3", "name": EVIL, "type": "observe", "class": "Observe",
         "parent": "t.yaml:1:1", "children": []},
    ]  # fmt: skip
    header = {
        "kind": "header",
        "format": FORMAT,
        "version": VERSION,
        "tree": {"name": EVIL, "file": "t.yaml", "params": {"p": EVIL}, "nodes": nodes},
        "seed": 1,
    }
    tick = {
        "kind": "tick",
        "tick": 1,
        "status": "FAILURE",
        "nodes": {
            "t.yaml:1:1": {"status": "FAILURE", "message": ""},
            "t.yaml:2:3": {"status": "FAILURE", "message": EVIL},
        },
        "blackboard": {"masks": None, "target_id": None, "priority": None, "note": EVIL},
        "observation": None,
        "action": None,
    }
    result = {"success": False, "failure_mode": "no_action", "n_actions": 0, "heap_size": 1,
              "target": 0, "steps": []}  # fmt: skip
    end = {"kind": "end", "ticks": 1, "result": result}
    d = tmp / "trace"
    d.mkdir()
    (d / "trace.jsonl").write_text("".join(json.dumps(r) + "\n" for r in (header, tick, end)))
    return d


class _Scripts(HTMLParser):
    """The page's script elements as an HTML parser sees them: (attributes, text)."""

    def __init__(self) -> None:
        super().__init__()
        self.starts = 0
        self.ends = 0
        self.scripts: list[tuple[dict, str]] = []
        self._open: dict | None = None

    def handle_starttag(self, tag: str, attrs: list) -> None:
        if tag == "script":
            self.starts += 1
            self._open = dict(attrs)
            self.scripts.append((self._open, ""))

    def handle_data(self, data: str) -> None:
        if self._open is not None:
            attrs, text = self.scripts[-1]
            self.scripts[-1] = (attrs, text + data)

    def handle_endtag(self, tag: str) -> None:
        if tag == "script":
            self.ends += 1
            self._open = None


def test_a_trace_string_cannot_break_out_of_the_page_script(tmp_path):
    trace_dir = _trace(tmp_path)
    page = write_replay(trace_dir, tmp_path / "page.html")
    text = page.read_text()
    p = _Scripts()
    p.feed(text)
    # the data and the page's own script, each closed once: nothing of the trace's own
    assert (p.starts, p.ends) == (2, 2), (p.starts, p.ends)
    (data_attrs, data), (code_attrs, _) = p.scripts
    assert data_attrs == {"type": "application/json", "id": "trace-data"} and code_attrs == {}
    # the page's data reads back as the trace's, strings and all
    expected = json.loads(json.dumps(page_data(load_trace(trace_dir))))
    assert json.loads(data) == expected
    assert expected["tree"]["name"] == EVIL
    title = re.search(r"<title>(.*?)</title>", text, re.S).group(1)
    assert html.unescape(title) == f"{EVIL}: episode replay"

    # in a real browser: the page's script ran (it selected tick 1), the trace's did not,
    # and the leaf's message shows as the text it is
    dom = _chromium(tmp_path / "profile", page.as_uri() + "#tick=1", "--dump-dom")
    body = re.search(r"<body[^>]*>", dom).group(0)
    assert 'data-tick="1"' in body and "data-pwned" not in body, body
    msgs = re.findall(r'<span class="msg">(.*?)</span>', dom, re.S)
    assert html.unescape(msgs[1]) == EVIL, msgs
    shown = re.search(r'<h1 id="title">(.*?)</h1>', dom, re.S).group(1)
    assert html.unescape(shown) == f"{EVIL}: episode replay"


def test_an_image_only_trace_labels_the_trees_own_masks(tmp_path):
    """With image-only perception the trace (and so the replay page) labels each look
    with the tree's own segmentation: each mask's id on exactly its pixels, the
    recognised target named."""
    from conftest import TREES

    from bt_search.cli import main

    trace_dir = tmp_path / "t"
    args = ["run", str(TREES / "largest_first_push.yaml"), "--heap-size", "4", "--seed", "1"]
    assert main([*args, "--perception", "image", "--trace", str(trace_dir)]) == 0
    t = load_trace(trace_dir)
    data = page_data(t)
    looks = 0
    for rec in t.ticks:
        obs = rec["observation"]
        if not obs or not obs["new"]:
            continue
        looks += 1
        bb = rec["blackboard"]
        assert obs["labels_from"] == "segmentation" and obs["target_id"] == bb["target_id"]
        labels = t.image(rec["tick"], "labels")
        ids, counts = np.unique(labels[labels != NO_LABEL], return_counts=True)
        assert dict(zip(ids.tolist(), counts.tolist(), strict=True)) == {
            m["id"]: m["area"] for m in bb["masks"]
        }
        look = data["looks"][str(obs["index"])]
        assert set(look["centres"]) == {str(m["id"]) for m in bb["masks"]}
    assert looks >= 1


def test_a_tree_named_like_a_placeholder_stays_text(tmp_path):
    """The page's skeleton is filled in one pass: a tree named ``@CSS@ @JS@ @DATA@`` is
    that text in the title, and the CSS, the script and the data each occur once."""
    from bt_search.watch.replay import page_file

    trace_dir = _trace(tmp_path)
    lines = (trace_dir / "trace.jsonl").read_text().splitlines()
    header = json.loads(lines[0])
    name = "@CSS@ @JS@ @DATA@ @TITLE@"
    header["tree"]["name"] = name
    (trace_dir / "trace.jsonl").write_text("\n".join([json.dumps(header), *lines[1:]]) + "\n")
    text = write_replay(trace_dir, tmp_path / "page.html").read_text()
    title = re.search(r"<title>(.*?)</title>", text, re.S).group(1)
    assert html.unescape(title) == f"{name}: episode replay"
    assert text.count(page_file("replay.js")) == 1 and text.count(page_file("replay.css")) == 1
    assert text.count('id="trace-data"') == 1
