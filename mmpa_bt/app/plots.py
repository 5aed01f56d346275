"""Pictures of a run: IPE convergence and, in simulation, taught vs executed tool path.

Written next to report.json as ``run.png`` (matplotlib, no display needed).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def plot_run(report: dict[str, Any], taught_T_map_tcp: np.ndarray | None, executed_T_map_tcp: np.ndarray | None,
             path: Path) -> Path:
    """Draw the run's IPE iterations and (when known) both tool paths in the map frame (mm)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    have_paths = taught_T_map_tcp is not None and executed_T_map_tcp is not None
    fig, axes = plt.subplots(1, 3 if have_paths else 1, figsize=(15 if have_paths else 5.5, 4.6), squeeze=False)
    ax = axes[0, 0]
    its = report.get("ipe", {}).get("iterations", [])
    searched = report.get("ipe", {}).get("search", []) or []
    for n, view in enumerate(searched):        # views from which the scene was not recognised
        ax.axvspan(view["k"] - 0.4, view["k"] + 0.4, color="0.85", zorder=0,
                   label="scene not recognised (search view)" if n == 0 else None)
        ax.text(view["k"], 0.5, f"view {view['yaw_deg']:+g} deg:\nnot recognised", transform=ax.get_xaxis_transform(),
                ha="center", va="center", rotation=90, fontsize=8, color="0.3")
    if its:
        k = [it["k"] for it in its]
        ax.semilogy(k, [max(it["translation_m"] * 1000, 1e-3) for it in its], "o-", label="camera offset (mm)")
        ax.semilogy(k, [max(it["rotation_deg"], 1e-4) for it in its], "s-", label="camera offset (deg)")
        alpha = next((it["alpha"] for it in reversed(its) if it.get("alpha")), None)
        if alpha:
            ax.axhline(alpha["translation_m"] * 1000, color="C0", ls=":", label="alpha (mm)")
            ax.axhline(alpha["rotation_deg"], color="C1", ls=":", label="alpha (deg)")
        ax.set_xticks(sorted(k + [v["k"] for v in searched]))
        ax.legend()
    else:
        if searched:
            ax.set_xticks([v["k"] for v in searched])
            ax.set_xlim(0.4, searched[-1]["k"] + 0.6)
            ax.set_yticks([])
        ax.text(0.5, 0.9, "no IPE estimate", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("IPE iteration k")
    ax.set_title(f"{report.get('task')}: {report.get('status')}" + (f" ({report['reason']})" if report.get("reason") else ""))
    ax.grid(True, which="both", alpha=0.3)
    if have_paths:
        taught = np.asarray(taught_T_map_tcp)[:, :3, 3] * 1000
        executed = np.asarray(executed_T_map_tcp)[:, :3, 3] * 1000
        for ax, (i, j, name) in zip(axes[0, 1:], ((0, 1, "top view (x, y)"), (1, 2, "side view (y, z)"))):
            ax.plot(taught[:, i], taught[:, j], "-", lw=3, alpha=0.5, label="taught")
            ax.plot(executed[:, i], executed[:, j], "--", lw=1.2, label="executed")
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_title(f"tool path in the map, {name}, mm")
            ax.grid(True, alpha=0.3)
            ax.legend()
        pe = (report.get("truth") or {}).get("path_error_mm") or {}
        if "max" in pe:
            axes[0, 1].set_xlabel(f"path error: mean {pe['mean']:.2f} mm, max {pe['max']:.2f} mm")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
