"""``bt-search objects``: list an object set's models.

For each model: key, split, extents, mass, volume, convex-hull volume (and their ratio),
and the number of convex collision parts; then how many models have a real concavity
(volume at most 0.85 of the hull's). Models are built on first use and cached, so a first
listing of a whole set takes a while (the concave set's random_urdfs meshes are decomposed
by CoACD, seconds each); ``--limit`` lists the first N.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from bt_search.cli.common import EXIT_USAGE, int_arg


def add_objects_commands(sub: argparse._SubParsersAction) -> None:
    q = sub.add_parser(
        "objects",
        help="list an object set's models (extents, mass, volume, hull volume, parts)",
        description=__doc__.splitlines()[0],
    )
    q.add_argument(
        "--objects",
        default=None,
        metavar="SET",
        help="the object set: concave (the default), convex, or a folder of meshes, a mesh "
        "file or a manifest of your own (see docs/objects.md)",
    )
    q.add_argument(
        "--split",
        choices=("train", "test", "all"),
        default="all",
        help="list only the models of one split (default: all)",
    )
    q.add_argument("--limit", type=int_arg("--limit", 1), help="list only the first N models")
    q.add_argument("--json", action="store_true", help="one JSON document instead of the table")
    q.set_defaults(func=cmd_objects)


def model_row(model: Any) -> dict[str, Any]:
    """The listing's facts about one model (SI units)."""
    volume = model.volume
    hull = model.hull_volume
    return {
        "key": model.key,
        "split": model.split,
        "extents_m": [round(float(e), 6) for e in model.extents],
        "mass_kg": round(float(model.mass), 6),
        "volume_m3": float(f"{volume:.6g}"),
        "hull_volume_m3": float(f"{hull:.6g}"),
        "volume_over_hull": round(volume / hull, 4) if hull > 0 else None,
        "collision_parts": len(model.convex_parts),
    }


def cmd_objects(args: argparse.Namespace) -> int:
    from backends.pybullet.objects import CONCAVE_THRESHOLD, DEFAULT_OBJECT_SET
    from backends.pybullet.user_objects import open_object_set

    name = args.objects if args.objects is not None else DEFAULT_OBJECT_SET
    try:
        objects = open_object_set(name)
    except ValueError as e:
        print(f"bt-search: error: --objects: {e}", file=sys.stderr)
        return EXIT_USAGE
    for note in getattr(objects, "notes", ()):
        print(f"bt-search: note: {note}", file=sys.stderr)
    keys = objects.keys(args.split)
    if args.limit is not None:
        keys = keys[: args.limit]
    rows = []
    if not args.json:
        print(
            f"{'key':28s} {'split':5s} {'extents (mm)':>17s} {'mass g':>7s} "
            f"{'vol cm3':>8s} {'hull cm3':>8s} {'ratio':>5s} {'parts':>5s}"
        )
    for key in keys:
        row = model_row(objects.model(key))
        rows.append(row)
        if not args.json:
            ext = "x".join(f"{e * 1000:.0f}" for e in row["extents_m"])
            print(
                f"{row['key']:28s} {row['split']:5s} {ext:>17s} {row['mass_kg'] * 1000:7.1f} "
                f"{row['volume_m3'] * 1e6:8.2f} {row['hull_volume_m3'] * 1e6:8.2f} "
                f"{row['volume_over_hull']:5.2f} {row['collision_parts']:5d}",
                flush=True,
            )
    concave = sum(
        1
        for r in rows
        if r["volume_over_hull"] is not None and r["volume_over_hull"] <= CONCAVE_THRESHOLD
    )
    summary = {
        "object_set": name,
        "split": args.split,
        "models": len(rows),
        "of": len(objects.keys(args.split)),
        "concave": concave,
        "concave_fraction": round(concave / len(rows), 4) if rows else 0.0,
        "concave_threshold": CONCAVE_THRESHOLD,
    }
    if args.json:
        json.dump({**summary, "rows": rows}, sys.stdout, indent=1)
        print()
    else:
        print(
            f"{name}: {len(rows)} of {summary['of']} models listed; {concave} "
            f"({100 * summary['concave_fraction']:.0f}%) have a volume at most "
            f"{CONCAVE_THRESHOLD} of their convex hull's"
        )
    return 0
