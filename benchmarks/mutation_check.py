"""Does the fast suite notice a one-line breakage? Break one line at a time and see.

Copies the repository (its tracked files, plus untracked ones git does not ignore) to a
temporary directory, and for each mutation below (file, exact old text, new text, what
it breaks) applies it in the copy, runs the test suite there and restores the file. A
mutation is *caught* when the suite fails, *missed* when it passes, and an *error* when
its old text is not in the file exactly once (so a mutation cannot rot silently when the
code it breaks moves or changes). Exit status 0 only if every mutation was caught.

The copy, not the editable install the venv points at, must be what the tests import:
the suite runs with the copy as its working directory and first on PYTHONPATH, and
``-p no:cacheprovider`` keeps pytest from writing into it. Before any mutation the script
checks that ``bt_search``, ``backends`` and ``primitives`` import from the copy and that
a deliberate breakage of the copy fails a test (the canary).

    .venv/bin/python benchmarks/mutation_check.py              # every mutation, full suite
    .venv/bin/python benchmarks/mutation_check.py -k streak    # the mutations matching 'streak'
    .venv/bin/python benchmarks/mutation_check.py --tests tests/test_bench.py -n 1

Slow (one suite run per mutation; a caught one stops at its first failure with ``-x``):
not part of ``make test``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Mutation:
    name: str
    file: str
    old: str
    new: str
    breaks: str


MUTATIONS = [
    # the five of issue 15
    Mutation(
        "failure_mode_always_no_action",
        "bt_search/run/episode.py",
        "failure_mode = visitor.failed.FAILURE_MODE",
        'failure_mode = "no_action"',
        "every failed episode reported as no_action, whatever leaf failed",
    ),
    Mutation(
        "step_limit_default_3n",
        "bt_search/leaves/conditions.py",
        'Arg("per_object", int, 2,',
        'Arg("per_object", int, 3,',
        "within_step_limit's default 3N instead of the paper's 2N",
    ),
    Mutation(
        "bench_workers_drop_set",
        "bt_search/study/bench.py",
        "        overrides=list(overrides),\n        trees={},",
        "        overrides=[],\n        trees={},",
        "bench worker processes silently drop the --set overrides",
    ),
    Mutation(
        "ray_tasks_drop_set",
        "bt_search/study/bench.py",
        "_WORKER.update(run=run, overrides=list(overrides),",
        "_WORKER.update(run=run, overrides=[],",
        "Ray tasks silently drop the --set overrides",
    ),
    Mutation(
        "resume_counts_errors_as_done",
        "bt_search/study/bench.py",
        'done = {item_key(r) for r in finished if "error" not in r}',
        "done = {item_key(r) for r in finished}",
        "errored episodes counted as done on a resume, so never retried",
    ),
    # more found reading the code
    Mutation(
        "push_limit_default_4",
        "bt_search/leaves/pushing.py",
        'Arg("max", int, 3, "most consecutive pushes"',
        'Arg("max", int, 4, "most consecutive pushes"',
        "push_streak_below's default 4 instead of the paper's 3",
    ),
    Mutation(
        "t_r_default_0",
        "bt_search/leaves/perception.py",
        'Arg("threshold", float, 0.9,',
        'Arg("threshold", float, 0.0,',
        "recognize_target's default t_r 0 instead of 0.9 (anything is the target)",
    ),
    Mutation(
        "grasp_keeps_push_streak",
        "bt_search/leaves/execution.py",
        'episode.push_streak + 1 if action.primitive == "push" else 0',
        'episode.push_streak + 1 if action.primitive == "push" else episode.push_streak',
        "a grasp does not reset the push streak",
    ),
    Mutation(
        "first_failing_leaf_names_the_mode",
        "bt_search/run/episode.py",
        'if behaviour.status == Status.FAILURE and getattr(behaviour, "FAILURE_MODE", None):',
        "if (\n            behaviour.status == Status.FAILURE\n"
        "            and self.failed is None\n"
        '            and getattr(behaviour, "FAILURE_MODE", None)\n        ):',
        "the first failing leaf of a tick names the failure mode, not the last",
    ),
    Mutation(
        "step_guard_off_by_one",
        "bt_search/leaves/conditions.py",
        "ok = episode.n_actions < limit",
        "ok = episode.n_actions <= limit",
        "within_step_limit allows one timestep more than its limit",
    ),
    Mutation(
        "max_ticks_default",
        "bt_search/run/episode.py",
        "max_ticks = max_ticks or 4 * n + 20",
        "max_ticks = max_ticks or 4 * n + 40",
        "the safety net on ticks is not 4N + 20",
    ),
    Mutation(
        "target_never_lost",
        "bt_search/leaves/conditions.py",
        "return Status.FAILURE if lost else Status.SUCCESS",
        "return Status.SUCCESS",
        "target_in_bin never fails: a target that left the bin is not target_lost",
    ),
    Mutation(
        "random_order_ignores_seed",
        "bt_search/leaves/ranking.py",
        "perm = self.bb.episode.rng.permutation(len(masks))",
        "perm = np.random.default_rng(0).permutation(len(masks))",
        "the Random priority list does not depend on the episode's seed",
    ),
    Mutation(
        "episode_rng_ignores_seed",
        "bt_search/run/episode.py",
        "rng=np.random.default_rng([seed, 7])",
        "rng=np.random.default_rng([0, 7])",
        "the episode's random generator is not seeded by the episode's seed",
    ),
    Mutation(
        "target_threshold_ignored",
        "bt_search/leaves/grasping.py",
        "t = t_target if object_id == target else t_other",
        "t = t_other",
        "plan_grasp applies t_high to the target too (target_threshold ignored)",
    ),
    Mutation(
        "reward_sign",
        "bt_search/run/episode.py",
        "step.reward = v_next - step.v_t",
        "step.reward = step.v_t - v_next",
        "R_t = v_t - v_{t+1} instead of v_{t+1} - v_t",
    ),
    Mutation(
        "ray_worker_keeps_first_bench",
        "bt_search/study/bench.py",
        'if _WORKER.get("run") != run:',
        'if "run" not in _WORKER:',
        "a Ray worker process Ray reuses keeps the previous bench's overrides and trees",
    ),
    Mutation(
        "record_without_params",
        "bt_search/run/episode.py",
        "        params=dict(tree.params),\n",
        "",
        "records (bench, Ray, bt-search run --json) do not say which params they ran with",
    ),
    Mutation(
        "error_retry_appends",
        "bt_search/study/bench.py",
        "if retried:\n        drop_results(results_path, retried)",
        "if False:\n        drop_results(results_path, retried)",
        "a retried episode's error line stays beside its new record (two lines a key)",
    ),
    Mutation(
        "bench_errors_exit_zero",
        "bt_search/cli/bench.py",
        "return 1 if errors else 0",
        "return 0",
        "bt-search bench ends with status 0 although episodes raised",
    ),
    Mutation(
        "dead_worker_unrecorded",
        "bt_search/study/bench.py",
        'yield from _lost(unit, f"worker failed: {type(e).__name__}: {e}")',
        "pass",
        "a worker that dies mid-episode leaves no record of it",
    ),
    Mutation(
        "paper_push_limit",
        "trees/largest_first_push.yaml",
        "push_limit: 3       #",
        "push_limit: 4       #",
        "Largest-First + Pushing allows a 4th push in a row",
    ),
    # issue 11: machine-independent numbers and bad heaps
    Mutation(
        "pin_skips_openblas",
        "primitives/determinism.py",
        '    env["OPENBLAS_CORETYPE"] = OPENBLAS_CORE\n',
        "",
        "the pin leaves OpenBLAS to pick its kernels by CPU",
    ),
    Mutation(
        "pin_skips_numpy_dispatch",
        "primitives/determinism.py",
        "dict.fromkeys([*disabled, *NUMPY_DISPATCH])",
        "dict.fromkeys(disabled)",
        "the pin leaves numpy's SIMD dispatch to the CPU",
    ),
    Mutation(
        "cache_tag_ignores_kernels",
        "primitives/cache.py",
        "repr((versions, kernel_tag()))",
        "repr((versions, None))",
        "cached models and grasp sets made with native kernels are read by pinned runs",
    ),
    Mutation(
        "bench_skips_heap_check",
        "bt_search/study/bench.py",
        "                check_heaps(dataset, checker)",
        "                pass",
        "bench runs a heap file naming an unknown model (episodes error instead)",
    ),
    Mutation(
        "records_without_environment",
        "bt_search/study/bench.py",
        '        record["environment"] = environment()\n',
        "",
        "bench records do not say where they came from",
    ),
]


CANARY = Mutation(
    "canary",
    "bt_search/leaves/conditions.py",
    "ok = episode.n_actions < limit",
    "ok = False",
    "(not scored) a breakage every step-limit test sees: proves the copy is what runs",
)


def copy_repo(dest: Path) -> None:
    """The working tree's tracked and untracked-but-not-ignored files, as they are now."""
    out = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        check=True,
        capture_output=True,
    ).stdout
    for rel in filter(None, out.decode().split("\0")):
        src = ROOT / rel
        if not src.is_file():  # deleted or moved in the working tree
            continue
        (dest / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, dest / rel)
    venv = ROOT / ".venv"
    if venv.is_dir():  # tests that run the venv's console scripts find them beside python
        (dest / ".venv").symlink_to(venv)


def suite_env(copy: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(copy), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


def check_imports(copy: Path, python: str) -> None:
    """Fail unless the copy's packages are the ones imported (not the editable install)."""
    code = (
        "import bt_search, backends, primitives, bt_search.leaves.conditions as c;"
        "print('\\n'.join(m.__file__ for m in (bt_search, backends, primitives, c)))"
    )
    out = subprocess.run(
        [python, "-c", code], cwd=copy, env=suite_env(copy), capture_output=True, text=True
    )
    if out.returncode != 0:
        sys.exit(f"mutation_check: the copy does not import:\n{out.stderr}")
    for f in out.stdout.split():
        if not Path(f).resolve().is_relative_to(copy.resolve()):
            sys.exit(f"mutation_check: {f} is imported from outside the copy {copy}")


def apply(copy: Path, m: Mutation) -> str | None:
    """Apply ``m`` in the copy; the original text, or None (and a message) if it cannot."""
    path = copy / m.file
    if not path.is_file():
        return None
    text = path.read_text()
    if text.count(m.old) != 1:
        return None
    path.write_text(text.replace(m.old, m.new, 1))
    return text


def run_suite(copy: Path, python: str, args: argparse.Namespace) -> tuple[bool, str]:
    cmd = [python, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider"]
    cmd += ["-n", str(args.n)] if args.n else ["-p", "no:xdist"]
    cmd += list(args.tests)
    out = subprocess.run(cmd, cwd=copy, env=suite_env(copy), capture_output=True, text=True)
    lines = [ln for ln in out.stdout.splitlines() if ln.strip()]
    failed = [ln for ln in lines if ln.startswith(("FAILED", "ERROR"))]
    return out.returncode == 0, (failed[0] if failed else (lines[-1] if lines else ""))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-k", default="", help="only mutations whose name contains one of A,B,...")
    ap.add_argument("-n", type=int, default=2, help="pytest-xdist workers (0: none)")
    ap.add_argument("--tests", nargs="*", default=[], help="test paths (default: all)")
    ap.add_argument("--python", default=sys.executable, help="the venv's python")
    ap.add_argument("--list", action="store_true", help="list the mutations and exit")
    args = ap.parse_args()
    chosen = [m for m in MUTATIONS if any(k in m.name for k in args.k.split(","))]
    if args.list:
        for m in chosen:
            print(f"{m.name:36} {m.file}: {m.breaks}")
        return 0
    with tempfile.TemporaryDirectory(prefix="mutation_check_") as tmp:
        copy = Path(tmp)
        copy_repo(copy)
        check_imports(copy, args.python)
        t0 = time.perf_counter()
        ok, why = run_suite(copy, args.python, args)
        if not ok:
            print(f"the unmutated suite fails in the copy ({why}): nothing to measure")
            return 2
        print(f"unmutated suite passes in the copy ({time.perf_counter() - t0:.0f} s)", flush=True)
        original = apply(copy, CANARY)
        if original is None:
            print(f"canary: its text is not in {CANARY.file} exactly once")
            return 2
        ok, _ = run_suite(copy, args.python, args)
        (copy / CANARY.file).write_text(original)
        if ok:
            print("canary: a deliberate breakage of the copy passed: the copy is not what runs")
            return 2
        print("canary caught: the copy's code is what the tests run", flush=True)
        caught, missed, errors = [], [], []
        for m in chosen:
            t1 = time.perf_counter()
            original = apply(copy, m)
            if original is None:
                errors.append(m)
                print(f"ERROR   {m.name}: old text not found exactly once in {m.file}", flush=True)
                continue
            try:
                ok, why = run_suite(copy, args.python, args)
            finally:
                (copy / m.file).write_text(original)
            dt = time.perf_counter() - t1
            (missed if ok else caught).append(m)
            verdict = "MISSED " if ok else "caught "
            print(f"{verdict} {m.name} ({dt:.0f} s): {m.breaks}", flush=True)
            if not ok:
                print(f"          {why}", flush=True)
        total = len(chosen)
        print(f"\nscore: {len(caught)}/{total} caught, {len(missed)} missed, {len(errors)} errors")
        for m in missed:
            print(f"  missed: {m.name}: {m.breaks}")
        for m in errors:
            print(f"  error: {m.name}: old text not found in {m.file}")
    return 0 if len(caught) == total else 1


if __name__ == "__main__":
    sys.exit(main())
