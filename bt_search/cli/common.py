"""What every command group of ``bt-search`` shares: exit status, argument types, backends."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bt_search.errors import DatasetError, UsageError

__all__ = [
    "EXIT_USAGE",
    "TREES_DIR",
    "ablation_options",
    "add_backend_options",
    "add_objects_option",
    "backend_options",
    "heap_size_arg",
    "fraction_arg",
    "int_arg",
    "make_backend",
    "objects_for_heaps",
    "seed_arg",
    "with_objects",
]

TREES_DIR = Path(__file__).resolve().parents[2] / "trees"
EXIT_USAGE = 2


def int_arg(what: str, minimum: int | None = None):
    """An argparse ``type`` for an integer named ``what`` (in its error messages)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be an integer, got {text!r}") from None
        if minimum is not None and value < minimum:
            raise argparse.ArgumentTypeError(f"{what} must be >= {minimum}, got {value}")
        return value

    return parse


def fraction_arg(what: str):
    """An argparse ``type`` for a number in [0, 1] named ``what`` (in its error messages)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be a number, got {text!r}") from None
        if not 0.0 <= value <= 1.0:
            raise argparse.ArgumentTypeError(f"{what} must be between 0 and 1, got {text}")
        return value

    return parse


seed_arg = int_arg("seed", minimum=0)
heap_size_arg = int_arg("heap size")  # its range is the backend's, checked with the backend


SPLITS = ("train", "test", "all")
DEFAULT_OBJECTS = "concave"
"""The object set when no ``--objects`` is given (``backends.pybullet.objects``'s
DEFAULT_OBJECT_SET, named here so that every command need not import the backend to
parse its flags)."""
PERCEPTIONS = ("ground_truth", "image")
MASKS = ("learned", "true")
SENSOR_NOISE = {"on": True, "off": False}


def add_backend_options(q: argparse.ArgumentParser, perception: bool = True) -> None:
    """``--objects``, ``--split`` (and ``--perception`` with its ablation stages ``--masks``
    and ``--sensor-noise``) for commands that make a simulated bin."""
    add_objects_option(q)
    q.add_argument(
        "--split",
        choices=SPLITS,
        default=None,
        help="which models heaps are drawn from: the object set's training or test split, or "
        "all (the default)",
    )
    if perception:
        q.add_argument(
            "--perception",
            choices=PERCEPTIONS,
            default=None,
            help="ground_truth (the default: the paper's simulation) or image: the tree sees "
            "only noisy images and the target's reference views, as on a robot",
        )
        q.add_argument(
            "--masks",
            choices=MASKS,
            default=None,
            help="with --perception image: learned (the default: the segmenter and the "
            "recognizer) or true: the simulator's visible masks and the target's id, the "
            "grasps still planned on the images (an ablation stage, docs/perception.md)",
        )
        q.add_argument(
            "--sensor-noise",
            choices=tuple(SENSOR_NOISE),
            default=None,
            help="with --perception image: on (the default: images through the sensor "
            "model) or off: the exact rendering, no dropout (an ablation stage)",
        )


OBJECTS_HELP = (
    "the object set heaps are drawn from: concave (the default; with heap files, the set "
    "they name), convex, or a folder of meshes, a mesh file or a manifest of your own (see "
    "docs/objects.md)"
)


def add_objects_option(q: argparse.ArgumentParser, help_text: str = OBJECTS_HELP) -> None:
    """``--objects SET``: the object set heaps are drawn from (the backend's
    ``object_set``); ``help_text`` says what its default is."""
    q.add_argument("--objects", default=None, metavar="SET", help=help_text)


def backend_options(args: argparse.Namespace) -> dict:
    """The backend keyword arguments that ``add_backend_options`` collected (given ones;
    ``--objects`` as ``object_set``, the default set when none is given). Only the
    simulated bin draws heaps from an object set: another ``--backend`` gets
    ``object_set`` only where ``--objects`` names one (and refuses it)."""
    options = {
        k: getattr(args, k) for k in ("split", "perception") if getattr(args, k, None) is not None
    }
    options.update(ablation_options(args))
    objects = getattr(args, "objects", None)
    if objects is None and getattr(args, "backend", "pybullet") != "pybullet":
        return options
    return with_objects(options, objects)


def ablation_options(args: argparse.Namespace) -> dict:
    """``masks`` and ``sensor_noise`` (a bool) where ``--masks`` and ``--sensor-noise`` are
    given, so that a command without them makes the records it always made. UsageError
    when one is given without ``--perception image``: the stages are those of image-only
    perception (ground-truth runs already see true masks and exact images)."""
    options: dict = {}
    masks, noise = getattr(args, "masks", None), getattr(args, "sensor_noise", None)
    if masks is not None:
        options["masks"] = masks
    if noise is not None:
        options["sensor_noise"] = SENSOR_NOISE[noise]
    if options and getattr(args, "perception", None) != "image":
        flag = f"--masks {masks}" if masks is not None else f"--sensor-noise {noise}"
        raise UsageError(
            f"{flag} is an ablation stage of image-only perception: add --perception image"
        )
    return options


def with_objects(options: dict, spec: str | None) -> dict:
    """``options`` with ``object_set=spec`` (the default set for None). Records leave the
    convex set out (``bt_search.study.bench.recorded_options``)."""
    options = {k: v for k, v in options.items() if k != "object_set"}
    return {**options, "object_set": spec if spec is not None else DEFAULT_OBJECTS}


def objects_for_heaps(args: argparse.Namespace, files: list[str]) -> dict:
    """The backend options for running the heaps of heap ``files``: ``--objects`` where
    it is given (a file drawn from another set is refused when its heaps are checked),
    else the object set the files name (their ``object_set`` stamp; convex without one).
    UsageError if the files name different sets, or a user's folder that is gone."""
    from bt_search.study.datasets import drawn_from, objects_spec, read_header

    explicit = getattr(args, "objects", None)
    if explicit is not None or not files:
        return backend_options(args)
    found: dict[str, tuple[str, str]] = {}  # what --objects opens it -> (file, its name)
    try:
        for f in files:
            meta = read_header(f)
            found.setdefault(objects_spec(f, meta), (f, drawn_from(meta)["name"]))
    except DatasetError as e:
        raise UsageError(str(e)) from None
    if len(found) > 1:
        (fa, na), (fb, nb) = list(found.values())[:2]
        raise UsageError(
            f"{fa} and {fb} were drawn from different object sets ({na!r}, {nb!r}): run them apart"
        )
    return with_objects(backend_options(args), next(iter(found)))


_NOTED: set[str] = set()


def make_backend(name: str, heap_size: int | None = None, **options):
    """The backend called ``name`` (made with ``options``); UsageError if there is none, it
    takes no such options, or it cannot hold the heap."""
    from backends import get_backend

    try:
        backend = get_backend(name, **options)
    except TypeError as e:
        raise UsageError(f"backend {name!r} does not take {sorted(options)}: {e}") from None
    except ValueError as e:  # a bad object set among them: one line naming its file
        raise UsageError(str(e)) from None
    for note in getattr(backend, "notes", ()):  # what loading the object set repaired
        if note not in _NOTED:  # once a command, however many backends it makes
            _NOTED.add(note)
            print(f"bt-search: note: {note}", file=sys.stderr)
    if heap_size is not None:
        limit = getattr(backend, "max_heap_size", None)
        if heap_size < 1 or (limit is not None and heap_size > limit):
            backend.close()
            if heap_size < 1:
                raise UsageError(f"heap size must be at least 1, got {heap_size}")
            raise UsageError(f"heap size {heap_size} is larger than the bin holds (max {limit})")
    return backend
