"""Live progress of a run on the terminal: node status changes, motions and IPE iterations."""

from __future__ import annotations

import time
from typing import Any

from rich.console import Console

_STATUS_STYLE = {"RUNNING": "yellow", "SUCCESS": "green", "FAILURE": "red", "INVALID": "dim"}


def _f(value: Any, fmt: str, scale: float = 1.0) -> str:
    try:
        return format(float(value) * scale, fmt)
    except (TypeError, ValueError):
        return "?"


class ProgressPrinter:
    """One line per notable event; ``quiet`` prints nothing (the caller prints the outcome).

    ``beta`` (the IPE retry bound) is shown as "iteration k/beta" when known.
    """

    def __init__(self, console: Console | None = None, quiet: bool = False):
        self.console = console or Console(highlight=False, soft_wrap=True)
        self.quiet = quiet
        self.t0 = time.monotonic()
        self.beta: int | None = None
        self._last_quarter = -1

    def line(self, text: str) -> None:
        if not self.quiet:
            self.console.print(f"[dim]{time.monotonic() - self.t0:7.2f}s[/dim] {text}", soft_wrap=True)

    def node_status(self, path: str, status: str) -> None:
        style = _STATUS_STYLE.get(status, "")
        self.line(f"[{style}]{status:<8}[/{style}] {path}")

    def event(self, ev: dict[str, Any]) -> None:
        handler = getattr(self, f"_on_{ev.get('type')}", None)
        if handler is not None:
            handler(ev)

    # ------------------------------------------------------------------ handlers

    def _k(self, ev: dict[str, Any]) -> str:
        return f"{ev.get('k')}/{self.beta}" if self.beta else f"{ev.get('k')}"

    def _on_ipe(self, ev: dict[str, Any]) -> None:
        what = {"moving": "moving the camera to the sampling pose",
                "registering": "capturing and registering against the taught cloud"}.get(ev.get("state"), ev.get("state"))
        self.line(f"IPE iteration {self._k(ev)}: {what}")

    def _on_ipe_iteration(self, ev: dict[str, Any]) -> None:
        if "translation_m" not in ev:
            self.line(f"[red]IPE iteration {self._k(ev)}: registration failed[/red] ({ev.get('failure')}), "
                      f"{_f(ev.get('register_s'), '.2f')} s")
            return
        alpha = ev.get("alpha") or {}
        within = ev.get("converged")
        verdict = "[green]within alpha[/green]" if within else "[yellow]above alpha[/yellow]"
        self.line(f"[bold]IPE iteration {self._k(ev)}[/bold]: camera offset "
                  f"{_f(ev.get('translation_m'), '.2f', 1000)} mm, {_f(ev.get('rotation_deg'), '.3f')} deg "
                  f"(alpha {_f(alpha.get('translation_m'), '.2f', 1000)} mm, {_f(alpha.get('rotation_deg'), '.2f')} deg) "
                  f"{verdict}; fitness {_f(ev.get('fitness'), '.3f')}, registration {_f(ev.get('register_s'), '.2f')} s")

    def _on_ipe_search(self, ev: dict[str, Any]) -> None:
        self.line(f"IPE iteration {self._k(ev)}: scene not recognised from the view turned "
                  f"{_f(ev.get('yaw_deg'), '+.0f')} deg; looking from the view turned "
                  f"{_f(ev.get('next_yaw_deg'), '+.0f')} deg about the arm base")

    def _on_retry(self, ev: dict[str, Any]) -> None:
        self.line(f"retry: run {ev.get('run')}/{ev.get('attempts')} ended {ev.get('reason')}; trying again")

    def _on_navigate(self, ev: dict[str, Any]) -> None:
        if ev.get("state") in ("started", "succeeded", "failed", "stopped", "cancel_requested"):
            self.line(f"navigate: {ev.get('state')}")

    def _on_motion(self, ev: dict[str, Any]) -> None:
        state = ev.get("state")
        extra = f", {_f(ev.get('duration_s'), '.1f')} s simulated/robot time" if state == "started" else ""
        self.line(f"arm motion {ev.get('id')} ({ev.get('purpose')}): {state}{extra}")
        if ev.get("purpose") == "path" and state == "started":
            self._last_quarter = 0

    def _on_path_progress(self, ev: dict[str, Any]) -> None:
        quarter = int(float(ev.get("fraction", 0.0)) * 4)
        if quarter > self._last_quarter:
            self._last_quarter = quarter
            self.line(f"path: {quarter * 25}% executed")

    def _on_plan(self, ev: dict[str, Any]) -> None:
        self.line(f"plan: {ev.get('samples')} samples over {_f(ev.get('duration_s'), '.1f')} s, within joint limits")

    def _on_adapt_path(self, ev: dict[str, Any]) -> None:
        self.line(f"adapt_path: {ev.get('samples')} samples moved by dT_B")

    def _on_failure(self, ev: dict[str, Any]) -> None:
        self.line(f"[red]{ev.get('node')} failed: {ev.get('reason')}[/red]: {ev.get('message')}")

    def _on_stop_arm(self, ev: dict[str, Any]) -> None:
        self.line(f"stop_arm: {ev.get('state')}")

    def _on_fail(self, ev: dict[str, Any]) -> None:
        self.line(f"[red]fail[/red]: the task ends as a failure ({ev.get('reason')})")
