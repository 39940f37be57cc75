"""Data, training and evaluation of the learned action selector (``choose_action``).

The network is :mod:`primitives.learned.selector`; the candidates and their features are
``bt_search.leaves.selector``'s (docs/policies.md says what each feature is).

**Data** (``bt-search data selector``): ``count`` episodes of ``trees/beyond/learned.yaml`` on
fresh heaps of the *training* split (N drawn in :data:`SIZES`), each from the seed
``(seed, i)`` alone, with a *behaviour policy* (the service ``action_chooser``) ranking
the candidates in place of the model: the paper's Largest-First + Pushing rule or an
occluders-first rule, each taking a random candidate with probability epsilon (drawn per
episode), or a trained selector taking its best (``behaviour="model"``, epsilon-greedy:
a second round of data, policy iteration). Every timestep is logged: each candidate's
features, which one was chosen, the step's reward R_t = v_{t+1} - v_t, its v_t and
outcome, and the episode's outcome. Files: ``meta.json``, ``episodes.jsonl`` (one line per
episode: heap, behaviour, success, actions, failure mode) and ``shard_NNN.npz`` with

- candidate rows: ``features`` (R, F) float32 (F = len(FEATURES), names in the meta),
  ``cand_decision`` (the decision a row belongs to), ``cand_primitive`` (index into
  ``primitives.types.PRIMITIVES``), ``cand_object``, ``cand_quality``, ``cand_invalid``
  (a push found invalid when planned);
- decisions, one per ``choose_action`` tick: ``dec_id`` (global, 0..D-1), ``dec_episode``,
  ``dec_step`` (actions made before it), ``dec_chosen`` (index of the chosen row among its
  rows; -1: none), ``dec_executed`` (its action was performed: the step's record
  follows), ``dec_reward`` (R_t; NaN where not executed), ``dec_v`` (v_t), ``dec_outcome``
  (index into :data:`OUTCOMES`; -1), ``dec_last`` (the episode's last action), and
  ``dec_success`` (the episode extracted the target);
- episodes: ``ep_index``, ``ep_heap_seed``, ``ep_heap_size``, ``ep_behaviour`` (index into
  :data:`BEHAVIOURS`), ``ep_epsilon``, ``ep_success``, ``ep_actions``, ``ep_failure``
  (index into ``FAILURE_MODES``; -1 on success).

**Training** (``bt-search train selector``): fitted Q-iteration (Ernst et al. 2005) with
Peng's Q(lambda) targets. The value of an executed action is ``Q = 1`` if it extracted the
target, ``0`` if the episode failed after it, else ``GAMMA * ((1 - LAMBDA) * max_a' Q(s', a')
+ LAMBDA * y_{t+1})`` over the next timestep's logged candidates: the chance of success,
discounted by GAMMA per later action, so the greedy choice trades success against
actions. The first fit is to the Monte-Carlo returns (GAMMA^k * success); each of
``ITERATIONS`` rounds recomputes the targets with the current network and refits it. Why
not a bandit on R_t: while the target is hidden v stays 0, so R_t is 0 for every removal
but the one that uncovers it, and a bandit cannot tell a useful removal from a useless
one; R_t = v_{t+1} - v_t is a potential-based shaping of the outcome (potential v; it
changes no optimal choice), and v_t is a feature, so the network has what R_t carries.
Why not imitation: it can at best match the trees it copies. Episodes whose index is a
multiple of ``VAL_EVERY`` are held out and scored at the end.

With ``value="composed"`` (``--value composed``) the network learns L, the value of an
action that changes the heap, fitted to the same targets on the executed pushes and the
grasps that lifted only; a grasp's Q is then composed with its planned quality P
(``primitives.learned.selector.compose``: Q = P L + (1 - P) gamma V), both in the targets'
next maxima and in the leaf. A grasp that lifts nothing costs one discounted action as
often as it fails, where the direct Q must learn that from the returns (and values a
futile grasp only one discount below the best action). P is the planner's quality, not
learned: with images it is calibrated in the loop, and a learned correction of it
overfitted (held-out BCE 0.35 against the quality's own 0.31).

**Evaluation** (``bt-search eval selector``): ``count`` fresh *test-split* heaps of
:data:`EVAL_HEAP_SIZE` objects, each run with ``trees/beyond/learned.yaml`` (the checkpoint) and
``trees/largest_first_push.yaml`` on the same heap and seed: success and mean actions of
each, the heaps each alone solved with McNemar's exact p, the ratio of mean actions over
the heaps both solved with a bootstrap 95% interval, the share of pushes, the same on the
hard heaps (target at most 10% visible at the start), and the leaf's wall time per
timestep.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from bt_search.errors import UsageError
from bt_search.learning.data import (
    drawn_from,
    read_meta,
    read_shards,
    torch_setup,
    trained_on,
    write_meta,
    write_shard,
)
from bt_search.leaves.selector import FEATURES, Decision
from bt_search.run.state import FAILURE_MODES
from primitives.learned.selector import compose
from primitives.types import PRIMITIVES

KIND = "selector"
MEMORY = "places"
"""How the data's memory features (``failed_here``, ``pushed_here``, ``acted_last``) were
kept with images: by the place each action acted on (``bt_search.leaves.selector``). Image
data without it were logged when those features were 0 with images, and are refused."""
TREES = Path(__file__).resolve().parents[2] / "trees"
TREE = TREES / "beyond" / "learned.yaml"
BASELINE = TREES / "largest_first_push.yaml"
SIZES = (10, 20)
"""Objects per heap of a data episode (inclusive range; the paper's N in {10, 15, 20})."""
EVAL_HEAP_SIZE = 15
EVAL_COUNT = 100
HARD_VISIBLE = 0.10
"""The hard heaps of the evaluation: the target at most this visible at the start."""
OUTCOMES = ("lifted", "moved", "nothing", "collision", "dropped")
BEHAVIOURS = ("mixed", "largest_first_push", "occluders_first", "random", "model")
EPSILON_MAX = 0.5
"""``mixed``: each episode's epsilon is drawn uniformly in [0, EPSILON_MAX]."""
MODEL_EPSILON = 0.1
T_THRESH, T_HIGH = 0.15, 0.30
"""The paper's simulation thresholds, used by the rule behaviours."""
SHARD_EPISODES = 200
DATA_STREAM, CHOOSER_STREAM, EVAL_STREAM, BOOT_STREAM = 0x5E1E, 0xC400, 0xE7A5, 0xB007

# training
GAMMA = 0.9
LAMBDA = 0.7
ITERATIONS = 6
DEFAULT_EPOCHS = 20
"""Epochs of each fit (the first, to the Monte-Carlo returns, and each iteration's)."""
BATCH = 256
LR = 1e-3
WEIGHT_DECAY = 1e-4
HIDDEN = (64, 64)
VAL_EVERY = 10

_COL = {name: i for i, name in enumerate(FEATURES)}


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# ---- behaviour policies ---------------------------------------------------------------


class RuleChooser:
    """A behaviour policy over a decision's candidates: a rule of the paper's kind, with a
    uniformly random ranking instead with probability ``epsilon`` (from ``rng``).

    ``largest_first_push``: the recognised target, then the others largest first; the
    first object whose better grasp reaches t(o) (T_THRESH for the target, T_HIGH for the
    others), else the first valid push in that order (the paper's Largest-First +
    Pushing). ``occluders_first``: the target's grasp at T_THRESH; a push of the target
    when nothing lies on it (once in a row); the objects lying on the target, then the
    largest, at T_HIGH; a push in that order; any grasp, best first (as singulate_first).
    ``random``: always the random ranking."""

    def __init__(self, rule: str, rng: np.random.Generator, epsilon: float = 0.0) -> None:
        self.rule, self.rng, self.epsilon = rule, rng, float(epsilon)

    def __call__(self, d: Decision) -> list[int]:
        k = len(d.candidates)
        if self.rule == "random" or (self.epsilon > 0 and self.rng.random() < self.epsilon):
            return [int(i) for i in self.rng.permutation(k)]
        f = d.features
        if self.rule == "largest_first_push":
            return _largest_first_push(d, f)
        return _occluders_first(d, f)


def _objects(d: Decision, f: np.ndarray, key) -> list[int]:
    seen: dict[int, tuple] = {}
    for i, c in enumerate(d.candidates):
        seen.setdefault(c.object_id, key(i, c))
    return sorted(seen, key=lambda o: seen[o])


def _best_grasp(d: Decision, oid: int) -> int | None:
    best = None
    for i, c in enumerate(d.candidates):  # suction first: it wins ties, as best_grasp's
        if c.object_id != oid or c.primitive == "push":
            continue
        if best is None or c.quality > d.candidates[best].quality:
            best = i
    return best


def _pushes(d: Decision, order: list[int]) -> list[int]:
    where = {c.object_id: i for i, c in enumerate(d.candidates) if c.primitive == "push"}
    return [where[o] for o in order if o in where]


def _largest_first_push(d: Decision, f: np.ndarray) -> list[int]:
    order = _objects(
        d, f, lambda i, c: (-f[i, _COL["is_target"]], -f[i, _COL["area"]], c.object_id)
    )
    grasps = []
    for oid in order:
        g = _best_grasp(d, oid)
        is_target = f[g, _COL["is_target"]] > 0 if g is not None else False
        if g is not None and d.candidates[g].quality >= (T_THRESH if is_target else T_HIGH):
            grasps.append(g)
    return grasps + _pushes(d, order)


def _occluders_first(d: Decision, f: np.ndarray) -> list[int]:
    order = _objects(
        d,
        f,
        lambda i, c: (
            -f[i, _COL["is_target"]],
            -f[i, _COL["occluder"]],
            -f[i, _COL["area"]],
            c.object_id,
        ),
    )
    target = next((o for o in order if _is_target(d, f, o)), None)
    out: list[int] = []
    if target is not None:
        g = _best_grasp(d, target)
        if g is not None and d.candidates[g].quality >= T_THRESH:
            out.append(g)
        uncovered = not any(f[i, _COL["occluder"]] > 0 for i in range(len(d.candidates)))
        if uncovered and f[0, _COL["push_streak"]] < 1:
            out += _pushes(d, [target])
    for oid in order:
        g = _best_grasp(d, oid)
        if oid != target and g is not None and d.candidates[g].quality >= T_HIGH:
            out.append(g)
    out += _pushes(d, order)
    rest = sorted(
        (i for i, c in enumerate(d.candidates) if c.primitive != "push" and i not in out),
        key=lambda i: (-d.candidates[i].quality, i),
    )
    return out + rest


def _is_target(d: Decision, f: np.ndarray, oid: int) -> bool:
    return any(
        c.object_id == oid and f[i, _COL["is_target"]] > 0 for i, c in enumerate(d.candidates)
    )


class ModelChooser:
    """Epsilon-greedy on a trained selector's Q (policy iteration's next round of data)."""

    def __init__(self, model, rng: np.random.Generator, epsilon: float = MODEL_EPSILON) -> None:
        self.model, self.rng, self.epsilon = model, rng, float(epsilon)

    def __call__(self, d: Decision) -> list[int]:
        k = len(d.candidates)
        d.scores = self.model.scores(d.features)
        if self.epsilon > 0 and self.rng.random() < self.epsilon:
            return [int(i) for i in self.rng.permutation(k)]
        return sorted(range(k), key=lambda i: (-d.scores[i], i))


def behaviour_for(
    behaviour: str, index: int, rng: np.random.Generator, model=None
) -> tuple[object, str, float]:
    """The chooser of episode ``index``: (chooser, its rule's name, its epsilon)."""
    if behaviour == "mixed":
        rule = ("largest_first_push", "occluders_first")[index % 2]
        eps = float(rng.uniform(0.0, EPSILON_MAX))
        return RuleChooser(rule, rng, eps), rule, eps
    if behaviour in ("largest_first_push", "occluders_first", "random"):
        return RuleChooser(behaviour, rng, 0.0), behaviour, 0.0
    if behaviour == "model":
        return ModelChooser(model, rng), "model", MODEL_EPSILON
    raise UsageError(f"unknown selector behaviour {behaviour!r} (known: {', '.join(BEHAVIOURS)})")


# ---- data -----------------------------------------------------------------------------


def _episode_heap(backend, seed: int, index: int, sizes: tuple[int, int], stream: int):
    rng = np.random.default_rng([int(seed), int(index), stream])
    lo, hi = sizes
    n = int(rng.integers(lo, min(hi, backend.max_heap_size) + 1))
    heap_seed = int(rng.integers(0, 2**31 - 1))
    return backend.generate_heap(n, heap_seed), heap_seed


def make_data(
    out: Path,
    count: int,
    seed: int,
    split: str,
    objects=None,
    behaviour: str = "mixed",
    model: Path | None = None,
    perception: str = "ground_truth",
    sizes: tuple[int, int] = SIZES,
) -> dict:
    """Run ``count`` logged episodes of ``trees/beyond/learned.yaml`` under a behaviour policy on
    heaps of ``split`` (see the module doc) and write them to ``out``. ``behaviour``: one
    of :data:`BEHAVIOURS` (``model``: epsilon-greedy on the selector ``model``, default the
    shipped one); ``perception``: ``ground_truth`` (the paper's simulation) or ``image``."""
    from backends.pybullet.backend import PybulletBackend
    from bt_search.language.loader import load_tree
    from bt_search.leaves.selector import load_model
    from bt_search.run.episode import run_episode
    from bt_search.run.planning import GraspPlanner
    from primitives.cache import cache_dir

    if behaviour not in BEHAVIOURS:
        known = ", ".join(BEHAVIOURS)
        raise UsageError(f"unknown selector behaviour {behaviour!r} (known: {known})")
    out = Path(out)
    t0 = time.perf_counter()
    chooser_model = load_model(model) if behaviour == "model" else None
    backend = PybulletBackend(split=split, object_set=objects, perception=perception)
    objects = backend.object_set
    planner = GraspPlanner(cache_dir=cache_dir())
    tree = load_tree(TREE)
    out.mkdir(parents=True, exist_ok=True)
    buf = _Buffers()
    shard = 0
    summary = {"episodes": 0, "successes": 0, "actions": 0, "decisions": 0, "candidates": 0}
    try:
        with (out / "episodes.jsonl").open("w") as episodes_file:
            for i in range(count):
                heap, heap_seed = _episode_heap(backend, seed, i, sizes, DATA_STREAM)
                rng = np.random.default_rng([int(seed), i, CHOOSER_STREAM])
                chooser, rule, eps = behaviour_for(behaviour, i, rng, chooser_model)
                decisions: list[Decision] = []
                services = {"action_chooser": chooser, "action_log": decisions.append}
                result = run_episode(tree, backend, heap, heap_seed, planner, services=services)
                buf.add(i, heap_seed, result, decisions, rule, eps)
                record = {
                    "episode": i,
                    "heap_seed": heap_seed,
                    "heap_size": result.heap_size,
                    "behaviour": rule,
                    "epsilon": round(eps, 4),
                    "success": result.success,
                    "n_actions": result.n_actions,
                    "failure_mode": result.failure_mode,
                    "actions": result.action_counts(),
                    "decisions": len(decisions),
                    "target_visible_fraction": result.target_visible_fraction,
                }
                episodes_file.write(json.dumps(record) + "\n")
                summary["episodes"] += 1
                summary["successes"] += int(result.success)
                summary["actions"] += result.n_actions
                summary["decisions"] += len(decisions)
                summary["candidates"] += sum(len(d.candidates) for d in decisions)
                if (i + 1) % SHARD_EPISODES == 0:
                    write_shard(out, shard, buf.arrays())
                    shard += 1
                    buf = _Buffers(start=buf.next_id)
                    done = time.perf_counter() - t0
                    _log(f"selector data: {i + 1}/{count} episodes ({done:.0f} s)")
            if buf.episodes:
                write_shard(out, shard, buf.arrays())
    finally:
        backend.close()
    summary = {
        "kind": KIND,
        **summary,
        "success_rate": round(summary["successes"] / max(1, summary["episodes"]), 4),
        "seconds": round(time.perf_counter() - t0, 1),
    }
    write_meta(
        out,
        KIND,
        count,
        seed,
        split,
        objects,
        behaviour=behaviour,
        model=str(model) if model else None,
        perception=perception,
        sizes=list(sizes),
        features=list(FEATURES),
        memory=MEMORY,
        outcomes=list(OUTCOMES),
        behaviours=list(BEHAVIOURS),
        failure_modes=list(FAILURE_MODES),
        primitives=list(PRIMITIVES),
        summary=summary,
    )
    return summary


class _Buffers:
    """One shard's rows, decisions and episodes as they are logged."""

    def __init__(self, start: int = 0) -> None:
        self.next_id = start
        self.rows: dict[str, list] = {k: [] for k in ("feat", "dec", "prim", "obj", "q", "inv")}
        self.decs: dict[str, list] = {
            k: [] for k in ("id", "ep", "step", "chosen", "exe", "r", "v", "out", "last", "succ")
        }
        self.episodes: dict[str, list] = {
            k: [] for k in ("i", "seed", "n", "beh", "eps", "succ", "act", "fail")
        }

    def add(self, index: int, heap_seed: int, result, decisions: list, rule: str, eps: float):
        steps = result.steps
        # the decision that chose each executed step: the last one logged at that step
        executed = {}
        for j, d in enumerate(decisions):
            if d.chosen is not None and d.step < len(steps):
                executed[d.step] = j
        for j, d in enumerate(decisions):
            did = self.next_id
            self.next_id += 1
            exe = executed.get(d.step) == j
            s = steps[d.step] if exe else None
            self.decs["id"].append(did)
            self.decs["ep"].append(index)
            self.decs["step"].append(d.step)
            self.decs["chosen"].append(-1 if d.chosen is None else d.chosen)
            self.decs["exe"].append(exe)
            self.decs["r"].append(s.reward if s is not None else np.nan)
            self.decs["v"].append(s.v_t if s is not None else np.nan)
            self.decs["out"].append(OUTCOMES.index(s.outcome) if s is not None else -1)
            self.decs["last"].append(exe and d.step == len(steps) - 1)
            self.decs["succ"].append(bool(result.success))
            self.rows["feat"].append(d.features)
            for k, c in enumerate(d.candidates):
                self.rows["dec"].append(did)
                self.rows["prim"].append(PRIMITIVES.index(c.primitive))
                self.rows["obj"].append(c.object_id)
                self.rows["q"].append(c.quality)
                self.rows["inv"].append(k in d.invalid)
        self.episodes["i"].append(index)
        self.episodes["seed"].append(heap_seed)
        self.episodes["n"].append(result.heap_size)
        self.episodes["beh"].append(BEHAVIOURS.index(rule) if rule in BEHAVIOURS else -1)
        self.episodes["eps"].append(eps)
        self.episodes["succ"].append(bool(result.success))
        self.episodes["act"].append(result.n_actions)
        fm = result.failure_mode
        self.episodes["fail"].append(FAILURE_MODES.index(fm) if fm in FAILURE_MODES else -1)

    def arrays(self) -> dict[str, np.ndarray]:
        r, d, e = self.rows, self.decs, self.episodes
        feats = np.concatenate(r["feat"]) if r["feat"] else np.zeros((0, len(FEATURES)))
        return {
            "features": feats.astype(np.float32),
            "cand_decision": np.array(r["dec"], np.int64),
            "cand_primitive": np.array(r["prim"], np.int8),
            "cand_object": np.array(r["obj"], np.int32),
            "cand_quality": np.array(r["q"], np.float32),
            "cand_invalid": np.array(r["inv"], bool),
            "dec_id": np.array(d["id"], np.int64),
            "dec_episode": np.array(d["ep"], np.int32),
            "dec_step": np.array(d["step"], np.int16),
            "dec_chosen": np.array(d["chosen"], np.int32),
            "dec_executed": np.array(d["exe"], bool),
            "dec_reward": np.array(d["r"], np.float32),
            "dec_v": np.array(d["v"], np.float32),
            "dec_outcome": np.array(d["out"], np.int8),
            "dec_last": np.array(d["last"], bool),
            "dec_success": np.array(d["succ"], bool),
            "ep_index": np.array(e["i"], np.int32),
            "ep_heap_seed": np.array(e["seed"], np.int64),
            "ep_heap_size": np.array(e["n"], np.int16),
            "ep_behaviour": np.array(e["beh"], np.int8),
            "ep_epsilon": np.array(e["eps"], np.float32),
            "ep_success": np.array(e["succ"], bool),
            "ep_actions": np.array(e["act"], np.int16),
            "ep_failure": np.array(e["fail"], np.int8),
        }


# ---- training -------------------------------------------------------------------------


class Transitions:
    """Selector data sets as fitted Q-iteration needs them: every candidate row, and for
    each executed decision its chosen row, its episode, whether it was the last action,
    the episode's success, and the next executed decision (-1 if none). Several data sets
    (rounds of policy iteration) are read as one; they must share the object set, the
    perception and the features."""

    def __init__(self, data: Path | list[Path]) -> None:
        sets = [Path(d) for d in (data if isinstance(data, list | tuple) else [data])]
        metas = [read_meta(d, KIND) for d in sets]
        for d, meta in zip(sets, metas, strict=True):
            if meta.get("features") != list(FEATURES):
                n = len(meta.get("features") or [])
                raise UsageError(
                    f"{d}: logged with other features than this build computes "
                    f"({n} against {len(FEATURES)}): make it again"
                )
            if meta.get("perception") == "image" and meta.get("memory") != MEMORY:
                raise UsageError(
                    f"{d}: image data logged before the episode's memory was kept by place "
                    "(failed_here, pushed_here and acted_last were 0 with images): make it again"
                )
            for key in ("object_set", "perception"):
                if _same(meta.get(key), metas[0].get(key)) is False:
                    raise UsageError(
                        f"{d}: another {key.replace('_', ' ')} than {sets[0]} "
                        f"({meta.get(key)!r} against {metas[0].get(key)!r})"
                    )
        self.meta = metas[0]
        self.paths = sets
        parts = []
        offset = 0
        for k, d in enumerate(sets):
            a = read_shards(d)
            n_dec = len(a["dec_id"])
            if not np.array_equal(a["dec_id"], np.arange(n_dec)):
                raise UsageError(f"{d}: shards missing or out of order (decision ids not 0..D-1)")
            a["cand_decision"] = a["cand_decision"] + offset
            a["dec_key"] = a["dec_episode"].astype(np.int64) + (k << 32)  # (set, episode)
            offset += n_dec
            parts.append(a)
        a = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
        self.features = a["features"]
        self.invalid = a["cand_invalid"]
        cand_dec = a["cand_decision"]
        n_dec = offset
        self.first = np.searchsorted(cand_dec, np.arange(n_dec))
        self.count = np.bincount(cand_dec, minlength=n_dec)
        exe = np.flatnonzero(a["dec_executed"])
        self.episode = a["dec_episode"][exe].astype(np.int64)  # index within its data set
        key = a["dec_key"][exe]
        self.step = a["dec_step"][exe].astype(np.int64)
        self.chosen_row = self.first[exe] + a["dec_chosen"][exe]
        self.last = a["dec_last"][exe]
        self.success = a["dec_success"][exe].astype(np.float64)
        self.reward = a["dec_reward"][exe]
        self.lifted = a["dec_outcome"][exe] == OUTCOMES.index("lifted")
        self.row_decision = cand_dec
        self.push_rows = a["cand_primitive"] == PRIMITIVES.index("push")
        at = {(int(e), int(s)): j for j, (e, s) in enumerate(zip(key, self.step, strict=True))}
        self.next = np.array(
            [
                -1 if last else at.get((int(e), int(s) + 1), -1)
                for e, s, last in zip(key, self.step, self.last, strict=True)
            ],
            np.int64,
        )
        self.decision = exe
        self.episodes = int(sum(len(p["ep_index"]) for p in parts))

    def __len__(self) -> int:
        return len(self.chosen_row)

    def monte_carlo(self, gamma: float = GAMMA) -> np.ndarray:
        """gamma^(actions after this one) x the episode's success."""
        y = np.zeros(len(self))
        for j in range(len(self) - 1, -1, -1):
            n = self.next[j]
            if self.last[j] or n < 0:
                y[j] = self.success[j] if self.last[j] else 0.0
            else:
                y[j] = gamma * y[n]
        return y

    def targets(self, q_rows: np.ndarray, gamma: float = GAMMA) -> np.ndarray:
        """Peng's Q(lambda) targets with the row values ``q_rows`` for the next maxima."""
        y = np.zeros(len(self))
        for j in range(len(self) - 1, -1, -1):  # a next action is logged after its own
            n = self.next[j]
            if self.last[j]:
                y[j] = self.success[j]
            elif n < 0:
                y[j] = 0.0  # the episode ended before another action: a failure
            else:
                d = self.decision[n]
                lo, k = self.first[d], self.count[d]
                q = q_rows[lo : lo + k][~self.invalid[lo : lo + k]]
                best = float(q.max()) if len(q) else 0.0
                y[j] = gamma * ((1.0 - LAMBDA) * best + LAMBDA * y[n])
        return y


def _same(a, b) -> bool | None:
    """Whether two meta values agree (object-set stamps by name and digest); None where
    either is missing."""
    if a is None or b is None:
        return None
    if isinstance(a, dict) and isinstance(b, dict):
        return (a.get("name"), a.get("digest")) == (b.get("name"), b.get("digest"))
    return a == b


def _fit(net, x, y, idx, epochs, gen, torch) -> float:
    opt = torch.optim.Adam(net.parameters(), lr=LR, weight_decay=WEIGHT_DECAY)
    loss_fn = torch.nn.BCEWithLogitsLoss()
    xt = torch.from_numpy(x)
    yt = torch.from_numpy(y.astype(np.float32))
    it = torch.from_numpy(idx)
    last = float("nan")
    net.train()
    for _ in range(epochs):
        perm = it[torch.randperm(len(it), generator=gen)]
        total, n = 0.0, 0
        for b in range(0, len(perm), BATCH):
            rows = perm[b : b + BATCH]
            loss = loss_fn(net(xt[rows]), yt[rows])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(rows)
            n += len(rows)
        last = total / max(1, n)
    net.eval()
    return last


def _predict(net, x, torch) -> np.ndarray:
    with torch.inference_mode():
        out = []
        for b in range(0, len(x), 65536):
            out.append(torch.sigmoid(net(torch.from_numpy(x[b : b + 65536]))).double().numpy())
    return np.concatenate(out) if out else np.zeros(0)


def _row_values(net, x_rows, tr: Transitions, gamma: float, value: str, torch) -> np.ndarray:
    """Each candidate row's Q: the network's, or composed from its L and quality."""
    q = _predict(net, x_rows, torch)
    if value == "composed":
        quality = x_rows[:, _COL["quality"]]
        q, _ = compose(q, quality, tr.push_rows, gamma, tr.row_decision, ~tr.invalid)
    return q


def _bce(p: np.ndarray, y: np.ndarray) -> float:
    p = np.clip(p, 1e-6, 1 - 1e-6)
    return float(np.mean(-(y * np.log(p) + (1 - y) * np.log(1 - p)))) if len(p) else float("nan")


def train(
    kind: str,
    data: Path | list[Path],
    out: Path,
    epochs: int | None,
    device: str,
    seed: int,
    gamma: float = GAMMA,
    value: str = "direct",
) -> dict:
    """Fit the selector on data set ``data`` (or several: rounds of policy iteration, read
    as one) by fitted Q-iteration (see the module doc) with the discount ``gamma`` per
    later action, learning Q itself or (``value="composed"``) the value of an action that
    changes the heap; write its checkpoint to ``out``."""
    import torch

    from primitives.learned.checkpoint import save
    from primitives.learned.selector import VALUES, make_network

    if kind != KIND:
        raise UsageError(f"selector data trains the selector, not {kind!r}")
    if not 0.0 < gamma <= 1.0:  # before the data are read
        raise UsageError(f"--gamma must be in (0, 1], got {gamma:g}")
    if value not in VALUES:
        raise UsageError(f"--value must be one of {', '.join(VALUES)}, got {value!r}")
    t0 = time.perf_counter()
    torch_setup(seed, device, threads=1)
    if device != "cpu":
        _log("selector: the network is small; it trains on the CPU")
    tr = Transitions(data)
    if len(tr) == 0:
        raise UsageError(f"{data}: no executed actions to learn from")
    val = tr.episode % VAL_EVERY == 0
    train_idx = np.flatnonzero(~val).astype(np.int64)
    if len(train_idx) == 0:  # a tiny data set: train on everything, validate on it too
        train_idx = np.arange(len(tr), dtype=np.int64)
    x_rows = np.ascontiguousarray(tr.features, dtype=np.float32)
    x = x_rows[tr.chosen_row]
    mean = x_rows.mean(axis=0)
    scale = x_rows.std(axis=0)
    scale[scale < 1e-3] = 1.0
    net = make_network(len(FEATURES), HIDDEN)
    net.mean.copy_(torch.from_numpy(mean.astype(np.float32)))
    net.scale.copy_(torch.from_numpy(scale.astype(np.float32)))
    gen = torch.Generator()
    gen.manual_seed(int(seed))
    epochs = int(epochs or DEFAULT_EPOCHS)
    y_mc = tr.monte_carlo(gamma)
    fit_idx = train_idx
    if value == "composed":  # L is the value of a push or of a grasp that lifted
        changed = tr.push_rows[tr.chosen_row] | tr.lifted
        fit_idx = train_idx[changed[train_idx]]
        if len(fit_idx) == 0:
            raise UsageError(f"{data}: no push and no grasp that lifted to learn a value from")
    history = [round(_fit(net, x, y_mc, fit_idx, epochs, gen, torch), 5)]
    y = y_mc
    for it in range(ITERATIONS):
        y = tr.targets(_row_values(net, x_rows, tr, gamma, value, torch), gamma)
        history.append(round(_fit(net, x, y, fit_idx, epochs, gen, torch), 5))
        _log(f"selector: iteration {it + 1}/{ITERATIONS} loss {history[-1]:.4f}")
    q_rows = _row_values(net, x_rows, tr, gamma, value, torch)
    y = tr.targets(q_rows, gamma)
    v_idx = np.flatnonzero(val) if val.any() else train_idx
    greedy = []
    for j in v_idx:
        d = tr.decision[j]
        lo, k = tr.first[d], tr.count[d]
        greedy.append(lo + int(np.argmax(q_rows[lo : lo + k])) == tr.chosen_row[j])
    starts = v_idx[tr.step[v_idx] == 0]
    metrics = {
        "transitions": int(len(tr)),
        "episodes": tr.episodes,
        "validation_transitions": int(len(v_idx)),
        "loss": history[-1],
        "loss_history": history,
        "validation_bce": round(_bce(q_rows[tr.chosen_row[v_idx]], y[v_idx]), 5),
        "validation_bce_monte_carlo": round(_bce(q_rows[tr.chosen_row[v_idx]], y_mc[v_idx]), 5),
        "validation_start_value": round(float(np.mean(y[starts])), 4) if len(starts) else None,
        "validation_start_return": round(float(np.mean(y_mc[starts])), 4) if len(starts) else None,
        "validation_greedy_is_behaviour": round(float(np.mean(greedy)), 4) if greedy else None,
        "train_seconds": round(time.perf_counter() - t0, 1),
    }
    config = {"n_features": len(FEATURES), "hidden": list(HIDDEN), "features": list(FEATURES)}
    if value == "composed":  # (a direct model's config stays as it was)
        config.update(value=value, gamma=float(gamma))
    meta = {
        "command": " ".join(["bt-search", *sys.argv[1:]]) if sys.argv else "",
        "data": {
            "path": str(tr.paths[0]) if len(tr.paths) == 1 else [str(p) for p in tr.paths],
            **{k: tr.meta.get(k) for k in ("count", "seed", "split", "behaviour", "perception")},
            "object_set": drawn_from(tr.meta),
        },
        "epochs": epochs,
        "iterations": ITERATIONS,
        "gamma": float(gamma),
        "value": value,
        "lambda": LAMBDA,
        "device": "cpu",
        "seed": int(seed),
        "metrics": metrics,
        "environment": tr.meta.get("environment"),
    }
    save(out, KIND, config, net.state_dict(), meta)
    return metrics


# ---- evaluation -----------------------------------------------------------------------


def _summary(results: list) -> dict:
    ok = [r for r in results if r.success]
    acts = np.array([r.n_actions for r in ok], float)
    counts = {"suction": 0, "parallel_jaw": 0, "push": 0}
    modes: dict[str, int] = {}
    for r in results:
        for k, v in r.action_counts().items():
            counts[k] = counts.get(k, 0) + v
        if not r.success:
            modes[r.failure_mode] = modes.get(r.failure_mode, 0) + 1
    total = sum(counts.values())
    return {
        "heaps": len(results),
        "success": round(len(ok) / len(results), 4) if results else None,
        "mean_actions": round(float(acts.mean()), 3) if len(acts) else None,
        "actions_se": round(float(acts.std(ddof=1) / np.sqrt(len(acts))), 3)
        if len(acts) > 1
        else None,
        "push_share": round(counts["push"] / total, 4) if total else 0.0,
        "failure_modes": modes,
    }


def paired(learned: list, baseline: list, seed: int = 0) -> dict:
    """The paired comparison of two runs over the same heaps: counts each alone solved,
    McNemar's exact p (a binomial test on those), and the ratio of mean actions over
    the heaps both solved with a 95% percentile bootstrap interval (seeded)."""
    from scipy.stats import binomtest

    a = np.array([r.success for r in learned], dtype=bool)
    b = np.array([r.success for r in baseline], dtype=bool)
    only_a, only_b = int(np.sum(a & ~b)), int(np.sum(~a & b))
    both = np.flatnonzero(a & b)
    out = {
        "both_solved": int(len(both)),
        "only_learned": only_a,
        "only_baseline": only_b,
        "mcnemar_p": round(float(binomtest(only_a, only_a + only_b).pvalue), 6)
        if only_a + only_b
        else 1.0,
    }
    if len(both):
        na = np.array([learned[i].n_actions for i in both], float)
        nb = np.array([baseline[i].n_actions for i in both], float)
        rng = np.random.default_rng([int(seed), BOOT_STREAM])
        idx = rng.integers(0, len(both), size=(2000, len(both)))
        ratios = na[idx].mean(axis=1) / nb[idx].mean(axis=1)
        out["actions_ratio"] = round(float(na.mean() / nb.mean()), 4)
        out["actions_ratio_ci95"] = [round(float(q), 4) for q in np.percentile(ratios, [2.5, 97.5])]
    return out


def evaluate(
    kind: str,
    count: int | None,
    seed: int,
    checkpoint: Path | None,
    objects: str | None = None,
    perception: str = "ground_truth",
    split: str = "test",
    heap_size: int = EVAL_HEAP_SIZE,
) -> dict:
    """``trees/beyond/learned.yaml`` with the selector ``checkpoint`` (default: the shipped one)
    against Largest-First + Pushing on ``count`` fresh heaps of ``split`` (see the module
    doc), of the object set ``objects`` (default: the set the checkpoint was trained on)."""
    import torch

    from backends.pybullet.backend import PybulletBackend
    from bt_search.language.loader import load_tree
    from bt_search.leaves.selector import ChooseAction, load_model
    from bt_search.run.episode import run_episode
    from bt_search.run.planning import GraspPlanner
    from primitives.cache import cache_dir

    if kind != KIND:
        raise UsageError(f"the selector module evaluates the selector, not {kind!r}")
    torch.set_num_threads(1)
    model = load_model(checkpoint)
    objects = objects or trained_on(model.meta)
    count = int(count or EVAL_COUNT)
    overrides = {"model": str(checkpoint)} if checkpoint else {}
    learned_tree = load_tree(TREE, overrides)
    baseline_tree = load_tree(BASELINE)
    leaves = [b for b in learned_tree.root.iterate() if isinstance(b, ChooseAction)]
    backend = PybulletBackend(split=split, object_set=objects, perception=perception)
    planner = GraspPlanner(cache_dir=cache_dir())
    learned, baseline, seconds, planning = [], [], [], {"learned": [], "baseline": []}
    t0 = time.perf_counter()
    try:
        for i in range(count):
            heap, heap_seed = _episode_heap(backend, seed, i, (heap_size, heap_size), EVAL_STREAM)
            for tree, runs, name in (
                (learned_tree, learned, "learned"),
                (baseline_tree, baseline, "baseline"),
            ):
                r = run_episode(tree, backend, heap, heap_seed, planner)
                runs.append(r)
                if r.n_actions:
                    planning[name].append(r.timing["planning"] / r.n_actions)
            for leaf in leaves:
                seconds.extend(leaf.timings)
            if (i + 1) % 25 == 0:
                _log(f"selector eval: {i + 1}/{count} heaps ({time.perf_counter() - t0:.0f} s)")
    finally:
        backend.close()
    hard = [
        i
        for i, r in enumerate(baseline)
        if r.target_visible_fraction is not None and r.target_visible_fraction <= HARD_VISIBLE
    ]
    metrics = {
        "split": split,
        "heap_size": heap_size,
        "perception": perception,
        "objects": str(objects),
        "learned": _summary(learned),
        "largest_first_push": _summary(baseline),
        "paired": paired(learned, baseline, seed),
        "hard": {
            "heaps": len(hard),
            "learned": _summary([learned[i] for i in hard]),
            "largest_first_push": _summary([baseline[i] for i in hard]),
            "paired": paired([learned[i] for i in hard], [baseline[i] for i in hard], seed),
        },
        "leaf_seconds_per_timestep": round(float(np.median(seconds)), 4) if seconds else None,
        "planning_seconds_per_action": {
            k: round(float(np.median(v)), 4) if v else None for k, v in planning.items()
        },
        "seconds": round(time.perf_counter() - t0, 1),
    }
    return metrics


__all__ = [
    "BEHAVIOURS",
    "ModelChooser",
    "RuleChooser",
    "Transitions",
    "evaluate",
    "make_data",
    "paired",
    "train",
]
