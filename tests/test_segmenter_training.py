"""The segmenter's training lowers its loss by a margin that holds on any CPU."""

from __future__ import annotations

# first: importing primitives pins the CPU kernels before numpy loads
import primitives  # noqa: F401

# isort: split

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from bt_search.learning import data as ds  # noqa: E402
from bt_search.learning import segmentation as seg  # noqa: E402
from primitives.learned.segmenter import load_segmenter, make_network  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _scene_loss(net, x, y) -> float:
    """The training loss on whole scenes, without a step (training mode: batch statistics,
    so the same scenes give the same loss whatever the running statistics)."""
    net.train()
    with torch.no_grad():
        return float(seg.loss_fn(torch, net(x), y))


def test_training_lowers_the_loss_on_its_scenes_by_a_wide_margin(tmp_path):
    """``segmentation.train`` (what ``bt-search train segmenter`` runs) on 3 simulated
    scenes, 10 one-step epochs: the loss on the whole scenes, before (the same seeded
    initial network) and after (the checkpoint it wrote), must fall by a wide margin.

    Measured on this CPU: after / before 0.39-0.46 over seeds 0-2, pinned, and 0.42-0.43
    with native kernels (whose numpy also makes other scenes). One seed, as the spread is
    a fifth of the margin (a training here costs ~5 CPU-s). 6 epochs at the default
    learning rate, as ``test_image_perception`` trains, gives only 0.85-0.88, and its
    ``loss[-1] < loss[0]`` held with the optimiser step skipped too. With the step skipped
    or the logits detached the ratio is 1 (docs/perception.md). Not asserted: the
    foreground and boundary AUCs, 0.85-0.998 and 0.51-0.95 after so short a training,
    depending on seed and scenes."""
    data = tmp_path / "seg"
    seg.make_data(data, 3, 4, "train")
    arrays = ds.read_shards(data)
    x = torch.from_numpy(arrays["x"].astype(np.float32))
    y = torch.from_numpy(np.stack([seg._targets(labels) for labels in arrays["labels"]]))
    seed = 0
    torch.manual_seed(seed)  # what train() seeds before it builds its network
    before = _scene_loss(make_network(seg.DEFAULTS["width"]), x, y)
    out = tmp_path / "seg.pt"
    metrics = seg.train("segmenter", data, out, 10, "cpu", seed, settings={"lr": 1e-2})
    assert metrics["epochs_done"] == 10 and len(metrics["loss"]) == 10
    after = _scene_loss(load_segmenter(out).net, x, y)
    assert after < 0.7 * before, (before, after)
