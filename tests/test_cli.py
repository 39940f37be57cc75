"""The command line as a user meets it: outputs, pictures and one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from conftest import PAPER_TREES, ROOT, TREES


def cli(*args: str, cwd=ROOT) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "bt_search.cli", *args], cwd=cwd, capture_output=True, text=True
    )


def assert_one_line_error(p: subprocess.CompletedProcess, *needles: str) -> None:
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    # one error line, last; before it at most argparse's usage (its first line "usage:")
    assert [ln for ln in lines if "error:" in ln] == lines[-1:], p.stderr
    usage = lines[:-1]
    assert not usage or (usage[0].startswith("usage: ") and "error" not in " ".join(usage))
    for n in needles:
        assert n in p.stderr, p.stderr


def test_validate_paper_trees():
    p = cli("validate", *[str(TREES / f"{n}.yaml") for n in PAPER_TREES])
    assert p.returncode == 0, p.stderr
    assert p.stdout.count(": ok") == len(PAPER_TREES)


def test_validate_reports_file_line_col(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "name: bad\nroot:\n  sequence:\n    - observe\n    - rank_object: {order: largest_first}\n"
    )
    p = cli("validate", str(bad))
    assert_one_line_error(p, f"{bad}:5:7: error:", "rank_objects")


def test_leaves_lists_every_leaf_and_argument():
    p = cli("leaves")
    assert p.returncode == 0
    for word in [
        "plan_grasp",
        "target_threshold",
        "rank_objects",
        "largest_first",
        "within_step_limit",
        "per_object",
        "push_streak_below",
        "sequence",
        "retry",
    ]:
        assert word in p.stdout


def test_render_text_and_dot(tmp_path):
    dot = tmp_path / "tree.dot"
    p = cli("render", str(TREES / "largest_first_push.yaml"), "-o", str(dot))
    assert p.returncode == 0, p.stderr
    assert "plan_grasp" in p.stdout and "execute" in p.stdout
    text = dot.read_text()
    assert text.startswith("digraph") and "plan_push" in text


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--heap-size", "0"], "at least 1"),
        (["--heap-size", "500"], "larger than the bin holds"),
        (["--seed", "-3"], "seed must be >= 0"),
        (["--backend", "pybulet"], "pybullet"),
        (["--set", "t_hihg=0.5"], "t_high"),
    ],
)
def test_impossible_requests_are_one_line_errors(args, needle):
    p = cli("run", str(TREES / "largest_first_push.yaml"), *args)
    assert_one_line_error(p, needle)


def test_missing_tree_file(tmp_path):
    p = cli("run", str(tmp_path / "nope.yaml"))
    assert_one_line_error(p, "nope.yaml")


def test_run_out_writes_result_and_pictures(tmp_path):
    out = tmp_path / "run"
    p = cli(
        "run",
        str(TREES / "largest_first_push.yaml"),
        "--heap-size",
        "5",
        "--seed",
        "3",
        "--out",
        str(out),
    )
    assert p.returncode == 0, p.stderr
    result = json.loads((out / "result.json").read_text())
    assert result["tree"] == "largest_first_push"
    assert (out / "before.png").stat().st_size > 1000
    assert (out / "after.png").stat().st_size > 1000
    assert len(list((out / "steps").glob("step_*.png"))) == result["n_actions"]
    assert "SUCCESS" in p.stdout or "FAILURE" in p.stdout
