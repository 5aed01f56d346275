"""Live progress of a run on the terminal: node status changes and IPE iterations."""

from __future__ import annotations

import time
from typing import Any

from rich.console import Console

_STATUS_STYLE = {"RUNNING": "yellow", "SUCCESS": "green", "FAILURE": "red", "INVALID": "dim"}


class ProgressPrinter:
    """Prints one line per notable event; ``quiet`` keeps only the summary lines."""

    def __init__(self, console: Console | None = None, quiet: bool = False):
        self.console = console or Console(highlight=False)
        self.quiet = quiet
        self.t0 = time.monotonic()

    def _stamp(self) -> str:
        return f"[dim]{time.monotonic() - self.t0:7.2f}s[/dim]"

    def line(self, text: str) -> None:
        if not self.quiet:
            self.console.print(f"{self._stamp()} {text}")

    def node_status(self, path: str, status: str) -> None:
        style = _STATUS_STYLE.get(status, "")
        self.line(f"{path} [{style}]{status}[/{style}]")

    def event(self, ev: dict[str, Any]) -> None:
        kind = ev.get("type")
        if kind == "ipe_iteration":
            alpha = ev.get("alpha") or {}
            a_t = alpha.get("translation_m", float("nan")) * 1000
            a_r = alpha.get("rotation_deg", float("nan"))
            t_mm = ev.get("translation_m", float("nan")) * 1000
            r_deg = ev.get("rotation_deg", float("nan"))
            ok = t_mm <= a_t and r_deg <= a_r
            beta = ev.get("beta")
            of = f"/{beta}" if beta else ""
            self.line(
                f"[bold]IPE[/bold] iteration {ev.get('k')}{of}: camera offset {t_mm:.2f} mm, {r_deg:.3f} deg "
                f"(alpha {a_t:.2f} mm, {a_r:.2f} deg) {'[green]within[/green]' if ok else '[yellow]above[/yellow]'}"
                f"  fitness {ev.get('fitness', float('nan')):.3f}  registration {ev.get('register_s', float('nan')):.2f} s")
        elif kind in ("motion", "navigate", "plan", "adapt_path", "failure", "progress"):
            detail = ", ".join(f"{k}={v}" for k, v in ev.items() if k != "type" and not isinstance(v, (list, dict)))
            self.line(f"{kind}: {detail}")
        else:
            detail = ", ".join(f"{k}={v}" for k, v in ev.items() if not isinstance(v, (list, dict)))
            self.line(detail)
