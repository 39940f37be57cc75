"""The learned action selector's network: one value per candidate action of a timestep.

A candidate is an object x primitive (suction, parallel jaw, push) that the planners can
perform now; its features (the candidate's, then the timestep's: planned quality, mask
area, recognition, occlusion, height, distances, time left; the names are the
checkpoint's ``config["features"]``, computed by ``bt_search.leaves.selector``) are one
row of a (K, F) array. The network maps each row to Q in (0, 1): the action's value as
fitted Q-iteration learned it, the chance that acting on it leads to the target's
extraction, discounted by ``gamma`` for every later action (``bt_search.learning.selector``).

**Network.** The rows are standardised with the training data's mean and spread (kept in
the checkpoint as buffers), then a small MLP (``hidden`` units a layer, ReLU) gives one
logit; Q = sigmoid(logit). Every candidate is scored alone, so K varies freely and the
order of the candidates changes nothing.

Inference is deterministic (eval mode, no randomness) and batched: one forward pass per
timestep.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np


def _torch():
    import torch

    return torch


def make_network(n_features: int, hidden: Sequence[int] = (64, 64)):
    """The selector MLP: (K, n_features) float32 features -> (K,) logits of Q.

    ``mean`` and ``scale`` (buffers, set from the training data) standardise the input."""
    torch = _torch()
    nn = torch.nn

    class SelectorNet(nn.Module):
        def __init__(self, n_features: int, hidden: Sequence[int]) -> None:
            super().__init__()
            self.register_buffer("mean", torch.zeros(n_features))
            self.register_buffer("scale", torch.ones(n_features))
            layers: list = []
            width = n_features
            for h in hidden:
                layers += [nn.Linear(width, int(h)), nn.ReLU()]
                width = int(h)
            layers.append(nn.Linear(width, 1))
            self.mlp = nn.Sequential(*layers)

        def forward(self, x):
            return self.mlp((x - self.mean) / self.scale)[..., 0]

    return SelectorNet(int(n_features), tuple(int(h) for h in hidden))


def _factory(n_features: int, hidden: Sequence[int] = (64, 64), features: Sequence[str] = ()):
    """:func:`make_network` from a checkpoint's config (its feature names checked apart)."""
    if features and len(features) != n_features:
        raise TypeError(f"config names {len(features)} features but n_features is {n_features}")
    return make_network(n_features, hidden)


class Selector:
    """A trained selector network: :meth:`scores` of a timestep's candidate features."""

    def __init__(self, net, meta: dict | None = None, features: Sequence[str] = ()) -> None:
        self.net = net.eval()
        self.meta = dict(meta or {})
        self.features = tuple(features)

    def scores(self, features: np.ndarray) -> np.ndarray:
        """Q in (0, 1) of each row of ``features`` (K, F): (K,) float64 (empty for K = 0)."""
        x = np.asarray(features, dtype=np.float32)
        if x.ndim != 2:
            raise ValueError(f"features must be (K, F), got shape {x.shape}")
        if len(x) == 0:
            return np.zeros(0)
        torch = _torch()
        with torch.inference_mode():
            logits = self.net(torch.from_numpy(np.ascontiguousarray(x)))
        return 1.0 / (1.0 + np.exp(-logits.double().numpy()))


def load_selector(path: str | Path) -> Selector:
    """The selector in checkpoint ``path`` (CheckpointError, one line naming the file, if
    it is missing, corrupt, another kind, or its weights do not fit)."""
    from primitives.learned.checkpoint import build, load

    config = load(path, "selector")["config"]
    net, meta = build(path, "selector", _factory)
    return Selector(net, meta, config.get("features", ()))


__all__ = ["Selector", "load_selector", "make_network"]
