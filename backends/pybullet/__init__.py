"""The pybullet backend: a simulated bin, heaps of convex household-like objects, an
overhead RGB-D camera, and physics rollouts of grasps and pushes (paper, Sec. V)."""

from backends.pybullet.backend import PybulletBackend
from backends.pybullet.heaps import Heap, HeapConfig
from backends.pybullet.objects import ObjectModel, ObjectSet

__all__ = ["Heap", "HeapConfig", "ObjectModel", "ObjectSet", "PybulletBackend"]
