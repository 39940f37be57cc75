"""Does the fast suite notice a one-line breakage? Break one line at a time and see.

Copies the repository (its tracked files, plus untracked ones git does not ignore) to a
temporary directory, and for each mutation below (file, exact old text, new text, what
it breaks) applies it in the copy, runs the test suite there and restores the file. A
mutation is *caught* when the suite fails, *missed* when it passes, and an *error* when
its old text is not in the file exactly once (so a mutation cannot rot silently when the
code it breaks moves or changes). Exit status 0 only if every mutation was caught.

The copy, not the editable install the venv points at, must be what the tests import:
the suite runs with the copy as its working directory and first on PYTHONPATH, and
``-p no:cacheprovider`` keeps pytest from writing into it. Before any mutation the script
checks that ``bt_search``, ``backends`` and ``primitives`` import from the copy and that
a deliberate breakage of the copy fails a test (the canary).

    .venv/bin/python benchmarks/mutation_check.py              # every mutation, full suite
    .venv/bin/python benchmarks/mutation_check.py -k streak    # the mutations matching 'streak'
    .venv/bin/python benchmarks/mutation_check.py --tests tests/test_bench.py -n 1

Slow (one suite run per mutation; a caught one stops at its first failure with ``-x``):
not part of ``make test``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Mutation:
    name: str
    file: str
    old: str
    new: str
    breaks: str


MUTATIONS = [
    # the five of issue 15
    Mutation(
        "failure_mode_always_no_action",
        "bt_search/run/episode.py",
        "failure_mode = visitor.failed.FAILURE_MODE",
        'failure_mode = "no_action"',
        "every failed episode reported as no_action, whatever leaf failed",
    ),
    Mutation(
        "step_limit_default_3n",
        "bt_search/leaves/conditions.py",
        'Arg("per_object", int, 2,',
        'Arg("per_object", int, 3,',
        "within_step_limit's default 3N instead of the paper's 2N",
    ),
    Mutation(
        "bench_workers_drop_set",
        "bt_search/study/bench.py",
        "        overrides=list(overrides),\n        trees={},",
        "        overrides=[],\n        trees={},",
        "bench worker processes silently drop the --set overrides",
    ),
    Mutation(
        "ray_tasks_drop_set",
        "bt_search/study/bench.py",
        "_WORKER.update(run=run, overrides=list(overrides),",
        "_WORKER.update(run=run, overrides=[],",
        "Ray tasks silently drop the --set overrides",
    ),
    Mutation(
        "resume_counts_errors_as_done",
        "bt_search/study/bench.py",
        'done = {item_key(r) for r in finished if "error" not in r}',
        "done = {item_key(r) for r in finished}",
        "errored episodes counted as done on a resume, so never retried",
    ),
    # more found reading the code
    Mutation(
        "push_limit_default_4",
        "bt_search/leaves/pushing.py",
        'Arg("max", int, 3, "most consecutive pushes"',
        'Arg("max", int, 4, "most consecutive pushes"',
        "push_streak_below's default 4 instead of the paper's 3",
    ),
    Mutation(
        "t_r_default_0",
        "bt_search/leaves/perception.py",
        'Arg("threshold", float, 0.9,',
        'Arg("threshold", float, 0.0,',
        "recognize_target's default t_r 0 instead of 0.9 (anything is the target)",
    ),
    Mutation(
        "grasp_keeps_push_streak",
        "bt_search/leaves/execution.py",
        'episode.push_streak + 1 if action.primitive == "push" else 0',
        'episode.push_streak + 1 if action.primitive == "push" else episode.push_streak',
        "a grasp does not reset the push streak",
    ),
    Mutation(
        "first_failing_leaf_names_the_mode",
        "bt_search/run/episode.py",
        'if behaviour.status == Status.FAILURE and getattr(behaviour, "FAILURE_MODE", None):',
        "if (\n            behaviour.status == Status.FAILURE\n"
        "            and self.failed is None\n"
        '            and getattr(behaviour, "FAILURE_MODE", None)\n        ):',
        "the first failing leaf of a tick names the failure mode, not the last",
    ),
    Mutation(
        "step_guard_off_by_one",
        "bt_search/leaves/conditions.py",
        "ok = episode.n_actions < limit",
        "ok = episode.n_actions <= limit",
        "within_step_limit allows one timestep more than its limit",
    ),
    Mutation(
        "max_ticks_default",
        "bt_search/run/episode.py",
        "max_ticks = max_ticks or 4 * n + 20",
        "max_ticks = max_ticks or 4 * n + 40",
        "the safety net on ticks is not 4N + 20",
    ),
    Mutation(
        "target_never_lost",
        "bt_search/leaves/conditions.py",
        "return Status.FAILURE if lost else Status.SUCCESS",
        "return Status.SUCCESS",
        "target_in_bin never fails: a target that left the bin is not target_lost",
    ),
    Mutation(
        "random_order_ignores_seed",
        "bt_search/leaves/ranking.py",
        "perm = self.bb.episode.rng.permutation(len(masks))",
        "perm = np.random.default_rng(0).permutation(len(masks))",
        "the Random priority list does not depend on the episode's seed",
    ),
    Mutation(
        "episode_rng_ignores_seed",
        "bt_search/run/episode.py",
        "rng=np.random.default_rng([seed, 7])",
        "rng=np.random.default_rng([0, 7])",
        "the episode's random generator is not seeded by the episode's seed",
    ),
    Mutation(
        "target_threshold_ignored",
        "bt_search/leaves/grasping.py",
        "t = t_target if object_id == target else t_other",
        "t = t_other",
        "plan_grasp applies t_high to the target too (target_threshold ignored)",
    ),
    Mutation(
        "reward_sign",
        "bt_search/run/episode.py",
        "step.reward = v_next - step.v_t",
        "step.reward = step.v_t - v_next",
        "R_t = v_t - v_{t+1} instead of v_{t+1} - v_t",
    ),
    Mutation(
        "ray_worker_keeps_first_bench",
        "bt_search/study/bench.py",
        'if _WORKER.get("run") != run:',
        'if "run" not in _WORKER:',
        "a Ray worker process Ray reuses keeps the previous bench's overrides and trees",
    ),
    Mutation(
        "record_without_params",
        "bt_search/run/episode.py",
        "        params=dict(tree.params),\n",
        "",
        "records (bench, Ray, bt-search run --json) do not say which params they ran with",
    ),
    Mutation(
        "error_retry_appends",
        "bt_search/study/bench.py",
        "if retried:\n        drop_results(results_path, retried)",
        "if False:\n        drop_results(results_path, retried)",
        "a retried episode's error line stays beside its new record (two lines a key)",
    ),
    Mutation(
        "bench_errors_exit_zero",
        "bt_search/cli/bench.py",
        "return 1 if errors else 0",
        "return 0",
        "bt-search bench ends with status 0 although episodes raised",
    ),
    Mutation(
        "dead_worker_unrecorded",
        "bt_search/study/bench.py",
        'yield from _lost(unit, f"worker failed: {type(e).__name__}: {e}")',
        "pass",
        "a worker that dies mid-episode leaves no record of it",
    ),
    Mutation(
        "paper_push_limit",
        "trees/largest_first_push.yaml",
        "push_limit: 3       #",
        "push_limit: 4       #",
        "Largest-First + Pushing allows a 4th push in a row",
    ),
    # issue 11: machine-independent numbers and bad heaps
    Mutation(
        "pin_skips_openblas",
        "primitives/determinism.py",
        '    env["OPENBLAS_CORETYPE"] = OPENBLAS_CORE\n',
        "",
        "the pin leaves OpenBLAS to pick its kernels by CPU",
    ),
    Mutation(
        "pin_skips_numpy_dispatch",
        "primitives/determinism.py",
        "dict.fromkeys([*disabled, *NUMPY_DISPATCH])",
        "dict.fromkeys(disabled)",
        "the pin leaves numpy's SIMD dispatch to the CPU",
    ),
    Mutation(
        "cache_tag_ignores_kernels",
        "primitives/cache.py",
        "repr((versions, kernel_tag()))",
        "repr((versions, None))",
        "cached models and grasp sets made with native kernels are read by pinned runs",
    ),
    Mutation(
        "bench_skips_heap_check",
        "bt_search/study/bench.py",
        "                check_heaps(dataset, checker)",
        "                pass",
        "bench runs a heap file naming an unknown model (episodes error instead)",
    ),
    Mutation(
        "records_without_environment",
        "bt_search/study/bench.py",
        '        record["environment"] = environment()\n',
        "",
        "bench records do not say where they came from",
    ),
    # issue 19, sections 2 and 3: the bench (resume, summary, corrupt lines, dead workers)
    Mutation(
        "bench_resume_unchecked",
        "bt_search/study/bench.py",
        "    check_resume(scan, expected, backend_options, models)\n",
        "",
        "a resume with other --set, backend options, tree file or checkpoints mixes them in",
    ),
    Mutation(
        "bench_resume_ignores_params",
        "bt_search/study/bench.py",
        'if rec["params"] != exp["params"]:',
        "if False:",
        "a resume with another --set reruns nothing and reports the old params' numbers",
    ),
    Mutation(
        "bench_summary_without_settings",
        "bt_search/study/report.py",
        '        "trees": settings,\n',
        "",
        "summary.json does not say what each tree ran with",
    ),
    Mutation(
        "bench_corrupt_line_dropped",
        "bt_search/study/bench.py",
        "        raise CorruptResultsError(scan.corrupt_message())\n    check_resume(",
        "        pass\n    check_resume(",
        "a corrupt line in the middle of results.jsonl is skipped silently",
    ),
    Mutation(
        "bench_interrupt_without_resume",
        "bt_search/cli/__init__.py",
        "print(interrupted_message(args, argv), file=sys.stderr)",
        'print("bt-search: interrupted", file=sys.stderr)',
        "Ctrl-C on a bench does not say how to resume it",
    ),
    Mutation(
        "bench_dead_worker_not_retried",
        "bt_search/study/bench.py",
        "WORKER_TRIES = 3\n",
        "WORKER_TRIES = 1\n",
        "one dead worker gives its heap up: no retry on a new worker",
    ),
    # end bench
    # issue 19 and 23: the robot path (backends/yumi, bt-search yumi)
    Mutation(
        "yumi_reply_code_unchecked",
        "backends/yumi/client.py",
        "if str(reply.code) != code:",
        "if False:",
        "a reply to another request is taken as the answer",
    ),
    Mutation(
        "yumi_move_timeout_no_margin",
        "backends/yumi/backend.py",
        'return dist / step.speed + t["motion_margin"]',
        "return dist / step.speed",
        "a move's timeout loses its margin",
    ),
    Mutation(
        "yumi_replay_depth_scale_default",
        "backends/yumi/camera.py",
        'info.get("depth_scale", 0.001)',
        'info.get("depth_scale", 0.01)',
        "a replay folder without a depth_scale is read in cm, not mm",
    ),
    Mutation(
        "yumi_dry_run_never_stops",
        "backends/yumi/backend.py",
        "            if len(self.plans) >= self.dry_run:",
        "            if False:",
        "a dry run replans until the step limit",
    ),
    Mutation(
        "yumi_dry_run_counts_across_episodes",
        "backends/yumi/backend.py",
        "        self.plans = []\n",
        "",
        "a second dry-run episode on one backend stops after its first plan",
    ),
    Mutation(
        "yumi_robot_heading_shows_seed",
        "bt_search/cli/run.py",
        '        if robot\n        else f"a {result.heap_size}',
        '        if False\n        else f"a {result.heap_size}',
        "a robot run's heading shows a heap seed",
    ),
    Mutation(
        "yumi_no_motion_timer",
        "backends/yumi/backend.py",
        '            self.timers["motion"] += time.perf_counter() - t0\n',
        "",
        "the arm's motion is counted as the tree's own time",
    ),
    Mutation(
        "yumi_virtual_bin_kept",
        "backends/yumi/virtual.py",
        "        if self.pristine:\n            return\n",
        "        return\n",
        "a second client of the virtual controller finds the bin the first left",
    ),
    Mutation(
        "yumi_virtual_never_changed",
        "backends/yumi/virtual.py",
        "            self.pristine = False\n",
        "            pass\n",
        "the virtual controller never notices that a client changed the bin",
    ),
    Mutation(
        "yumi_virtual_keep_bin_ignored",
        "backends/yumi/virtual.py",
        "        if self.keep_bin:\n",
        "        if False:\n",
        "--keep-bin does not keep the bin",
    ),
    Mutation(
        "yumi_virtual_push_for_no_object",
        "backends/yumi/virtual.py",
        "oid = self.sim.touched(line)",
        "oid = None",
        "the virtual controller's pushes move nothing",
    ),
    Mutation(
        "yumi_push_not_judged",
        "backends/yumi/backend.py",
        '        if r is not None and r.outcome == "moved" and self._before is not None:',
        "        if False:",
        "a push always reports moved",
    ),
    Mutation(
        "yumi_push_min_area",
        "backends/yumi/backend.py",
        'if area >= c["min_area"]:',
        "if area >= 0:",
        "a push that changed no depth is moved",
    ),
    Mutation(
        "yumi_push_frame_not_reused",
        "backends/yumi/backend.py",
        "        self._next_frame = after\n",
        "",
        "the frame that judged a push is not the next observation (a replay frame more)",
    ),
    Mutation(
        "yumi_push_stale_before",
        "backends/yumi/backend.py",
        "            self._before = self._frame or self._read()",
        "            self._before = self._frame",
        "a push after another action is not judged",
    ),
    Mutation(
        "yumi_push_check_corridor",
        "backends/yumi/push_check.py",
        "<= corridor) | (",
        "<= 10 * corridor) | (",
        "depth changes far from the push line count",
    ),
    Mutation(
        "yumi_push_check_depth_change",
        "backends/yumi/push_check.py",
        "np.abs(after - before) > depth_change",
        "np.abs(after - before) > 0",
        "sensor noise counts as a change",
    ),
    Mutation(
        "yumi_push_check_unseen",
        "backends/yumi/push_check.py",
        "changed = (before > 0) & (after > 0) & ",
        "changed = ",
        "pixels the sensor missed count as changed",
    ),
    Mutation(
        "yumi_realsense_hint",
        "backends/yumi/camera.py",
        "(pip install -e '.[realsense]')",
        "(pip install pyrealsense2)",
        "the RealSense hint disagrees with the docs",
    ),
    Mutation(
        "yumi_dry_run_out_accepted",
        "bt_search/cli/yumi.py",
        '    if args.dry_run is not None and getattr(args, "out", None):',
        "    if False:",
        "--dry-run --out is accepted",
    ),
    Mutation(
        "yumi_refusal_accepted",
        "backends/yumi/client.py",
        "if reply.status == protocol.REFUSED:",
        "if False:",
        "a refused request is taken as done",
    ),
    Mutation(
        "yumi_fault_not_latched",
        "backends/yumi/client.py",
        "        self.fault = error\n",
        "",
        "a faulted link sends again",
    ),
    Mutation(
        "yumi_endless_reply_waited",
        "backends/yumi/client.py",
        "            if len(buf) > protocol.MAX_MESSAGE:\n",
        "            if False:\n",
        "a reply without an end is waited for until the timeout",
    ),
    Mutation(
        "yumi_hangup_waited",
        "backends/yumi/client.py",
        '                raise ConnectionError("connection closed by the controller")',
        "                continue",
        "a controller hanging up is waited for, not a lost connection",
    ),
    Mutation(
        "yumi_version_unchecked",
        "backends/yumi/client.py",
        "if version != [protocol.VERSION]:",
        "if False:",
        "a server of another protocol version is accepted",
    ),
    Mutation(
        "yumi_state_unchecked",
        "backends/yumi/client.py",
        'if state.payload.strip() != "running":',
        "if False:",
        "a stopped controller is accepted",
    ),
    Mutation(
        "yumi_one_port_for_both_arms",
        "backends/yumi/client.py",
        "base_port + arm.port_offset",
        "base_port",
        "both arms talk to one server",
    ),
    Mutation(
        "yumi_default_port",
        "backends/yumi/backend.py",
        "        return address, 5000",
        "        return address, 5001",
        "--robot HOST is not port 5000",
    ),
    Mutation(
        "yumi_port_zero_accepted",
        "backends/yumi/backend.py",
        "not 0 < int(port) < 65536",
        "not 0 <= int(port) < 65536",
        "--robot HOST:0 is accepted",
    ),
    Mutation(
        "yumi_target_mask_threshold",
        "backends/yumi/backend.py",
        "mask = (m > 127) if m is not None",
        "mask = (m > 0) if m is not None",
        "a target mask's grey edges count as the target",
    ),
    Mutation(
        "yumi_target_without_mask_empty",
        "backends/yumi/backend.py",
        "np.ones(bgr.shape[:2], dtype=bool)",
        "np.zeros(bgr.shape[:2], dtype=bool)",
        "a target image without a mask has no target",
    ),
    Mutation(
        "yumi_pose_units",
        "backends/yumi/backend.py",
        "np.asarray(v[:3], dtype=float) / 1000.0",
        "np.asarray(v[:3], dtype=float) / 100.0",
        "the arms' poses read in cm",
    ),
    Mutation(
        "yumi_two_actions_at_once",
        "backends/yumi/backend.py",
        "        if self._worker is not None and self._worker.is_alive():\n            raise",
        "        if False:\n            raise",
        "a second action starts while one runs",
    ),
    Mutation(
        "yumi_wait_timeout",
        "backends/yumi/backend.py",
        'return step.seconds + t["reply"]',
        'return t["reply"]',
        "a wait's timeout does not include its length",
    ),
    Mutation(
        "yumi_tcp_not_tracked",
        "backends/yumi/backend.py",
        "            if isinstance(step, Move) and reply.status == protocol.DONE:\n",
        "            if False:\n",
        "the arm's position is not followed along a plan (wrong timeouts)",
    ),
    Mutation(
        "yumi_always_held",
        "backends/yumi/backend.py",
        "held = reply.numbers()[:1] == (1.0,)",
        "held = True",
        "a grasp that holds nothing is lifted",
    ),
    Mutation(
        "yumi_never_dropped",
        "backends/yumi/backend.py",
        "                    outcome = step.then\n",
        '                    outcome = "nothing"\n',
        "an object lost on the way is nothing, not dropped",
    ),
    Mutation(
        "yumi_empty_grasp_to_drop_bin",
        "backends/yumi/backend.py",
        '                        s for s in steps[i + 1 :] if s.label in ("release", "home")',
        "                        s for s in steps[i + 1 :]",
        "a grasp that holds nothing still visits the drop bin",
    ),
    Mutation(
        "yumi_cancel_ignored",
        "backends/yumi/backend.py",
        "            if self._cancel.is_set():\n",
        "            if False:\n",
        "cancel does not stop the plan",
    ),
    Mutation(
        "yumi_not_paced",
        "backends/yumi/backend.py",
        "    paced = True",
        "    paced = False",
        "a robot run ends at the simulation's tick limit",
    ),
    Mutation(
        "yumi_dry_run_from_nowhere",
        "backends/yumi/backend.py",
        (
            "            self.tcp = {n: np.asarray(a.home, dtype=float) for n, a in self.cell.arms"
            ".items()}"
        ),
        "            self.tcp = {}",
        "a dry run does not check the first move from home",
    ),
    Mutation(
        "yumi_replay_nan_kept",
        "backends/yumi/camera.py",
        "np.nan_to_num(depth, nan=0.0, posinf=0.0)",
        "depth",
        "unseen replay pixels are NaN, not 0",
    ),
    Mutation(
        "yumi_replay_png_first",
        "backends/yumi/camera.py",
        "        if npy.exists():",
        "        if False:",
        "a replay folder's float depth is ignored for its PNG",
    ),
    Mutation(
        "yumi_replay_8bit_depth",
        "backends/yumi/camera.py",
        "if raw is None or raw.dtype != np.uint16:",
        "if raw is None:",
        "an 8-bit depth image is read",
    ),
    Mutation(
        "yumi_replay_size_unchecked",
        "backends/yumi/camera.py",
        "if rgb.shape[:2] != (h, w) or depth.shape != (h, w):",
        "if False:",
        "frames of another size than the intrinsics are read",
    ),
    Mutation(
        "yumi_camera_header_unchecked",
        "backends/yumi/camera.py",
        'if info["rgb_bytes"] != w * h * 3 or info["depth_bytes"] != w * h * 4:',
        "if False:",
        "a frame disagreeing with its header is read",
    ),
    Mutation(
        "yumi_camera_bad_frame_kept",
        "backends/yumi/camera.py",
        "        except (ValueError, KeyError, TypeError) as e:\n            self.close()\n",
        "        except (ValueError, KeyError, TypeError) as e:\n",
        "the camera link is kept after a bad frame",
    ),
    Mutation(
        "yumi_camera_spec_host",
        "backends/yumi/camera.py",
        "if not host or not port.isdigit():",
        "if not port.isdigit():",
        "virtual:PORT without a host is accepted",
    ),
    Mutation(
        "yumi_cell_matrix_shape",
        "backends/yumi/config.py",
        "if T.shape != (4, 4):",
        "if False:",
        "a calibration that is not 4x4 is accepted",
    ),
    Mutation(
        "yumi_cell_matrix_last_row",
        "backends/yumi/config.py",
        "if not np.allclose(T[3], (0, 0, 0, 1)):",
        "if False:",
        "a calibration with a wrong last row is accepted",
    ),
    Mutation(
        "yumi_cell_tool_names",
        "backends/yumi/config.py",
        'if a["tool"] not in TOOLS:',
        "if False:",
        "an unknown tool is accepted",
    ),
    Mutation(
        "yumi_cell_push_arm_known",
        "backends/yumi/config.py",
        "if cell.push_arm not in cell.arms:",
        "if False:",
        "a push arm that is no arm is accepted",
    ),
    Mutation(
        "yumi_cell_push_arm_jaws",
        "backends/yumi/config.py",
        'if cell.arms[cell.push_arm].tool != "parallel_jaw":',
        "if False:",
        "pushing with the suction cup is accepted",
    ),
    Mutation(
        "yumi_cell_floor_stop_default",
        "backends/yumi/config.py",
        'float(s.get("floor_stop", 0.0))',
        'float(s.get("floor_stop", 0.01))',
        "a cell without floor_stop raises low grasps",
    ),
    Mutation(
        "yumi_cell_arm_for",
        "backends/yumi/config.py",
        "            if arm.tool == tool:",
        "            if True:",
        "a tool no arm holds is planned on the first arm",
    ),
    Mutation(
        "yumi_tilted_grasp_raised",
        "backends/yumi/plans.py",
        "and app[2] < -0.7:",
        ":",
        "a tilted grasp below the least height is raised instead of refused",
    ),
    Mutation(
        "yumi_push_without_direction",
        "backends/yumi/plans.py",
        "        if np.linalg.norm(d) < 1e-6:  # no direction: close the jaws along the bin's x\n",
        "        if False:\n",
        "a push without a direction gets an arbitrary wrist angle",
    ),
    Mutation(
        "yumi_rotation_speed_cap",
        "backends/yumi/plans.py",
        'if not 0 < step.rot_speed <= sp["max_orientation"] + 1e-9:',
        "if False:",
        "a rotation faster than the cap is sent",
    ),
    Mutation(
        "yumi_zero_speed",
        "backends/yumi/plans.py",
        'if not 0 < step.speed <= sp["max"] + 1e-9:',
        'if not step.speed <= sp["max"] + 1e-9:',
        "a move at zero speed is sent",
    ),
    Mutation(
        "yumi_wall_margin",
        "backends/yumi/plans.py",
        "        mg = cell.wall_margin\n",
        "        mg = 0.0\n",
        "below the rim the TCP may touch the walls",
    ),
    Mutation(
        "yumi_payload_hash",
        "backends/yumi/protocol.py",
        'payload = " ".join(payload.replace(TERMINATOR, " ").split())',
        'payload = " ".join(payload.split())',
        "a '#' in a reply's payload ends it early",
    ),
    Mutation(
        "yumi_request_not_finite",
        "backends/yumi/protocol.py",
        "if not all(math.isfinite(a) for a in args):",
        "if False:",
        "a request with nan or inf is accepted",
    ),
    Mutation(
        "yumi_virtual_rotation_speed",
        "backends/yumi/virtual.py",
        "or not 0 < a[8] <= MAX_ROT_SPEED:",
        ":",
        "the virtual controller accepts any rotation speed",
    ),
    Mutation(
        "yumi_virtual_unit_quaternion",
        "backends/yumi/virtual.py",
        "if abs(float(np.linalg.norm(q)) - 1.0) > 1e-3:",
        "if False:",
        "the virtual controller accepts a non-unit quaternion",
    ),
    Mutation(
        "yumi_virtual_jaws_only",
        "backends/yumi/virtual.py",
        (
            '            if arm.cfg.tool != "parallel_jaw":\n                return protocol.REFUS'
            'ED, f"the {name} arm has no jaws"\n            w = a[0]'
        ),
        "            w = a[0]",
        "the suction arm accepts jaw commands",
    ),
    Mutation(
        "yumi_virtual_opening",
        "backends/yumi/virtual.py",
        "if not 0.0 <= w <= self.cell.max_opening + 1e-9:",
        "if False:",
        "the virtual jaws open beyond their range",
    ),
    Mutation(
        "yumi_virtual_lose_fault",
        "backends/yumi/virtual.py",
        '        if fault == "lose" and held is not None:',
        "        if False:",
        "the lose fault loses nothing",
    ),
    Mutation(
        "yumi_virtual_calibration",
        "backends/yumi/virtual.py",
        "if not np.allclose(cam_T, self.sim.camera.T_world_camera, atol=1e-6):",
        "if False:",
        "a cell whose camera is elsewhere is simulated anyway",
    ),
    Mutation(
        "yumi_virtual_fault_at_zero",
        "backends/yumi/virtual.py",
        "if kind not in FAULT_KINDS or not n.isdigit() or int(n) < 1:",
        "if kind not in FAULT_KINDS or not n.isdigit():",
        "--fault KIND@0 is accepted",
    ),
    # end yumi
    # issue 19 and 23: the language, the BT.CPP reader and writer, the episode loop
    Mutation(
        "blackboard_keys_leak",
        "bt_search/run/episode.py",
        "    py_trees.blackboard.Blackboard.storage.clear()\n",
        "",
        "a user leaf's own blackboard key outlives its episode (only the standard keys reset)",
    ),
    Mutation(
        "backend_timers_not_subtracted",
        "bt_search/run/episode.py",
        "outside = sum(backend_s.values()) + planning + perception",
        'outside = backend_s["physics"] + backend_s["rendering"] + planning + perception',
        "a robot's motion time counted as the tree's own time",
    ),
    Mutation(
        "backend_timers_not_reported",
        "bt_search/run/episode.py",
        'for key in dict.fromkeys(["physics", "rendering", *timers0, *timers])',
        'for key in ("physics", "rendering")',
        "timing reports only physics and rendering of the backend's timers",
    ),
    Mutation(
        "subtree_set_ignored",
        "bt_search/language/params.py",
        "return CliOverrides(self.below.get(address), (*self.path, address))",
        "return CliOverrides(None, (*self.path, address))",
        "--set SUB.K=V accepted but never reaches the subtree",
    ),
    Mutation(
        "subtree_set_loses_to_file",
        "bt_search/language/loader.py",
        "self.params.apply({**overrides, **self.cli.own})",
        "self.params.apply({**self.cli.own, **overrides})",
        "the including node's params: win over --set SUB.K=V",
    ),
    Mutation(
        "subtree_set_unknown_address_silent",
        "bt_search/language/params.py",
        "            if address in self.addresses:\n                continue",
        "            if True:\n                continue",
        "--set SUB.K=V with no subtree SUB is silently ignored",
    ),
    Mutation(
        "quoted_number_old_hint",
        "bt_search/language/args.py",
        'return f"; quoted, it is a string: write {text} without quotes"',
        'return "; YAML reads it as a string: write a number such as 1.0e-3 without quotes"',
        'a quoted "3" is told to write 1.0e-3 without quotes',
    ),
    Mutation(
        "unknown_leaf_module_not_named",
        "bt_search/language/registry.py",
        "found = find_leaf_source(name, search_dir)",
        "found = None",
        "a leaf of a module the tree forgot to import gets a did-you-mean, not its module",
    ),
    Mutation(
        "xml_unsupported_node_did_you_mean",
        "bt_search/language/btcpp.py",
        "elif tag in UNSUPPORTED_NODES:",
        "elif False:",
        "<SequenceWithMemory> gets did you mean 'Sequence', not why it is not supported",
    ),
    Mutation(
        "xml_remapping_unexplained",
        "bt_search/language/btcpp.py",
        'if key != "name" and _REMAPPING.fullmatch(value.strip()):',
        "if False:",
        "{limit} in XML gets 'must be an integer', not 'blackboard remapping is not supported'",
    ),
    Mutation(
        "xml_script_attributes_ignored",
        "bt_search/language/btcpp.py",
        "if key in SCRIPT_ATTRIBUTES:",
        "if False:",
        "BT.CPP's _skipIf-style scripts are silently ignored",
    ),
    Mutation(
        "plural_pushes",
        "bt_search/leaves/pushing.py",
        "f\"{counted(streak, 'push', 'pushes')} in a row\"",
        'f"{streak} pushes in a row"',
        "'1 pushes in a row'",
    ),
    Mutation(
        "plural_objects",
        "bt_search/leaves/grasping.py",
        'on = counted(n, noun) if n == 1 else f"any of {n} {noun}s"',
        'on = f"any of {n} {noun}s"',
        "'no collision-free grasp on any of 1 objects'",
    ),
    Mutation(
        "xml_description_dashes",
        "bt_search/language/btcpp.py",
        'text = " ".join(tree.description.split()).replace("--", "- -")',
        'text = " ".join(tree.description.split())',
        "a description with '--' makes the exported XML malformed",
    ),
    Mutation(
        "xml_lone_parallel_child",
        "bt_search/language/btcpp.py",
        'if success == 1 and attrs.get("success_count", "-1") != "-1":',
        "if success == 1:",
        '<Parallel success_count="-1"> over one child read as policy one',
    ),
    Mutation(
        "xml_memory_sequence_reactive",
        "bt_search/language/btcpp.py",
        'XmlNode("Sequence", "sequence", (("memory", True),)),',
        'XmlNode("ReactiveSequence", "sequence", (("memory", True),)),',
        "sequence with memory exported (and read back) as BT.CPP's ReactiveSequence",
    ),
    # end language
    # issue 23: perception, planning, learned models, target views, the watch pages
    Mutation(
        "views_crop_loses_last_row",
        "backends/pybullet/views.py",
        "min(vs.max() + margin + 1, H)",
        "min(vs.max() + margin, H)",
        "a target view's crop loses its last row",
    ),
    Mutation(
        "views_without_sensor_noise",
        "backends/pybullet/views.py",
        "rgb, _ = noise.apply(rgb, depth, camera.K, rng)",
        "pass",
        "the target's reference views skip the sensor model's colour noise",
    ),
    Mutation(
        "segment_background_is_a_mask",
        "bt_search/run/perception.py",
        "range(1, len(area))",
        "range(0, len(area))",
        "an image-only segmentation makes a mask of the background (label 0)",
    ),
    Mutation(
        "segment_min_area_strict",
        "bt_search/run/perception.py",
        "if area[k] >= min_area]",
        "if area[k] > min_area]",
        "a segment of exactly min_area pixels is not a mask",
    ),
    Mutation(
        "segment_ids_are_labels",
        "bt_search/run/perception.py",
        "ObjectMask.from_mask(i, labels == k) for i, k in enumerate(kept)",
        "ObjectMask.from_mask(k, labels == k) for i, k in enumerate(kept)",
        "image-only mask ids are the segmenter's labels, not 0..K-1",
    ),
    Mutation(
        "segment_auto_is_classical",
        "bt_search/run/perception.py",
        'return "ground_truth" if obs.ground_truth is not None else "learned"',
        'return "ground_truth" if obs.ground_truth is not None else "classical"',
        "segment method auto uses the classical baseline without ground truth",
    ),
    Mutation(
        "segment_ground_truth_unchecked",
        "bt_search/run/perception.py",
        'if method == "ground_truth" and obs.ground_truth is None:\n'
        '        raise SearchError("segment method',
        'if False:\n        raise SearchError("segment method',
        "segment ground_truth on an image-only look is a traceback, not a one-line error",
    ),
    Mutation(
        "perception_keeps_first_masks",
        "bt_search/run/perception.py",
        "if obs is not self._obs:\n            self._obs, self._masks = obs, {}",
        "if self._obs is None:\n            self._obs, self._masks = obs, {}",
        "the perception service returns the first look's masks for every later look",
    ),
    Mutation(
        "perception_ignores_checkpoint_override",
        "bt_search/run/perception.py",
        "key = (kind, str(self.checkpoints.get(kind) or default_path(kind)))",
        "key = (kind, str(default_path(kind)))",
        "Perception(checkpoints=...) uses the shipped model anyway",
    ),
    Mutation(
        "visible_push_reads_ground_truth",
        "bt_search/run/planning.py",
        'if center != "visible" and obs.ground_truth is not None:',
        "if obs.ground_truth is not None:",
        "center: visible pushes read the ground-truth centre of mass anyway",
    ),
    Mutation(
        "auto_push_visible",
        "bt_search/run/planning.py",
        'if center != "visible" and obs.ground_truth is not None:',
        'if center == "ground_truth":',
        "center: auto pushes through the visible centroid in the simulation",
    ),
    Mutation(
        "grasp_memo_ignores_exclude",
        "bt_search/run/planning.py",
        "key = (object_id, policy, method, exclude)",
        "key = (object_id, policy, method)",
        "a replan with a failed grasp excluded returns the memoised grasp",
    ),
    Mutation(
        "recognizer_view_rules_swapped",
        "primitives/learned/recognizer.py",
        'pair.max(axis=1) if rule == "max" else pair.mean(axis=1)',
        'pair.mean(axis=1) if rule == "max" else pair.max(axis=1)',
        "the max and mean view rules swapped",
    ),
    Mutation(
        "recognizer_default_rule_mean",
        "primitives/learned/recognizer.py",
        'self.combine = combine or self.meta.get("combine") or "max"',
        'self.combine = combine or self.meta.get("combine") or "mean"',
        "a checkpoint naming no view rule gets the mean, not the paper's max",
    ),
    Mutation(
        "recognizer_ignores_logit_bias",
        "primitives/learned/recognizer.py",
        'self.bias = float(self.meta.get("logit_bias", 0.0))',
        "self.bias = 0.0",
        "the checkpoint's logit bias is not applied",
    ),
    Mutation(
        "recognizer_keeps_first_views",
        "primitives/learned/recognizer.py",
        "if key != self._views_key or self._views_embedding is None:",
        "if self._views_embedding is None:",
        "a recognizer scores every later heap against the first heap's views",
    ),
    Mutation(
        "recognizer_bad_rule_traceback",
        "primitives/learned/recognizer.py",
        'except ValueError as e:\n        raise CheckpointError(f"{path}: {e}")',
        'except KeyError as e:\n        raise CheckpointError(f"{path}: {e}")',
        "a checkpoint naming an unknown view rule is a traceback",
    ),
    Mutation(
        "checkpoint_kind_unchecked",
        "primitives/learned/checkpoint.py",
        'if blob.get("kind") != kind:',
        "if False:",
        "a checkpoint of another kind is not refused as such",
    ),
    Mutation(
        "checkpoint_version_unchecked",
        "primitives/learned/checkpoint.py",
        'if blob.get("version") != VERSION:',
        "if False:",
        "a checkpoint of another format version is read",
    ),
    Mutation(
        "checkpoint_format_unchecked",
        "primitives/learned/checkpoint.py",
        'if not isinstance(blob, dict) or blob.get("format") != FORMAT:',
        "if not isinstance(blob, dict):",
        "a dict that is no bt_search checkpoint is read as one",
    ),
    Mutation(
        "checkpoint_misfit_traceback",
        "primitives/learned/checkpoint.py",
        "except (TypeError, RuntimeError) as e:",
        "except TypeError as e:",
        "weights that do not fit the network are a traceback",
    ),
    Mutation(
        "checkpoint_train_mode",
        "primitives/learned/checkpoint.py",
        '    net.eval()\n    return net, blob["meta"]',
        '    return net, blob["meta"]',
        "a loaded network infers in training mode (dropout, batch statistics)",
    ),
    Mutation(
        "gqcnn_exclude_radius_1mm",
        "primitives/learned/gqcnn/policy.py",
        "exclude_radius: float = 0.01,",
        "exclude_radius: float = 0.001,",
        "a failed grasp's neighbourhood shrinks from 1 cm to 1 mm",
    ),
    Mutation(
        "gqcnn_calibration_ignored",
        "primitives/learned/gqcnn/policy.py",
        'cal = self.meta.get("calibration")',
        "cal = None",
        "a GQ-CNN's qualities skip its checkpoint's rollout calibration",
    ),
    Mutation(
        "suction_tilt_60",
        "primitives/learned/gqcnn/sampler.py",
        "MAX_TILT = math.radians(45.0)",
        "MAX_TILT = math.radians(60.0)",
        "suction approaches up to 60 degrees off the camera axis",
    ),
    Mutation(
        "jaw_fingers_unchecked",
        "primitives/learned/gqcnn/collision.py",
        "finger_hit = (finger & (depth_m < tip)).any(axis=(1, 2))",
        "finger_hit = np.zeros(len(c), dtype=bool)",
        "a jaw grasp whose fingers land on a neighbour is planned",
    ),
    Mutation(
        "suction_tool_axis_unchecked",
        "primitives/learned/gqcnn/collision.py",
        "behind = z > d + tolerance",
        "behind = np.zeros(len(z), dtype=bool)",
        "the suction tool may run into a tall neighbour beyond the crop",
    ),
    Mutation(
        "sensor_edge_step_5cm",
        "backends/pybullet/sensor.py",
        "edge_step: float = 0.01",
        "edge_step: float = 0.05",
        "no dropout behind occluding edges lower than 5 cm",
    ),
    Mutation(
        "sensor_sigma_units",
        "backends/pybullet/sensor.py",
        "depth_sigma_z2: float = 0.0015",
        "depth_sigma_z2: float = 0.015",
        "depth noise 10x the documented 1.3 mm at 0.75 m",
    ),
    Mutation(
        "sensor_no_quantisation",
        "backends/pybullet/sensor.py",
        "noisy = np.round(noisy / self.depth_step) * self.depth_step",
        "pass",
        "depths are not quantised to the sensor's 0.1 mm step",
    ),
    Mutation(
        "sensor_random_dropout_2pc",
        "backends/pybullet/sensor.py",
        "random_dropout: float = 0.002",
        "random_dropout: float = 0.02",
        "10x the random dropout",
    ),
    Mutation(
        "sensor_noise_on_no_return",
        "backends/pybullet/sensor.py",
        "noisy[drop | (z <= 0)] = 0.0",
        "noisy[drop] = 0.0",
        "a pixel without a return gets a noisy reading near the camera",
    ),
    Mutation(
        "sensor_grazing_85",
        "backends/pybullet/sensor.py",
        "grazing_angle_deg: float = 75.0",
        "grazing_angle_deg: float = 85.0",
        "steep surfaces drop out only beyond 85 degrees",
    ),
    Mutation(
        "sensor_colour_sigma_6",
        "backends/pybullet/sensor.py",
        "rgb_sigma: float = 3.0",
        "rgb_sigma: float = 6.0",
        "twice the colour noise",
    ),
    Mutation(
        "replay_json_unescaped",
        "bt_search/watch/replay.py",
        '.replace("<", "\\\\u003c")',
        "",
        "a trace string holding </script> breaks out of the replay page's script",
    ),
    Mutation(
        "replay_json_escapes_only_end_tags",
        "bt_search/watch/replay.py",
        '.replace("<", "\\\\u003c")',
        '.replace("</", "<\\\\/")',
        'a trace string holding "<!--<script>" keeps the page\'s own script from running',
    ),
    Mutation(
        "replay_title_unescaped",
        "bt_search/watch/replay.py",
        "title = html.escape(f\"{trace.header['tree']['name']}: {what}\")",
        "title = f\"{trace.header['tree']['name']}: {what}\"",
        "a tree's name is written into the page's title and heading as HTML",
    ),
    Mutation(
        "trace_image_only_unlabelled",
        "bt_search/watch/trace.py",
        'masks = _bb("masks") or ()',
        "masks = ()",
        "an image-only trace's looks carry no labels of the tree's masks",
    ),
    Mutation(
        "watch_text_py_trees_status",
        "bt_search/watch/live.py",
        "return tick_statuses(bt.root, recorder)",
        "return {n.id: (n.status.value, n.feedback_message) for n in bt.root.iterate()}",
        "--watch text shows py_trees' INVALID or a stale status where the pages say not ticked",
    ),
    # end perception
    # issue 19: the simulated bin, heaps, benchmarks/
    Mutation(
        "benchmark_numpy_unpinned",
        "benchmarks/foundation.py",
        "import primitives  # noqa: E402,F401  first: pins the CPU kernels before numpy loads\n",
        "",
        "benchmarks/foundation.py imports numpy before the project: it runs unpinned",
    ),
    Mutation(
        "heap_same_position_unchecked",
        "backends/pybullet/heaps.py",
        "        check_positions_apart(self.models, poses)\n",
        "",
        "a heap with two objects at the same position loads and runs",
    ),
    Mutation(
        "push_moved_threshold_ignored",
        "backends/pybullet/rollouts.py",
        "if displacement > cfg.moved_threshold:",
        "if displacement >= 0.0:",
        "every push that starts reports moved, whether its object moved or not",
    ),
    Mutation(
        "heaps_show_out_dir_as_file",
        "bt_search/cli/heaps.py",
        "out = path / name if as_dir else path",
        "out = path",
        "heaps show --out DIR writes to the directory's own path (a cv2 error)",
    ),
    # end pybullet
]


CANARY = Mutation(
    "canary",
    "bt_search/leaves/conditions.py",
    "ok = episode.n_actions < limit",
    "ok = False",
    "(not scored) a breakage every step-limit test sees: proves the copy is what runs",
)


def copy_repo(dest: Path) -> None:
    """The working tree's tracked and untracked-but-not-ignored files, as they are now."""
    out = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        check=True,
        capture_output=True,
    ).stdout
    for rel in filter(None, out.decode().split("\0")):
        src = ROOT / rel
        if not src.is_file():  # deleted or moved in the working tree
            continue
        (dest / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, dest / rel)
    venv = ROOT / ".venv"
    if venv.is_dir():  # tests that run the venv's console scripts find them beside python
        (dest / ".venv").symlink_to(venv)


def suite_env(copy: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(copy), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


def check_imports(copy: Path, python: str) -> None:
    """Fail unless the copy's packages are the ones imported (not the editable install)."""
    code = (
        "import bt_search, backends, primitives, bt_search.leaves.conditions as c;"
        "print('\\n'.join(m.__file__ for m in (bt_search, backends, primitives, c)))"
    )
    out = subprocess.run(
        [python, "-c", code], cwd=copy, env=suite_env(copy), capture_output=True, text=True
    )
    if out.returncode != 0:
        sys.exit(f"mutation_check: the copy does not import:\n{out.stderr}")
    for f in out.stdout.split():
        if not Path(f).resolve().is_relative_to(copy.resolve()):
            sys.exit(f"mutation_check: {f} is imported from outside the copy {copy}")


def apply(copy: Path, m: Mutation) -> str | None:
    """Apply ``m`` in the copy; the original text, or None (and a message) if it cannot."""
    path = copy / m.file
    if not path.is_file():
        return None
    text = path.read_text()
    if text.count(m.old) != 1:
        return None
    path.write_text(text.replace(m.old, m.new, 1))
    return text


def run_suite(copy: Path, python: str, args: argparse.Namespace) -> tuple[bool, str]:
    cmd = [python, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider"]
    cmd += ["-n", str(args.n)] if args.n else ["-p", "no:xdist"]
    cmd += list(args.tests)
    out = subprocess.run(cmd, cwd=copy, env=suite_env(copy), capture_output=True, text=True)
    lines = [ln for ln in out.stdout.splitlines() if ln.strip()]
    failed = [ln for ln in lines if ln.startswith(("FAILED", "ERROR"))]
    return out.returncode == 0, (failed[0] if failed else (lines[-1] if lines else ""))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-k", default="", help="only mutations whose name contains one of A,B,...")
    ap.add_argument("-n", type=int, default=2, help="pytest-xdist workers (0: none)")
    ap.add_argument("--tests", nargs="*", default=[], help="test paths (default: all)")
    ap.add_argument("--python", default=sys.executable, help="the venv's python")
    ap.add_argument("--list", action="store_true", help="list the mutations and exit")
    args = ap.parse_args()
    chosen = [m for m in MUTATIONS if any(k in m.name for k in args.k.split(","))]
    if args.list:
        for m in chosen:
            print(f"{m.name:36} {m.file}: {m.breaks}")
        return 0
    with tempfile.TemporaryDirectory(prefix="mutation_check_") as tmp:
        copy = Path(tmp)
        copy_repo(copy)
        check_imports(copy, args.python)
        t0 = time.perf_counter()
        ok, why = run_suite(copy, args.python, args)
        if not ok:
            print(f"the unmutated suite fails in the copy ({why}): nothing to measure")
            return 2
        print(f"unmutated suite passes in the copy ({time.perf_counter() - t0:.0f} s)", flush=True)
        original = apply(copy, CANARY)
        if original is None:
            print(f"canary: its text is not in {CANARY.file} exactly once")
            return 2
        ok, _ = run_suite(copy, args.python, args)
        (copy / CANARY.file).write_text(original)
        if ok:
            print("canary: a deliberate breakage of the copy passed: the copy is not what runs")
            return 2
        print("canary caught: the copy's code is what the tests run", flush=True)
        caught, missed, errors = [], [], []
        for m in chosen:
            t1 = time.perf_counter()
            original = apply(copy, m)
            if original is None:
                errors.append(m)
                print(f"ERROR   {m.name}: old text not found exactly once in {m.file}", flush=True)
                continue
            try:
                ok, why = run_suite(copy, args.python, args)
            finally:
                (copy / m.file).write_text(original)
            dt = time.perf_counter() - t1
            (missed if ok else caught).append(m)
            verdict = "MISSED " if ok else "caught "
            print(f"{verdict} {m.name} ({dt:.0f} s): {m.breaks}", flush=True)
            if not ok:
                print(f"          {why}", flush=True)
        total = len(chosen)
        print(f"\nscore: {len(caught)}/{total} caught, {len(missed)} missed, {len(errors)} errors")
        for m in missed:
            print(f"  missed: {m.name}: {m.breaks}")
        for m in errors:
            print(f"  error: {m.name}: old text not found in {m.file}")
    return 0 if len(caught) == total else 1


if __name__ == "__main__":
    sys.exit(main())
