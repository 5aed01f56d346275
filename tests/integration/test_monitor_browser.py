"""`mmpa monitor` in a real browser: Playwright drives Debian's chromium (the system package, see
the Makefile's SYSTEM_LIBS; nothing is downloaded) against the monitor's page while `mmpa run`
processes run simulated tasks that connect to the monitor's loopback endpoint.

Checked (issue 14, Show): the page has one node element per node `mmpa show` prints; the `ipe`
node goes RUNNING -> SUCCESS; the chart has as many points as report.json has IPE iterations
within 2 s of the run's end (report.json written); a page opened after `navigate` finished
shows the whole tree with the statuses the monitor holds; a failing task's reason is shown;
a killed runner shows "runner lost" within the liveliness window. Screenshots of these states go
to the test's tmp dir, and to ``$MMPA_MONITOR_SHOTS`` when set.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import urllib.request
from contextlib import contextmanager
from pathlib import Path

import pytest
from typer.testing import CliRunner

from drivers.bus.session import DEFAULT_LEASE_MS, free_tcp_port
from mmpa_bt.app.cli import app
from mmpa_bt.app.monitor.robots import load_monitored
from mmpa_bt.app.monitor.server import MonitorServer, open_monitor
from tests.paths import EXAMPLE_TASK, REPO

pytestmark = [pytest.mark.slow, pytest.mark.browser]

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
#: a runner killed with SIGKILL: its link closes at once, at worst its lease expires
LOST_WITHIN_S = 2 * DEFAULT_LEASE_MS / 1000 + 0.5


@pytest.fixture(scope="module")
def shots(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("monitor_shots")
    yield d
    wanted = os.environ.get("MMPA_MONITOR_SHOTS")
    if wanted:
        Path(wanted).mkdir(parents=True, exist_ok=True)
        for png in d.glob("*.png"):
            shutil.copy(png, Path(wanted) / png.name)


@pytest.fixture(scope="module")
def monitor():
    """(page url, bus endpoint) of a monitor served in this process on free loopback ports."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    with open_monitor(load_monitored(None, endpoint)) as hub, MonitorServer(hub, port=0) as server:
        yield server.url, endpoint


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    from playwright.sync_api import sync_playwright

    assert Path(CHROMIUM).exists(), f"{CHROMIUM} missing: `make system-deps` installs Debian's chromium"
    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(str(tmp_path_factory.mktemp("chromium-profile")),
                                                   executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS,
                                                   viewport={"width": 1400, "height": 1000})
        yield ctx
        ctx.close()


def start_run(task: Path, out: Path, endpoint: str, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "mmpa_bt.app.cli", "run", str(task), "--out", str(out), "-q",
                             "--monitor-connect", endpoint, *extra], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=dict(os.environ, PYTHONUNBUFFERED="1"))


def finish(proc: subprocess.Popen, timeout_s: float = 120.0) -> str:
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return out


def api_view(url: str) -> dict:
    with urllib.request.urlopen(url + "api/snapshot?robot=sim", timeout=2) as r:
        return json.loads(r.read())


def api_statuses(url: str) -> dict[str, str]:
    return api_view(url)["run"]["status"]


def page_statuses(page) -> dict[str, str]:
    return page.evaluate("() => Object.fromEntries([...document.querySelectorAll('#tree .node')]"
                         ".map((n) => [n.dataset.id, n.dataset.status]))")


def open_page(browser, url: str):
    page = browser.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    page.wait_for_selector('#link[data-link="open"]', timeout=10_000)
    return page, errors


@contextmanager
def explained(page, url: str, proc: subprocess.Popen, errors: list[str]):
    """On a failure, say what the monitor held, what the page showed and what the runner printed."""
    try:
        yield
    except Exception as exc:
        try:
            view = api_view(url)
            run = view.get("run") or {}
            held = {"presence": view.get("presence"), "seq": run.get("seq"), "status": run.get("status"),
                    "final": run.get("final"), "ipe": len(run.get("ipe") or [])}
        except OSError as err:
            held = {"error": str(err)}
        shown = {"link": page.inner_text("#link"), "presence": page.inner_text("#presence"),
                 "run": page.inner_text("#run-time"), "statuses": page_statuses(page), "errors": errors}
        raise AssertionError(f"{exc}\nmonitor: {held}\npage: {shown}\nrunner: {finish(proc, 10)[-3000:]}") from exc


def node(status: str, node_type: str) -> str:
    return f'#tree .node[data-type="{node_type}"][data-status="{status}"]'


def test_a_successful_run_live_and_on_a_late_page(monitor, browser, shots: Path, tmp_path: Path) -> None:
    url, endpoint = monitor
    shown = CliRunner().invoke(app, ["show", str(EXAMPLE_TASK)])
    assert shown.exit_code == 0
    node_lines = len(shown.output.strip().splitlines())
    page, errors = open_page(browser, url)
    out = tmp_path / "ok"
    proc = start_run(EXAMPLE_TASK, out, endpoint)
    try:
        with explained(page, url, proc, errors):
            page.wait_for_selector(node("RUNNING", "ipe"), timeout=60_000)
            page.screenshot(path=str(shots / "ipe_running.png"))
            assert page.locator("#tree .node").count() == node_lines == 11
            assert page.locator(node("SUCCESS", "navigate")).count() == 1
            assert page.locator("#tree .node.running-path").count() >= 4          # selector, sequence, retry, ipe
            assert page.locator(f'{node("RUNNING", "ipe")}.active').count() == 1   # the running path's end
            # a page opened after navigate finished: the whole tree, with the statuses the monitor holds
            late, late_errors = open_page(browser, url)
            late.wait_for_selector(node("SUCCESS", "navigate"), timeout=5_000)
            assert late.locator("#tree .node").count() == node_lines
            deadline = time.monotonic() + 5
            while page_statuses(late) != api_statuses(url):
                assert time.monotonic() < deadline, (page_statuses(late), api_statuses(url))
                time.sleep(0.05)
            late.screenshot(path=str(shots / "late_page.png"))
            late.close()
            page.wait_for_selector(node("SUCCESS", "ipe"), timeout=60_000)
            deadline = time.monotonic() + 90
            while not (out / "report.json").exists():                              # the run's end
                assert time.monotonic() < deadline and proc.poll() is None, "no report.json"
                time.sleep(0.02)
            t_end = time.monotonic()
            report = json.loads((out / "report.json").read_text())
            n = len(report["ipe"]["iterations"])
            assert n >= 1
            chart_points = "document.querySelectorAll('#ipe-chart circle.ipe-point').length"
            while page.evaluate(chart_points) != n:
                assert time.monotonic() - t_end < 2.0, (page.evaluate(chart_points), n, len(api_view(url)["run"]["ipe"]))
                time.sleep(0.02)
            page.wait_for_function("document.getElementById('outcome-status').textContent === 'SUCCESS'", timeout=2_000)
            assert page.locator("#ipe-table tbody tr").count() == n
            page.wait_for_selector('#img-overlay[src^="data:image/jpeg"]', timeout=5_000)
            output = finish(proc)
            assert proc.returncode == 0, output
            page.wait_for_selector('#presence[data-presence="finished"]', timeout=5_000)
            page.screenshot(path=str(shots / "success.png"), full_page=True)
    finally:
        finish(proc, 10)
        page.close()
    assert not errors and not late_errors, errors + late_errors


def test_a_failing_task_shows_its_reason(monitor, browser, shots: Path, tmp_path: Path) -> None:
    """Parked 2 m aside with the search views off: the taught view does not recognise the scene
    at the first iteration (a fatal IPE_REGISTRATION_FAILED), the recover branch runs."""
    url, endpoint = monitor
    task = tmp_path / "no_search.yaml"
    text = EXAMPLE_TASK.read_text()
    ipe = "ipe: {alpha: {translation_m: 0.002, rotation_deg: 0.5}}"
    assert ipe in text
    task.write_text(text.replace("bundle: open_valve.bundle", f"bundle: {EXAMPLE_TASK.parent / 'open_valve.bundle'}")
                    .replace(ipe, ipe[:-1] + ", search_yaw_deg: []}"))
    page, errors = open_page(browser, url)
    out = tmp_path / "fail"
    proc = start_run(task, out, endpoint, "--parking-error", "0,2.0,0")
    try:
        with explained(page, url, proc, errors):
            output = finish(proc)
            assert proc.returncode == 1, output
            report = json.loads((out / "report.json").read_text())
            # IPE_REGISTRATION_FAILED; on a starved machine the simulator's 0.2 s controller watchdog may
            # halt the ipe motion first (EXECUTION_FAULT): either way the page must show the report's reason
            assert report["reason"] in ("IPE_REGISTRATION_FAILED", "EXECUTION_FAULT"), report["reason_message"]
            page.wait_for_function("document.getElementById('outcome-status').textContent === 'FAILURE'", timeout=5_000)
            assert page.inner_text("#outcome-reason") == report["reason"]
            assert page.inner_text("#outcome-message") == report["reason_message"]
            assert page.locator(node("FAILURE", "fail")).count() == 1
            # the failed branch is INVALID again (the selector moved on); the page shows how ipe ended
            assert page.locator('#tree .node[data-type="ipe"][data-outcome="FAILURE"]').count() == 1
            assert "ended FAILURE" in page.inner_text('#tree .node[data-type="ipe"] .node-status')
            assert page.locator("#events li.failure").count() >= 1
            if report["reason"] == "IPE_REGISTRATION_FAILED":
                # this run's capture, and no overlay: the capture was never registered (no stale picture)
                page.wait_for_selector('#img-capture[src^="data:image/jpeg"]', timeout=5_000)
                assert page.get_attribute("#img-overlay", "src") is None
                assert page.inner_text("#overlay-caption").startswith("no estimate")
            else:                                    # no capture in this run: none of the last run's either
                assert page.get_attribute("#img-capture", "src") is None
            page.screenshot(path=str(shots / "failure.png"), full_page=True)
    finally:
        finish(proc, 10)
        page.close()
    assert not errors, errors


def test_a_killed_runner_is_shown_lost(monitor, browser, shots: Path, tmp_path: Path) -> None:
    url, endpoint = monitor
    page, errors = open_page(browser, url)
    proc = start_run(EXAMPLE_TASK, tmp_path / "killed", endpoint)
    try:
        with explained(page, url, proc, errors):
            page.wait_for_selector('#presence[data-presence="alive"]', timeout=60_000)
            page.wait_for_selector(node("RUNNING", "navigate") + ", " + node("RUNNING", "ipe"), timeout=60_000)
            proc.kill()
            t_kill = time.monotonic()
            page.wait_for_selector('#presence[data-presence="lost"]', timeout=LOST_WITHIN_S * 1000)
            lost_after = time.monotonic() - t_kill
            assert page.inner_text("#presence") == "runner lost"
            assert page.inner_text("#outcome-status") == "RUNNER LOST"
            page.screenshot(path=str(shots / "runner_lost.png"), full_page=True)
    finally:
        finish(proc, 10)
        page.close()
    assert lost_after < LOST_WITHIN_S and not errors, (lost_after, errors)
