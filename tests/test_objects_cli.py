"""``bt-search objects``: an object set's models on the command line."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from conftest import ROOT

from bt_search.cli import main


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("BT_SEARCH_CACHE", str(tmp_path))


def test_objects_lists_a_sets_models_as_json(capsys):
    assert main(["objects", "--objects", "concave", "--limit", "3", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["object_set"] == "concave" and d["models"] == 3 and d["of"] > 1000
    for row in d["rows"]:
        assert row["key"].startswith("concave/bowl_")
        assert row["split"] in ("train", "test")
        assert len(row["extents_m"]) == 3 and min(row["extents_m"]) >= 0.015
        assert 0.02 <= row["mass_kg"] <= 0.5
        assert 0 < row["volume_m3"] < row["hull_volume_m3"]
        assert row["volume_over_hull"] <= 0.85 and row["collision_parts"] == 12
    assert d["concave"] == 3 and d["concave_fraction"] == 1.0


def test_objects_lists_the_default_concave_set_as_a_table(capsys):
    assert main(["objects", "--limit", "2", "--split", "test"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split()[:2] == ["key", "split"]
    assert len(lines) == 4 and all(" test " in ln for ln in lines[1:3])
    assert lines[1].split()[0].startswith("concave/bowl_") and lines[1].split()[-1] == "12"
    assert float(lines[1].split()[-2]) <= 0.85  # a bowl: far from its hull
    assert lines[-1].startswith("concave: 2 of ") and "2 (100%)" in lines[-1]


def test_objects_lists_the_convex_set_by_name(capsys):
    assert main(["objects", "--objects", "convex", "--limit", "2", "--split", "test"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 4 and all(" test " in ln for ln in lines[1:3])
    assert lines[1].split()[-1] == "1" and lines[1].split()[-2] == "1.00"  # a hull: 1 part
    assert lines[-1].startswith("convex: 2 of ") and "0 (0%)" in lines[-1]


def test_an_unknown_object_set_is_a_one_line_error_from_the_command_line():
    p = subprocess.run(
        [sys.executable, "-m", "bt_search.cli", "objects", "--objects", "concav"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    assert p.stderr.strip().splitlines() == [
        "bt-search: error: --objects: unknown object set 'concav' (known: convex, concave); "
        "did you mean 'concave'?"
    ]
