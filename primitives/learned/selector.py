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

**Composed value** (a checkpoint whose ``config["value"]`` is ``"composed"``). The network
learns L, an action's value *if it changes the heap* (a push; a grasp that lifts), and the
grasp's chance to lift is its planned quality P (with images a calibrated probability; a
push's P is 1). A grasp that lifts nothing leaves the heap as it was, so its value is
Q = P L + (1 - P) gamma V, with V = max_a Q(a) the timestep's value: :func:`compose` solves
that fixed point, V = max_a P L / (1 - gamma (1 - P)) (the value of trying a until it
works), and gives each row its Q. A futile grasp then costs one discounted action as often
as it fails, where a network that learns Q directly must find that in the returns.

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


VALUES = ("direct", "composed")
"""What the network's output is: Q itself, or L, composed with the quality into Q."""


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


def compose(
    lift_value: np.ndarray,
    lift_prob: np.ndarray,
    push: np.ndarray,
    gamma: float,
    group: np.ndarray | None = None,
    valid: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Q of each row from L (``lift_value``) and P (``lift_prob``, clipped to [0, 1]; 1
    where ``push``): Q = P L + (1 - P) gamma V, V = the largest P L / (1 - gamma (1 - P))
    over a timestep's ``valid`` rows (0 where none is valid). ``group`` (the timestep of
    each row, ints from 0; None: all one timestep) composes many at once. Returns (Q per
    row, V per group)."""
    lv = np.asarray(lift_value, np.float64)
    p = np.where(np.asarray(push, bool), 1.0, np.clip(np.asarray(lift_prob, np.float64), 0, 1))
    g = np.zeros(len(lv), np.int64) if group is None else np.asarray(group, np.int64)
    ok = np.ones(len(lv), bool) if valid is None else np.asarray(valid, bool)
    tries = p * lv / np.maximum(1.0 - gamma * (1.0 - p), 1e-12)  # 0 where P = 0
    s = np.where(ok, tries, -np.inf)
    v = np.full(int(g.max()) + 1 if len(g) else 0, -np.inf)
    np.maximum.at(v, g, s)
    v[np.isinf(v)] = 0.0
    return p * lv + (1.0 - p) * gamma * v[g], v


def _factory(
    n_features: int,
    hidden: Sequence[int] = (64, 64),
    features: Sequence[str] = (),
    value: str = "direct",
    gamma: float | None = None,
):
    """:func:`make_network` from a checkpoint's config (its feature names, value and
    discount checked apart)."""
    if features and len(features) != n_features:
        raise TypeError(f"config names {len(features)} features but n_features is {n_features}")
    if value not in VALUES:
        raise TypeError(f"config value {value!r} is none of {', '.join(VALUES)}")
    if value == "composed" and not (
        {"push", "quality"} <= set(features) and gamma is not None and 0.0 < gamma <= 1.0
    ):
        raise TypeError("a composed value needs the features push and quality, and gamma")
    return make_network(n_features, hidden)


class Selector:
    """A trained selector network: :meth:`scores` of a timestep's candidate features."""

    def __init__(
        self,
        net,
        meta: dict | None = None,
        features: Sequence[str] = (),
        value: str = "direct",
        gamma: float | None = None,
    ) -> None:
        self.net = net.eval()
        self.meta = dict(meta or {})
        self.features = tuple(features)
        self.value = value
        self.gamma = gamma

    def scores(self, features: np.ndarray) -> np.ndarray:
        """Q in (0, 1) of each row of ``features`` (K, F), one timestep's candidates: (K,)
        float64 (empty for K = 0); a composed value's is :func:`compose`'s."""
        x = np.asarray(features, dtype=np.float32)
        if x.ndim != 2:
            raise ValueError(f"features must be (K, F), got shape {x.shape}")
        if len(x) == 0:
            return np.zeros(0)
        torch = _torch()
        with torch.inference_mode():
            logits = self.net(torch.from_numpy(np.ascontiguousarray(x)))
        q = 1.0 / (1.0 + np.exp(-logits.double().numpy()))
        if self.value != "composed":
            return q
        col = self.features.index
        return compose(q, x[:, col("quality")], x[:, col("push")] > 0.5, float(self.gamma))[0]


def load_selector(path: str | Path) -> Selector:
    """The selector in checkpoint ``path`` (CheckpointError, one line naming the file, if
    it is missing, corrupt, another kind, or its weights do not fit)."""
    from primitives.learned.checkpoint import build, load

    config = load(path, "selector")["config"]
    net, meta = build(path, "selector", _factory)
    return Selector(
        net, meta, config.get("features", ()), config.get("value", "direct"), config.get("gamma")
    )


__all__ = ["VALUES", "Selector", "compose", "load_selector", "make_network"]
