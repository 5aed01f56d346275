"""``mmpa bench hand-eye``: hand-eye calibration in simulation against the true hand-eye.

For each world variant, pose count N (default 5, 10, 15, 25) and trial (world seeds ``seed``,
``seed + 1``, ...; the views of trial ``s`` start at azimuth ``53 * s`` deg) a fresh simulated robot in configs/sim/handeye.yaml runs
``mmpa_bt.app.calibrate.calibrate_hand_eye`` with N views; each run's ``hand_eye.json`` is kept
under ``OUT/<world>/n<N>-s<seed>/``. Figures: ``truth_error_mm`` / ``truth_error_deg`` (the
calibrated value against the simulator's TRUE hand-eye), the error against the effective
hand-eye of the nominal kinematics (mmpa_bt.calibration.report), the 1-sigma the refinement
claims, the RMS residual, poses used, wall time; medians and maxima over trials.

World variants:

- ``sensor``: the sensor noise on (D435 depth noise, colour noise, exposure and white balance
  per capture) and the arm's repeatability; everything a hand-eye calibration from colour
  images cannot tell apart from the hand-eye itself, off: the error budget (``errors: {profile:
  ideal}``: lens and intrinsics errors, kinematic deviations, base sway, ...), the fixed DH
  deviation (``arm.true_dh_error``: its flange part is a hand-eye offset for the nominal
  kinematics) and the colour-to-depth misalignment (a colour camera frame ~0.1 deg off the
  depth frame the truth is given in).
- ``calibrated``: configs/sim/handeye.yaml as it is (the demo world's robot with its whole
  error budget): what a robot with those errors gets, against the true and the effective value.
- ``calibrated-lens``: the same, with the camera's intrinsics and radial distortion refined
  with the hand-eye (the world's true lens differs from the intrinsics the frames carry).
- ``announced``: ``calibrated`` with the controller announcing its factory calibration
  (``arm.announce_calibration``: the arm's true DH plus a residual of ~0.16 mm mean, as a real
  UR's controller reports its own): the reported TCP poses are the calibrated chain's, so what
  is left of the arm's error is the residual and the gravity deflection (``errors.compliance``).
- ``announced-rigid``: ``announced`` with ``errors.compliance`` off (what the deflection costs).
- ``announced-lens``: ``announced`` with the lens refined with the hand-eye.
- ``announced-flex``: ``announced`` with the lens, the arm's gravity compliance and the base's
  sway refined with the hand-eye (mmpa_bt.calibration.arm_flex; no tool payload assumed).
- ``announced-flex-depth``: ``announced-flex`` with the corners moved into the depth image
  (the colour image's misalignment measured at the board's edge: mmpa_bt.calibration.colour_depth).

Writes ``OUT/results.json`` ({world: {N: {trials: [...], median/max figures}}}) and
``OUT/tables.md``; prints the table.
"""

from __future__ import annotations

import gc
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from mmpa_bt.errors import MmpaError
from mmpa_bt.robot_config import CONFIGS

__all__ = ["HANDEYE_WORLD", "WORLD_VARIANTS", "run_bench", "run_cli", "world_overrides"]

HANDEYE_WORLD: Path = CONFIGS / "sim" / "handeye.yaml"
WORLD_VARIANTS: tuple[str, ...] = ("sensor", "calibrated", "calibrated-lens", "announced", "announced-rigid",
                                   "announced-lens", "announced-flex", "announced-flex-depth")
#: each trial's views start at another azimuth (deg per seed): trials differ in views and in noise
VIEW_AZIMUTH_STEP_DEG = 53.0
_ZERO_DH = {"theta_deg": [0.0] * 6, "d_m": [0.0] * 6, "a_m": [0.0] * 6, "alpha_deg": [0.0] * 6}


def world_overrides(variant: str) -> dict[str, Any]:
    """Top-level world-config overrides of a variant (module doc)."""
    if variant in ("calibrated", "calibrated-lens"):
        return {}
    if variant in ("announced", "announced-rigid", "announced-lens", "announced-flex", "announced-flex-depth"):
        from drivers.sim.config import load_world_config

        base = load_world_config(HANDEYE_WORLD)
        out: dict[str, Any] = {"arm": {**base.arm.model_dump(), "announce_calibration": {"enabled": True}}}
        if variant == "announced-rigid":
            errors = base.errors.model_dump()
            errors["compliance"]["enabled"] = False
            out["errors"] = errors
        return out
    if variant == "sensor":
        from drivers.sim.config import load_world_config

        base = load_world_config(HANDEYE_WORLD)
        arm = {**base.arm.model_dump(), "true_dh_error": dict(_ZERO_DH)}
        camera = base.camera.model_dump()
        camera["noise"]["color"].update({"misalignment_px": [0.0, 0.0], "misalignment_deg": 0.0})
        return {"errors": {"profile": "ideal"}, "arm": arm, "camera": camera}
    raise ValueError(f"unknown world variant {variant!r}; known: {', '.join(WORLD_VARIANTS)}")


def calibrate_once(variant: str, n_poses: int, seed: int, out_dir: Path) -> dict[str, Any]:
    """One calibration in a fresh simulated robot; its figures (and ``hand_eye.json`` in ``out_dir``)."""
    from mmpa_bt.app.calibrate import calibrate_hand_eye
    from mmpa_bt.app.connection import SimOptions, connect_robot
    from mmpa_bt.app.progress import ProgressPrinter
    from mmpa_bt.robot_config import load_robot_config

    gc.collect()            # the previous trial's world and scene, before this one's motions
    cfg = load_robot_config(None)
    t0 = time.perf_counter()
    with connect_robot(cfg, SimOptions(seed=seed, world=HANDEYE_WORLD, extra=world_overrides(variant))) as conn:
        run = calibrate_hand_eye(cfg, conn, out_dir, n_poses=n_poses, printer=ProgressPrinter(quiet=True),
                                 view_options={"azimuth0_deg": VIEW_AZIMUTH_STEP_DEG * seed},
                                 refine_intrinsics=variant.endswith(("-lens", "-flex", "-depth")),
                                 refine_arm_flex="-flex" in variant, align_depth=variant.endswith("-depth"))
    r = run.report
    eff = r["truth"].get("effective", {})
    return {"seed": seed, "n_poses": n_poses, "n_used": r["n_used"], "truth_error_mm": r["truth_error_mm"],
            "truth_error_deg": r["truth_error_deg"], "effective_error_mm": eff.get("error_mm"),
            "effective_error_deg": eff.get("error_deg"), "sigma_mm": r["uncertainty"]["translation_mm"],
            "sigma_deg": r["uncertainty"]["rotation_deg"], "rms_px": r["rms_px"],
            "believed_error_mm": r["truth"]["believed_error_mm"], "believed_error_deg": r["truth"]["believed_error_deg"],
            "warnings": sorted({w["code"] for w in r["warnings"]}), "wall_s": time.perf_counter() - t0,
            "methods_truth": _methods_truth(r)}


def _methods_truth(report: dict[str, Any]) -> dict[str, list[float] | None]:
    """Each OpenCV method's [mm, deg] from the TRUE hand-eye (before the refinement)."""
    from mmpa_bt.calibration.report import transform_difference

    T_true = np.asarray(report["truth"]["T_tcp_camera_true"])
    return {name: (list(transform_difference(T_true, np.asarray(m["T_tcp_camera"]))) if m["ok"] else None)
            for name, m in report["methods"].items()}


_FIGURES = ("truth_error_mm", "truth_error_deg", "effective_error_mm", "effective_error_deg", "sigma_mm", "sigma_deg",
            "rms_px", "n_used", "wall_s")


def _summary(runs: list[dict[str, Any]]) -> dict[str, float]:
    """Medians of every figure and maxima of the errors over the trials that ran (NaN: none ran)."""
    def pick(f: str) -> list[float]:
        return [r[f] for r in runs if r.get(f) is not None]

    out = {f"{f}_median": float(np.median(pick(f))) if pick(f) else float("nan") for f in _FIGURES}
    out.update({f"{f}_max": float(np.max(pick(f))) if pick(f) else float("nan") for f in _FIGURES[:4]})
    return out


def run_bench(out: Path, pose_counts: tuple[int, ...] = (5, 10, 15, 25), trials: int = 5,
              worlds: tuple[str, ...] = ("sensor",), seed: int = 0, log=print) -> dict[str, Any]:
    """Run every (world, N, trial) calibration; write results.json and tables.md (module doc)."""
    for w in worlds:
        world_overrides(w)          # an unknown variant fails before any run
    if not pose_counts or min(pose_counts) < 3:
        raise ValueError(f"pose counts: at least 3 each, got {list(pose_counts)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    results: dict[str, Any] = {"seed": seed, "trials": trials, "pose_counts": list(pose_counts), "worlds": {}}
    for w in worlds:
        per_n: dict[str, Any] = {}
        for n in pose_counts:
            runs = []
            failed = []
            for k in range(trials):
                s = seed + k
                try:
                    r = calibrate_once(w, n, s, out / w / f"n{n}-s{s}")
                except MmpaError as exc:      # a failed calibration or motion is a result, not the bench's end
                    failed.append({"seed": s, "n_poses": n, "error": str(exc)})
                    log(f"{w} N={n} seed {s}: FAILED: {exc}")
                    continue
                runs.append(r)
                log(f"{w} N={n} seed {s}: {r['truth_error_mm']:.3f} mm, {r['truth_error_deg']:.4f} deg "
                    f"({r['n_used']} poses used, {r['wall_s']:.1f} s)")
            per_n[str(n)] = {"trials": runs, "failed": failed, **_summary(runs)}
        results["worlds"][w] = per_n
    results["wall_s"] = time.perf_counter() - t0
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    (out / "tables.md").write_text(tables_md(results))
    return results


def tables_md(results: dict[str, Any]) -> str:
    """One markdown table per world variant: medians (max) over trials per pose count."""
    lines = [f"# Hand-eye calibration in simulation (seeds {results['seed']}..{results['seed'] + results['trials'] - 1})", ""]
    for w, per_n in results["worlds"].items():
        lines += [f"## world `{w}`", "",
                  "| poses | used | truth error mm | truth error deg | vs effective mm | vs effective deg | 1-sigma mm | "
                  "1-sigma deg | RMS px | wall s |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for n, s in per_n.items():
            if not s["trials"]:
                lines.append(f"| {n} | every trial failed | | | | | | | | |")
                continue
            lines.append(f"| {n} | {s['n_used_median']:.0f} | {s['truth_error_mm_median']:.3f} ({s['truth_error_mm_max']:.3f}) | "
                         f"{s['truth_error_deg_median']:.4f} ({s['truth_error_deg_max']:.4f}) | "
                         f"{s['effective_error_mm_median']:.3f} | {s['effective_error_deg_median']:.4f} | "
                         f"{s['sigma_mm_median']:.3f} | {s['sigma_deg_median']:.4f} | {s['rms_px_median']:.3f} | "
                         f"{s['wall_s_median']:.1f} |")
        lines += ["", "Median over trials (max in brackets). Truth: the simulator's TRUE T_tcp_camera; effective: the "
                      "fixed hand-eye that maps the arm's reported TCP poses onto the true camera poses.", ""]
    return "\n".join(lines)


def run_cli(out: Path, pose_counts: tuple[int, ...] = (5, 10, 15, 25), trials: int = 5,
            worlds: tuple[str, ...] = ("sensor",), seed: int = 0) -> int:
    """``mmpa bench hand-eye``: 0 when every calibration ran, 1 when one failed, 2 on bad arguments."""
    from rich.console import Console
    from rich.table import Table

    console = Console(highlight=False)
    try:
        results = run_bench(out, pose_counts, trials, worlds, seed, log=lambda line: console.print(line, markup=False))
    except ValueError as exc:
        console.print(f"[red]error[/red]: {exc}")
        return 2
    for w, per_n in results["worlds"].items():
        t = Table("poses", "used", "truth mm", "truth deg", "vs effective mm", "vs effective deg", "1-sigma mm",
                  "1-sigma deg", "RMS px", title=f"hand-eye, world {w}: median (max) over {results['trials']} trials")
        for n, s in per_n.items():
            if not s["trials"]:
                t.add_row(n, "failed")
                continue
            t.add_row(n, f"{s['n_used_median']:.0f}", f"{s['truth_error_mm_median']:.3f} ({s['truth_error_mm_max']:.3f})",
                      f"{s['truth_error_deg_median']:.4f} ({s['truth_error_deg_max']:.4f})",
                      f"{s['effective_error_mm_median']:.3f}", f"{s['effective_error_deg_median']:.4f}",
                      f"{s['sigma_mm_median']:.3f}", f"{s['sigma_deg_median']:.4f}", f"{s['rms_px_median']:.3f}")
        console.print(t)
    n_failed = sum(len(s["failed"]) for per_n in results["worlds"].values() for s in per_n.values())
    console.print(f"{n_failed} calibration(s) failed; wall time {results['wall_s']:.0f} s; "
                  f"wrote {Path(out) / 'results.json'} and {Path(out) / 'tables.md'}")
    return 1 if n_failed else 0
