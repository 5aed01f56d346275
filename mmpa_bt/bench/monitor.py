"""``mmpa bench monitor``: does a connected monitor delay the runner's tick loop?

One bench process runs the simulated task ``2 * runs`` times, alternately without and with a
monitor connected (the order swaps every pair, so that a drift of the machine favours neither).
The monitor is a real ``mmpa monitor`` process with a page attached (a WebSocket client reading
every push); in the runs "with" the runner's session connects to it, so every delta, event,
snapshot and image is published to a subscriber, and the bench checks that the monitor saw the
whole run (final status and every IPE record). In the runs "without" nothing subscribes.

Figures per mode, over every tick of its runs: the tick period (ms, start of one tick to the
start of the next: the work plus the loop's ``tick_period_s`` sleep) and the tick work (ms,
the tick and every post-tick handler, the run stream's included): median, p95, p99, max.
Written to ``results.json`` in ``--out``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np

MODES = ("without", "with")


class TickProbe:
    """py_trees pre/post-tick handlers that time every tick (perf_counter, s)."""

    def __init__(self) -> None:
        self.starts: list[float] = []
        self.works: list[float] = []

    def pre(self, tree: Any) -> None:
        self.starts.append(time.perf_counter())

    def post(self, tree: Any) -> None:
        self.works.append(time.perf_counter() - self.starts[-1])

    def periods(self) -> list[float]:
        return list(np.diff(self.starts)) if len(self.starts) > 1 else []


def summary_ms(values_s: list[float]) -> dict[str, float | int]:
    """median, p95, p99, max, mean (ms) and the count of ``values_s`` (s)."""
    if not values_s:
        return {"n": 0}
    a = np.asarray(values_s, dtype=float) * 1000.0
    return {"n": int(a.size), "median": float(np.median(a)), "p95": float(np.percentile(a, 95)),
            "p99": float(np.percentile(a, 99)), "max": float(a.max()), "mean": float(a.mean())}


def _get_json(url: str, timeout_s: float = 2.0) -> Any:
    with urllib.request.urlopen(url, timeout=timeout_s) as r:   # noqa: S310 (loopback only)
        return json.loads(r.read())


class MonitorProcess:
    """``mmpa monitor`` on free loopback ports, and a page's WebSocket reading its pushes."""

    def __init__(self, log_dir: Path):
        from drivers.bus.session import free_tcp_port

        self.http_port, bus_port = free_tcp_port(), free_tcp_port()
        self.endpoint = f"tcp/127.0.0.1:{bus_port}"
        self.url = f"http://127.0.0.1:{self.http_port}/"
        log_dir.mkdir(parents=True, exist_ok=True)
        self._log = open(log_dir / "monitor.log", "wb")  # noqa: SIM115 (closed in stop)
        self.proc = subprocess.Popen([sys.executable, "-m", "mmpa_bt.app.cli", "monitor", "--port", str(self.http_port),
                                      "--bus-listen", self.endpoint], stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, env=dict(os.environ, PYTHONUNBUFFERED="1"))
        self.pushes = 0
        self._stop = threading.Event()
        self._ws_thread: threading.Thread | None = None

    def wait_ready(self, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"mmpa monitor exited with {self.proc.returncode}")
            try:
                _get_json(self.url + "api/snapshot", 1.0)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"mmpa monitor did not answer on {self.url} within {timeout_s:.0f} s") from None
                time.sleep(0.1)
        self._ws_thread = threading.Thread(target=self._read_ws, name="bench-page", daemon=True)
        self._ws_thread.start()

    def _read_ws(self) -> None:
        from websockets.sync.client import connect

        with connect(f"ws://127.0.0.1:{self.http_port}/ws", max_size=None) as ws:
            while not self._stop.is_set():
                try:
                    ws.recv(timeout=0.2)
                    self.pushes += 1
                except TimeoutError:
                    continue

    def view(self) -> dict[str, Any]:
        return _get_json(self.url + "api/snapshot?robot=sim")

    def stop(self) -> None:
        self._stop.set()
        if self._ws_thread is not None:
            self._ws_thread.join(2.0)
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._log.close()


def _monitor_saw(monitor: MonitorProcess, report: dict[str, Any], timeout_s: float = 5.0) -> dict[str, Any]:
    """Wait until the monitor has the run's final status and every IPE record; what it shows."""
    want = len(report["ipe"]["iterations"])
    deadline = time.monotonic() + timeout_s
    while True:
        view = monitor.view()
        run = view.get("run") or {}
        final = run.get("final") or {}
        seen = {"final": final.get("status"), "ipe_records": len(run.get("ipe") or []), "seq": run.get("seq"),
                "presence": view.get("presence")}
        if final.get("status") == report["status"] and seen["ipe_records"] == want:
            seen["ok"] = True
            return seen
        if time.monotonic() > deadline:
            seen["ok"] = False
            return seen
        time.sleep(0.05)


def run_bench(task: Path, runs: int, out: Path) -> dict[str, Any]:
    """Run the bench; the results (also written to ``out/results.json``)."""
    from mmpa_bt.app.connection import SimOptions
    from mmpa_bt.app.progress import ProgressPrinter
    from mmpa_bt.app.runner import RunOptions, run_task
    from mmpa_bt.robot_config import load_robot_config

    cfg = load_robot_config()
    monitor = MonitorProcess(out)
    probes: dict[str, list[TickProbe]] = {m: [] for m in MODES}
    trials: list[dict[str, Any]] = []
    try:
        monitor.wait_ready()
        for i in range(runs):
            for mode in (MODES if i % 2 == 0 else MODES[::-1]):
                probe = TickProbe()
                sim = SimOptions(seed=i, monitor_connect=(monitor.endpoint,) if mode == "with" else ())
                t0 = time.monotonic()
                outcome = run_task(task, cfg, out_dir=None, sim_options=sim, printer=ProgressPrinter(quiet=True),
                                   options=RunOptions(pre_tick=(probe.pre,), post_tick=(probe.post,)))
                trial: dict[str, Any] = {"run": i, "mode": mode, "status": outcome.status, "reason": outcome.reason,
                                         "seconds": time.monotonic() - t0, "ticks": len(probe.starts)}
                if mode == "with":
                    trial["monitor"] = _monitor_saw(monitor, outcome.report)
                probes[mode].append(probe)
                trials.append(trial)
                print(f"run {i} {mode:>7} a monitor: {outcome.status}, {trial['ticks']} ticks in {trial['seconds']:.1f} s"
                      + (f"; the monitor saw final {trial['monitor']['final']}, {trial['monitor']['ipe_records']} IPE "
                         f"records" if mode == "with" else ""), flush=True)
    finally:
        monitor.stop()
    figures = {m: {"tick_period_ms": summary_ms([p for pr in probes[m] for p in pr.periods()]),
                   "tick_work_ms": summary_ms([w for pr in probes[m] for w in pr.works])} for m in MODES}
    results = {"task": str(task), "runs_per_mode": runs, "tick_period_s": RunOptions().tick_period_s, "figures": figures,
               "trials": trials, "page_pushes": monitor.pushes,
               "all_seen": all(t["monitor"]["ok"] for t in trials if t["mode"] == "with"),
               "all_succeeded": all(t["status"] == "success" for t in trials)}
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    return results


def print_figures(results: dict[str, Any]) -> None:
    print(f"{'':>8} {'':>12} {'n':>6} {'median':>8} {'p95':>8} {'p99':>8} {'max':>8}  (ms)")
    for mode in MODES:
        for what in ("tick_period_ms", "tick_work_ms"):
            f = results["figures"][mode][what]
            if f.get("n"):
                print(f"{mode:>8} {what[:-3]:>12} {f['n']:>6} {f['median']:8.3f} {f['p95']:8.3f} {f['p99']:8.3f} {f['max']:8.2f}")
    print(f"page pushes received: {results['page_pushes']}; monitor saw every run: {results['all_seen']}")


def run_cli(runs: int, out: Path, task: Path = Path("tasks/open_valve.yaml")) -> int:
    """``mmpa bench monitor``: exit 0 when every run succeeded and the monitor saw each of its runs."""
    results = run_bench(task, runs, out)
    print_figures(results)
    print(f"results: {out / 'results.json'}")
    return 0 if results["all_seen"] and results["all_succeeded"] else 1
