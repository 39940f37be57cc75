"""``bt-search data``, ``train`` and ``eval``: the learned models' data, training, evaluation.

bt-search data {segmentation,recognition,grasps,occupancy,selector} --count N --seed S --out DIR
               [--split SPLIT] [--objects SET] [--masks true|learned] [--from-policy]
               [--labels mesh|rollout] (grasps)
               [--behaviour B] [--model FILE] [--perception P] (selector)
bt-search train {segmenter,recognizer,gqcnn-pj,gqcnn-suction,occupancy,selector} --data DIR
                [--data DIR (GQ-CNNs, selector, occupancy)] --out FILE [--epochs E] [--device D]
                [--seed S]
                [--inputs depth|depth+mask (GQ-CNNs)]
bt-search train {gqcnn-pj,gqcnn-suction} --calibrate FILE [--masks learned|true | --episodes RUN...]
bt-search eval {segmenter,...,occupancy,selector} [--count N] [--seed S]
               [--checkpoint FILE] [--objects SET] [--heaps FILE (occupancy)] [--json]

``data`` and ``eval`` draw their scenes from the concave set (the bin's default, which
the shipped models were trained on) unless told otherwise (``eval``: the set the
checkpoint's data were drawn from, which ``train`` records; convex for a checkpoint that
records none, made before checkpoints recorded it).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from bt_search.cli.common import (
    add_objects_option,
    fraction_arg,
    int_arg,
    make_backend,
    seed_arg,
    with_objects,
)
from bt_search.errors import DatasetError, SearchError, UsageError


def _checkpoint_errors(func):
    """CheckpointError (a missing or corrupt model file) as a one-line user error."""

    def run(args: argparse.Namespace) -> int:
        from primitives.learned.checkpoint import CheckpointError

        try:
            return func(args)
        except CheckpointError as e:
            raise SearchError(str(e)) from None

    return run


def cmd_data(args: argparse.Namespace) -> int:
    from bt_search.learning import dataset_module
    from bt_search.learning.data import MODELS_OBJECT_SET

    out = Path(args.out)
    if args.masks is not None and args.kind != "grasps":
        raise UsageError(
            f"data {args.kind}: --masks is for grasps data (where candidates are sampled)"
        )
    if out.exists() and any(out.iterdir()):
        raise UsageError(f"--out {out}: not empty (data sets are written into a new folder)")
    # the object set, opened (and checked: a bad one is one line) before any scene is drawn
    backend = make_backend("pybullet", **with_objects({}, args.objects or MODELS_OBJECT_SET))
    objects = backend.object_set
    backend.close()
    selector_only = {"--behaviour": args.behaviour, "--model": args.model}
    if args.kind != "selector":
        given = [k for k, v in selector_only.items() if v is not None]
        if given or args.perception != "ground_truth":
            flag = given[0] if given else "--perception"
            raise UsageError(f"data {args.kind}: {flag} is for selector data")
    if args.from_policy and args.kind != "grasps":
        raise UsageError(f"data {args.kind}: --from-policy is for grasps data")
    if args.labels is not None and args.kind != "grasps":
        raise UsageError(f"data {args.kind}: --labels is for grasps data")
    if args.from_policy and args.masks == "true":
        raise UsageError("data grasps --from-policy plans on the learned masks: drop --masks true")
    extra = {} if args.masks is None else {"masks": args.masks}
    if args.from_policy:
        extra["from_policy"] = True
    if args.labels is not None:
        extra["labels"] = args.labels
    if args.kind == "selector":
        if args.model is not None and not Path(args.model).is_file():
            raise UsageError(f"--model {args.model}: no such checkpoint")
        if args.model is not None and args.behaviour not in (None, "model"):
            raise UsageError(f"--model is for --behaviour model, not {args.behaviour}")
        extra["behaviour"] = args.behaviour or ("model" if args.model else "mixed")
        extra["model"] = Path(args.model) if args.model else None
        extra["perception"] = args.perception
    summary = dataset_module(args.kind).make_data(
        out, args.count, args.seed, args.split, objects=objects, **extra
    )
    print(json.dumps(summary))
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from bt_search.learning import model_module
    from primitives.determinism import unpin_torch_for_training

    if args.calibrate is not None:
        return _calibrate(args)
    if args.episodes:
        raise UsageError("train --episodes RUN is for --calibrate FILE (a GQ-CNN's calibration)")
    missing = [f for f in ("data", "out") if getattr(args, f) is None]
    if missing:
        raise UsageError(
            f"train {args.model}: --{' and --'.join(missing)} required (or --calibrate FILE)"
        )

    if len(args.data) > 1 and args.model not in (
        "gqcnn-pj",
        "gqcnn-suction",
        "selector",
        "occupancy",
    ):
        raise UsageError(
            f"train {args.model}: one --data (several are for the GQ-CNNs: a sampled set "
            "and one mined with --from-policy; for the selector: rounds of its data; for "
            "occupancy: sets made from other seeds)"
        )
    extra = {}
    if args.inputs is not None:
        if args.model not in ("gqcnn-pj", "gqcnn-suction"):
            raise UsageError(f"train {args.model}: --inputs is for the GQ-CNNs")
        extra["inputs"] = args.inputs
    if args.gamma is not None:
        if args.model != "selector":
            raise UsageError(f"train {args.model}: --gamma is for the selector")
        extra["gamma"] = args.gamma
    if args.value is not None:
        if args.model != "selector":
            raise UsageError(f"train {args.model}: --value is for the selector")
        extra["value"] = args.value
    data = [Path(d) for d in args.data] if len(args.data) > 1 else Path(args.data[0])
    unpin_torch_for_training()  # before torch loads: training runs this CPU's fast kernels
    metrics = model_module(args.model).train(
        args.model, data, Path(args.out), args.epochs, args.device, args.seed, **extra
    )
    print(json.dumps(metrics))
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    """``train gqcnn-pj|gqcnn-suction --calibrate FILE``: refit the checkpoint's rollout
    calibration in place, on the loop's masks (``--masks``), weights untouched."""
    if args.model not in ("gqcnn-pj", "gqcnn-suction"):
        raise UsageError(
            f"train {args.model}: --calibrate is for the GQ-CNNs (gqcnn-pj, gqcnn-suction)"
        )
    if args.data is not None or args.out is not None:
        raise UsageError("train --calibrate FILE refits FILE in place: give no --data or --out")
    from bt_search.learning.grasps import recalibrate, recalibrate_from_episodes

    path = Path(args.calibrate)
    if not path.is_file():
        raise UsageError(f"--calibrate {path}: no such checkpoint")
    if args.episodes:
        from bt_search.study.compare import load_run
        from bt_search.study.datasets import read_header

        runs = [(run, load_run(run)) for run in args.episodes]

        def split_of(heap_file: str):
            return read_header(heap_file).get("split")

        print(json.dumps(recalibrate_from_episodes(path, args.model, runs, split_of)))
    else:
        print(json.dumps(recalibrate(path, args.model, masks=args.masks)))
    print(f"wrote {path}", file=sys.stderr)
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from bt_search.learning import model_module
    from bt_search.learning.data import trained_on
    from primitives.learned.checkpoint import default_path, load

    ckpt = Path(args.checkpoint) if args.checkpoint else None
    objects = args.objects
    if args.heaps is not None and args.model != "occupancy":
        raise UsageError(f"eval {args.model}: --heaps is for occupancy")
    dataset = None
    if args.heaps is not None:  # loaded, and (below) checked against its object set
        from bt_search.study.datasets import load_heaps, objects_spec

        try:
            dataset = load_heaps(args.heaps)
            objects = objects or objects_spec(args.heaps, dataset.meta)
        except DatasetError as e:
            raise UsageError(str(e)) from None
    if objects is None:  # the set the checkpoint was trained on
        objects = trained_on(load(ckpt or default_path(args.model), args.model)["meta"])
    # the set, opened (and checked: a bad or missing one is one line) before any scene
    backend = make_backend("pybullet", **with_objects({}, objects))
    try:
        if dataset is not None:
            from bt_search.study.datasets import check_heaps

            check_heaps(dataset, backend)
    except DatasetError as e:
        raise UsageError(str(e)) from None
    finally:
        backend.close()
    extra = {}
    if args.perception != "ground_truth":
        if args.model != "selector":
            raise UsageError(f"eval {args.model}: --perception is for the selector")
        extra["perception"] = args.perception
    if dataset is not None:
        extra["heaps"] = dataset
    metrics = model_module(args.model).evaluate(
        args.model, args.count, args.seed, ckpt, objects=objects, **extra
    )
    if args.json:
        print(json.dumps(metrics))
    else:
        for k, v in metrics.items():
            if isinstance(v, float):
                print(f"{k:28s} {v:.4f}")
            elif isinstance(v, (dict, list)):
                print(f"{k:28s} {json.dumps(v)}")
            else:
                print(f"{k:28s} {v}")
    return 0


def add_learning_commands(sub: argparse._SubParsersAction) -> None:
    """Add ``data``, ``train`` and ``eval`` to the ``bt-search`` subcommands."""
    from bt_search.learning import DATASETS, MODELS

    count = int_arg("--count", minimum=1)
    d = sub.add_parser("data", help="generate a training data set in the simulator")
    d.add_argument("kind", choices=sorted(DATASETS))
    d.add_argument("--count", type=count, required=True, metavar="N", help="scenes to draw")
    d.add_argument("--seed", type=seed_arg, default=0, metavar="S")
    d.add_argument("--out", required=True, metavar="DIR")
    d.add_argument("--split", choices=("train", "test", "all"), default="train")
    d.add_argument(
        "--masks",
        choices=("true", "learned"),
        default=None,
        help="grasps: sample candidates in the simulator's visible masks (true, the default) "
        "or in the learned segmenter's, as the loop does (learned)",
    )
    d.add_argument(
        "--from-policy",
        action="store_true",
        help="grasps: mine the candidates the loop's own GQ-CNN policies choose (the models "
        "BT_SEARCH_MODELS or models/ holds; their best-scored ones, CEM included) on the "
        "learned segmenter's masks: hard examples to train on beside a sampled set",
    )
    d.add_argument(
        "--labels",
        choices=("mesh", "rollout"),
        default=None,
        help="grasps: label each candidate on the object's mesh (mesh, the default) or by "
        "executing it in the simulator from the heap at rest (rollout: positive when an "
        "object is lifted out, as the loop counts; ~0.03 s a candidate)",
    )
    d.add_argument(
        "--behaviour",
        choices=("mixed", "largest_first_push", "occluders_first", "random", "model"),
        default=None,
        help="selector: the behaviour policy of the logged episodes (default mixed; model: "
        "epsilon-greedy on --model, a further round of fitted Q-iteration)",
    )
    d.add_argument("--model", metavar="FILE", help="selector: the checkpoint of --behaviour model")
    d.add_argument(
        "--perception",
        choices=("ground_truth", "image"),
        default="ground_truth",
        help="selector: what the logged episodes see (the selector of image runs needs its "
        "own data)",
    )
    add_objects_option(
        d,
        "the object set scenes are drawn from: concave (the default, the set the "
        "shipped models were trained on), convex, or a folder of meshes, a mesh file or a "
        "manifest of your own",
    )
    d.set_defaults(func=_checkpoint_errors(cmd_data))

    t = sub.add_parser("train", help="train a model on a data set")
    t.add_argument("model", choices=sorted(MODELS))
    t.add_argument(
        "--data",
        metavar="DIR",
        action="append",
        help="the data set (required unless --calibrate); the GQ-CNNs, the selector and "
        "occupancy take several (repeat it: trained on all together)",
    )
    t.add_argument("--out", metavar="FILE", help="the checkpoint to write")
    t.add_argument(
        "--calibrate",
        metavar="FILE",
        help="GQ-CNNs: refit FILE's rollout calibration in place (no training) on training-"
        "split heaps, the plans made on --masks",
    )
    t.add_argument(
        "--masks",
        choices=("learned", "true"),
        default="learned",
        help="what the calibration's plans are made on: the learned segmenter's masks, as "
        "in the loop (the default), or the simulator's visible masks",
    )
    t.add_argument(
        "--episodes",
        nargs="+",
        metavar="RUN",
        help="with --calibrate: fit on the grasps that image-only benches RUN (training-split "
        "heaps, made with FILE as it is) executed, instead of first-look rollouts",
    )
    t.add_argument(
        "--inputs",
        choices=("depth", "depth+mask"),
        help="GQ-CNNs: what the network sees on each candidate's crop: the depth (the "
        "default) or the depth and the segment's mask (data made since grasps data store it)",
    )
    t.add_argument(
        "--gamma",
        type=fraction_arg("--gamma"),
        metavar="G",
        help="selector: the discount per later action of its fitted Q-iteration (default "
        "0.9; lower trades success for fewer actions, docs/policies.md)",
    )
    t.add_argument(
        "--value",
        choices=("direct", "composed"),
        help="selector: what the network learns, Q itself (the default) or the value of an "
        "action that changes the heap and a grasp's chance to lift, composed into Q "
        "(docs/policies.md)",
    )
    t.add_argument("--epochs", type=int_arg("--epochs", minimum=1), metavar="E")
    t.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    t.add_argument("--seed", type=seed_arg, default=0, metavar="S")
    t.set_defaults(func=_checkpoint_errors(cmd_train))

    e = sub.add_parser("eval", help="evaluate a model on fresh test-split scenes")
    e.add_argument("model", choices=sorted(MODELS))
    e.add_argument("--count", type=count, default=None, metavar="N", help="test scenes")
    e.add_argument("--seed", type=seed_arg, default=1000, metavar="S")
    e.add_argument("--checkpoint", metavar="FILE", help="default: the shipped model")
    add_objects_option(
        e,
        "the object set test scenes are drawn from (default: the set the checkpoint was "
        "trained on, as train records it; convex for one that "
        "records none)",
    )
    e.add_argument(
        "--perception",
        choices=("ground_truth", "image"),
        default="ground_truth",
        help="selector: what the episodes of the evaluation see",
    )
    e.add_argument(
        "--heaps",
        metavar="FILE",
        help="occupancy: evaluate on this heap file's heaps (their start; the first --count) "
        "instead of fresh scenes: the same heaps as a bench",
    )
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.set_defaults(func=_checkpoint_errors(cmd_eval))
