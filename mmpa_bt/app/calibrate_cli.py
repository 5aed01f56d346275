"""The ``mmpa calibrate`` commands and ``mmpa bench hand-eye`` (registered on cli.py's apps).

Exit status of ``mmpa calibrate hand-eye``: 0 calibrated (warnings printed), 1 the calibration
failed (no board, too few or degenerate poses, a motion failed; nothing in the robot config
changes), 2 a bad option or configuration.
"""

from __future__ import annotations

from pathlib import Path

import typer

calibrate_app = typer.Typer(no_args_is_help=True, help="Calibrations of a robot: the wrist camera's hand-eye.")

METHODS_HELP = "OpenCV hand-eye methods to compare (repeatable): TSAI, PARK, HORAUD, ANDREFF, DANIILIDIS (default all)"


@calibrate_app.command("hand-eye")
def hand_eye(robot: Path | None = typer.Option(None, "--robot", help="robot config YAML (default: the embedded simulated robot)"),
             out: Path = typer.Option(..., "--out", help="directory for hand_eye.json"),
             poses: int = typer.Option(15, "--poses", min=1, help="views of the board to visit"),
             methods: list[str] | None = typer.Option(None, "--methods", help=METHODS_HELP),
             world: Path | None = typer.Option(None, "--world", help="simulation: world config with a calibration_board "
                                                                     "(default: the robot config's world)"),
             board: str | None = typer.Option(None, "--board", help="real robot: the ChArUco board as "
                                                                    "COLSxROWS,SQUARE_MM,MARKER_MM,DICTIONARY, e.g. "
                                                                    "7x5,35,26,DICT_5X5_100 (simulation: the world's)"),
             speed_scale: float = typer.Option(0.5, "--speed-scale", min=0.01, max=1.0, help="arm speed, fraction of full"),
             update_config: bool = typer.Option(False, "--update-config",
                                                help="write the calibrated T_tcp_camera into the robot config (atomic; "
                                                     "the old file kept as <config>.bak-<time>)"),
             refine_intrinsics: bool = typer.Option(False, "--refine-intrinsics",
                                                    help="refine the camera's focal, principal point and radial "
                                                         "distortion with the hand-eye (reported, not applied)"),
             refine_arm_flex: bool = typer.Option(False, "--refine-arm-flex",
                                                  help="refine the arm's gravity compliance (shoulder, elbow, wrist 1) "
                                                       "and the mobile base's sway with the hand-eye (UR5e masses)"),
             payload_kg: float = typer.Option(0.0, "--payload-kg", min=0.0,
                                              help="with --refine-arm-flex: the tool's mass (camera and bracket), kg"),
             align_depth: bool = typer.Option(False, "--align-depth",
                                              help="measure the colour image's misalignment against depth at the "
                                                   "board's outer edge and calibrate the depth camera (the point "
                                                   "clouds' frame)"),
             board_outline: str | None = typer.Option(None, "--board-outline",
                                                      help="with --align-depth on a real robot: the board's margin "
                                                           "round the chessboard and its thickness, mm, e.g. 10,3"),
             taught: bool = typer.Option(False, "--taught", "--freedrive",
                                         help="teach the views by hand: the arm goes into freedrive, guide the camera "
                                              "to each view of the board and press Enter there ('done' ends); "
                                              "nothing is planned or moved by the command"),
             seed: int | None = typer.Option(None, "--seed", help="simulation: seed of the simulator's draws"),
             quiet: bool = typer.Option(False, "--quiet", "-q", help="print only the outcome")) -> None:
    """Calibrate the wrist camera's hand-eye (T_tcp_camera) against a ChArUco board: the arm visits
    views around it, OpenCV's methods are compared, a joint refinement gives the value and its
    uncertainty; writes OUT/hand_eye.json."""
    from mmpa_bt.app.cli_common import _err, _robot
    from mmpa_bt.app.runner import handle_signals

    cfg = _robot(robot)
    spec = _parse_board(board) if board is not None else None
    if cfg.kind == "real" and spec is None:
        _err("--board: a real robot needs the board, e.g. --board 7x5,35,26,DICT_5X5_100")
        raise typer.Exit(2)
    if update_config and cfg.source is None:
        _err("--update-config: the robot config has no file to update")
        raise typer.Exit(2)
    outline = _parse_outline(board_outline) if board_outline is not None else None
    handle_signals()            # Ctrl-C and SIGTERM: the arm is stopped, nothing is written
    code = run_hand_eye(cfg, out, poses, tuple(m.upper() for m in methods) if methods else None, world, spec,
                        speed_scale, update_config, seed, quiet, _console(), _err, refine_intrinsics=refine_intrinsics,
                        taught=taught, refine_arm_flex=refine_arm_flex, payload_kg=payload_kg, align_depth=align_depth,
                        board_outline=outline)
    raise typer.Exit(code)


def _console():
    from rich.console import Console

    return Console(highlight=False, soft_wrap=True)


def _parse_outline(text: str):
    """``MARGIN_MM,THICKNESS_MM`` -> BoardOutline; exit 2 on a malformed value."""
    from mmpa_bt.app.cli_common import _err
    from mmpa_bt.calibration.colour_depth import BoardOutline

    try:
        margin_mm, thickness_mm = (float(v) for v in text.split(","))
        return BoardOutline(margin_m=margin_mm / 1000.0, thickness_m=thickness_mm / 1000.0)
    except ValueError as exc:
        _err(f"--board-outline {text!r}: expected MARGIN_MM,THICKNESS_MM (e.g. 10,3): {exc}")
        raise typer.Exit(2) from None


def _parse_board(text: str):
    from mmpa_bt.calibration.board import BoardSpec

    try:
        size, square, marker, dictionary = (p.strip() for p in text.split(","))
        cols, rows = (int(v) for v in size.lower().split("x"))
        return BoardSpec(cols, rows, float(square) / 1000.0, float(marker) / 1000.0, dictionary)
    except ValueError as exc:
        raise typer.BadParameter(f"--board {text!r}: expected COLSxROWS,SQUARE_MM,MARKER_MM,DICTIONARY "
                                 f"(e.g. 7x5,35,26,DICT_5X5_100): {exc}") from None


def run_hand_eye(cfg, out: Path, n_poses: int, methods, world: Path | None, board, speed_scale: float,
                 update_config: bool, seed: int | None, quiet: bool, console, err, refine_intrinsics: bool = False,
                 taught: bool = False, ask=input, refine_arm_flex: bool = False, payload_kg: float = 0.0,
                 align_depth: bool = False, board_outline=None) -> int:
    """Connect, calibrate, print the outcome (and update the config); the exit status. ``taught``:
    the views are taught by hand in freedrive, answering ``ask`` at each."""
    from drivers.interfaces import DriverError
    from mmpa_bt.app.calibrate import CalibrateError, calibrate_hand_eye
    from mmpa_bt.app.connection import RobotConnectionError, SimOptions, connect_robot
    from mmpa_bt.app.progress import ProgressPrinter
    from mmpa_bt.app.runner import Terminated
    from mmpa_bt.calibration.checks import HandEyeCalibrationError
    from mmpa_bt.calibration.files import update_robot_config_hand_eye
    from mmpa_bt.calibration.solve import METHODS
    from mmpa_bt.errors import ConfigurationError

    printer = ProgressPrinter(console, quiet=quiet)
    sim = SimOptions(seed=seed, world=world) if cfg.kind == "sim" else None
    try:
        with connect_robot(cfg, sim) as conn:
            run = calibrate_hand_eye(cfg, conn, out, n_poses=n_poses, methods=methods or METHODS, board=board,
                                     speed_scale=speed_scale, printer=printer, refine_intrinsics=refine_intrinsics,
                                     taught=taught, ask=ask, refine_arm_flex=refine_arm_flex, payload_kg=payload_kg,
                                     align_depth=align_depth, board_outline=board_outline)
    except (CalibrateError, HandEyeCalibrationError, DriverError) as exc:
        err(f"hand-eye calibration failed (robot config unchanged): {exc}")
        return 1
    except (KeyboardInterrupt, Terminated):
        err("hand-eye calibration interrupted: the arm was stopped where it was; nothing written")
        return 1
    except RobotConnectionError as exc:
        err(str(exc))
        return 2
    except (ConfigurationError, ValueError) as exc:     # a world file (pydantic names the field), the bus profile
        err(str(exc))
        return 2
    print_hand_eye(run.report, console)
    console.print(f"wrote {run.path}")
    if update_config:
        try:
            backup = update_robot_config_hand_eye(cfg.source, run.report["T_tcp_camera_xyzrpy"], run.report["created"],
                                                  str(run.path))
        except (ConfigurationError, OSError) as exc:
            err(f"robot config not updated: {exc}")
            return 1
        console.print(f"updated T_tcp_camera_xyzrpy in {cfg.source} (old file kept as {backup})")
    return 0


def print_hand_eye(report: dict, console) -> None:
    """The calibration's outcome: value, uncertainty, methods, warnings, truth in simulation."""
    from rich.table import Table

    x = report["T_tcp_camera_xyzrpy"]
    u = report["uncertainty"]
    console.print(f"[bold]T_tcp_camera[/bold] xyz [{x[0] * 1000:.3f}, {x[1] * 1000:.3f}, {x[2] * 1000:.3f}] mm, "
                  f"rpy [{x[3]:.4f}, {x[4]:.4f}, {x[5]:.4f}] deg; 1-sigma {u['translation_mm']:.3f} mm, "
                  f"{u['rotation_deg']:.4f} deg; RMS {report['rms_px']:.3f} px over {report['n_used']} of "
                  f"{report['n_poses']} poses")
    t = Table("method", "from refined (mm)", "from refined (deg)", "RMS (px)", title="OpenCV's methods")
    for name, m in report["methods"].items():
        if m["ok"]:
            t.add_row(name, f"{m['from_refined_mm']:.3f}", f"{m['from_refined_deg']:.4f}", f"{m['rms_px']:.3f}")
        else:
            t.add_row(name, "failed", "", m["error"] or "")
    console.print(t)
    lens = report.get("refined_intrinsics")
    if lens:
        console.print("refined intrinsics (not applied to the frames): " + ", ".join(f"{k} {v:.5g}" for k, v in lens.items()))
    c2d = report.get("colour_to_depth")
    if c2d:
        console.print(f"colour image against depth: shift {c2d['du_px']:+.2f}, {c2d['dv_px']:+.2f} px, rotation "
                      f"{c2d['rotation_deg']:+.3f} deg ({c2d['n_samples']} edge samples, RMS {c2d['rms_px']:.2f} px); "
                      "the corners were moved into the depth image")
    flex = report.get("arm_flex")
    if flex:
        c, sw = flex["compliance_rad_per_nm"], flex["sway_rad_per_nm"]
        console.print("refined arm flex (rad per N m): compliance " + ", ".join(f"{k} {v:.3g}" for k, v in c.items())
                      + "; base sway " + ", ".join(f"{k} {v:.3g}" for k, v in sw.items()))
    b = report["believed"]
    console.print(f"change from the robot config's value: {b['change_mm']:.3f} mm, {b['change_deg']:.4f} deg")
    for w in report["warnings"]:
        console.print(f"[yellow]warning {w['code']}[/yellow]: {w['message']}")
    if "truth_error_mm" in report:
        tr = report["truth"]
        console.print(f"simulation truth: error {report['truth_error_mm']:.3f} mm, {report['truth_error_deg']:.4f} deg "
                      f"(the robot config's value: {tr['believed_error_mm']:.3f} mm, {tr['believed_error_deg']:.4f} deg)")
        eff = tr.get("effective")
        if eff:
            console.print(f"  against the effective hand-eye of the reported kinematics: {eff['error_mm']:.3f} mm, "
                          f"{eff['error_deg']:.4f} deg (it is {eff['from_true_mm']:.3f} mm, {eff['from_true_deg']:.4f} deg "
                          f"from the true one)")


def bench_hand_eye(out: Path = typer.Option(Path("out/bench-hand-eye"), "--out"),
                   poses: list[int] | None = typer.Option(None, "--poses", help="pose counts (repeatable; default 5 10 15 25)"),
                   trials: int = typer.Option(5, "--trials", min=1, help="calibrations per pose count (seeds seed, seed+1, ...)"),
                   world: list[str] | None = typer.Option(None, "--world", help="sensor (default), calibrated, calibrated-lens, "
                                                                          "announced, announced-rigid, announced-lens, "
                                                                          "announced-flex, announced-flex-depth"),
                   seed: int = typer.Option(0, "--seed")) -> None:
    """Hand-eye calibration in simulation: error against the true hand-eye for 5 / 10 / 15 / 25 poses."""
    from mmpa_bt.bench.hand_eye import run_cli

    raise typer.Exit(run_cli(out=out, pose_counts=tuple(poses or (5, 10, 15, 25)), trials=trials,
                             worlds=tuple(world or ("sensor",)), seed=seed))


def add_commands(app: typer.Typer, bench_app: typer.Typer) -> None:
    """Register ``mmpa calibrate ...`` on ``app`` and ``mmpa bench hand-eye`` on ``bench_app``."""
    app.add_typer(calibrate_app, name="calibrate")
    bench_app.command("hand-eye")(bench_hand_eye)
