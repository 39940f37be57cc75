"""bt_search: Mechanical Search policies as YAML behaviour trees over py_trees.

A search policy is a tree file (``docs/language.md``); its leaves perceive, rank objects,
plan grasps and pushes and act on a backend (a simulated bin or a real robot).
``bt-search`` is the command line. User scripts need only the names below::

    import bt_search
    from backends import get_backend

    tree = bt_search.load_tree("trees/largest_first_push.yaml", {"t_high": 0.5})
    backend = get_backend("pybullet")
    heap = backend.generate_heap(15, seed=0)
    result = bt_search.run_episode(tree, backend, heap, seed=0)   # an EpisodeResult
    heaps = bt_search.generate_heaps(backend, size=15, count=10, seed=15)
    bt_search.run_bench(["trees/random.yaml"], [(15, 10)], "runs/r")  # results + report

- ``load_tree(path, overrides=None) -> LoadedTree``: parse and validate a tree file
  (``TreeError`` with FILE:LINE:COL on bad input).
- ``run_episode(tree, backend, heap, seed, ...) -> EpisodeResult``: one search.
- ``generate_heaps(backend, size, count, seed, ...) -> list[Heap]``; ``load_heaps(path)``
  and ``save_heaps(path, heaps, meta)`` read and write heap files.
- ``run_bench(trees, heap_sources, out_dir, ...)``: every tree on every heap, resumable.
- ``Leaf`` and ``Arg``: the base class and argument declaration for your own leaves.
"""

from __future__ import annotations

import importlib
from typing import Any

import primitives  # noqa: F401  first, so CPU kernels are pinned before numpy loads

__version__ = "0.1.0"

# name -> module that defines it; imported on first use, so `import bt_search` stays cheap
_PUBLIC = {
    "load_tree": "bt_search.language.loader",
    "LoadedTree": "bt_search.language.loader",
    "run_episode": "bt_search.run.episode",
    "EpisodeResult": "bt_search.run.episode",
    "generate_heaps": "bt_search.study.datasets",
    "load_heaps": "bt_search.study.datasets",
    "save_heaps": "bt_search.study.datasets",
    "run_bench": "bt_search.study.bench",
    "Leaf": "bt_search.language.leaf",
    "Arg": "bt_search.language.args",
    "TreeError": "bt_search.errors",
}

__all__ = ["__version__", *_PUBLIC]


def __getattr__(name: str) -> Any:
    module = _PUBLIC.get(name)
    if module is None:
        raise AttributeError(f"module 'bt_search' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


def __dir__() -> list[str]:
    return sorted(__all__)
