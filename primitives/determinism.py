"""Bit-identical numbers on any x86-64 machine, and the stamp that says where a result came from.

numpy picks SIMD kernels for the CPU it runs on (on this project's numpy, X86_V3 = AVX2 +
FMA, X86_V4 = AVX-512 and two later AVX-512 levels), and OpenBLAS picks a kernel per CPU
core type. Their variants round differently in the last bit, and the physics turns one
bit into another heap: on 3 heaps of 15 and the six study trees, forcing OpenBLAS's
generic kernel changed 7 of 18 episodes and switching numpy to its baseline kernels 1.

``pin_cpu()`` (run when ``primitives`` is first imported, before numpy loads) therefore
asks both libraries for the kernels every x86-64 machine runs: numpy's baseline only
(``NPY_DISABLE_CPU_FEATURES``, added to whatever the environment already disables) and
OpenBLAS's generic ``Prescott`` kernels on one thread; torch's ATen and oneDNN kernels at
their baseline ISA too, and the MKL inside torch (its matrix products: every linear layer,
some convolutions) on its ``COMPATIBLE`` branch (``TORCH_PIN``). Set ``BT_SEARCH_NATIVE_CPU=1`` to
skip the pin (faster numpy, results that may differ between machines; the stamp says
``pinned: false``). If numpy was imported before bt_search, the pin comes too late for
that process: ``environment()`` then reports ``pinned: false`` too.

``environment()`` is the ``environment`` object that heap files and result records
carry: library versions, the kernels in use, the lock file and the git commit.
This module imports nothing but the standard library at import time.
"""

from __future__ import annotations

import hashlib
import os
import platform
import subprocess
import sys
import warnings
from functools import cache
from pathlib import Path
from typing import Any

NATIVE_ENV = "BT_SEARCH_NATIVE_CPU"
# numpy >= 2.4's x86 dispatch targets above its X86_V2 baseline (numpy reports any name it
# does not dispatch as an ImportWarning, hidden by default, and ignores it)
NUMPY_DISPATCH = ("X86_V3", "X86_V4", "AVX512_ICL", "AVX512_SPR")
OPENBLAS_CORE = "Prescott"  # SSE3 kernels: every x86-64 CPU runs them, the same way
# what OpenBLAS then reports (its DYNAMIC_ARCH builds alias Prescott to the Katmai entry)
OPENBLAS_PINNED_NAMES = ("prescott", "katmai")
ONE_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
# torch's own kernels: ATen's vectorised CPU code and oneDNN's convolutions pick an ISA per
# CPU too (AVX-512, AVX2, ...), and their sums round differently; pinned, both run the
# kernels every x86-64 CPU has (about 2x slower for the segmenter: 0.03 -> 0.07 s). torch's
# BLAS is MKL, linked in: it picks its code path by CPU vendor and ISA, not by the two
# above (on an AMD EPYC, MKL's own choice, MKL_CBWR=AVX2 and MKL_CBWR=COMPATIBLE give
# three different results for the recognizer's last layer). COMPATIBLE is the branch Intel
# documents for the same results on Intel and other x86-64 CPUs, and it turns on MKL's
# conditional numerical reproducibility (no dependence on memory alignment). Its cost, on
# the loaded 2-core AMD machine: segmenter and recognizer as fast, a GQ-CNN batch of 400
# grasps 5-15% slower (43 -> 49 ms for the jaws).
TORCH_PIN = {
    "ATEN_CPU_CAPABILITY": "default",
    "ONEDNN_MAX_CPU_ISA": "SSE41",
    "MKL_CBWR": "COMPATIBLE",
}
REPO = Path(__file__).resolve().parent.parent
LOCK_FILE = REPO / "requirements.lock"
VERSIONED = {
    "numpy": "numpy",
    "scipy": "scipy",
    "pybullet": "pybullet",
    "trimesh": "trimesh",
    "opencv": "opencv-python-headless",
    "torch": "torch",
    "py_trees": "py_trees",
}

_state: dict[str, bool] = {"warned": False}


def _x86() -> bool:
    return platform.machine().lower() in ("x86_64", "amd64")


def pin_cpu(environ: Any = None) -> bool:
    """Ask numpy and OpenBLAS for machine-independent kernels (see the module docstring).

    Sets the variables in ``environ`` (default ``os.environ``, so child processes inherit
    the pin) and returns True. If numpy is already loaded in this process with other
    kernels, it is too late: the environment is left alone (so worker processes compute
    as this one does), a warning says how to fix it, and False is returned.
    """
    env = os.environ if environ is None else environ
    native = env.get(NATIVE_ENV, os.environ.get(NATIVE_ENV, ""))
    if native not in ("", "0") or not _x86():
        return False
    if environ is None and "numpy" in sys.modules:
        if is_pinned():
            return True  # loaded with the pin already (a worker that inherited it)
        if not _state["warned"]:
            _state["warned"] = True
            warnings.warn(
                "bt_search: numpy was imported before bt_search, so its CPU kernels are "
                "not pinned and results may differ between machines; import bt_search (or "
                f"primitives) first, or set {NATIVE_ENV}=1 to accept native kernels",
                RuntimeWarning,
                stacklevel=3,
            )
        return False
    disabled = env.get("NPY_DISABLE_CPU_FEATURES", "").replace(",", " ").split()
    env["NPY_DISABLE_CPU_FEATURES"] = " ".join(dict.fromkeys([*disabled, *NUMPY_DISPATCH]))
    env["OPENBLAS_CORETYPE"] = OPENBLAS_CORE
    env.update(TORCH_PIN)
    for var in ONE_THREAD_VARS:
        env.setdefault(var, "1")
    return True


def pinned_environment() -> dict[str, str]:
    """The variables a process needs in its environment at start to run pinned (for
    workers that load numpy before our code does, such as Ray's); empty if unpinned."""
    env: dict[str, str] = {}
    return env if pin_cpu(env) else {}


def _version(dist: str) -> str | None:
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def numpy_dispatch() -> tuple[list[str], list[str]]:
    """(numpy's active dispatch targets, its baseline), as numpy reports them."""
    from numpy._core import _multiarray_umath as m

    active = [t for t in m.__cpu_dispatch__ if m.__cpu_features__.get(t)]
    return active, list(m.__cpu_baseline__)


@cache
def openblas_cores() -> dict[str, str]:
    """The core type each loaded OpenBLAS (numpy's, scipy's) runs its kernels for (fixed
    once loaded, so looked up once a process)."""
    import ctypes
    import importlib

    cores: dict[str, str] = {}
    for pkg, symbols in (
        ("numpy", ("scipy_openblas_get_corename64_", "openblas_get_corename64_")),
        ("scipy", ("scipy_openblas_get_corename", "openblas_get_corename")),
    ):
        try:
            mod = importlib.import_module(pkg)
            if pkg == "scipy":
                importlib.import_module("scipy.linalg")  # loads scipy's OpenBLAS
        except ImportError:
            continue
        libs = Path(mod.__file__).resolve().parent.parent / f"{pkg}.libs"
        for lib in sorted(libs.glob("*openblas*.so*")):
            try:
                handle = ctypes.CDLL(str(lib))
            except OSError:
                continue
            for sym in symbols:
                fn = getattr(handle, sym, None)
                if fn is not None:
                    fn.restype = ctypes.c_char_p
                    cores[pkg] = fn().decode()
                    break
    return cores


def is_pinned() -> bool:
    """Whether this process runs the machine-independent kernels right now."""
    if not _x86():
        return False
    active, _ = numpy_dispatch()
    cores = openblas_cores()
    torch_pinned = all(os.environ.get(k) == v for k, v in TORCH_PIN.items())
    return (
        not active
        and torch_pinned
        and all(c.lower() in OPENBLAS_PINNED_NAMES for c in cores.values())
    )


def unpin_torch_for_training() -> None:
    """Let torch use this CPU's fastest kernels in this process (call before torch is
    imported): training makes a checkpoint once, and the checkpoint is what reproduces;
    inference stays pinned. It removes the ``TORCH_PIN`` variables that hold their pinned
    value (ATen then runs this CPU's best capability, oneDNN its best ISA, MKL its own
    branch) and leaves numpy and OpenBLAS pinned. With torch already imported it does nothing:
    its libraries may have read their variables already."""
    if "torch" in sys.modules:
        return
    for k, v in TORCH_PIN.items():
        if os.environ.get(k) == v:
            del os.environ[k]


@cache
def kernel_tag() -> str:
    """ "pinned", or the native kernels in use (dispatch targets and OpenBLAS cores): cached
    results made with one set of kernels must not be read by a process using another."""
    if is_pinned():
        return "pinned"
    active, _ = numpy_dispatch()
    return f"native:{'+'.join(active)}:{'+'.join(sorted(openblas_cores().values()))}"


@cache
def _git() -> tuple[str | None, bool | None]:
    try:
        head = subprocess.run(
            ["git", "-C", str(REPO), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
        )
        if head.returncode != 0:
            return None, None
        dirty = subprocess.run(
            # results/ holds what runs write (a study rewrites its heap files and
            # timing.log as it goes): changes there do not make the code dirty
            ["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no", "--", "."]
            + [":(exclude)results"],
            capture_output=True,
            text=True,
            timeout=10,
        )
        return head.stdout.strip(), bool(dirty.stdout.strip())
    except (OSError, subprocess.SubprocessError):
        return None, None


def lock_digest() -> str | None:
    """sha256 (first 16 hex digits) of requirements.lock, or None without one."""
    try:
        return hashlib.sha256(LOCK_FILE.read_bytes()).hexdigest()[:16]
    except OSError:
        return None


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo), or the platform's processor string."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


@cache
def environment() -> dict[str, Any]:
    """Where a result came from: versions, kernels, lock and commit (a JSON-able dict).

    Records made with the same ``lock``, the same clean ``commit`` and ``pinned: true``
    are promised bit-identical whatever the x86-64 machine; others compare statistically.
    """
    active, baseline = numpy_dispatch()
    commit, dirty = _git()
    env: dict[str, Any] = {"python": platform.python_version()}
    env.update({name: _version(dist) for name, dist in VERSIONED.items()})
    env.update(
        {
            "machine": platform.machine(),
            "cpu": cpu_model(),
            "cpu_dispatch": active,
            "cpu_baseline": baseline,
            "openblas_core": openblas_cores(),
            "torch_kernels": {k: os.environ.get(k, "native") for k in TORCH_PIN},
            "pinned": is_pinned(),
            "lock": lock_digest(),
            "commit": commit,
            "dirty": dirty,
        }
    )
    return env


def describe(env: dict[str, Any] | None) -> str:
    """One line for a person: versions, kernels, lock and commit of a stamp."""
    if not env:
        return "no environment stamp (made before stamps were kept)"
    libs = ", ".join(f"{k} {env[k]}" for k in ("numpy", "scipy", "pybullet") if env.get(k))
    kernels = "kernels pinned" if env.get("pinned") else "native kernels (not pinned)"
    commit = (env.get("commit") or "no commit")[:10] + (" (dirty)" if env.get("dirty") else "")
    return (
        f"Python {env.get('python')}, {libs}; {env.get('cpu')}; {kernels}; "
        f"lock {env.get('lock') or 'none'}; commit {commit}"
    )


def exact_match_promised(a: dict[str, Any] | None, b: dict[str, Any] | None) -> str | None:
    """None if records stamped ``a`` and ``b`` are promised identical (same code assumed),
    else why not: an unpinned or dirty side, or another lock or Python."""
    if not a or not b:
        return "a record has no environment stamp"
    if not (a.get("pinned") and b.get("pinned")):
        return "CPU kernels were not pinned"
    if a.get("dirty") or b.get("dirty"):
        return "made from a working tree with uncommitted changes"
    for key in ("lock", "python"):
        if a.get(key) != b.get(key):
            return f"different {key} ({a.get(key)} vs {b.get(key)})"
    return None
