"""Do the training tests pass whatever kernels the CPU runs? Run them under each setting.

    .venv/bin/python benchmarks/cpu_variants.py                # every setting, the tests below
    .venv/bin/python benchmarks/cpu_variants.py -k native      # the settings matching 'native'
    .venv/bin/python benchmarks/cpu_variants.py --ops          # the torch ops each setting changes
    .venv/bin/python benchmarks/cpu_variants.py --tests tests/test_gqcnn.py

Machines differ in the kernels their libraries pick: torch's ATen by CPU capability
(``ATEN_CPU_CAPABILITY``: default, avx2, avx512 where the CPU has it), oneDNN's
convolutions by ISA (``ONEDNN_MAX_CPU_ISA``), the MKL inside torch (its matrix products) by
CPU vendor and ISA (``MKL_CBWR``), numpy by dispatch target and OpenBLAS by core type (the
settings of ``tests/test_determinism.py``). For each setting, in fresh processes started
from the environment this script was given (less the pin's variables, so a native setting
is not handed the pinned ones): a probe reports the kernels as the libraries see them
(``torch.backends.cpu.get_cpu_capability()``, OpenBLAS's core, numpy's dispatch) and a
digest of one recognizer training step's gradients and of a numpy BLAS product (so the
table shows which settings change the numbers), then pytest runs the tests that train or
whose answer rests on floating-point rounding. The table: pass / fail per setting. A
setting whose probe does not show the kernels it asked for is marked ``NOT APPLIED``.

Pinned settings are what ``make test`` runs: the pin overrides the numpy and OpenBLAS
variables (the digests must equal the first row's). Native ones
(``BT_SEARCH_NATIVE_CPU=1``) are what ``bt-search train`` runs for torch (it unpins torch
only) and what another machine's own kernels would give. Not a test: slow (one pytest
run per setting, ~1.5 min each on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

# the environment as given, before the pin below adds to it: each setting's processes
# start from it, so a native one is not handed this process's pinned variables
GIVEN_ENV = dict(os.environ)
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import primitives  # noqa: E402,F401  first: pins this process's kernels before numpy loads

# isort: split

from primitives.determinism import NATIVE_ENV, TORCH_PIN, cpu_model  # noqa: E402

# the tests that train, and those whose answer rests on floating-point rounding of network
# outputs (checkpoint round trips, the shipped models' thresholds)
TESTS = [
    "tests/test_recognizer.py",
    "tests/test_gqcnn.py",
    "tests/test_segmenter_training.py",
    "tests/test_image_perception.py",
]
KERNEL_PREFIXES = ("NPY_", "OPENBLAS_", "ATEN_", "ONEDNN_", "DNNL_", "MKL_CBWR")
AVX2_NUMPY = {"NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR"}
BASELINE_NUMPY = {"NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4 AVX512_ICL AVX512_SPR"}
NATIVE = {NATIVE_ENV: "1"}


def has_avx512() -> bool:
    try:
        return " avx512f" in Path("/proc/cpuinfo").read_text()
    except OSError:
        return False


# (name, environment, what the probe must show: ATen capability, OpenBLAS core)
SETTINGS: list[tuple[str, dict[str, str], dict[str, str]]] = [
    ("pinned (make test)", {}, {"aten": "DEFAULT", "openblas": "Prescott|Katmai"}),
    (
        "pinned + numpy AVX2, OpenBLAS Haswell",
        {**AVX2_NUMPY, "OPENBLAS_CORETYPE": "Haswell"},
        {"aten": "DEFAULT", "openblas": "Prescott|Katmai"},
    ),
    (
        "pinned + numpy baseline, OpenBLAS Nehalem",
        {**BASELINE_NUMPY, "OPENBLAS_CORETYPE": "Nehalem"},
        {"aten": "DEFAULT", "openblas": "Prescott|Katmai"},
    ),
    ("native (this CPU's own kernels)", NATIVE, {}),
    ("native, ATen default", {**NATIVE, "ATEN_CPU_CAPABILITY": "default"}, {"aten": "DEFAULT"}),
    ("native, ATen avx2", {**NATIVE, "ATEN_CPU_CAPABILITY": "avx2"}, {"aten": "AVX2"}),
    ("native, ATen avx512", {**NATIVE, "ATEN_CPU_CAPABILITY": "avx512"}, {"aten": "AVX512"}),
    ("native, oneDNN SSE41", {**NATIVE, "ONEDNN_MAX_CPU_ISA": "SSE41"}, {}),
    ("native, MKL COMPATIBLE", {**NATIVE, "MKL_CBWR": "COMPATIBLE"}, {}),
    (
        "native, numpy AVX2, OpenBLAS Haswell",
        {**NATIVE, **AVX2_NUMPY, "OPENBLAS_CORETYPE": "Haswell"},
        {"openblas": "Haswell"},
    ),
    (
        "native, numpy baseline, OpenBLAS Nehalem",
        {**NATIVE, **BASELINE_NUMPY, "OPENBLAS_CORETYPE": "Nehalem"},
        {"openblas": "Nehalem"},
    ),
    (
        "native, OpenBLAS Prescott",
        {**NATIVE, "OPENBLAS_CORETYPE": "Prescott"},
        {"openblas": "Prescott|Katmai"},
    ),
]

PROBE = r"""
import hashlib, json, os, sys
sys.path.insert(0, sys.argv[1])
import primitives  # first, as the tests do: it pins, unless BT_SEARCH_NATIVE_CPU=1
import numpy as np
import torch
from torch.nn import functional as F
from primitives.determinism import TORCH_PIN, is_pinned, numpy_dispatch, openblas_cores
from primitives.learned.recognizer import make_network

def digest(arrays):
    data = b"".join(np.ascontiguousarray(a).tobytes() for a in arrays)
    return hashlib.sha256(data).hexdigest()[:10]

torch.set_num_threads(1)
rng = np.random.default_rng(0)
x = torch.from_numpy(rng.standard_normal((24, 4, 32, 32)).astype(np.float32))
torch.manual_seed(0)
net = make_network(width=8, embed=16, hidden=32)  # the tests' recognizer, seeded
e = net.embed(x)
logits = net.pair_logits(e[:12], e[12:])
F.binary_cross_entropy_with_logits(logits, torch.eye(12)).backward()
a = rng.standard_normal((200, 200))
active, _ = numpy_dispatch()
print(json.dumps({
    "aten": torch.backends.cpu.get_cpu_capability(),
    "openblas": sorted(set(openblas_cores().values())),
    "numpy": active[-1] if active else "baseline",
    "pinned": is_pinned(),
    "torch_env": {k: os.environ.get(k, "-") for k in TORCH_PIN},
    "train_step": digest(p.grad.numpy() for p in net.parameters()),
    "numpy_blas": digest([a @ a, np.linalg.solve(a, a[:, 0])]),
}))
"""

OPS = r"""
import hashlib, json, sys
sys.path.insert(0, sys.argv[1])
import primitives
import numpy as np
import torch
from torch.nn import functional as F
from primitives.learned.recognizer import make_network

torch.set_num_threads(1)
rng = np.random.default_rng(0)  # inputs from numpy: the same bits under every torch setting

def r(*shape):
    return torch.from_numpy(rng.standard_normal(shape).astype(np.float32))

def h(*ts):
    data = b"".join(t.detach().contiguous().numpy().tobytes() for t in ts)
    return hashlib.sha256(data).hexdigest()[:8]

out = {"ATen capability": torch.backends.cpu.get_cpu_capability()}
g = torch.Generator().manual_seed(0)
out["torch.randn, seeded"] = h(torch.randn(1000, generator=g))
out["torch.rand, seeded"] = h(torch.rand(1000, generator=g))
torch.manual_seed(0)
out["initial weights (make_network)"] = h(*make_network(width=8, embed=16, hidden=32).parameters())
x, w = r(12, 16, 16, 16).requires_grad_(), r(32, 16, 3, 3).requires_grad_()
y = F.conv2d(x, w, padding=1)
y.backward(r(*y.shape))
out["conv forward"] = h(y)
out["conv backward, input"] = h(x.grad)
out["conv backward, weight"] = h(w.grad)
a, W = r(64, 77).requires_grad_(), r(45, 77).requires_grad_()
z = F.linear(a, W)
z.backward(r(*z.shape))
out["linear forward"] = h(z)
out["linear backward"] = h(a.grad, W.grad)
out["linear to one output"] = h(F.linear(r(40, 128), r(1, 128)))
t = r(24, 8, 32, 32)
out["sum, mean"] = h(t.sum(), t.mean(dim=(2, 3)))
out["exp, log1p, sigmoid"] = h(t.exp(), t.abs().log1p(), torch.sigmoid(t))
out["batch norm (training)"] = h(F.batch_norm(t, None, None, training=True))
th = torch.from_numpy(rng.random(24).astype(np.float32)) * 6.28
A = torch.zeros(24, 2, 3)
A[:, 0, 0], A[:, 0, 1], A[:, 1, 0], A[:, 1, 1] = th.cos(), -th.sin(), th.sin(), th.cos()
grid = F.affine_grid(A, [24, 8, 32, 32], align_corners=False)
out["grid_sample (augmentation)"] = h(F.grid_sample(t, grid, align_corners=False))
out["BCE with logits"] = h(F.binary_cross_entropy_with_logits(t, (t > 0).float(), reduction="none"))
out["max pool"] = h(F.max_pool2d(t, 2))
p = r(1000).requires_grad_()
opt = torch.optim.Adam([p], lr=1e-2)
p.grad = r(1000)
opt.step()
out["Adam step"] = h(p)
print(json.dumps(out))
"""

# the torch pin with one of its variables changed (None: unset, the library's own choice)
TORCH_SETTINGS = [
    ("pinned", {}),
    ("ATen avx2", {"ATEN_CPU_CAPABILITY": "avx2"}),
    ("ATen avx512", {"ATEN_CPU_CAPABILITY": "avx512"}),
    ("oneDNN native", {"ONEDNN_MAX_CPU_ISA": None}),
    ("MKL native", {"MKL_CBWR": None}),
    ("all native", dict.fromkeys(TORCH_PIN)),
]


def fresh_env(extra: dict[str, str | None]) -> dict[str, str]:
    """The given environment without any kernel setting, then ``extra`` (None: unset)."""
    env = {k: v for k, v in GIVEN_ENV.items() if not k.startswith(KERNEL_PREFIXES)}
    env.pop(NATIVE_ENV, None)
    for k, v in extra.items():
        if v is None:
            env.pop(k, None)
        else:
            env[k] = v
    return env


def probe(code: str, env: dict[str, str]) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", code, str(ROOT)], env=env, cwd=ROOT, capture_output=True, text=True
    )
    if out.returncode != 0:
        raise RuntimeError(out.stderr.strip().splitlines()[-1] if out.stderr else "probe failed")
    return json.loads(out.stdout.strip().splitlines()[-1])


def applied(seen: dict, want: dict[str, str]) -> bool:
    if "aten" in want and seen["aten"] != want["aten"]:
        return False
    if "openblas" in want:
        allowed = set(want["openblas"].split("|"))
        return bool(seen["openblas"]) and set(seen["openblas"]) <= allowed
    return True


def run_tests(tests: list[str], env: dict[str, str]) -> tuple[str, list[str], float]:
    t0 = time.perf_counter()
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:xdist"]
    out = subprocess.run([*cmd, *tests], env=env, cwd=ROOT, capture_output=True, text=True)
    lines = [ln for ln in out.stdout.splitlines() if ln.strip()]
    summary = next((ln for ln in reversed(lines) if re.search(r"\d+ (passed|failed)", ln)), "")
    summary = re.sub(r"\s*in [\d.]+s.*$", "", summary.strip("= "))
    failed = [ln.split()[1] for ln in lines if ln.startswith(("FAILED", "ERROR"))]
    if out.returncode not in (0, 1) and not summary:
        summary = f"pytest exit {out.returncode}"
    return summary, failed, time.perf_counter() - t0


def ops_table() -> int:
    rows = {}
    for name, extra in TORCH_SETTINGS:
        if "avx512" in name and not has_avx512():
            print(f"{name}: skipped, this CPU has no AVX-512")
            continue
        # the pin's torch variables, set by hand (the pin itself would overwrite a change)
        rows[name] = probe(OPS, fresh_env({NATIVE_ENV: "1", **TORCH_PIN, **extra}))
    base = rows["pinned"]
    names = list(rows)
    print("| op | " + " | ".join(names) + " |")
    print("|---|" + "---|" * len(names))
    for op in base:
        if op == "ATen capability":
            cells = [rows[n][op] for n in names]
        else:
            cells = ["same" if rows[n][op] == base[op] else "**differs**" for n in names]
        print(f"| {op} | " + " | ".join(cells) + " |")
    print("\n(pinned: ATen default, oneDNN SSE41, MKL COMPATIBLE; each column changes one of them)")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-k", default="", help="only settings whose name contains one of A,B,...")
    ap.add_argument("--tests", nargs="+", default=TESTS, help="pytest arguments (files, ::ids)")
    ap.add_argument("--ops", action="store_true", help="print which ops each torch setting changes")
    args = ap.parse_args()
    if args.ops:
        return ops_table()
    cpu = cpu_model()
    print(f"CPU: {cpu}; AVX-512: {'yes' if has_avx512() else 'no'}; tests: {' '.join(args.tests)}")
    keys = [k for k in args.k.split(",") if k]
    rows, bad = [], 0
    first = None
    for name, extra, want in SETTINGS:
        if keys and not any(k in name for k in keys):
            continue
        if "avx512" in name and not has_avx512():
            rows.append((name, *["-"] * 6, "skipped: this CPU has no AVX-512"))
            continue
        env = fresh_env(extra)
        seen = probe(PROBE, env)
        first = first or seen
        ok = applied(seen, want)
        summary, failed, secs = run_tests(args.tests, env)
        passed = ok and summary and "failed" not in summary and "error" not in summary
        bad += not passed
        result = summary + (f" ({', '.join(failed)})" if failed else "") + f", {secs:.0f} s"
        if not ok:
            result = "NOT APPLIED; " + result
        mkl = seen["torch_env"].get("MKL_CBWR", "-")
        onednn = seen["torch_env"].get("ONEDNN_MAX_CPU_ISA", "-")
        rows.append(
            (
                name,
                seen["aten"],
                "best" if onednn == "-" else onednn,
                "auto" if mkl == "-" else mkl,
                f"{'/'.join(seen['openblas'])}, numpy {seen['numpy']}",
                seen["train_step"],
                seen["numpy_blas"],
                result,
            )
        )
        print(f"{name}: {result}", file=sys.stderr, flush=True)
    head = ("setting", "ATen", "oneDNN", "MKL", "OpenBLAS, numpy", "train step", "numpy BLAS")
    head = (*head, "tests")
    print("| " + " | ".join(head) + " |")
    print("|---" * len(head) + "|")
    for row in rows:
        print("| " + " | ".join(row) + " |")
    print(
        "\ntrain step: digest of one recognizer training step's gradients; numpy BLAS: of a "
        "200x200 product and solve (equal digests: the same bits)"
    )
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
