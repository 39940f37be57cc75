"""Shared fixtures: one pybullet backend per test process, a grasp cache per session."""

from __future__ import annotations

# first: importing primitives pins the CPU kernels before numpy loads
import primitives  # noqa: F401

# isort: split

from pathlib import Path

import numpy as np
import py_trees
import pytest

ROOT = Path(__file__).resolve().parent.parent
TREES = ROOT / "trees"
OUR_TREES = ["occluders_first_push", "singulate_first"]
PAPER_TREES = [
    "random",
    "preempted_random",
    "preempted_random_push",
    "largest_first",
    "largest_first_push",
]


@pytest.fixture
def one_torch_thread():
    """torch on one thread for the test (as training and inference run on the shared
    2-core machine), its thread count restored after; a module asks for it with
    ``pytestmark = pytest.mark.usefixtures("one_torch_thread")``."""
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


@pytest.fixture(scope="session")
def grasp_cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("grasps")


@pytest.fixture(scope="session")
def backend():
    """The simulated bin with its defaults: heaps from the default (concave) object set."""
    from backends import get_backend

    b = get_backend("pybullet")
    yield b
    b.close()


@pytest.fixture(scope="session")
def convex_backend():
    """The simulated bin drawing heaps from the convex set: for tests whose expected
    actions, outcomes or numbers were found on that set's heaps (and its faster models)."""
    from backends import get_backend

    b = get_backend("pybullet", object_set="convex")
    yield b
    b.close()


@pytest.fixture()
def planner(grasp_cache):
    from bt_search.run.planning import GraspPlanner

    return GraspPlanner(cache_dir=grasp_cache)


@pytest.fixture()
def episode_state():
    """A fresh blackboard with an EpisodeState on it (N = 5)."""
    from bt_search.run.episode import _reset_blackboard
    from bt_search.run.state import EpisodeState

    state = EpisodeState(heap_size=5, rng=np.random.default_rng(0))
    _reset_blackboard(state)
    return state


def tick(leaf: py_trees.behaviour.Behaviour) -> py_trees.common.Status:
    """Tick one behaviour once and return its status."""
    leaf.tick_once()
    return leaf.status
