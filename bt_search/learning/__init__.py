"""Data generation, training and evaluation of the learned models (``bt-search data|train|eval``).

One module per model family, each with the same three functions::

    make_data(out: Path, count: int, seed: int, split: str, objects=None) -> dict  # summary
    train(kind: str, data: Path, out: Path, epochs: int | None, device: str, seed: int) -> dict
    evaluate(kind: str, count: int, seed: int, checkpoint: Path | None, objects=None) -> dict

- ``segmentation``: data ``segmentation``, model ``segmenter``;
- ``recognition``: data ``recognition``, model ``recognizer``;
- ``grasps``: data ``grasps``, models ``gqcnn-pj`` and ``gqcnn-suction``;
- ``occupancy``: data ``occupancy``, model ``occupancy`` (where the hidden target lies);
- ``selector``: data ``selector`` (episodes' candidate actions), model ``selector``.

Data always come from the pybullet backend with its sensor model on, seeded, from the
object set's training split (``objects``: ``bt-search data --objects``; default the concave
set, :data:`~bt_search.learning.data.MODELS_OBJECT_SET`, which the shipped models were
trained on, not the bin's concave default, until they are retrained on it: issue 21);
``train`` records the data's set in the checkpoint (and the GQ-CNNs' rollout calibration
draws its heaps from it); ``evaluate`` makes its own data from the test split (objects
never seen in training) of ``objects``, by default the set the checkpoint was trained on
(the convex set for one that records none). The networks themselves live in
``primitives.learned``.
"""

from __future__ import annotations

import importlib
from types import ModuleType

DATASETS = {
    "segmentation": "bt_search.learning.segmentation",
    "recognition": "bt_search.learning.recognition",
    "grasps": "bt_search.learning.grasps",
    "occupancy": "bt_search.learning.occupancy",
    "selector": "bt_search.learning.selector",
}
MODELS = {
    "segmenter": "bt_search.learning.segmentation",
    "recognizer": "bt_search.learning.recognition",
    "gqcnn-pj": "bt_search.learning.grasps",
    "gqcnn-suction": "bt_search.learning.grasps",
    "occupancy": "bt_search.learning.occupancy",
    "selector": "bt_search.learning.selector",
}


def dataset_module(name: str) -> ModuleType:
    return importlib.import_module(DATASETS[name])


def model_module(kind: str) -> ModuleType:
    return importlib.import_module(MODELS[kind])
