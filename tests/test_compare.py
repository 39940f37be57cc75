"""Paired comparison (bt_search.study.compare, ``bt-search compare``, the report's section):
known answers on hand-made records (McNemar's p for a known discordant split, the sign
test, a bootstrap interval around a known ratio), the refusals when heaps differ, the
command's exit codes and JSON, and one real bench of two trees."""

from __future__ import annotations

import gzip
import json
import random
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import wilcoxon

from bt_search.cli import main
from bt_search.errors import UsageError
from bt_search.study.bench import run_bench
from bt_search.study.compare import compare, load_run, paired_stats, pick_tree
from bt_search.study.report import write_report
from bt_search.study.results import RESULTS

ROOT = Path(__file__).resolve().parent.parent
HEAPS = "heaps_15.jsonl"


def _rec(tree: str, index: int, success: bool, actions: int, **extra) -> dict:
    """A result line of ``tree`` on heap ``index`` of HEAPS (seed 1000 + index, N = 15)."""
    rec = {
        "tree": tree,
        "tree_file": f"trees/{tree}.yaml",
        "heap_file": HEAPS,
        "index": index,
        "seed": 1000 + index,
        "heap_size": 15,
        "target": index % 7,
        "success": success,
        "failure_mode": None if success else "no_action",
        "n_actions": actions,
        "actions": {"suction": actions, "parallel_jaw": 0, "push": 0},
        "steps": [],
    }
    return {**rec, **extra}


def _write(path: Path, records: list[dict]) -> Path:
    """``records`` as a results file (gzip-compressed for a ``.gz`` name)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    text = "".join(json.dumps(r) + "\n" for r in records)
    if path.name.endswith(".gz"):
        path.write_bytes(gzip.compress(text.encode()))
    else:
        path.write_text(text)
    return path


def _split(tree_a="a", tree_b="b") -> tuple[list[dict], list[dict]]:
    """20 heaps: both solve 0..11 (A 6 actions; B 4 on 0..5, 5 on 6..7, 6 on 8..9, 8 on
    10..11), only A solves 12..17, only B 18, neither 19."""
    a, b = [], []
    for i in range(20):
        sa, sb = i < 18, i < 12 or i == 18
        b_actions = 4 if i < 6 else 5 if i < 8 else 6 if i < 10 else 8
        a.append(_rec(tree_a, i, sa, 6 if sa else 30))
        b.append(_rec(tree_b, i, sb, b_actions if sb else 30))
    return a, b


def _side(records, run="RUN", tree=None):
    return pick_tree(records, run, tree)


# -- known answers ---------------------------------------------------------------------------
def test_mcnemar_sign_test_and_counts_known_answers():
    a, b = _split()
    r = compare(_side(a, "A"), _side(b, "B"))
    assert r["heaps"] == 20 and r["heap_sizes"] == [15] and r["by_heap_size"] == {}
    assert r["solved"] == {"both": 12, "only_a": 6, "only_b": 1, "neither": 1}
    su = r["success"]
    assert (su["a_count"], su["b_count"]) == (18, 13)
    assert su["difference"] == pytest.approx(-0.25)
    # McNemar exact: 1 of 7 discordant heaps, two-sided binomial at 1/2: 2 * (1 + 7) / 2^7
    assert su["mcnemar_p"] == pytest.approx(16 / 128)
    lo, hi = su["interval"]
    assert lo < -0.25 < hi
    ac = r["actions"]
    assert ac["heaps"] == 12
    assert (ac["mean_a"], ac["mean_b"]) == (6.0, pytest.approx(62 / 12))
    assert ac["difference"] == pytest.approx(-10 / 12)
    assert ac["ratio"] == pytest.approx(62 / 72)
    assert (ac["b_fewer"], ac["b_more"], ac["ties"]) == (8, 2, 2)
    # sign test: 8 of the 10 untied heaps, two-sided: 2 * (1 + 10 + 45) / 2^10
    assert ac["sign_p"] == pytest.approx(112 / 1024)
    d = np.array([-2] * 6 + [-1] * 2 + [0] * 2 + [2] * 2)  # zeros ranked, then dropped
    assert ac["wilcoxon_p"] == pytest.approx(wilcoxon(d, zero_method="pratt").pvalue)


def test_wilcoxon_ranks_zero_differences_then_drops_them():
    """Pratt's treatment: 30 heaps, 10 of them tied; the zeros move the other ranks up, so
    the p differs from the test that drops them first (Wilcoxon's own)."""
    a = [5] * 30
    b = [5] * 10 + [4] * 9 + [3] * 6 + [6] * 5
    ac = paired_stats([True] * 30, [True] * 30, a, b)["actions"]
    d = np.array(b) - np.array(a)
    assert ac["wilcoxon_p"] == pytest.approx(wilcoxon(d, zero_method="pratt").pvalue)
    assert ac["wilcoxon_p"] != pytest.approx(wilcoxon(d, zero_method="wilcox").pvalue)
    assert ac["wilcoxon_zero_method"] == "pratt"


def test_bootstrap_interval_contains_the_true_ratio_and_is_deterministic():
    """400 heaps from a known population: A takes 2..10 actions (mean 6), B takes A's
    minus 0, 1 or 2 (mean 5): the true difference is -1, the true ratio 5/6."""
    a = [2 + (i % 9) for i in range(400)]
    b = [x - ((i * 7) % 3) for i, x in enumerate(a)]
    s = paired_stats([True] * 400, [True] * 400, a, b)["actions"]
    lo, hi = s["ratio_interval"]
    assert lo < 5 / 6 < hi and hi - lo < 0.06
    lo, hi = s["difference_interval"]
    assert lo < -1 < hi and hi - lo < 0.3
    # the same numbers whatever the order of the heaps; another seed moves the ends a little
    order = list(range(400))
    random.Random(3).shuffle(order)
    again = paired_stats([True] * 400, [True] * 400, [a[i] for i in order], [b[i] for i in order])
    assert again["actions"] == s
    other = paired_stats([True] * 400, [True] * 400, a, b, seed=1)["actions"]
    assert other["ratio_interval"] != s["ratio_interval"]
    assert other["ratio_interval"] == pytest.approx(s["ratio_interval"], abs=0.01)


def test_bootstrap_with_many_distinct_values_is_the_same_distribution():
    """Spread-out action counts take the heap-index draw, few distinct ones the
    multinomial one: both centre on the same ratio with the same width."""
    rng = np.random.default_rng(5)
    a = rng.integers(1, 60, 600)
    b = a + rng.integers(-20, 21, 600)
    wide = paired_stats([True] * 600, [True] * 600, a, b)["actions"]
    lo, hi = wide["ratio_interval"]
    assert lo < wide["ratio"] < hi
    sd = np.sqrt(np.var(b - a * wide["ratio"], ddof=1) / 600) / a.mean()  # delta method
    assert hi - lo == pytest.approx(2 * 1.96 * sd, rel=0.1)
    order = np.random.default_rng(6).permutation(600)
    again = paired_stats([True] * 600, [True] * 600, a[order], b[order])["actions"]
    assert again == wide


def test_no_heap_solved_by_both_and_all_ties():
    none = paired_stats([True, False], [False, True], [3, 9], [9, 4])
    assert none["solved"] == {"both": 0, "only_a": 1, "only_b": 1, "neither": 0}
    assert none["actions"]["mean_a"] is None and none["actions"]["ratio_interval"] is None
    assert none["actions"]["wilcoxon_p"] is None and none["success"]["mcnemar_p"] == 1.0
    same = paired_stats([True] * 4, [True] * 4, [3, 4, 5, 6], [3, 4, 5, 6])["actions"]
    assert same["ratio_interval"] == [1.0, 1.0] and same["difference_interval"] == [0.0, 0.0]
    assert same["sign_p"] == 1.0 and same["wilcoxon_p"] == 1.0 and same["ties"] == 4


def test_several_heap_sizes_are_also_compared_size_by_size():
    a, b = _split()
    more = {"heap_size": 20, "heap_file": "heaps_20.jsonl"}
    a += [_rec("a", i, True, 10, seed=2000 + i, **more) for i in range(5)]
    b += [_rec("b", i, True, 12, seed=2000 + i, **more) for i in range(5)]
    r = compare(_side(a), _side(b))
    assert r["heaps"] == 25 and r["heap_sizes"] == [15, 20]
    assert r["by_heap_size"]["15"]["solved"]["only_a"] == 6
    assert r["by_heap_size"]["20"]["actions"]["ratio"] == pytest.approx(1.2)


# -- refusals ----------------------------------------------------------------------------
def _refused(a: list[dict], b: list[dict]) -> str:
    with pytest.raises(UsageError) as e:
        compare(_side(a, "RUN_A"), _side(b, "RUN_B"))
    msg = str(e.value)
    assert "\n" not in msg
    return msg


def test_refuses_when_the_heaps_differ():
    a, b = _split()
    msg = _refused(a, b[:15])
    assert msg.startswith("the heaps differ: RUN_A (a) has 20 heaps (heaps_15.jsonl), RUN_B (b)")
    assert "has 15" in msg and "5 heaps of RUN_A (a) are not in RUN_B (b)" in msg
    assert "first: heaps_15.jsonl #15 (seed 1015)" in msg
    # other heaps on both sides: another seed for heap 3 of B
    b2 = [dict(r, seed=9) if r["index"] == 3 else r for r in b]
    msg = _refused(a, b2)
    assert "1 heap of RUN_A (a) is not in RUN_B (b)" in msg
    assert "1 heap of RUN_B (b) is not in RUN_A (a) (first: heaps_15.jsonl #3 (seed 9))" in msg


def test_refuses_other_object_sets_targets_duplicates_and_errors():
    a, b = _split()
    concave = {"name": "concave", "digest": "abc"}
    msg = _refused(a, [dict(r, object_set=concave) for r in b])
    assert "RUN_A (a) drew them from object set 'convex'" in msg and "'concave' (abc)" in msg
    msg = _refused(a, [dict(r, target=99) if r["index"] == 4 else r for r in b])
    assert "heap heaps_15.jsonl #4 (seed 1004) of RUN_A (a) has target 4" in msg
    twice = [*b, dict(b[0], heap_file="copy.jsonl")]
    assert "RUN_B (b) ran heap" in _refused(a, twice) and "twice" in _refused(a, twice)
    error = {k: b[0][k] for k in ("tree_file", "heap_file")} | {"index": 0, "error": "boom"}
    msg = _refused(a, [error, *b[1:]])
    assert msg.startswith("RUN_B (b): 1 episode(s) raised and have no result")


# -- the command -------------------------------------------------------------------------
def _err_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith("bt-search: error: ") and "\n" not in err, err
    return err


def test_cli_two_runs_json_and_text(tmp_path, capsys):
    a, b = _split("lf", "lf")
    run_a = _write(tmp_path / "a" / RESULTS, a).parent
    run_b = _write(tmp_path / "b" / "results.jsonl.gz", b).parent  # as committed
    assert main(["compare", str(run_a), str(run_b), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["a"]["label"] == f"{run_a} (lf)" and doc["b"]["tree_file"] == "trees/lf.yaml"
    assert doc["success"]["mcnemar_p"] == pytest.approx(16 / 128)
    assert doc["solved"]["only_a"] == 6 and doc["bootstrap"]["resamples"] == 10000
    assert main(["compare", str(run_a), str(run_b), "--tree", "lf", "--seed", "4"]) == 0
    out = capsys.readouterr().out
    assert "20 heaps (N = 15), each run by both" in out
    assert "McNemar exact p = 0.125" in out and "sign test p = 0.109" in out
    assert "seed 4" in out


def test_cli_one_run_two_trees(tmp_path, capsys):
    a, b = _split()
    run = _write(tmp_path / "run" / RESULTS, a + b).parent
    assert main(["compare", str(run), "--tree", "a", "--tree", "trees/b.yaml", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert (doc["a"]["tree"], doc["b"]["tree"]) == ("a", "b")
    assert doc["solved"] == {"both": 12, "only_a": 6, "only_b": 1, "neither": 1}


@pytest.mark.parametrize(
    "argv, says",
    [
        (["{run}"], "one run ({run}) needs two trees to compare: --tree T1 --tree T2"),
        (["{run}", "--tree", "a", "--tree", "zz"], "{run} has no tree 'zz' (it has: a, b)"),
        (["{run}", "{run}"], "{run} holds 2 trees (a, b): name one with --tree T"),
        (["{run}", "{run}", "{run}"], "compare takes one or two runs, got 3"),
        (["{run}", "--tree", "a", "--tree", "a", "--tree", "b"], "at most two --tree, got 3"),
        (["{run}/nothing", "{run}"], "{run}/nothing: no such file or folder"),
        (["{empty}", "{run}"], "{empty}: no results.jsonl or results.jsonl.gz"),
        (["{other}", "{run}", "--tree", "a"], "the heaps differ: {other} (a) has 19 heaps"),
        (["{bad}", "{run}", "--tree", "a"], "{bad}/results.jsonl:2: a corrupt line"),
    ],
)
def test_cli_bad_arguments_are_one_line_exit_2(tmp_path, capsys, argv, says):
    a, b = _split()
    paths = {
        "run": _write(tmp_path / "run" / RESULTS, a + b).parent,
        "other": _write(tmp_path / "other" / RESULTS, a[1:]).parent,
        "empty": tmp_path / "empty",
    }
    paths["empty"].mkdir()
    bad = tmp_path / "bad" / RESULTS
    _write(bad, a[:1])
    bad.write_text(bad.read_text() + "{not json\n")
    paths["bad"] = bad.parent
    fill = {k: str(v) for k, v in paths.items()}
    assert main(["compare", *(x.format(**fill) for x in argv)]) == 2
    assert says.format(**fill) in _err_line(capsys)


def test_visible_at_most_compares_the_hidden_targets_heaps_only(tmp_path, capsys):
    """--visible-at-most F: the heaps whose target starts at most F visible, after the
    same-heaps check over all of them; a record without the fraction, or a bound no heap
    meets, is a one-line error."""
    a, b = _split("lf", "lf")
    for recs in (a, b):  # heaps 12..19 hidden (only A solves 12..17, only B 18, neither 19)
        for r in recs:
            r["target_visible_fraction"] = 0.05 if r["index"] >= 12 else 0.5
    run_a = _write(tmp_path / "a" / RESULTS, a).parent
    run_b = _write(tmp_path / "b" / RESULTS, b).parent
    argv = ["compare", str(run_a), str(run_b)]
    assert main([*argv, "--visible-at-most", "0.1", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert (doc["heaps"], doc["all_heaps"], doc["visible_at_most"]) == (8, 20, 0.1)
    assert doc["solved"] == {"both": 0, "only_a": 6, "only_b": 1, "neither": 1}
    assert doc["success"]["mcnemar_p"] == pytest.approx(2 * 8 / 128)  # 1 of 7 discordant
    assert main([*argv, "--visible-at-most", "0.1"]) == 0
    assert "8 heaps (N = 15), each run by both, of 20: those whose target starts at most 10%" in (
        capsys.readouterr().out
    )
    assert main([*argv, "--visible-at-most", "0.01"]) == 2
    assert "the target of none of the 20 heaps starts that hidden" in _err_line(capsys)
    # the same-heaps check is over all heaps, hidden or not
    other = _write(tmp_path / "other" / RESULTS, b[:-1]).parent
    assert main(["compare", str(run_a), str(other), "--visible-at-most", "0.1"]) == 2
    assert "the heaps differ" in _err_line(capsys)
    del a[0]["target_visible_fraction"]
    old = _write(tmp_path / "old" / RESULTS, a).parent
    assert main(["compare", str(old), str(run_b), "--visible-at-most", "0.1"]) == 2
    assert "records no target_visible_fraction" in _err_line(capsys)
    with pytest.raises(SystemExit) as e:  # argparse's own usage error
        main([*argv, "--visible-at-most", "1.5"])
    assert e.value.code == 2
    assert "--visible-at-most must be between 0 and 1" in capsys.readouterr().err


# -- the report --------------------------------------------------------------------------
def test_report_compares_every_tree_with_largest_first_push(tmp_path):
    a, b = _split("largest_first_push", "random")
    _, c = _split("x", "largest_first")
    partial = [_rec("singulate_first", i, True, 3) for i in range(19)]  # heap 19 missing
    write_report(tmp_path, a + b + c + partial, None, None)
    doc = json.loads((tmp_path / "summary.json").read_text())
    entries = {e["tree"]: e for e in doc["paired"]}
    assert set(entries) == {"random", "largest_first", "singulate_first"}
    assert all(e["reference"] == "largest_first_push" for e in entries.values())
    assert entries["random"]["solved"] == {"both": 12, "only_a": 6, "only_b": 1, "neither": 1}
    assert entries["random"]["success"]["mcnemar_p"] == pytest.approx(16 / 128)
    assert entries["singulate_first"]["not_compared"].startswith("the heaps differ:")
    md = (tmp_path / "summary.md").read_text()
    assert "## Paired comparison" in md
    row = next(x for x in md.splitlines() if x.startswith("| random | largest_first_push |"))
    assert "| 15 | 20 | 65.0% | -25.0 [" in row
    assert "| 0.125 | 1 / 6 | 12 | 6.00 | 5.17 | -0.83 [" in row
    assert "- singulate_first at N = 15 is not compared with largest_first_push: the heaps" in md


def test_report_without_largest_first_push_takes_the_first_tree_and_one_tree_has_none(
    tmp_path,
):
    a, b = _split("largest_first", "random")
    write_report(tmp_path / "two", a + b, None, None)
    (entry,) = json.loads((tmp_path / "two" / "summary.json").read_text())["paired"]
    assert (entry["reference"], entry["tree"]) == ("random", "largest_first")  # paper order
    write_report(tmp_path / "one", a, None, None)
    assert json.loads((tmp_path / "one" / "summary.json").read_text())["paired"] == []
    assert "Paired comparison" not in (tmp_path / "one" / "summary.md").read_text()
    partial = [_rec("random", i, True, 3) for i in range(19)]
    write_report(tmp_path / "refused", a + partial, None, None)
    md = (tmp_path / "refused" / "summary.md").read_text()
    assert "## Paired comparison" in md and "| policy | vs |" not in md  # no empty table
    assert "- largest_first at N = 15 is not compared with random: the heaps differ: random" in md


def test_a_real_bench_of_two_trees(tmp_path, capsys):
    """Largest-First and Random on the same two generated heaps of 3: the report's paired
    section and ``bt-search compare`` agree, and each heap was run by both trees."""
    trees = [ROOT / "trees" / "largest_first.yaml", ROOT / "trees" / "random.yaml"]
    out = tmp_path / "bench"
    run_bench(trees, [(3, 2)], out, workers=1, overrides=[], seed=0, progress=False)
    (entry,) = json.loads((out / "summary.json").read_text())["paired"]
    assert (entry["reference"], entry["tree"], entry["heaps"]) == ("random", "largest_first", 2)
    assert "| largest_first | random | 3 | 2 |" in (out / "summary.md").read_text()
    assert main(["compare", str(out), "--tree", "random", "--tree", "largest_first", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert {k: doc[k] for k in ("heaps", "success", "solved", "actions")} == {
        k: entry[k] for k in ("heaps", "success", "solved", "actions")
    }
    records = load_run(out)
    assert {r["seed"] for r in records if r["tree"] == "random"} == {
        r["seed"] for r in records if r["tree"] == "largest_first"
    }
    # a tree against itself in two runs of the same heaps: no difference at all
    assert main(["compare", str(out), str(out / RESULTS), "--tree", "largest_first"]) == 0
    text = capsys.readouterr().out
    assert "McNemar exact p = 1.000" in text and "solved alone" in text
