"""report.html: self-contained, every section, and overlays that show registration at work.

The runs are written by ``tests.fakes.fake_record`` (a ray-cast scene, exact ``T_target_source``),
in the recorder's layout (``mmpa_bt.app.report_record``).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from mmpa_bt.app import report_figures as fig
from mmpa_bt.app.report_html import REPORT_HTML_NAME, render_report_html, write_report_html, write_report_html_or_warn
from mmpa_bt.app.report_record import read_record
from tests.fakes.fake_record import NODE_STATUSES, render, write_fake_run
from tests.fakes.report_page import ReportPage


def _paths() -> tuple[np.ndarray, np.ndarray]:
    taught = np.stack([np.eye(4)] * 12)
    taught[:, 0, 3] = np.linspace(0.0, 0.1, 12)
    executed = taught.copy()
    executed[:, 1, 3] += 0.0005
    return taught, executed


@pytest.fixture(scope="module")
def fake_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict, str]:
    run = tmp_path_factory.mktemp("run")
    report = write_fake_run(run)
    halted = {p: "INVALID" for p in NODE_STATUSES}          # what a halted tree reports: the record's events win
    path = write_report_html(run, tool_paths=_paths(), node_statuses=halted)
    return run, report, path.read_text()


def test_the_page_is_self_contained(fake_run) -> None:
    run, _, text = fake_run
    assert (run / REPORT_HTML_NAME).is_file() and oct((run / REPORT_HTML_NAME).stat().st_mode & 0o044) == "0o44"
    page = ReportPage(text)
    assert not re.search(r"https?://|<script|<link|@import|url\(", text, re.IGNORECASE)
    assert page.images and all(i["src"].startswith(("data:image/png;base64,", "data:image/jpeg;base64,"))
                               for i in page.images)
    assert "style" in page.tags


def test_summary_tree_plots_and_every_iteration_are_on_the_page(fake_run) -> None:
    _, report, text = fake_run
    page = ReportPage(text)
    assert report["status"] == "success" and ">success</span></h1>" in text
    assert "E_t 0.500 mm" in text and "mean 0.400 mm, max 0.900 mm over 12 samples" in text
    assert page.tree == NODE_STATUSES                              # every node of the task file, its final status
    assert {i["data-kind"] for i in page.images if "data-k" not in i} == {"convergence", "taught", "tool-paths"}
    assert page.kinds(1) == {"capture", "overlay-before"}          # the search view: no estimate to overlay after
    assert re.search(r'data-kind="overlay-after" data-k="1">no estimate', text)
    for it in report["ipe"]["iterations"]:
        assert page.kinds(it["k"]) == {"capture", "overlay-before", "overlay-after"}
        assert f'id="k{it["k"]}"' in text
    assert "verdict search (IPE_REGISTRATION_FAILED)" in text and "verdict not_converged" in text
    assert "verdict converged" in text and "fitness 0.900, inlier RMSE 1.00 mm, registration 0.50 s" in text
    assert "registration's best guess, refused" not in text


def test_inside_the_overlap_registration_lowers_the_median_colour_difference(fake_run) -> None:
    """Measured on the page's own images: overlap = overlay pixels that are not the dimmed taught image."""
    _, report, text = fake_run
    page = ReportPage(text)
    taught = page.image("taught")
    seen = {}
    for it in report["ipe"]["iterations"]:
        before, n_before = fig.overlap_colour_difference(page.image("overlay-before", it["k"]), taught)
        after, n_after = fig.overlap_colour_difference(page.image("overlay-after", it["k"]), taught)
        seen[it["k"]] = (before, after)
        assert n_before > 0.3 * taught.shape[0] * taught.shape[1] and n_after > 0.3 * taught.shape[0] * taught.shape[1]
        assert after <= before, seen
        if it["translation_m"] > 0.01:       # an offset beyond a fifth of the 5 cm squares shows in the median
            assert after < before, seen
    # measured: after 0.0 (exact T: the same squares); before 41 at k=2 (3 cm, 3 deg), 0.0 at k=3, 4 (< 5 mm: most
    # pixels stay inside their square, so the median cannot tell; the mean would)
    assert all(after < 2.0 for _, after in seen.values()), seen
    assert seen[2][0] > 20.0, seen


def test_overlap_difference_is_computed_from_its_own_pixels() -> None:
    taught = np.full((4, 5, 3), 200, np.uint8)
    dim = (taught.astype(np.float32) * fig.DIM).astype(np.uint8)
    assert fig.overlap_colour_difference(dim, taught) == (pytest.approx(float("nan"), nan_ok=True), 0)
    o = dim.copy()
    o[0, :2] = 190
    o[1, 0] = 100
    assert fig.overlap_colour_difference(o, taught) == (10.0, 3)


def test_compressed_captures_parse_with_the_frame_reader(tmp_path: Path) -> None:
    write_fake_run(tmp_path, truth=False)
    record = read_record(tmp_path)
    assert record is not None and [c.k for c in record.captures] == [1, 2, 3, 4]
    assert all(c.error is None and c.frame is not None for c in record.captures)
    assert record.captures[0].T_target_source is None and record.captures[1].T_target_source.shape == (4, 4)
    from mmpa_bt.geometry import T_from_xyzrpy

    expected = render(T_from_xyzrpy([0.030, -0.015, 0.010, 1.0, 2.0, -3.0]))
    np.testing.assert_array_equal(record.captures[1].frame.depth, expected.depth)
    np.testing.assert_array_equal(record.captures[1].frame.color, expected.color)


def test_a_refused_estimate_is_drawn_and_labelled_refused(tmp_path: Path) -> None:
    write_fake_run(tmp_path)
    meta = tmp_path / "record" / "captures" / "ipe-k01.json"
    meta.write_text(json.dumps({**json.loads(meta.read_text()), "T_target_source": np.eye(4).tolist()}))
    (after,) = [i for i in ReportPage(render_report_html(tmp_path)).images
                if i.get("data-k") == "1" and i["data-kind"] == "overlay-after"]
    assert after["alt"] == "registration's best guess, refused (search) k=1"


def test_without_status_events_the_runners_statuses_are_drawn(tmp_path: Path) -> None:
    write_fake_run(tmp_path, record_statuses=False)
    given = {**NODE_STATUSES, "do_or_recover/t/navigate": "FAILURE"}
    assert ReportPage(render_report_html(tmp_path, node_statuses=given)).tree == given


def test_a_run_without_a_record_or_truth_still_gets_its_page(tmp_path: Path) -> None:
    write_fake_run(tmp_path, with_record=False, truth=False)
    text = render_report_html(tmp_path, node_statuses=None)
    page = ReportPage(text)
    assert "kept no flight record" in text and "no final statuses were recorded" in text
    assert {i["data-kind"] for i in page.images} == {"convergence"}
    assert "Tool paths" not in text                                 # not a simulated run
    assert set(page.tree.values()) == {""}                          # the tree is drawn, statuses unknown


def test_a_broken_capture_is_named_and_the_others_are_shown(tmp_path: Path) -> None:
    write_fake_run(tmp_path)
    (tmp_path / "record" / "captures" / "ipe-k03.npz").write_bytes(b"PK\x03\x04 not a zip")
    (tmp_path / "record" / "captures" / "ipe-k04.json").write_text("[1, 2]")
    text = render_report_html(tmp_path)
    page = ReportPage(text)
    assert "ipe-k03.npz: not a readable .npz archive" in text and "ipe-k04.json: not a JSON object" in text
    assert page.kinds(3) == set() and page.kinds(2) == {"capture", "overlay-before", "overlay-after"}
    assert "Tool paths (simulation)</h2><p class=\"note\">no executed path" in text


def test_the_bundle_dir_may_be_relative_to_the_run_and_a_missing_bundle_is_reported(tmp_path: Path) -> None:
    write_fake_run(tmp_path)
    manifest = tmp_path / "record" / "manifest.json"
    m = json.loads(manifest.read_text())
    manifest.write_text(json.dumps({**m, "bundle_dir": "t.bundle"}))
    assert ReportPage(render_report_html(tmp_path)).kinds(2) == {"capture", "overlay-before", "overlay-after"}
    manifest.write_text(json.dumps({**m, "bundle_dir": "gone.bundle"}))
    text = render_report_html(tmp_path)
    assert "taught view unavailable" in text and ReportPage(text).kinds(2) == set()
    manifest.write_text("[]")
    assert "record unreadable" in render_report_html(tmp_path)


def test_a_failure_to_render_is_a_warning_never_an_exception(tmp_path: Path) -> None:
    warnings: list[str] = []
    assert write_report_html_or_warn(tmp_path, warnings.append) is None           # no report.json
    assert len(warnings) == 1 and "could not write report.html" in warnings[0] and "report.json" in warnings[0]
    (tmp_path / "report.json").write_text("[]")
    assert write_report_html_or_warn(tmp_path, warnings.append) is None
    assert "not a JSON object" in warnings[1]
    assert not list(tmp_path.glob("*.html")) and not list(tmp_path.glob(".report.html.*"))
