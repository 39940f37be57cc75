"""``bt-search yumi-virtual`` (the virtual YuMi controller, a test and rehearsal tool) and
the robot options of ``bt-search run --backend yumi``."""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path

from bt_search.cli.common import add_objects_option, heap_size_arg, int_arg, seed_arg
from bt_search.errors import UsageError

EXIT_ROBOT = 3
"""Exit status of a run that a robot fault ended (unsafe motion, controller or camera)."""

ROBOT_OPTIONS = ("robot", "camera", "robot_config", "target_images", "dry_run")


def add_robot_options(run: argparse.ArgumentParser) -> None:
    """``--robot``, ``--camera``, ``--robot-config``, ``--target-images``, ``--dry-run``."""
    g = run.add_argument_group("robot (--backend yumi; docs/yumi.md)")
    g.add_argument(
        "--robot", metavar="HOST[:PORT]", help="the YuMi's RAPID servers (first arm's port; 5000)"
    )
    g.add_argument(
        "--camera",
        metavar="SPEC",
        help="replay:DIR (captures and intrinsics.json), realsense, or virtual:HOST:PORT",
    )
    g.add_argument(
        "--robot-config",
        metavar="FILE",
        help="the cell file: calibration, bin, arms, workspace, speed caps "
        "(default backends/yumi/virtual_cell.yaml)",
    )
    g.add_argument(
        "--target-images", metavar="DIR", help="reference images of the target (*.png, *_mask.png)"
    )
    g.add_argument(
        "--dry-run",
        nargs="?",
        const=1,
        default=None,
        type=int_arg("--dry-run", 1),
        metavar="N",
        help="print the motion plans of the first N timesteps (default 1) against the bin as "
        "the camera sees it, send nothing to the controller, then stop (give FILE first)",
    )


def robot_options(args: argparse.Namespace) -> dict:
    """The YumiBackend's keyword arguments from ``run``'s options (empty for other backends)."""
    given = [k for k in ROBOT_OPTIONS if getattr(args, k, None) is not None]
    if args.backend != "yumi":
        if given:
            flags = ", ".join("--" + k.replace("_", "-") for k in given)
            raise UsageError(f"{flags}: only with --backend yumi")
        return {}
    if args.dry_run is None and (args.robot is None or args.camera is None):
        raise UsageError("--backend yumi needs --robot HOST[:PORT] and --camera SPEC")
    opts: dict = {
        "camera": args.camera or "virtual:127.0.0.1:5002",
        "dry_run": args.dry_run or 0,
    }
    if args.robot is not None:
        opts["robot"] = args.robot
    if args.robot_config is not None:
        opts["cell"] = args.robot_config
    if args.target_images is not None:
        opts["target_images"] = args.target_images
    if args.dry_run is not None and args.camera is None:
        raise UsageError("--dry-run still looks at the bin: give --camera SPEC")
    if args.dry_run is not None and getattr(args, "out", None):
        raise UsageError("--out: a dry run moves nothing and writes no result; leave --out out")
    return opts


def report_robot_error(args: argparse.Namespace, error: Exception) -> None:
    """How a run that a robot fault ended went: the result (``--json`` on stdout,
    ``--out DIR/result.json``) with ``failure_mode: robot_error``, the error's class and
    line, and the steps done before it."""
    if getattr(args, "command", None) != "run" or not (args.json or args.out):
        return
    import json

    import py_trees

    try:
        steps = [s.to_json() for s in py_trees.blackboard.Blackboard.get("/episode").steps]
    except (KeyError, AttributeError):
        steps = []
    record = {
        "tree": str(args.file),
        "backend": args.backend,
        "success": False,
        "failure_mode": "robot_error",
        "robot_error": type(error).__name__,
        "failure_message": str(error),
        "n_actions": len(steps),
        "steps": steps,
    }
    if args.json:
        print(json.dumps(record), flush=True)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "result.json").write_text(json.dumps(record, indent=2) + "\n")


def cmd_yumi_virtual(args: argparse.Namespace) -> int:
    from backends.yumi.backend import write_target_views
    from backends.yumi.config import load_cell
    from backends.yumi.virtual import Fault, VirtualController

    try:
        faults = tuple(Fault.parse(f) for f in args.fault or ())
    except ValueError as e:
        raise UsageError(f"--fault: {e}") from None
    cell = load_cell(args.cell)
    print(
        "yumi-virtual: a TEST AND REHEARSAL TOOL, not a robot: a simulated YuMi cell "
        f"({cell.source}) over a pybullet heap of {args.heap_size} (seed {args.seed})",
        file=sys.stderr,
        flush=True,
    )
    try:
        vc = VirtualController(
            heap_size=args.heap_size,
            seed=args.seed,
            port=args.port,
            cell=cell,
            time_scale=args.time_scale,
            faults=faults,
            exit_on_die=True,
            noisy=not args.exact_images,
            keep_bin=args.keep_bin,
            log=lambda line: print(f"yumi-virtual: {line}", file=sys.stderr, flush=True),
            object_set=args.objects,
        )
    except ValueError as e:  # heap size, calibration, object set
        raise UsageError(str(e)) from None
    try:
        vc.start()
    except OSError as e:
        vc.shutdown()
        raise UsageError(f"--port {args.port}: {e.strerror or e}") from None
    if args.target_images_out:
        files = write_target_views(vc.target_views(), args.target_images_out)
        print(
            f"yumi-virtual: {len(files)} target images in {args.target_images_out}",
            file=sys.stderr,
        )
    arms = ", ".join(
        f"{n} {vc.cell.arms[n].task} :{p}" for n, p in vc.ports.items() if n != "camera"
    )
    print(f"yumi-virtual: arms {arms}; camera :{vc.ports['camera']}", file=sys.stderr)
    print(
        "yumi-virtual: "
        + (
            "the bin stays as each client leaves it (--keep-bin)"
            if args.keep_bin
            else "each new client starts on the heap afresh (--keep-bin keeps the last run's bin)"
        ),
        file=sys.stderr,
    )
    if faults:
        print(
            f"yumi-virtual: injected faults: {', '.join(f'{f.kind}@{f.at}' for f in faults)}",
            file=sys.stderr,
        )
    # the one stdout line: what `bt-search run --backend yumi` needs
    print(f"--robot {vc.robot_address} --camera {vc.camera_address}", flush=True)

    def stop(*_: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    try:
        while not vc.dead:
            time.sleep(0.2)
    except KeyboardInterrupt:
        print("yumi-virtual: stopped", file=sys.stderr, flush=True)
    finally:
        vc.shutdown()
    return 0


def add_yumi_commands(sub: argparse._SubParsersAction) -> None:
    v = sub.add_parser(
        "yumi-virtual",
        help="a virtual YuMi controller on 127.0.0.1 (a test and rehearsal tool, not a robot)",
        description="Serve the YuMi backend's protocol on 127.0.0.1 (one port per arm, the "
        "camera's frames on the next) and execute what arrives on simulated grippers over a "
        "pybullet heap. A TEST AND REHEARSAL TOOL: it says nothing about a real controller.",
    )
    v.add_argument(
        "--port",
        type=int_arg("--port", 0),
        default=5000,
        help="the first arm's port (0: any free block)",
    )
    v.add_argument("--heap-size", type=heap_size_arg, default=10, metavar="N")
    v.add_argument("--seed", type=seed_arg, default=0, metavar="S")
    add_objects_option(
        v,
        "the object set the heap is drawn from: concave (the default), convex, or a folder "
        "of meshes, a mesh file or a manifest of your own (see docs/objects.md)",
    )
    v.add_argument("--cell", metavar="FILE", help="the cell file (default: the virtual cell)")
    v.add_argument(
        "--time-scale",
        type=float,
        default=1.0,
        metavar="X",
        help="moves take X times their real duration (0: as fast as possible)",
    )
    v.add_argument(
        "--target-images-out",
        metavar="DIR",
        help="write the target's reference images here (for --target-images)",
    )
    v.add_argument(
        "--exact-images",
        action="store_true",
        help="serve exact renderings instead of frames through the sensor model",
    )
    v.add_argument(
        "--keep-bin",
        action="store_true",
        help="a new client finds the bin as the last one left it (default: the heap afresh)",
    )
    v.add_argument(
        "--fault",
        action="append",
        metavar="KIND@N",
        help="for tests: die@N, garble@N, slow@N, lose@N (N-th request), camera-gone@N",
    )
    v.set_defaults(func=cmd_yumi_virtual)


__all__ = [
    "EXIT_ROBOT",
    "add_robot_options",
    "add_yumi_commands",
    "report_robot_error",
    "robot_options",
]
