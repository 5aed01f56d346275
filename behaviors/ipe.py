"""``ipe``: ONE iteration of IPE (paper Fig. 4; wrap it in ``retry`` for beta iterations).

Frames (DESIGN.md §3): ``T_base_camera_0`` is the taught camera pose in the taught arm
base, ``bundle.T_base_tcp_sampling @ bundle.T_tcp_camera`` (the hand-eye used at
teaching). The TCP goal of iteration k is ``dT_B @ T_base_camera_0 @ inv(ctx.T_tcp_camera)``
with the hand-eye believed NOW, and after the move ``T_base_camera_k = fk(q_k) @
ctx.T_tcp_camera``. The update is ``dT_B = T_base_camera_k @ dT_C @ inv(T_base_camera_0)``
(eq. 19-20). At k = 1 the estimate is the identity: the paper's starting assumption
that the base parked where it was taught, not a fallback.

One run: initialise plans and starts the arm move (IK nearest the current joints; no
solution -> ``IPE_UNREACHABLE`` with no motion started); update polls the move, then
runs capture + registration in a worker thread so that ticks stay short; the result
updates ``dT_B`` and appends an ``ipe_iterations`` record. SUCCESS when the camera
offset dT_C is within alpha, else ``IPE_NOT_CONVERGED`` (retryable). Other reasons:
``SENSOR_FAULT`` (empty frame, camera fault), ``IPE_REGISTRATION_FAILED`` (registration
did not converge), ``IPE_DEGENERATE`` (a result flagged ``degenerate``), ``TIMEOUT``
(``params.timeout_s`` bounds motion + capture + registration), ``DRIVER_LOST``,
``IPE_REGISTRATION_FAILED`` also for an estimate beyond ``params.max_base_offset`` (a base
offset no parked ground vehicle has: the arm does not move on it),
``EXECUTION_FAULT`` (the move failed).

Search: until an iteration recognises the scene (``dT_B`` still unset), a failed
registration is not the end while ``params.search_yaw_deg`` has views left: the next run
aims the camera at the taught sampling pose turned by the next angle about the arm base's
z axis (a hypothesis of how far the base turned, not an estimate), and the view is recorded
in ``ipe_search``; the failure is the retryable ``IPE_NOT_CONVERGED``. After the last view
it is ``IPE_REGISTRATION_FAILED``. Iterations are numbered over all views.
"""

from __future__ import annotations

import concurrent.futures
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from py_trees.common import Status

from behaviors.context import RobotContext
from behaviors.robot_behaviour import RobotBehaviour
from drivers.interfaces import DriverError, MotionStatus
from mmpa_bt.geometry import rotation_angle_deg, translation_norm, xyzrpy_from_T
from mmpa_bt.ipe import (
    camera_offset_from_registration,
    camera_offset_within,
    implausible_base_offset,
    next_sampling_T_base_tcp,
    search_view_dT_B,
    search_yaw_views,
    update_base_offset,
)
from mmpa_bt.reasons import Reason
from mmpa_bt.task.nodes import IPEParams, NodeKind, NodeType

#: fraction of the joint velocity / acceleration limits for the IPE sampling moves
IPE_SPEED_SCALE = 0.5
#: joint distance (rad, max-abs) below which the arm is already at the goal: no motion
AT_GOAL_RAD = 1e-6
#: the registration's initial guess: the camera was sent where it should see the taught view
INIT_T_TARGET_SOURCE = np.eye(4)


@dataclass
class _Capture:
    """What the worker thread returns: the frame's valid pixel count, the registration and the frame."""

    valid_count: int
    result: Any            # RegistrationResult | None (None for an empty frame)
    wall_s: float
    frame: Any = None      # the RGBDFrame registered (for the run's recorder)


class IPEIteration(RobotBehaviour):
    """One IPE iteration: move to the next sampling pose, capture, register, update dT_B."""

    NODE = NodeType("ipe", NodeKind.LEAF, IPEParams)
    READS = ("ipe_iterations", "ipe_search", "dT_B")
    WRITES = ("ipe_iterations", "ipe_search", "dT_B", "ipe_converged")

    params: IPEParams

    def __init__(self, name: str, ctx: RobotContext, params: IPEParams):
        super().__init__(name, ctx, params)
        self.k = 0
        self.q_goal: np.ndarray | None = None
        self.T_base_camera_0: np.ndarray | None = None
        self.dT_B_prior: np.ndarray | None = None
        self.search_yaw_deg: float | None = None      # the view's turn while the scene is not yet recognised
        self.q_capture: np.ndarray | None = None
        self._executor: concurrent.futures.ThreadPoolExecutor | None = None
        self._future: concurrent.futures.Future | None = None

    # ------------------------------------------------------------------ lifecycle
    def initialise(self) -> None:
        from mmpa_bt.planning import plan_transfer

        self.begin(self.params.timeout_s)
        self._future = None
        ctx = self.ctx
        iterations = list(self.bb.ipe_iterations)
        searched = list(self.bb.ipe_search)
        self.k = len(iterations) + len(searched) + 1
        if self.bb.dT_B is None:
            if iterations:
                raise RuntimeError("ipe: iterations are recorded but dT_B is unset (blackboard corrupted)")
            views = search_yaw_views(self.params.search_yaw_deg)
            if len(searched) >= len(views):
                raise RuntimeError(f"ipe: {len(searched)} search views recorded but only {len(views)} exist "
                                   "(blackboard corrupted)")
            # paper: the base is assumed where it was taught at k = 1; then the search hypotheses
            self.search_yaw_deg = views[len(searched)]
            self.dT_B_prior = search_view_dT_B(self.search_yaw_deg)
        else:
            self.search_yaw_deg = None
            self.dT_B_prior = np.asarray(self.bb.dT_B, dtype=float)
        bundle = ctx.bundle
        self.T_base_camera_0 = np.asarray(bundle.T_base_tcp_sampling, dtype=float) @ np.asarray(bundle.T_tcp_camera, dtype=float)

        if (failure := self.check_arm_alive()) is not None:
            self.pending = failure
            return
        if not ctx.camera.is_alive():
            self.pending = self.fail(Reason.DRIVER_LOST, "camera driver is not alive")
            return
        T_base_tcp_goal = next_sampling_T_base_tcp(self.dT_B_prior, self.T_base_camera_0, ctx.T_tcp_camera)
        try:
            q_now = self.current_joints()
        except DriverError as err:
            self.pending = self.fail_driver(err, "arm", "get_state")
            return
        q_goal = ctx.kinematics.ik_nearest(T_base_tcp_goal, q_now)
        if q_goal is None:
            p = T_base_tcp_goal[:3, 3]
            self.pending = self.fail(
                Reason.IPE_UNREACHABLE,
                f"iteration {self.k}: sampling pose at base ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m has no IK solution")
            return
        self.q_goal = np.asarray(q_goal, dtype=float)
        self.emit("ipe", state="moving", k=self.k)
        if float(np.max(np.abs(self.q_goal - q_now))) <= AT_GOAL_RAD:
            return                                           # already there: capture at once
        plan = plan_transfer(q_now, self.q_goal, ctx.limits, IPE_SPEED_SCALE)
        if not plan.ok:
            self.pending = self.fail(Reason.IPE_UNREACHABLE,
                                     f"iteration {self.k}: no joint move to the sampling pose: {plan.message}")
            return
        try:
            self.start_motion(plan.q, plan.t, "ipe", k=self.k)
        except DriverError as err:
            self.pending = self.fail_driver(err, "arm", "move_joints")

    def update(self) -> Status:
        if self.pending is not None:
            return self.pending
        if self.motion_id is not None:
            polled = self.poll_motion()
            if isinstance(polled, MotionStatus):
                self.feedback_message = f"iteration {self.k}: moving ({polled.progress:.0%})"
                return Status.RUNNING
            if polled == Status.FAILURE:
                return polled
        if self._future is None:
            return self._start_capture()
        if not self._future.done():
            if self.expired():
                self._abandon_worker()
                return self.fail_timeout(f"iteration {self.k} capture + registration")
            self.feedback_message = f"iteration {self.k}: registering"
            return Status.RUNNING
        return self._finish(self._future)

    def terminate(self, new_status: Status) -> None:
        if new_status == Status.INVALID:
            self.stop_motion()
        self._abandon_worker()

    # ------------------------------------------------------------------ steps
    def _start_capture(self) -> Status:
        """The move is done: read the joints, then capture + register in the worker."""
        try:
            self.q_capture = self.current_joints()
        except DriverError as err:
            return self.fail_driver(err, "arm", "get_state")
        if not self.ctx.camera.is_alive():
            return self.fail(Reason.DRIVER_LOST, "camera driver lost before the capture")
        self._executor = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"ipe-{self.k}")
        self._future = self._executor.submit(self._capture_and_register)
        self.emit("ipe", state="registering", k=self.k)
        return Status.RUNNING

    def _capture_and_register(self) -> _Capture:
        """Worker thread: one capture, then registration against the taught reference."""
        t0 = time.perf_counter()
        frame = self.ctx.camera.capture()
        valid = frame.valid_count()
        if valid == 0:
            return _Capture(0, None, time.perf_counter() - t0)
        # The camera was sent where it should see what it saw at teaching: the predicted camera
        # offset is the identity. It is a guess that registration evaluates (and replaces by its
        # global stage when it does not explain the data), not a fallback.
        try:
            target = self.ctx.registration_target()
        except ValueError as exc:                    # a taught reference that cannot be prepared
            from mmpa_bt.registration import RegistrationResult

            return _Capture(valid, RegistrationResult(T_target_source=None, fitness=0.0, inlier_rmse=0.0,
                                                      converged=False, failure=f"taught reference unusable: {exc}",
                                                      seconds=time.perf_counter() - t0), time.perf_counter() - t0, frame)
        result = self.ctx.register(frame, target, config=self.ctx.registration_config, init_T_target_source=INIT_T_TARGET_SOURCE.copy())
        return _Capture(valid, result, time.perf_counter() - t0, frame)

    def _search_on(self, k: int, failure: str | None) -> Status:
        """The scene was not recognised from this view: record it; look from the next search view
        (retryable ``IPE_NOT_CONVERGED``), or fail with ``IPE_REGISTRATION_FAILED`` after the last."""
        views = search_yaw_views(self.params.search_yaw_deg)
        searched = list(self.bb.ipe_search) + [{"k": k, "yaw_deg": self.search_yaw_deg, "failure": failure}]
        self.bb.ipe_search = searched
        where = "the taught view" if self.search_yaw_deg == 0.0 else f"the view turned {self.search_yaw_deg:+g} deg"
        if len(searched) < len(views):
            self.emit("ipe_search", k=k, yaw_deg=self.search_yaw_deg, next_yaw_deg=views[len(searched)])
            return self.fail(Reason.IPE_NOT_CONVERGED,
                             f"iteration {k}: scene not recognised from {where} ({failure}); "
                             f"next: the view turned {views[len(searched)]:+g} deg")
        tried = ", ".join(f"{v:+g}" for v in views)
        return self.fail(Reason.IPE_REGISTRATION_FAILED,
                         f"iteration {k}: registration failed: {failure}"
                         + (f" (scene not recognised from any search view: {tried} deg)" if len(views) > 1 else ""))

    def _search_views_left(self) -> int | None:
        """How many search views remain after this one (None once the scene is recognised)."""
        if self.search_yaw_deg is None:
            return None
        return len(search_yaw_views(self.params.search_yaw_deg)) - len(self.bb.ipe_search) - 1

    def _record(self, capture: _Capture, verdict: str, dT_C: np.ndarray | None = None,
                dT_B: np.ndarray | None = None) -> None:
        """Hand this iteration to the run's recorder (``ctx.recorder``; none: nothing happens). A
        recorder that fails costs the run nothing: an ``ipe_record_failed`` event says so."""
        recorder = self.ctx.recorder
        if recorder is None or capture.frame is None:
            return
        try:
            result = capture.result
            T = getattr(result, "T_target_source", None)
            T_base_tcp = self.ctx.kinematics.fk(self.q_capture)
            p, bound = self.params.alpha, self.params.max_base_offset
            recorder.on_iteration(capture.frame, {
                "k": self.k, "q_capture": np.asarray(self.q_capture, dtype=float).tolist(),
                "T_base_tcp": T_base_tcp, "T_base_camera_k": T_base_tcp @ self.ctx.T_tcp_camera,
                "T_base_camera_0": self.T_base_camera_0, "init_T_target_source": INIT_T_TARGET_SOURCE,
                "T_target_source": None if T is None else np.asarray(T, dtype=float),
                "converged": bool(result.converged), "degenerate": bool(getattr(result, "degenerate", False)),
                "failure": result.failure, "fitness": float(result.fitness),
                "inlier_rmse": float(getattr(result, "inlier_rmse", 0.0)),
                "dT_C": dT_C, "dT_B": dT_B, "verdict": verdict,
                "alpha": {"translation_m": p.translation_m, "rotation_deg": p.rotation_deg},
                "max_base_offset": {"translation_m": bound.translation_m, "tilt_deg": bound.tilt_deg},
                "search_yaw_deg": self.search_yaw_deg, "search_views_left": self._search_views_left()})
        except Exception as exc:        # the record must never cost the run
            self.emit("ipe_record_failed", k=self.k, error=f"{type(exc).__name__}: {exc}")

    def _abandon_worker(self) -> None:
        if self._future is not None:
            self._future.cancel()        # a running registration cannot be interrupted: it is left to finish
            self._future = None
        if self._executor is not None:
            self._executor.shutdown(wait=False, cancel_futures=True)
            self._executor = None

    def _finish(self, future: concurrent.futures.Future) -> Status:
        self._abandon_worker()
        try:
            capture: _Capture = future.result()
        except DriverError as err:
            return self.fail_driver(err, "camera", "capture")
        k = self.k
        if capture.result is None:
            return self.fail(Reason.SENSOR_FAULT, f"iteration {k}: the camera returned an empty frame (no depth)")
        result = capture.result
        register_s = float(getattr(result, "seconds", capture.wall_s))
        if getattr(result, "degenerate", False):      # before `converged`: a degenerate result is not converged
            weak = "; ".join(getattr(result, "weak_directions", []) or [])
            self._record(capture, "degenerate")
            self.emit("ipe_iteration", k=k, converged=False, fitness=float(result.fitness),
                      register_s=register_s, failure=result.failure, degenerate=True)
            return self.fail(Reason.IPE_DEGENERATE,
                             f"iteration {k}: registration is degenerate (the view does not constrain all 6 DoF"
                             + (f": {weak})" if weak else ")"))
        if not result.converged:
            left = self._search_views_left()
            self._record(capture, "search" if left else "registration_failed")
            self.emit("ipe_iteration", k=k, converged=False, fitness=float(result.fitness),
                      register_s=register_s, failure=result.failure)
            if self.search_yaw_deg is not None:
                return self._search_on(k, result.failure)
            return self.fail(Reason.IPE_REGISTRATION_FAILED, f"iteration {k}: registration failed: {result.failure}")
        dT_C = camera_offset_from_registration(np.asarray(result.T_target_source, dtype=float))
        T_base_camera_k = self.ctx.kinematics.fk(self.q_capture) @ self.ctx.T_tcp_camera
        dT_B = update_base_offset(T_base_camera_k, dT_C, self.T_base_camera_0)
        if (implausible := implausible_base_offset(dT_B, self.params.max_base_offset)) is not None:
            self._record(capture, "implausible", dT_C, dT_B)
            self.emit("ipe_iteration", k=k, converged=False, fitness=float(result.fitness),
                      register_s=register_s, failure=implausible)
            return self.fail(Reason.IPE_REGISTRATION_FAILED, f"iteration {k}: {implausible}")
        translation_m = translation_norm(dT_C)
        rotation_deg = rotation_angle_deg(dT_C)
        dT_C_xyzrpy = xyzrpy_from_T(dT_C).tolist()
        p = self.params.alpha
        converged = bool(camera_offset_within(dT_C, p))
        self._record(capture, "converged" if converged else "not_converged", dT_C, dT_B)
        record = {"k": k, "dT_C": dT_C_xyzrpy, "translation_m": translation_m, "rotation_deg": rotation_deg,
                  "fitness": float(result.fitness), "inlier_rmse": float(result.inlier_rmse),
                  "register_s": register_s, "dT_B": dT_B.tolist(), "converged": converged,
                  "alpha": {"translation_m": p.translation_m, "rotation_deg": p.rotation_deg}}
        self.bb.ipe_iterations = list(self.bb.ipe_iterations) + [record]
        self.bb.dT_B = dT_B
        self.bb.ipe_converged = converged
        self.emit("ipe_iteration", k=k, dT_C=dT_C_xyzrpy, translation_m=translation_m, rotation_deg=rotation_deg,
                  alpha={"translation_m": p.translation_m, "rotation_deg": p.rotation_deg},
                  fitness=float(result.fitness), register_s=register_s, converged=converged,
                  dT_B=xyzrpy_from_T(dT_B).tolist())
        if converged:
            self.feedback_message = f"iteration {k}: converged ({translation_m * 1000:.2f} mm, {rotation_deg:.3f} deg)"
            return Status.SUCCESS
        return self.fail(Reason.IPE_NOT_CONVERGED,
                         f"iteration {k}: camera offset {translation_m * 1000:.2f} mm / {rotation_deg:.3f} deg "
                         f"above alpha {p.translation_m * 1000:.2f} mm / {p.rotation_deg:g} deg")
