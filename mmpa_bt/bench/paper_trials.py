"""The paper's experiment on the simulator, one site at a time, through the real system.

One :class:`SiteBench` holds ONE robot connection (``connect_robot``: the simulated
drivers served over loopback zenoh), teaches the scripted valve task once with
``teach_scripted``, and then runs trials. A trial:

1. resets the world: the mobile base back to the taught parking pose, the arm to its
   start (stow) joints (``SimWorld.set_base_pose`` / ``reset_arm``);
2. re-seeds the world's random streams for the trial; draws the parking error ``[x, y, z,
   roll, pitch, yaw]`` (m, deg) from the site's preset with a per-trial seeded RNG and makes
   the base park exactly there (``SimWorld.set_parking_error_override``); on a speed bump
   (``parking_error.z_roll_pitch: terrain``) the world draws x, y, yaw and the residual from
   its re-seeded parking stream and sets the base down on the bump;
3. runs the task tree built from a task file (``load_task`` + ``build_tree`` +
   ``tick_until_done``): navigate -> retry(beta){ipe(alpha)} -> adapt_path ->
   plan_and_execute, with the recover branch; the blackboard is re-initialised;
4. collects the ground truth (``runner.truth_section``).

Baselines run on the SAME parked pose (the base is not moved again; the arm is reset
to stow before each):

- ``replay``: ``[adapt_path, plan_and_execute]`` with ``dT_B = I`` preset (no compensation);
- ``planar``: the same tree with ``dT_B`` from a perfect planar marker: the TRUE parking
  error of the mobile base reduced to x, y and yaw (z, roll and pitch unseen), composed
  with the robot config's mount ``T_mobile_base`` (what a floor marker / QR-code method
  can correct);
- ``single_shot``: ``retry(1){ipe(alpha = 1000 m / 360 deg)}`` -> adapt -> execute: the
  first registration from the taught sampling pose is accepted as it is (beta = 1).

A trial that fails (named reason) executes nothing and counts as not successful.
"""

from __future__ import annotations

import contextlib
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

import numpy as np

from mmpa_bt.geometry import T_from_xyzrpy, inv_T, xyzrpy_from_T

#: the bench's task name (taught once per connection)
TASK = "bench_valve"
#: alpha of the single-shot baseline: every first estimate is accepted
SINGLE_SHOT_ALPHA = {"translation_m": 1000.0, "rotation_deg": 360.0}
BASELINES = ("replay", "single_shot", "planar")
#: simulated seconds per wall second in the bench (motions are simulated; nothing waits on them)
BENCH_SPEEDUP = 100.0
TICK_PERIOD_S = 0.005
TRIAL_DEADLINE_S = 600.0

_RECOVER = """\
      - sequence:
          name: recover
          children:
            - stop_arm: {}
            - move_named: {pose: stow}
            - fail: {}
"""


def ipe_task_yaml(alpha_translation_m: float, alpha_rotation_deg: float, beta: int, *,
                  navigate: bool = True, name: str = "ipe") -> str:
    """Task file text: [navigate ->] retry(beta){ipe(alpha)} -> adapt_path -> plan_and_execute."""
    nav = "            - navigate: {timeout_s: 120}\n" if navigate else ""
    return (f"version: 1\ntask: {TASK}\nbundle: {TASK}.bundle\ntree:\n  selector:\n    name: do_or_recover\n"
            f"    children:\n      - sequence:\n          name: {name}\n          children:\n{nav}"
            f"            - retry:\n                attempts: {int(beta)}\n                child:\n"
            f"                  ipe: {{alpha: {{translation_m: {float(alpha_translation_m)!r}, "
            f"rotation_deg: {float(alpha_rotation_deg)!r}}}}}\n"
            f"            - adapt_path: {{}}\n            - plan_and_execute: {{speed_scale: 0.5}}\n" + _RECOVER)


def execute_task_yaml(name: str) -> str:
    """Task file text: adapt_path -> plan_and_execute with whatever dT_B the blackboard holds."""
    return (f"version: 1\ntask: {TASK}\nbundle: {TASK}.bundle\ntree:\n  selector:\n    name: do_or_recover\n"
            f"    children:\n      - sequence:\n          name: {name}\n          children:\n"
            f"            - adapt_path: {{}}\n            - plan_and_execute: {{speed_scale: 0.5}}\n" + _RECOVER)


@dataclass(frozen=True)
class IPEVariant:
    """The IPE settings of a run: alpha (m, deg) and beta (retry attempts)."""

    alpha_translation_m: float
    alpha_rotation_deg: float
    beta: int

    @property
    def key(self) -> str:
        return f"a{self.alpha_translation_m:g}m_{self.alpha_rotation_deg:g}deg_b{self.beta}"


def trial_entropy(seed: int, site: str, trial: int, stream: str) -> list[int]:
    """Seed-sequence entropy of one random stream of one trial (stable across runs)."""
    tag = [ord(c) for c in f"{site}/{stream}"]
    return [int(seed), int(trial), *tag]


def draw_parking_error(parking_cfg, seed: int, site: str, trial: int) -> np.ndarray:
    """The trial's parking error [x, y, z, roll, pitch, yaw] (m, deg) from the world's distribution."""
    rng = np.random.default_rng(np.random.SeedSequence(trial_entropy(seed, site, trial, "parking")))
    return np.asarray(parking_cfg.draw(rng), dtype=float)


def reseed_world(world, entropy: list[int]) -> list[str]:
    """Re-seed every random stream of the simulated world from ``entropy``; returns their names.

    Uses ``world.reseed(seed_sequence)`` when the simulator has one; otherwise replaces
    each ``*_rng`` attribute (``parking_rng``, ``camera_rng``, ...) by a fresh generator.
    """
    ss = np.random.SeedSequence(entropy)
    if hasattr(world, "reseed"):
        world.reseed(ss)
        return ["reseed()"]
    names = sorted(n for n, v in vars(world).items() if n.endswith("_rng") and isinstance(v, np.random.Generator))
    for name, child in zip(names, ss.spawn(len(names))):
        setattr(world, name, np.random.default_rng(child))
    return names


def planar_base_offset(T_map_mobile_goal: np.ndarray, T_map_mobile_true: np.ndarray,
                       T_mobile_base: np.ndarray) -> np.ndarray:
    """``dT_B`` a perfect planar marker gives: the mobile base's true error in x, y and yaw only."""
    e = xyzrpy_from_T(inv_T(T_map_mobile_goal) @ T_map_mobile_true)
    T_map_mobile_believed = T_map_mobile_goal @ T_from_xyzrpy([e[0], e[1], 0.0, 0.0, 0.0, e[5]])
    return inv_T(T_map_mobile_believed @ T_mobile_base) @ (T_map_mobile_goal @ T_mobile_base)


def contact_index(events: list[str]) -> int:
    """The path sample where the tool closes on the valve (the needle-tip analogue); mid-path if none."""
    for i, e in enumerate(events):
        if e == "close":
            return i
    return len(events) // 2


def _iteration_errors(iterations: list[dict], dT_B_true: np.ndarray) -> list[dict]:
    from mmpa_bt.evaluation import estimate_errors

    out = []
    for it in iterations:
        err = estimate_errors(dT_B_true, np.asarray(it["dT_B"], dtype=float))
        out.append({"k": int(it["k"]), "E_R": float(err["E_R"]), "E_t": float(err["E_t"]),
                    "translation_m": float(it["translation_m"]), "rotation_deg": float(it["rotation_deg"]),
                    "fitness": float(it["fitness"]), "converged": bool(it.get("converged", False)),
                    "register_s": float(it["register_s"])})
    return out


class SiteBench:
    """One connection to a simulated world, one taught task, many trials (see module doc)."""

    def __init__(self, site: str, world_path: Path | None, world_overrides: dict[str, Any], *, seed: int,
                 registration_config=None, robot_config=None, workdir: Path | None = None):
        self.site = site
        self.world_path = world_path
        self.world_overrides = dict(world_overrides)
        self.seed = int(seed)
        self.registration_config = registration_config
        self.robot_config = robot_config
        self.workdir = workdir
        self.conn = None
        self.bundle = None
        self.world = None
        self._stack: contextlib.ExitStack | None = None
        self._task_files: dict[str, Path] = {}
        self.teach_seconds = 0.0

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> Self:
        from mmpa_bt.app.connection import SimOptions, connect_robot
        from mmpa_bt.app.progress import ProgressPrinter
        from mmpa_bt.app.teach import teach_scripted
        from mmpa_bt.robot_config import load_robot_config
        from mmpa_bt.task.bundle import load_bundle

        self.cfg = self.robot_config or load_robot_config()
        stack = contextlib.ExitStack()
        self._stack = stack
        try:
            if self.workdir is None:
                self.workdir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix=f"mmpa-bench-{self.site.replace('/', '-')}-")))
            self.workdir.mkdir(parents=True, exist_ok=True)
            sim = SimOptions(seed=self.seed, world=self.world_path, extra=self.world_overrides)
            self.conn = stack.enter_context(connect_robot(self.cfg, sim))
            self.world = self.conn.world
            t0 = time.monotonic()
            result = teach_scripted(TASK, self.workdir, self.cfg, self.conn, printer=ProgressPrinter(quiet=True))
            self.teach_seconds = time.monotonic() - t0
            self.bundle = load_bundle(result.bundle_dir)
            self.T_map_tcp_taught_true = self._taught_motion_truth()
            self.q_stow = np.asarray(self.world.config.arm.initial_q, dtype=float)
        except BaseException:
            stack.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        if self._stack is not None:
            self._stack.close()
            self._stack = None

    def _taught_motion_truth(self) -> np.ndarray | None:
        """TRUE world TCP poses (N, 4, 4) of the demonstrated path at teaching (the red dot the
        needle must find again), from the simulator's motion truth; None when not identifiable."""
        n = len(self.bundle.path)
        motions = (self.conn.truth() or {}).get("motions") or {}
        found = [m for m in motions.values() if m.get("n_waypoints") == n and m.get("state") == "succeeded"]
        if len(found) != 1 or len(found[0]["T_map_tcp"]) != n:
            return None
        return np.asarray(found[0]["T_map_tcp"], dtype=float)

    # ------------------------------------------------------------------ task files
    def _task_file(self, name: str, text: str) -> Path:
        path = self._task_files.get(name)
        if path is None:
            path = self.workdir / f"{name}.yaml"
            path.write_text(text)
            self._task_files[name] = path
        return path

    def _spec(self, path: Path):
        from mmpa_bt.app.tree import NODE_TYPES
        from mmpa_bt.task.taskfile import load_task

        return load_task(path, named_poses=set(self.cfg.named_poses), node_types=NODE_TYPES)

    # ------------------------------------------------------------------ world helpers
    def _reset_arm(self) -> None:
        w = self.world
        w.stop_arm()
        w.reset_arm(self.q_stow)

    def _park_at_start(self) -> None:
        self._reset_arm()
        self.world.set_base_pose(np.asarray(self.bundle.T_map_mobile, dtype=float))

    # ------------------------------------------------------------------ one tree run
    def _run(self, task_file: Path, *, preset_dT_B: np.ndarray | None = None) -> dict[str, Any]:
        """Build the tree of ``task_file``, tick it to the end, return outcome + IPE + truth."""
        from behaviors.blackboard import init_blackboard, make_client
        from behaviors.context import RobotContext
        from mmpa_bt.app.progress import ProgressPrinter
        from mmpa_bt.app.runner import (
            RunOptions,
            _bb_get,
            ipe_section,
            joint_limits_for,
            tick_until_done,
            truth_section,
        )
        from mmpa_bt.app.tree import build_tree
        from mmpa_bt.kinematics import kinematics_for

        spec = self._spec(task_file)
        init_blackboard()
        if preset_dT_B is not None:
            bb = make_client("bench_preset", write=("dT_B", "ipe_converged"))
            bb.dT_B = np.asarray(preset_dT_B, dtype=float)
            bb.ipe_converged = True
        printer = ProgressPrinter(quiet=True)
        arm = self.conn.clients.arm
        ctx = RobotContext(arm=arm, camera=self.conn.clients.camera, base=self.conn.clients.base,
                           kinematics=kinematics_for(self.cfg.arm_model), bundle=self.bundle,
                           T_tcp_camera=self.cfg.T_tcp_camera, named_poses=self.cfg.named_pose_arrays(),
                           limits=joint_limits_for(self.cfg), registration_config=self.registration_config,
                           on_event=printer.event)
        root = build_tree(spec, ctx)
        t0 = time.monotonic()
        status, reason, message = tick_until_done(
            root, printer=printer, stop_arm=arm.stop,
            options=RunOptions(tick_period_s=TICK_PERIOD_S, deadline_s=TRIAL_DEADLINE_S))
        seconds = time.monotonic() - t0
        if reason == "CANCELLED":
            raise KeyboardInterrupt
        ipe = ipe_section()
        motions = list(_bb_get("motions", []) or [])
        path_motion_id = _bb_get("path_motion_id")
        truth = truth_section(self.conn, self.bundle, path_motion_id, _bb_get("dT_B"))
        return {"status": status, "reason": reason, "message": message, "seconds": seconds, "ipe": ipe,
                "truth": truth, "executed_path": path_motion_id is not None,
                "purposes": [m.get("purpose") for m in motions]}

    def _path_record(self, run: dict[str, Any]) -> dict[str, Any]:
        """Outcome, path error and contact-point offset of one run (no path when it failed)."""
        truth = run["truth"]
        rec: dict[str, Any] = {"status": run["status"], "reason": run["reason"], "message": run["message"],
                               "executed_path": bool(run["executed_path"]), "path_error_mm": None,
                               "tip_offset_mm": None}
        pe = truth.get("path_error_mm")
        paths = truth.get("_paths")
        if paths is not None and self.T_map_tcp_taught_true is not None:
            from mmpa_bt.evaluation import path_error_mm

            # against the TRUE taught path: the arm's own (nominal-model) error cancels as on a real robot
            rec["path_error_nominal_mm"] = {k: float(pe[k]) for k in ("mean", "max", "std")}
            paths = (self.T_map_tcp_taught_true, paths[1])
            pe = path_error_mm(*paths)
        if isinstance(pe, dict) and "mean" in pe:
            rec["path_error_mm"] = {k: float(pe[k]) for k in ("mean", "max", "std")}
        elif isinstance(pe, dict):
            rec["path_error_mm"] = None
            rec["path_problem"] = pe.get("error")
        if paths is not None:
            taught, executed = paths
            c = contact_index(self.bundle.path.events)
            offset = (inv_T(taught[c]) @ executed[c])[:3, 3] * 1000.0
            rec["tip_offset_mm"] = offset.tolist()
        return rec

    # ------------------------------------------------------------------ a trial
    def trial(self, trial: int, variant: IPEVariant, *, baselines: bool = True) -> dict[str, Any]:
        """One trial: park with the drawn error, IPE + execute, then the baselines on that pose."""
        from mmpa_bt.evaluation import estimate_errors

        parking_cfg = self.world.config.parking_error
        error = draw_parking_error(parking_cfg, self.seed, self.site, trial)
        self._park_at_start()
        reseed_world(self.world, trial_entropy(self.seed, self.site, trial, "world"))
        terrain = getattr(parking_cfg, "z_roll_pitch", "drawn") == "terrain"
        if terrain:
            # on a speed bump the world draws x, y, yaw and its residual noise itself, from its
            # parking stream (re-seeded for this trial above); height, roll and pitch come from
            # the terrain under the wheels
            self.world.set_parking_error_override(None)
            error = None
        else:
            self.world.set_parking_error_override(error)
        task = self._task_file(f"ipe_{variant.key}", ipe_task_yaml(
            variant.alpha_translation_m, variant.alpha_rotation_deg, variant.beta, name=f"ipe_{variant.key}"))
        run = self._run(task)
        truth = run["truth"]
        dT_B_true = np.asarray(truth["dT_B"], dtype=float)
        parking = estimate_errors(dT_B_true, np.eye(4))
        iterations = _iteration_errors(run["ipe"]["iterations"], dT_B_true)
        ipe: dict[str, Any] = self._path_record(run)
        success = run["status"] == "success"
        search = list(run["ipe"].get("search", []))
        # L counts every view IPE took, the search views that did not recognise the scene too
        ipe.update({"success": success, "L": len(iterations) + len(search), "search": search,
                    "converged": bool(run["ipe"]["converged"]),
                    "E_R": truth.get("E_R"), "E_t": truth.get("E_t"), "axis_error": truth.get("axis_error"),
                    "dT_B_est_xyzrpy": None if run["ipe"]["dT_B"] is None
                    else xyzrpy_from_T(np.asarray(run["ipe"]["dT_B"])).tolist(),
                    "iterations": iterations, "seconds": run["seconds"]})
        record: dict[str, Any] = {
            "trial": trial,
            "parking_error_xyzrpy": list(truth["parking_error_xyzrpy"] if truth.get("parking_error_xyzrpy")
                                         is not None else error.tolist()),
            "parking_error_drawn_xyzrpy": None if error is None else error.tolist(),
            "dT_B_true_xyzrpy": truth["dT_B_xyzrpy"],
            "parking": {"E_R": float(parking["E_R"]), "E_t": float(parking["E_t"])},
            "ipe": ipe,
        }
        if baselines:
            record["baselines"] = self._baselines(trial, truth, dT_B_true)
        self.world.set_parking_error_override(None)
        return record

    def _baselines(self, trial: int, truth: dict[str, Any], dT_B_true: np.ndarray) -> dict[str, Any]:
        T_map_mobile_true = np.asarray(self.conn.truth(include_motions=False)["T_map_mobile"], dtype=float)
        out: dict[str, Any] = {}
        for name in BASELINES:
            self._reset_arm()
            preset = None
            if name == "replay":
                task = self._task_file("replay", execute_task_yaml("replay"))
                preset = np.eye(4)
            elif name == "planar":
                task = self._task_file("planar", execute_task_yaml("planar"))
                preset = planar_base_offset(np.asarray(self.bundle.T_map_mobile, dtype=float), T_map_mobile_true,
                                            self.cfg.T_mobile_base)
            else:
                task = self._task_file("single_shot", ipe_task_yaml(
                    SINGLE_SHOT_ALPHA["translation_m"], SINGLE_SHOT_ALPHA["rotation_deg"], 1,
                    navigate=False, name="single_shot"))
                reseed_world(self.world, trial_entropy(self.seed, self.site, trial, "world/single_shot"))
            run = self._run(task, preset_dT_B=preset)
            rec = self._path_record(run)
            rec["success"] = run["status"] == "success"
            est = preset if preset is not None else run["ipe"]["dT_B"]
            if est is not None:
                from mmpa_bt.evaluation import estimate_errors

                err = estimate_errors(dT_B_true, np.asarray(est, dtype=float))
                rec.update({"E_R": float(err["E_R"]), "E_t": float(err["E_t"])})
            out[name] = rec
        return out


@contextlib.contextmanager
def site_bench(site: str, world_path: Path | None, world_overrides: dict[str, Any], *, seed: int,
               registration_config=None) -> Iterator[SiteBench]:
    """``with site_bench(...) as bench:`` connect, teach, yield; everything closed on exit."""
    with SiteBench(site, world_path, world_overrides, seed=seed, registration_config=registration_config) as bench:
        yield bench
