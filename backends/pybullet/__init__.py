"""The pybullet backend: a simulated bin, heaps of convex household-like objects, an
overhead RGB-D camera, and physics rollouts of grasps and pushes (paper, Sec. V)."""

from backends.pybullet.quiet import quiet

with quiet():  # the first import of pybullet prints its build time
    import pybullet  # noqa: F401

from backends.pybullet.backend import PybulletBackend  # noqa: E402
from backends.pybullet.heaps import Heap, HeapConfig  # noqa: E402
from backends.pybullet.objects import ObjectModel, ObjectSet  # noqa: E402

__all__ = ["Heap", "HeapConfig", "ObjectModel", "ObjectSet", "PybulletBackend"]
