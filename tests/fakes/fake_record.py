"""A run directory with ``report.json`` and a flight record ``record/`` in the recorder's layout, made
without a simulator: a ray-cast scene of textured planes seen from the taught camera and from
offset cameras (``mmpa_bt.app.report_record`` documents the layout).

Scene (map frame = taught camera 0's optical frame: x right, y down, z forward, metres): a wall at
z = 1.0 m and a slanted board in front of it, both textured with random-coloured 5 cm squares, so
that any misalignment of a capture shows as a colour difference in the taught view.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from mmpa_bt.geometry import T_from_xyzrpy, inv_T, rotation_angle_deg, translation_norm, xyzrpy_from_T
from mmpa_bt.rgbd import Intrinsics, RGBDFrame
from mmpa_bt.task.bundle import save_bundle

K_SCENE = Intrinsics(fx=200.0, fy=200.0, cx=159.5, cy=119.5, width=320, height=240)
CELL_M = 0.05
#: the planes: (point on it, normal, in-plane axes u, v, half extents (m)) in the map frame
_PLANES = (
    (np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0]), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), (2.0, 2.0)),
    (np.array([-0.05, 0.05, 0.7]), np.array([0.3, 0.0, -1.0]) / np.hypot(0.3, 1.0),
     np.array([1.0, 0, 0.3]) / np.hypot(0.3, 1.0), np.array([0, 1.0, 0]), (0.15, 0.12)),
)


def _texture(points: np.ndarray, u_axis: np.ndarray, v_axis: np.ndarray, salt: int) -> np.ndarray:
    """uint8 colours of the squares the points (N, 3) fall in: a fixed pseudo-random colour per square."""
    iu = np.floor(points @ u_axis / CELL_M).astype(np.int64)
    iv = np.floor(points @ v_axis / CELL_M).astype(np.int64)
    h = (iu * 73856093) ^ (iv * 19349663) ^ (salt * 83492791)
    return np.stack([(h >> s) & 0xFF for s in (0, 8, 16)], axis=-1).astype(np.uint8)


def render(T_map_camera: np.ndarray, K: Intrinsics = K_SCENE) -> RGBDFrame:
    """The RGB-D frame the camera at ``T_map_camera`` sees of the scene (exact ray casting)."""
    v, u = np.mgrid[0:K.height, 0:K.width]
    rays = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u, dtype=float)], axis=-1).reshape(-1, 3)
    R, o = T_map_camera[:3, :3], T_map_camera[:3, 3]
    d = rays @ R.T
    depth = np.full(len(rays), np.inf)
    color = np.zeros((len(rays), 3), dtype=np.uint8)
    for salt, (p0, n, ua, va, (hu, hv)) in enumerate(_PLANES):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((p0 - o) @ n) / (d @ n)
        hit = o + t[:, None] * d
        rel = hit - p0
        ok = (t > 0) & (np.abs(rel @ ua) <= hu) & (np.abs(rel @ va) <= hv) & (t < depth)
        depth[ok] = t[ok]                       # z in the camera frame: rays have z = 1
        color[ok] = _texture(hit[ok], ua, va, salt)
    depth[~np.isfinite(depth)] = 0.0
    return RGBDFrame(color=color.reshape(K.height, K.width, 3), depth=depth.reshape(K.height, K.width).astype(np.float32),
                     intrinsics=K)


def _npz_compressed(frame: RGBDFrame) -> bytes:
    import io

    K = frame.intrinsics
    buf = io.BytesIO()
    np.savez_compressed(buf, color=frame.color, depth=frame.depth,
                        intrinsics=np.array([K.fx, K.fy, K.cx, K.cy, K.width, K.height], dtype=np.float64))
    return buf.getvalue()


#: capture camera k's pose in the taught camera's frame (x y z m, roll pitch yaw deg), and whether
#: registration gave an estimate; k = 1 is a search view that was not recognised
DEFAULT_OFFSETS: tuple[tuple[list[float], bool], ...] = (
    ([0.10, -0.04, 0.05, 2.0, -6.0, 8.0], False),
    ([0.030, -0.015, 0.010, 1.0, 2.0, -3.0], True),
    ([0.004, 0.002, -0.001, 0.2, -0.1, 0.3], True),
    ([0.0004, -0.0002, 0.0001, 0.02, 0.01, -0.03], True),
)


#: the task file of the fake run (its node paths: do_or_recover/t/navigate, ...)
TASK_YAML = """version: 1
task: t
bundle: t.bundle
tree:
  selector:
    name: do_or_recover
    children:
      - sequence:
          name: t
          children:
            - navigate: {}
            - retry: {attempts: 5, child: {ipe: {}}}
            - adapt_path: {}
            - plan_and_execute: {}
      - sequence:
          name: recover
          children:
            - stop_arm: {}
            - fail: {}
"""
#: final statuses of the fake run's nodes (a success: the recovery branch never ran)
NODE_STATUSES = {"do_or_recover": "SUCCESS", "do_or_recover/t": "SUCCESS", "do_or_recover/t/navigate": "SUCCESS",
                 "do_or_recover/t/retry": "SUCCESS", "do_or_recover/t/retry/ipe": "SUCCESS",
                 "do_or_recover/t/adapt_path": "SUCCESS", "do_or_recover/t/plan_and_execute": "SUCCESS",
                 "do_or_recover/recover": "INVALID", "do_or_recover/recover/stop_arm": "INVALID",
                 "do_or_recover/recover/fail": "INVALID"}


def write_fake_run(run_dir: Path, *, offsets=DEFAULT_OFFSETS, with_record: bool = True, task_file: Path | None = None,
                   truth: bool = True, record_statuses: bool = True) -> dict[str, Any]:
    """Write ``run_dir/report.json``, the taught bundle ``run_dir/t.bundle`` and (``with_record``)
    ``run_dir/record/`` (with ``record_statuses`` an ``events.jsonl`` of the final node statuses
    :data:`NODE_STATUSES`, cut short at its end); returns the report. ``T_target_source`` of
    iteration k is the exact ``inv(T_map_cam0) @ T_map_camk``; ``dT_C`` its inverse (4x4, as the
    recorder writes it; report.json's iterations carry it as [x y z roll pitch yaw], m and deg)."""
    from tests.fakes.fake_bundle import make_small_bundle

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    taught = render(np.eye(4))
    bundle = replace(make_small_bundle(task="t"), intrinsics=K_SCENE, reference_frame=taught)
    bundle_dir = save_bundle(bundle, run_dir / "t.bundle")
    alpha = {"translation_m": 0.002, "rotation_deg": 0.5}
    iterations, search, captures = [], [], []
    for k, (offset, estimated) in enumerate(offsets, start=1):
        T = T_from_xyzrpy(offset)                      # T_cam0_camk = T_target_source
        dT_C = inv_T(T)
        converged = translation_norm(dT_C) <= alpha["translation_m"] and rotation_angle_deg(dT_C) <= alpha["rotation_deg"]
        captures.append((k, render(T), T if estimated else None, converged if estimated else False,
                         ("converged" if converged else "not_converged") if estimated else "search",
                         dT_C.tolist() if estimated else None))
        if estimated:
            iterations.append({"k": k, "dT_C": xyzrpy_from_T(dT_C).tolist(), "translation_m": translation_norm(dT_C),
                               "rotation_deg": rotation_angle_deg(dT_C), "fitness": 0.9, "inlier_rmse": 0.001,
                               "register_s": 0.5, "dT_B": np.eye(4).tolist(), "converged": bool(converged),
                               "alpha": alpha})
        else:
            search.append({"k": k, "yaw_deg": 25.0, "failure": "IPE_REGISTRATION_FAILED"})
    converged = bool(iterations and iterations[-1]["converged"])
    report: dict[str, Any] = {
        "task": "t", "task_file": str(task_file or run_dir / "t.yaml"), "robot": "fake",
        "status": "success" if converged else "failure", "reason": None if converged else "IPE_NOT_CONVERGED",
        "reason_message": None if converged else "IPE did not converge", "seconds": 12.5,
        "ipe": {"converged": converged, "iterations": iterations, "search": search,
                "dT_B": np.eye(4).tolist() if iterations else None},
        "motions": [],
    }
    if truth:
        report["truth"] = {"dT_B": np.eye(4).tolist(), "dT_B_xyzrpy": [0.0] * 6, "parking_error_xyzrpy": None,
                           "E_R": 0.001, "E_t": 0.0005, "axis_error": [0.0] * 6,
                           "path_error_mm": {"mean": 0.4, "max": 0.9, "std": 0.2, "samples": 12},
                           "motion_states": {}, "arm_moving_at_end": False}
    (run_dir / "report.json").write_text(json.dumps(report, indent=2))
    if task_file is None:
        (run_dir / "t.yaml").write_text(TASK_YAML)
    if with_record:
        cap_dir = run_dir / "record" / "captures"
        cap_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "record" / "manifest.json").write_text(json.dumps({
            "bundle_dir": str(bundle_dir), "T_tcp_camera": np.eye(4).tolist(),
            "registration_config": {"voxel_m": 0.005}, "software_version": "0.1.0"}))
        for k, frame, T, _ipe_converged, verdict, dT_C in captures:
            (cap_dir / f"ipe-k{k:02d}.npz").write_bytes(_npz_compressed(frame))
            (cap_dir / f"ipe-k{k:02d}.json").write_text(json.dumps({
                "k": k, "init_T_target_source": np.eye(4).tolist(), "T_target_source": None if T is None else T.tolist(),
                "converged": T is not None, "failure": None if T is not None else "IPE_REGISTRATION_FAILED",
                "fitness": 0.9 if T is not None else 0.1, "inlier_rmse": 0.001, "verdict": verdict, "dT_C": dT_C}))
        ran = [p for p, s in NODE_STATUSES.items() if s != "INVALID"]     # as the recorder: changes only
        events = [{"seq": 1, "t": 0.0, "type": "status", "nodes": [{"path": p, "status": "RUNNING"} for p in ran]},
                  {"seq": 2, "t": 1.0, "type": "status",
                   "nodes": [{"path": p, "status": NODE_STATUSES[p]} for p in ran], "root": "SUCCESS"}]
        if record_statuses:
            (run_dir / "record" / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events) + "{cut")
    return report
