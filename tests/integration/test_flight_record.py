"""Every run leaves a flight record (issue 15): `mmpa demo --out D` writes D/record/ and D/run.rrd;
`mmpa replay D` reproduces each registration and verdict, reports what another config changes,
and refuses a record or bundle that changed since the run; `--no-record` writes none."""

from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from mmpa_bt.app.cli import app
from mmpa_bt.app.record import EVENTS, MANIFEST, RECORD_DIR, sha256_path
from mmpa_bt.app.record_rrd import RRD_NAME
from mmpa_bt.app.replay import EXACT, replay_run, verify_record
from mmpa_bt.geometry import xyzrpy_from_T
from mmpa_bt.task.npz_frame import parse_frame_npz
from tests.paths import EXAMPLE_TASK

pytestmark = pytest.mark.slow

cli = CliRunner()
#: the issue's bound on the demo's record (record/ + run.rrd)
MAX_RECORD_BYTES = 20 * 10**6


@pytest.fixture(scope="module")
def demo_dir(demo_run_dir: Path) -> Path:
    """The session's one `mmpa demo --out D` (tests/conftest.py): read, never changed."""
    return demo_run_dir


@pytest.fixture(scope="module")
def report(demo_dir: Path) -> dict:
    return json.loads((demo_dir / "report.json").read_text())


@pytest.fixture(scope="module")
def manifest(demo_dir: Path) -> dict:
    return json.loads((demo_dir / RECORD_DIR / MANIFEST).read_text())


def _events(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / RECORD_DIR / EVENTS).read_text().splitlines()]


def _captures(run_dir: Path) -> dict[int, dict]:
    return {int(p.stem[-2:]): json.loads(p.read_text()) for p in sorted((run_dir / RECORD_DIR / "captures").glob("*.json"))}


def test_every_event_line_parses_and_sequence_numbers_strictly_increase(demo_dir: Path, report: dict) -> None:
    lines = (demo_dir / RECORD_DIR / EVENTS).read_text().splitlines()
    events = [json.loads(line) for line in lines]          # every line is one JSON object
    assert all(isinstance(e, dict) for e in events) and len(events) > 20
    seqs = [e["seq"] for e in events]
    assert seqs == list(range(1, len(events) + 1))
    ts = [e["t"] for e in events]
    assert all(b >= a for a, b in zip(ts, ts[1:])) and ts[0] >= 0
    types = {e["type"] for e in events}
    assert {"status", "motion", "ipe", "ipe_iteration", "capture", "final"} <= types
    assert events[-1]["type"] == "final" and events[-1]["status"] == report["status"] == "success"
    # the root's statuses are on the timeline, ending in SUCCESS
    roots = [e["root"] for e in events if e["type"] == "status"]
    assert roots[0] == "RUNNING" and roots[-1] == "SUCCESS"
    assert [e["k"] for e in events if e["type"] == "ipe_iteration"] == [it["k"] for it in report["ipe"]["iterations"]]


def test_the_manifest_names_the_task_the_bundle_the_config_and_every_file(demo_dir: Path, manifest: dict) -> None:
    from mmpa_bt.registration import RegistrationConfig

    assert manifest["version"] == 1 and manifest["errors"] == []
    assert manifest["robot_id"] == "sim" and manifest["task"] == "demo_valve" and manifest["arm_model"] == "ur5e"
    assert manifest["task_sha256"] == sha256_path(Path(manifest["task_file"]))
    bundle = Path(manifest["bundle_dir"])
    assert bundle == (demo_dir / "demo_valve.bundle").resolve()
    assert {"bundle.yaml", "reference.ply", "path.csv"} <= set(manifest["bundle_files"])
    assert all(sha256_path(bundle / rel) == sha for rel, sha in manifest["bundle_files"].items())
    assert manifest["registration_config"] == RegistrationConfig().model_dump(mode="json")
    assert manifest["kinematics"]["source"] == "nominal" and np.asarray(manifest["T_tcp_camera"]).shape == (4, 4)
    assert manifest["software_version"].startswith("0.") and manifest["started_wall"].endswith("+00:00")
    record = demo_dir / RECORD_DIR
    on_disk = {p.relative_to(record).as_posix() for p in record.rglob("*") if p.is_file() and p.name != MANIFEST}
    assert set(manifest["files"]) == on_disk
    assert all(sha256_path(record / rel) == sha for rel, sha in manifest["files"].items())


def test_each_iteration_left_its_capture_poses_and_verdict(demo_dir: Path, report: dict, manifest: dict) -> None:
    captures = _captures(demo_dir)
    iterations = report["ipe"]["iterations"]
    assert sorted(captures) == [it["k"] for it in iterations] and len(iterations) >= 2
    T_tcp_camera = np.asarray(manifest["T_tcp_camera"])
    for it in iterations:
        c = captures[it["k"]]
        assert c["verdict"] == ("converged" if it["converged"] else "not_converged")
        np.testing.assert_allclose(xyzrpy_from_T(np.asarray(c["dT_C"])), it["dT_C"], atol=1e-12)
        np.testing.assert_allclose(c["dT_B"], it["dT_B"], atol=1e-12)
        np.testing.assert_allclose(c["T_base_camera_k"], np.asarray(c["T_base_tcp"]) @ T_tcp_camera, atol=1e-12)
        assert c["fitness"] == pytest.approx(it["fitness"]) and c["converged"] is True and c["failure"] is None
        npz = demo_dir / RECORD_DIR / "captures" / f"ipe-k{it['k']:02d}.npz"
        with zipfile.ZipFile(npz) as zf:
            assert all(i.compress_type == zipfile.ZIP_DEFLATED for i in zf.infolist())
        frame = parse_frame_npz(npz.read_bytes())
        assert frame.valid_count() > 10_000
    assert captures[max(captures)]["verdict"] == "converged"


def _rrd_points(path: Path) -> dict[str, np.ndarray]:
    """Every Points3D entity of an .rrd, read with rerun's own reader (rerun.chunk.RrdReader)."""
    from rerun.chunk import RrdReader

    out: dict[str, np.ndarray] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        if "Points3D:positions" not in batch.schema.names:
            continue
        column = batch.column("Points3D:positions")
        assert len(column) == 1, f"{chunk.entity_path}: one cloud per entity expected"
        out[chunk.entity_path] = np.asarray(column[0].values.flatten(), dtype=float).reshape(-1, 3)
    return out


def test_the_rrd_holds_the_aligned_capture_of_every_iteration(demo_dir: Path, report: dict) -> None:
    from scipy.spatial import cKDTree

    clouds = _rrd_points(demo_dir / RRD_NAME)
    taught = cKDTree(clouds["/camera0/taught"])
    captures = _captures(demo_dir)
    medians = {}
    for it in report["ipe"]["iterations"]:
        base = f"/camera0/ipe/k{it['k']:02d}"
        before, aligned = clouds[f"{base}/before"], clouds[f"{base}/aligned"]
        assert len(aligned) == len(before) > 5_000
        T = np.asarray(captures[it["k"]]["T_target_source"])
        np.testing.assert_allclose(aligned, before @ T[:3, :3].T + T[:3, 3], atol=2e-5)    # float32 positions
        medians[it["k"]] = (np.median(taught.query(before)[0]), np.median(taught.query(aligned)[0]))
    # measured: k=1 38 mm before, 3.5 mm after; later iterations ~3 mm (the taught cloud's thinned spacing)
    assert all(after < 0.007 for _, after in medians.values()), medians
    first_before, first_after = medians[min(medians)]
    assert first_after < first_before / 3, medians


def test_the_rrd_has_the_tree_statuses_paths_and_estimates(demo_dir: Path, report: dict) -> None:
    from rerun.chunk import RrdReader

    rows = {}
    for chunk in RrdReader(demo_dir / RRD_NAME).stream().to_chunks():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    n = len(report["ipe"]["iterations"])
    assert rows["/ipe/dT_B"] == n and rows["/plots/dT_C/translation_mm"] == n
    assert rows["/tree/status"] == sum(e["type"] == "status" for e in _events(demo_dir))
    assert rows["/paths/taught"] == 1 and rows["/paths/executed"] == 1            # sim truth


def test_the_demo_record_is_under_20_mb(demo_dir: Path) -> None:
    size = sum(p.stat().st_size for p in (demo_dir / RECORD_DIR).rglob("*") if p.is_file())
    size += (demo_dir / RRD_NAME).stat().st_size
    assert size < MAX_RECORD_BYTES, f"{size / 1e6:.1f} MB"


def test_replay_with_the_recorded_config_reproduces_every_estimate_and_verdict(demo_dir: Path, report: dict) -> None:
    outcome = replay_run(demo_dir)
    assert outcome.same_config and outcome.exit_code == 0
    assert [it.k for it in outcome.iterations] == [it["k"] for it in report["ipe"]["iterations"]]
    for it in outcome.iterations:
        assert it.reproduced and not it.verdict_changed
        assert it.max_abs_T is not None and it.max_abs_T <= EXACT
        assert it.max_abs_dT_C is not None and it.max_abs_dT_C <= EXACT


def test_replay_with_a_changed_config_reports_the_changed_verdicts_and_exits_1(demo_dir: Path, tmp_path: Path) -> None:
    cfg = tmp_path / "strict.yaml"
    cfg.write_text("max_error_t_m: 0.0001   # 0.1 mm: no estimate is that certain\n")
    result = cli.invoke(app, ["replay", str(demo_dir), "--config", str(cfg)])
    assert result.exit_code == 1, result.output
    lines = [line for line in result.output.splitlines() if line.startswith("k=")]
    assert len(lines) == len(_captures(demo_dir))
    assert all("VERDICT CHANGED" in line and ("-> registration_failed" in line or "-> search" in line)
               for line in lines), lines
    assert "verdict(s) changed" in result.output and "a changed registration config" in result.output


def test_a_config_that_is_not_a_registration_config_is_exit_2(demo_dir: Path, tmp_path: Path) -> None:
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("max_error_t_m: -1\nno_such_field: 3\n")
    result = cli.invoke(app, ["replay", str(demo_dir), "--config", str(cfg)])
    assert result.exit_code == 2
    assert "max_error_t_m" in result.output and "no_such_field" in result.output


@pytest.fixture()
def record_copy(demo_dir: Path, tmp_path: Path) -> Path:
    """The demo's record and its bundle copied (the manifest pointed at the copied bundle), free to break."""
    run = tmp_path / "run"
    shutil.copytree(demo_dir / RECORD_DIR, run / RECORD_DIR)
    shutil.copytree(demo_dir / "demo_valve.bundle", tmp_path / "bundle")
    path = run / RECORD_DIR / MANIFEST
    manifest = json.loads(path.read_text())
    manifest["bundle_dir"] = str(tmp_path / "bundle")
    path.write_text(json.dumps(manifest))
    verify_record(run)                                     # the untouched copy passes
    return run


def _replay_exit_2(run: Path, *expected: str) -> None:
    result = cli.invoke(app, ["replay", str(run)])
    assert result.exit_code == 2, result.output
    for text in expected:
        assert text in result.output, result.output


def test_a_tampered_capture_is_a_named_error(record_copy: Path) -> None:
    npz = record_copy / RECORD_DIR / "captures" / "ipe-k02.npz"
    data = bytearray(npz.read_bytes())
    data[len(data) // 2] ^= 0x01
    npz.write_bytes(bytes(data))
    _replay_exit_2(record_copy, "ipe-k02.npz", "checksum mismatch")


def test_a_changed_bundle_is_a_named_error(record_copy: Path, tmp_path: Path) -> None:
    csv = tmp_path / "bundle" / "path.csv"
    csv.write_text(csv.read_text().replace("0.", "0.0", 1))
    _replay_exit_2(record_copy, "path.csv", "changed since the run")


def test_an_added_capture_and_an_incomplete_record_are_named_errors(record_copy: Path) -> None:
    extra = record_copy / RECORD_DIR / "captures" / "ipe-k09.json"
    extra.write_text("{}")
    _replay_exit_2(record_copy, "ipe-k09.json", "not in the record's manifest")
    extra.unlink()
    path = record_copy / RECORD_DIR / MANIFEST
    manifest = json.loads(path.read_text())
    manifest["files"] = None
    path.write_text(json.dumps(manifest))
    _replay_exit_2(record_copy, "incomplete")
    shutil.rmtree(record_copy / RECORD_DIR)
    _replay_exit_2(record_copy, "no flight record")


# ---------------------------------------------------------------- short runs: --no-record, a failing run

@pytest.fixture()
def short_task(tmp_path: Path) -> Path:
    """The example bundle with a tree that ends at once: move_named stow, then fail."""
    task = tmp_path / "short.yaml"
    task.write_text(f"version: 1\ntask: short\nbundle: {EXAMPLE_TASK.parent / 'open_valve.bundle'}\n"
                    "tree:\n  sequence:\n    children:\n      - move_named: {pose: stow}\n      - fail: {}\n")
    return task


def test_no_record_writes_no_record(short_task: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    result = cli.invoke(app, ["run", str(short_task), "--out", str(out), "--quiet", "--no-record"])
    assert result.exit_code == 1, result.output            # the fail node
    assert (out / "report.json").is_file()
    assert not (out / RECORD_DIR).exists() and not (out / RRD_NAME).exists()


def test_a_failing_run_without_ipe_still_leaves_a_complete_record(short_task: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    result = cli.invoke(app, ["run", str(short_task), "--out", str(out), "--quiet"])
    assert result.exit_code == 1, result.output
    manifest = json.loads((out / RECORD_DIR / MANIFEST).read_text())
    assert manifest["files"] is not None and set(manifest["files"]) == {EVENTS}
    events = _events(out)
    assert events[-1]["type"] == "final" and events[-1]["reason"] == "EXECUTION_FAULT"
    assert [e["type"] for e in events] == ["fail", "status", "final"]     # the arm was at stow already: no motion
    assert {n["path"]: n["status"] for n in events[1]["nodes"]}["sequence/fail"] == "FAILURE"
    assert (out / RRD_NAME).is_file()
    replay = cli.invoke(app, ["replay", str(out)])
    assert replay.exit_code == 0 and "0 iteration(s)" in replay.output


def test_a_record_that_cannot_be_written_costs_the_run_nothing(short_task: Path, tmp_path: Path, capsys) -> None:
    from mmpa_bt.app.connection import SimOptions
    from mmpa_bt.app.runner import run_task
    from mmpa_bt.robot_config import load_robot_config

    out = tmp_path / "out"
    out.mkdir()
    (out / RECORD_DIR).write_text("a file where the record should go")
    outcome = run_task(short_task, load_robot_config(), out_dir=out, sim_options=SimOptions(seed=0))
    assert outcome.status == "failure" and outcome.reason == "EXECUTION_FAULT"      # what the fail node records
    assert (out / "report.json").is_file() and not (out / RRD_NAME).exists()
    assert "no flight record" in capsys.readouterr().out
