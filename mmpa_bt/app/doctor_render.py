"""The doctor's report as a terminal table (rich) or as JSON (``mmpa doctor --json``)."""

from __future__ import annotations

import json

from mmpa_bt.app.doctor import DoctorReport
from mmpa_bt.app.doctor_checks import Verdict

__all__ = ["print_table", "report_json"]

_STYLE = {Verdict.PASS: "bold green", Verdict.WARN: "bold yellow", Verdict.FAIL: "bold red"}


def print_table(report: DoctorReport, console) -> None:
    """One row per check (verdict, what was found, what to do) and a summary line, on a rich Console."""
    from rich.table import Table

    table = Table(title=f"mmpa doctor: robot {report.robot_id}", show_lines=False)
    for column in ("check", "verdict", "found", "what to do"):
        table.add_column(column, overflow="fold")
    for r in report.results:
        table.add_row(r.name, f"[{_STYLE[r.verdict]}]{r.verdict.value}[/]", r.detail, r.action)
    console.print(table)
    c = report.counts()
    verdict = "ready" if report.ok else "NOT ready"
    rule = " (strict: WARN fails)" if report.strict else " (WARN passes; --strict to fail on it)"
    console.print(f"{verdict}: {c['PASS']} pass, {c['WARN']} warn, {c['FAIL']} fail{rule}")


def report_json(report: DoctorReport) -> str:
    """``{"robot", "ok", "strict", "counts", "checks": [{check, verdict, detail, action}]}``, indented."""
    return json.dumps(report.as_dict(), indent=2)
