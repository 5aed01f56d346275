"""``mmpa calibrate hand-eye``: visit poses around a ChArUco board, detect it, solve the hand-eye.

The flow (mmpa_bt.calibration for the math):

1. Where the board is: in simulation the world's ``calibration_board`` as the operator placed
   it, seen through the base's reported pose and the robot config's arm mounting (a guess);
   on a real robot the board as detected from the start pose (place the arm so that the camera
   sees the board, e.g. in freedrive, before running).
2. Views: ``n_poses`` camera poses on a cone of directions over the board, each reachable by
   the arm's IK within its limits and clear of the surface the board lies on, at the pose and
   along the move to it (mmpa_bt.calibration.views). All are planned before the arm moves; no
   motion when fewer than 3 are found. Or, taught (``taught=True``, ``--taught``): the arm is
   put in freedrive and the operator guides the camera by hand to each view and presses Enter
   there (``done`` ends early); nothing is planned or moved by the command.
3. At each: a joint move (mmpa_bt.planning.plan_transfer, speed-scaled, the driver's own
   checks), the reported joints and ``T_base_tcp`` (the controller's calibrated kinematics on a
   real UR, and on the sim arm with ``arm.announce_calibration``; views are planned with the
   model the arm announces, mmpa_bt.app.arm_kinematics), one capture, ChArUco detection and the
   board pose (solvePnP with the frame's intrinsics). A pose where the board is not detected
   is skipped with ``BOARD_NOT_DETECTED``. Planned views: the arm returns to its start joints
   at the end (and is stopped on an error or Ctrl-C); taught: freedrive is switched off.
4. Diversity checks, OpenCV's methods compared, the joint refinement with its uncertainty;
   outlier poses are named and left out of a second refinement (mmpa_bt.calibration.checks).
   Options: the lens (``refine_intrinsics``), the arm's gravity compliance and the base's sway
   (``refine_arm_flex``) refined with it; before it, the colour image's misalignment against
   depth measured at the board's edge and the corners moved into the depth image
   (``align_depth``, mmpa_bt.calibration.colour_depth), so that the value is the depth camera's.
   All three together remove the bias of the full simulated world (``mmpa bench hand-eye
   --world announced-flex-depth``).
5. ``out_dir/hand_eye.json`` (mmpa_bt.calibration.report); with ``update_config`` the robot
   config's ``T_tcp_camera_xyzrpy`` is replaced atomically and the old file kept beside it
   (mmpa_bt.calibration.files).

In simulation every pose also records the TRUE camera pose (``sim/truth``), so the report
has ``truth_error_mm`` / ``truth_error_deg`` against the simulator's true hand-eye.
"""

from __future__ import annotations

import contextlib
import gc
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mmpa_bt.app.connection import RobotConnection
from mmpa_bt.app.progress import ProgressPrinter
from mmpa_bt.calibration.arm_flex import ArmFlexModel
from mmpa_bt.calibration.board import BoardSpec
from mmpa_bt.calibration.checks import (
    MIN_POSES_RECOMMENDED,
    CalibrationWarning,
    HandEyeCalibrationError,
    diversity_warnings,
    rotation_diversity,
)
from mmpa_bt.calibration.colour_depth import (
    BoardOutline,
    ColourDepthMisalignment,
    EdgeSamples,
    board_edge_samples,
    fit_misalignment,
    observation_in_depth,
)
from mmpa_bt.calibration.detect import detect_board
from mmpa_bt.calibration.report import PoseRecord, hand_eye_report
from mmpa_bt.calibration.solve import METHODS, HandEyeSolution, outlier_poses, solve_hand_eye
from mmpa_bt.calibration.views import SurfaceClearance, plan_views
from mmpa_bt.errors import MmpaError
from mmpa_bt.geometry import inv_T
from mmpa_bt.robot_config import RobotConfig

__all__ = ["CalibrateError", "HandEyeRun", "calibrate_hand_eye", "sim_board_guess"]


class CalibrateError(MmpaError, RuntimeError):
    """The calibration could not run: no board in view, no reachable views, a motion failed."""


@dataclass
class HandEyeRun:
    """What a calibration produced: the report (``hand_eye.json``'s content), its path, the solution."""

    report: dict[str, Any]
    path: Path
    solution: HandEyeSolution
    poses: list[PoseRecord]


def sim_board_guess(conn: RobotConnection, cfg: RobotConfig) -> tuple[BoardSpec, np.ndarray]:
    """The simulated world's board (its spec) and where the operator put it, in the arm base as
    the robot believes it (base's reported pose @ the config's mounting). CalibrateError when the
    world has no ``calibration_board``."""
    board_cfg = getattr(conn.world.config, "calibration_board", None) if conn.world is not None else None
    if board_cfg is None:
        raise CalibrateError("the simulated world has no calibration_board: use a world with one "
                             "(e.g. --world configs/sim/handeye.yaml)")
    T_map_base = conn.clients.base.get_pose() @ cfg.T_mobile_base
    return board_cfg.board_spec(), inv_T(T_map_base) @ board_cfg.T_map_board()


def _move_to(conn: RobotConnection, q_goal: np.ndarray, limits, speed_scale: float, what: str) -> None:
    """A planned joint move to ``q_goal`` that waits until it ends; CalibrateError unless it succeeded."""
    from behaviors.async_request import AsyncRequest, RequestOutcome
    from mmpa_bt.planning import plan_transfer

    arm = conn.clients.arm
    plan = plan_transfer(arm.get_state().q, q_goal, limits, speed_scale)
    if not plan.ok:
        raise CalibrateError(f"{what}: cannot plan the move: {plan.message}")
    timeout_s = 30.0 + float(plan.t[-1]) * 2
    motion = AsyncRequest(status=arm.motion_status, cancel=lambda _motion_id: arm.stop())
    motion_id = motion.start(lambda: arm.move_joints(plan.q, plan.t), deadline=time.monotonic() + timeout_s)
    polled = motion.wait(period_s=0.01)
    if polled.outcome is RequestOutcome.SUCCEEDED:
        return
    if polled.outcome is RequestOutcome.ERROR:
        raise CalibrateError(f"{what}: {polled.error}")
    if polled.outcome is RequestOutcome.TIMED_OUT:
        motion.cancel()
        raise CalibrateError(f"{what}: arm motion {motion_id} did not finish within {timeout_s:.0f} s (stopped)")
    st = polled.status
    raise CalibrateError(f"{what}: arm motion {motion_id} ended {st.state.value}: {st.error_code} {st.error_message}")


def _truth_seen(conn: RobotConnection, T_base_tcp_reported: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """In simulation: (TRUE camera pose relative to the reported TCP, the TRUE hand-eye)."""
    truth = conn.truth(include_motions=False)
    if truth is None:
        return None
    T_map_camera = np.asarray(truth["T_map_camera"])
    T_map_base = np.asarray(truth["T_map_base"])
    return inv_T(T_base_tcp_reported) @ inv_T(T_map_base) @ T_map_camera, np.asarray(truth["T_tcp_camera_true"])


def _solve_with_outliers(poses: list[PoseRecord], T_tcp: list[np.ndarray], obs: list, used_idx: list[int], K,
                         methods, warnings: list[CalibrationWarning], printer: ProgressPrinter,
                         refine_intrinsics: bool, flex: ArmFlexModel | None = None) -> HandEyeSolution:
    """Solve; name outlier poses and solve again without them while at least 3 remain."""
    sol = solve_hand_eye(T_tcp, obs, K, methods, refine_intrinsics=refine_intrinsics, flex=flex)
    bad = outlier_poses(sol.pose_rms_px)
    for k in bad:
        p = poses[used_idx[k]]
        p.outlier = True
        warnings.append(CalibrationWarning("OUTLIER_POSE", f"pose {p.index}: RMS residual {sol.pose_rms_px[k]:.2f} px "
                                                           f"(median {np.median(sol.pose_rms_px):.2f} px); left out",
                                           pose=p.index))
    keep = [k for k in range(len(obs)) if k not in bad]
    if bad and len(keep) >= 3:
        printer.line(f"left out {len(bad)} outlier pose(s): {', '.join(str(poses[used_idx[k]].index) for k in bad)}")
        sol2 = solve_hand_eye([T_tcp[k] for k in keep], [obs[k] for k in keep], K, methods,
                              refine_intrinsics=refine_intrinsics, flex=None if flex is None else flex.subset(keep))
        for k in bad:
            poses[used_idx[k]].used = False
        for j, k in enumerate(keep):
            poses[used_idx[k]].rms_px = float(sol2.pose_rms_px[j])
        for k in bad:
            poses[used_idx[k]].rms_px = float(sol.pose_rms_px[k])
        return sol2
    for k in range(len(obs)):
        poses[used_idx[k]].rms_px = float(sol.pose_rms_px[k])
    return sol


@dataclass
class _Views:
    """What the visited poses gave: every pose's record, and the detected ones' observations,
    reported ``T_base_tcp`` and index into ``poses``; the frames' intrinsics; the TRUE hand-eye
    (simulation)."""

    poses: list[PoseRecord]
    obs: list
    T_tcp: list[np.ndarray]
    used_idx: list[int]
    warnings: list[CalibrationWarning]
    K: Any = None
    true_X: np.ndarray | None = None
    outline: BoardOutline | None = None
    edges: list[EdgeSamples] = field(default_factory=list)

    def capture(self, conn: RobotConnection, board: BoardSpec, index: int, label: str, printer: ProgressPrinter) -> bool:
        """At the arm's pose now: its reported joints and ``T_base_tcp``, one frame, the board in it
        (``BOARD_NOT_DETECTED`` and skipped when not seen). True when the board was detected."""
        state = conn.clients.arm.get_state()
        frame = conn.clients.camera.capture()
        self.K = frame.intrinsics
        seen = _truth_seen(conn, state.T_base_tcp)
        rec = PoseRecord(index=index, q=state.q, T_base_tcp=state.T_base_tcp, n_corners=None,
                         T_tcp_camera_seen=None if seen is None else seen[0])
        if seen is not None:
            self.true_X = seen[1]
        o = detect_board(frame.color, frame.intrinsics, board)
        self.poses.append(rec)
        if o is None:
            rec.notes.append("board not detected: skipped")
            self.warnings.append(CalibrationWarning("BOARD_NOT_DETECTED", f"pose {index}: the board was not detected "
                                                                          "(skipped)", pose=index))
            printer.line(f"pose {label}: board not detected, skipped")
            return False
        rec.n_corners, rec.detect_rms_px, rec.used = o.n_corners, o.rms_px, True
        if self.outline is not None:
            self.edges.append(board_edge_samples(frame.depth, o, board, self.outline))
        self.obs.append(o)
        self.T_tcp.append(state.T_base_tcp)
        self.used_idx.append(len(self.poses) - 1)
        printer.line(f"pose {label}: {o.n_corners} corners, board at "
                     f"{np.linalg.norm(o.T_camera_board[:3, 3]) * 1000:.0f} mm, PnP RMS {o.rms_px:.2f} px")
        return True


def _sim_board_outline(conn: RobotConnection) -> BoardOutline:
    """The simulated world's board outline (margin, thickness); CalibrateError on a real robot."""
    board_cfg = getattr(conn.world.config, "calibration_board", None) if conn.world is not None else None
    if board_cfg is None:
        raise CalibrateError("--align-depth: give the board's outline (its margin round the chessboard and its "
                             "thickness, e.g. --board-outline 10,3 in mm)")
    return BoardOutline(margin_m=float(board_cfg.margin_m), thickness_m=float(board_cfg.thickness_m))


def _align_to_depth(views: _Views, K) -> ColourDepthMisalignment | None:
    """Fit the colour-to-depth misalignment over every view's edge samples and move each
    observation into the depth image (in place); None (and ``DEPTH_EDGES_UNUSABLE``) when the
    edges do not determine it, the observations then stay in colour."""
    samples = EdgeSamples.concat(views.edges)
    mis = fit_misalignment(samples, K)
    moved = [] if mis is None else [observation_in_depth(o, mis, K) for o in views.obs]
    if mis is None or any(o is None for o in moved):
        views.warnings.append(CalibrationWarning("DEPTH_EDGES_UNUSABLE", f"{len(samples.d)} samples of the board's "
                                                 "outer edge in depth: too few to measure the colour image's "
                                                 "misalignment against depth; the colour camera was calibrated"))
        return None
    views.obs[:] = moved
    return mis


#: answers at a taught pose's prompt that end the capture (Enter captures)
TAUGHT_DONE_ANSWERS = ("d", "done", "q", "quit")


def _collect_taught(conn: RobotConnection, board: BoardSpec, n_poses: int, views: _Views, printer: ProgressPrinter,
                    ask: Callable[[str], str]) -> None:
    """Freedrive on; at each prompt the operator places the camera by hand and presses Enter (a
    capture) or answers ``done`` (the end); up to ``n_poses`` captures; freedrive off at the end
    and on any error. End of input is an abort (CalibrateError, nothing written)."""
    arm = conn.clients.arm
    if not callable(getattr(arm, "set_freedrive", None)):
        raise CalibrateError("--taught: the arm driver has no set_freedrive(): teach the poses by hand on an arm with "
                             "freedrive, or let the views be planned (without --taught)")
    arm.set_freedrive(True)
    try:
        printer.line(f"freedrive is ON: guide the camera by hand to up to {n_poses} views of the board, tilted about "
                     "different axes (Enter captures, 'done' ends)")
        while len(views.poses) < n_poses:
            k = len(views.poses) + 1
            try:
                answer = ask(f"view {k}/{n_poses} ({len(views.obs)} with the board so far): place the camera, then "
                             "press Enter to capture ('done' to finish): ")
            except EOFError:
                raise CalibrateError("aborted at the prompt (end of input): nothing was written") from None
            if answer.strip().lower() in TAUGHT_DONE_ANSWERS:
                break
            views.capture(conn, board, k, f"{k}/{n_poses}", printer)
    finally:
        arm.set_freedrive(False)
        printer.line("freedrive is OFF")


def _collect_planned(cfg: RobotConfig, conn: RobotConnection, board: BoardSpec, T_base_board_guess: np.ndarray | None,
                     n_poses: int, views: _Views, printer: ProgressPrinter, speed_scale: float,
                     view_options: dict[str, float] | None) -> None:
    """Plan views around the board (module doc, step 2), visit each, capture; back to the start joints."""
    from mmpa_bt.app.arm_kinematics import robot_kinematics
    from mmpa_bt.app.runner import joint_limits_for

    limits = joint_limits_for(cfg)
    arm, camera = conn.clients.arm, conn.clients.camera
    kin = robot_kinematics(arm, cfg.arm_model)     # the controller's calibrated chain when the arm announces one
    X_believed = cfg.T_tcp_camera
    start = arm.get_state()
    if T_base_board_guess is None:
        frame = camera.capture()
        seen = detect_board(frame.color, frame.intrinsics, board)
        if seen is None:
            raise CalibrateError("the board is not in view at the start pose: place the arm (e.g. in freedrive) so "
                                 "that the camera sees the whole board, then run again (or use --taught)")
        T_base_board_guess = start.T_base_tcp @ X_believed @ seen.T_camera_board
    plan = plan_views(kin, T_base_board_guess, board.size_m, n_poses, X_believed, start.q,
                      clearance=SurfaceClearance(T_base_board_guess), **(view_options or {}))
    printer.line(f"hand-eye: {len(plan.q)} of {n_poses} views planned around the board "
                 f"({plan.rejected_reach} candidates out of reach, {plan.rejected_clearance} too close to the surface)")
    if len(plan.q) < 3:
        raise CalibrateError(f"only {len(plan.q)} reachable, clear view(s) of the board: move the base or the board "
                             "closer (nothing was moved)")
    if len(plan.q) < n_poses:
        views.warnings.append(CalibrationWarning("VIEWS_UNREACHABLE", f"{n_poses - len(plan.q)} of {n_poses} views are "
                                                                      "out of reach or too close to the surface"))
    # a full garbage collection now, not in the middle of a motion (it holds the interpreter for a
    # while, and an in-process simulated arm's watchdog kicker with it)
    gc.collect()
    try:
        for i, q in enumerate(plan.q):
            _move_to(conn, q, limits, speed_scale, f"pose {i + 1}/{len(plan.q)}")
            views.capture(conn, board, i + 1, f"{i + 1}/{len(plan.q)}", printer)
    except BaseException:
        # leave the arm where it stopped: a move back could meet what made this one fail
        with contextlib.suppress(Exception):
            arm.stop()
        raise
    _move_to(conn, start.q, limits, speed_scale, "back to the start joints")


def calibrate_hand_eye(cfg: RobotConfig, conn: RobotConnection, out_dir: Path, *, n_poses: int = 15,
                       methods: tuple[str, ...] | list[str] = METHODS, board: BoardSpec | None = None,
                       T_base_board_guess: np.ndarray | None = None, speed_scale: float = 0.5,
                       min_poses: int = MIN_POSES_RECOMMENDED, printer: ProgressPrinter | None = None,
                       created: str | None = None, view_options: dict[str, float] | None = None,
                       refine_intrinsics: bool = False, taught: bool = False,
                       ask: Callable[[str], str] = input, refine_arm_flex: bool = False,
                       payload_kg: float = 0.0, payload_com_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
                       align_depth: bool = False, board_outline: BoardOutline | None = None) -> HandEyeRun:
    """Calibrate the hand-eye of the robot behind ``conn`` (module doc) and write
    ``out_dir/hand_eye.json``. ``board`` / ``T_base_board_guess`` default to the simulated world's
    (``sim_board_guess``); a real robot needs ``board``. ``view_options`` go to
    mmpa_bt.calibration.views.camera_views (distances, tilts, rolls, ``azimuth0_deg``);
    ``refine_intrinsics`` refines the lens with the hand-eye (mmpa_bt.calibration.solve);
    ``refine_arm_flex`` also the arm's gravity compliance and the base's sway
    (mmpa_bt.calibration.arm_flex; a UR5e's masses, the tool's ``payload_kg`` at ``payload_com_m``
    in the flange frame, the config's ``T_mobile_base``), with the arm's announced kinematics.
    ``align_depth``: the colour image's misalignment against depth is measured at the board's
    outer edge (``board_outline``; simulation: the world's board) and the corners are moved into
    the depth image before solving, so that the hand-eye is that of the depth camera, the frame of
    the point clouds (mmpa_bt.calibration.colour_depth; ``DEPTH_EDGES_UNUSABLE`` when it cannot).
    ``taught``: no views are planned and the arm is not moved: in freedrive the operator places
    the camera by hand and answers ``ask`` (Enter: capture here; ``done``: end) at each of up to
    ``n_poses`` views; the same checks follow. Raises CalibrateError (cannot run, a motion failed,
    end of input at a prompt) or HandEyeCalibrationError (the data do not determine a hand-eye)."""
    from mmpa_bt.calibration.files import write_hand_eye_json
    from mmpa_bt.task.bundle import now_iso

    if n_poses < 3:
        raise CalibrateError(f"--poses {n_poses}: a hand-eye needs at least 3 poses (recommended {min_poses} or more)")
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise CalibrateError(f"--methods: unknown {', '.join(unknown) or '(none)'}; known: {', '.join(METHODS)}")
    printer = printer or ProgressPrinter()
    created = created or now_iso()
    if conn.world is not None:
        # the simulated camera builds its scene on first use (seconds on a busy machine): before the
        # first capture, so that it is not a request timeout
        conn.world.scene()
    if board is None:
        board, guess = sim_board_guess(conn, cfg)
        T_base_board_guess = guess if T_base_board_guess is None else T_base_board_guess
    if align_depth and board_outline is None:
        board_outline = _sim_board_outline(conn)
    views = _Views(poses=[], obs=[], T_tcp=[], used_idx=[], warnings=[], outline=board_outline if align_depth else None)
    if taught:
        _collect_taught(conn, board, n_poses, views, printer, ask)
    else:
        _collect_planned(cfg, conn, board, T_base_board_guess, n_poses, views, printer, speed_scale, view_options)
    poses, T_tcp, warnings = views.poses, views.T_tcp, views.warnings
    div = rotation_diversity(T_tcp) if len(T_tcp) >= 2 else None
    if div is None:
        raise HandEyeCalibrationError("NOT_ENOUGH_POSES", f"the board was detected in {len(T_tcp)} of {len(poses)} poses")
    warnings.extend(diversity_warnings(len(T_tcp), div, min_poses=min_poses))
    K = views.K
    misalignment = _align_to_depth(views, K) if align_depth else None
    flex = None
    if refine_arm_flex:
        from mmpa_bt.app.arm_kinematics import robot_kinematics

        kin = robot_kinematics(conn.clients.arm, cfg.arm_model)
        flex = ArmFlexModel(kin, np.stack([poses[i].q for i in views.used_idx]), cfg.T_mobile_base, payload_kg,
                            payload_com_m)
    sol = _solve_with_outliers(poses, T_tcp, views.obs, views.used_idx, K, methods, warnings, printer, refine_intrinsics,
                               flex)
    warnings.extend(sol.warnings)
    report = hand_eye_report(sol, poses, robot_id=cfg.robot_id, board=board.to_dict(), intrinsics=K.to_dict(),
                             believed_T_tcp_camera=cfg.T_tcp_camera, created=created, warnings=warnings,
                             true_T_tcp_camera=views.true_X)
    report["diversity"] = {"max_pairwise_deg": div.max_pairwise_deg, "axis_spread": div.axis_spread}
    report["kind"] = cfg.kind
    report["views"] = "taught" if taught else "planned"
    if sol.lens is not None:
        report["refined_intrinsics"] = dict(zip(("fx", "fy", "cx", "cy", "k1", "k2"), sol.lens))
    if align_depth:
        report["colour_to_depth"] = None if misalignment is None else misalignment.to_dict()
    if sol.flex_gains is not None:
        report["arm_flex"] = {"compliance_rad_per_nm": dict(zip(("shoulder", "elbow", "wrist1"), sol.flex_gains[:3])),
                              "sway_rad_per_nm": dict(zip(("x", "y"), sol.flex_gains[3:])), "payload_kg": payload_kg}
    path = write_hand_eye_json(Path(out_dir), report)
    return HandEyeRun(report=report, path=path, solution=sol, poses=poses)
