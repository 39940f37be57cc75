"""Every script under ``benchmarks/`` runs pinned: its start, run in a fresh process with
no pin inherited, leaves the CPU kernels pinned and prints no warning about unpinned
kernels. A script that imports nothing outside the standard library (anywhere in it) has
no kernels to pin and is exempt.

The start is the module's top level, run with ``runpy`` under a name other than
``__main__``, so the script's imports happen and its ``main()`` does not.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT

from primitives.determinism import NATIVE_ENV, TORCH_PIN

SCRIPTS = sorted((ROOT / "benchmarks").glob("*.py"))
# what the pin sets; the test process has them (conftest pinned it): a child must not
PIN_VARS = ("NPY_DISABLE_CPU_FEATURES", "OPENBLAS_CORETYPE", NATIVE_ENV, *TORCH_PIN)

START = """
import json, runpy, sys, warnings
path = sys.argv[1]
sys.argv = [path]
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    runpy.run_path(path, run_name="__benchmark_start__")
# the project (which pins when first imported), imported by the script's start itself
project = "primitives" in sys.modules
from primitives.determinism import is_pinned
print(json.dumps({
    "pinned": is_pinned(),
    "project_at_start": project,
    "warnings": [str(w.message) for w in caught if "pinned" in str(w.message)],
}))
"""


def _imports(path: Path) -> set[str]:
    """Top-level names of every module the script imports, anywhere in it."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def _stdlib_only(path: Path) -> bool:
    return _imports(path) <= set(sys.stdlib_module_names) | {"__future__"}


def _unpinned_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in PIN_VARS}
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


def test_the_check_sees_an_unpinned_start(tmp_path: Path) -> None:
    """The harness itself: numpy imported before the project is reported unpinned."""
    script = tmp_path / "numpy_first.py"
    script.write_text("import numpy\nimport primitives\n")
    out = subprocess.run(
        [sys.executable, "-c", START, str(script)],
        cwd=ROOT,
        env=_unpinned_env(),
        capture_output=True,
        text=True,
        check=True,
    )
    got = json.loads(out.stdout.splitlines()[-1])
    assert got["pinned"] is False and got["project_at_start"] is True
    assert any("numpy was imported before bt_search" in w for w in got["warnings"]), got


@pytest.mark.parametrize("script", SCRIPTS, ids=[s.name for s in SCRIPTS])
def test_benchmark_script_runs_pinned(script: Path) -> None:
    if _stdlib_only(script):
        return  # no numpy, torch or project code in this process: nothing to pin
    out = subprocess.run(
        [sys.executable, "-c", START, str(script)],
        cwd=ROOT,
        env=_unpinned_env(),
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    got = json.loads(out.stdout.splitlines()[-1])
    assert got["warnings"] == [], got["warnings"]
    # a script whose start leaves the project unimported would pin only if nothing in
    # its main() imported numpy first: its start must pin
    assert got["project_at_start"], f"{script.name}: its start does not import the project"
    assert got["pinned"], f"{script.name}: runs with unpinned CPU kernels"
