"""``mmpa bench security``: can a stranger move the robot, or a bad file fool it?

Brings up the secure profile on loopback (router, simulator and runner as real processes, see
:mod:`mmpa_bt.bench.security_bus`), tries every attack of issue 12 against it and against the
default loopback profile, and feeds the runner every kind of bad file
(:mod:`mmpa_bt.bench.security_files`). Writes ``results.json`` (``checks``: ``{name, passed,
detail}``; ``all_passed``) and ``tables.md``, and prints the table.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mmpa_bt.bench import security_bus as sb
from mmpa_bt.bench import security_files as sf
from mmpa_bt.bench.security_bus import Check


def teach_task(out_dir: Path) -> Path:
    """The scripted valve task, taught in the in-process simulator (loopback); returns the task file."""
    from mmpa_bt.app.connection import SimOptions, connect_robot
    from mmpa_bt.app.progress import ProgressPrinter
    from mmpa_bt.app.teach import teach_scripted
    from mmpa_bt.robot_config import load_robot_config

    cfg = load_robot_config()
    with connect_robot(cfg, SimOptions(seed=0)) as conn:
        result = teach_scripted("valve", out_dir, cfg, conn, printer=ProgressPrinter(quiet=True))
    return Path(result.task_file)


def run_checks(out: Path, log: Callable[[str], None] = print) -> list[Check]:
    """Every check of the bench, in order (each logged as it ends)."""
    checks: list[Check] = []

    def add(*new: Check) -> None:
        for c in new:
            checks.append(c)
            log(f"{'PASS' if c.passed else 'FAIL'}  {c.name}: {c.detail}")

    t0 = time.monotonic()
    task = teach_task(out / "taught")
    log(f"taught {task.name} in {time.monotonic() - t0:.1f} s")
    with sb.SecureStack(out / "secure") as stack:
        stack.start()
        run_check, status_seen = sb.check_run(stack, task)
        add(run_check)
        runner = stack.open("runner")
        add(sb.check_no_certificate(stack))
        add(*sb.check_cannot_command(stack, runner))
        add(*sb.check_impostors(stack, runner))
        add(sb.check_monitor_reads(stack, status_seen))
    add(*sb.check_loopback_conflict())
    add(sb.check_listen_refused(out))
    add(*sf.check_bad_files(task, out / "files"))
    add(*sf.check_bundle_swap(task, out / "swap"))
    add(*sf.check_teach_keeps_task_file(out / "teach-again"))
    return checks


def table(checks: list[Check]) -> str:
    lines = ["| check | result | detail |", "|---|---|---|"]
    for c in checks:
        lines.append(f"| {c.name} | {'pass' if c.passed else '**FAIL**'} | {c.detail.replace('|', '/')} |")
    return "\n".join(lines) + "\n"


def run_cli(out: Path) -> int:
    """Run the bench, print the table, write results.json and tables.md; exit 0 when all passed."""
    from rich.console import Console
    from rich.table import Table

    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    checks = run_checks(out)
    results: dict[str, Any] = {"checks": [c.as_dict() for c in checks], "all_passed": all(c.passed for c in checks),
                               "seconds": round(time.monotonic() - t0, 1)}
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    (out / "tables.md").write_text("# mmpa bench security\n\n" + table(checks))
    t = Table(title=f"security: {sum(c.passed for c in checks)}/{len(checks)} checks passed")
    t.add_column("check")
    t.add_column("result")
    t.add_column("detail", overflow="fold")
    for c in checks:
        t.add_row(c.name, "[green]pass[/green]" if c.passed else "[red]FAIL[/red]", c.detail)
    Console(highlight=False, width=200).print(t)
    print(f"results: {out / 'results.json'}")
    return 0 if results["all_passed"] else 1
