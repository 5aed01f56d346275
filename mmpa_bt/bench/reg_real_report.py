"""tables.md section and ``calibration.png`` of the ``real`` registration suite (:mod:`.reg_real`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mmpa_bt.bench.reg_real import AGREE_R, AGREE_T, METHODS, SUCCESS_R, SUCCESS_T, WRONG_R, WRONG_T

__all__ = ["real_tables", "plot_calibration"]

TABLE_METHODS = ("ours", "ours_cloud", "reference")


def _f(v: float | None, scale: float = 1.0, digits: int = 2) -> str:
    return "-" if v is None else f"{v * scale:.{digits}f}"


def _sequences(real: dict[str, Any]) -> list[str]:
    return [s for s, v in real.items() if isinstance(v, dict) and "ours" in v]


def _summary_table(res: dict[str, Any]) -> list[str]:
    lines = ["| method | pairs | success | silent wrong | refused | E_t median mm | E_R median | median s |",
             "|---|---|---|---|---|---|---|---|"]
    for m in METHODS:
        s = res[m]
        lines.append(f"| {m} | {s['pairs']} | {_f(s['success_rate'])} | {_f(s['silent_wrong'])} "
                     f"({s['silent_wrong_n']}) | {_f(s['refused'])} | {_f(s['E_t_median'], 1000, 1)} | "
                     f"{_f(s['E_R_median'], 1, 4)} | {_f(s['median_s'], 1, 3)} |")
    return lines


def _bin_table(res: dict[str, Any]) -> list[str]:
    lines = ["| bin | method | pairs | success | E_t median mm | median s | silent wrong |", "|---|---|---|---|---|---|---|"]
    groups = [(b, lambda m, b=b: res[m]["by_bin"][b]) for b in res["ours"]["by_bin"]]
    groups.append(("IPE-like (pooled)", lambda m: res[m]["ipe_like"]))
    for label, get in groups:
        if get("ours")["pairs"] == 0:
            continue
        for m in TABLE_METHODS:
            s = get(m)
            lines.append(f"| {label} | {m} | {s['pairs']} | {_f(s['success_rate'])} | {_f(s['E_t_median'], 1000, 1)} "
                         f"| {_f(s['median_s'], 1, 3)} | {s['silent_wrong_n']} |")
    return lines


def _fit_text(fit: Any, scale: float = 1.0) -> str:
    return "-" if not fit else f"{fit[0] * scale:.4g} + {fit[1]:.2f} x raw"


def _calibration_table(cal: dict[str, Any]) -> list[str]:
    lines = ["Predicted bound = floor + k x raw (raw = sqrt(sigma^2 + disagreement^2)), fitted to cover "
             f"{cal['quantile']:g} % of the OTHER sequences' pairs with the narrowest median bound.", "",
             "| held-out sequence | n | fit E_t (mm) | E_t inside | E_t inside shipped | fit E_R | E_R inside | "
             "E_R inside shipped |", "|---|---|---|---|---|---|---|---|"]
    for s, d in cal["by_sequence"].items():
        fit_t = None if d["k_t"] is None else (d["floor_t"], d["k_t"])
        fit_R = None if d["k_R"] is None else (d["floor_R"], d["k_R"])
        lines.append(f"| {s} | {d['n_t']} | {_fit_text(fit_t, 1000)} | {_f(d['within_k_t'])} | "
                     f"{_f(d['within_bound_t'])} | {_fit_text(fit_R)} | {_f(d['within_k_R'])} | "
                     f"{_f(d['within_bound_R'])} |")
    p = cal["pooled"]
    lines.append(f"| all | {p['n_t']} | {_fit_text(p['fit_t'], 1000)} | - | {_f(p['within_bound_t'])} | "
                 f"{_fit_text(p['fit_R'])} | - | {_f(p['within_bound_R'])} |")
    lines += ["", f"Fit without fr1_plant (how the shipped values were chosen): E_t "
                  f"{_fit_text(p['fit_without_plant_t'], 1000)} mm, E_R {_fit_text(p['fit_without_plant_R'])}."]
    return lines


def real_tables(real: dict[str, Any]) -> str:
    """The markdown section of the real suite."""
    d = real["definitions"]
    lines = ["## real", "",
             "Real RGB-D pairs with motion-capture truth: TUM RGB-D benchmark (J. Sturm, N. Engelhard, F. Endres, "
             "W. Burgard, D. Cremers, \"A Benchmark for the Evaluation of RGB-D SLAM Systems\", IROS 2012; "
             "CC BY 4.0). Target = the earlier frame (the taught view).",
             "",
             f"Methods: `ours` = register(frame, target frame prepared once), no guess; `ours_cloud` = the same on "
             f"coloured clouds (image stage on their renderings); `ours_init` = `ours` with init = I (IPE's guess); "
             f"`ours_k2` = IPE's second iteration: `ours` again with init = `ours`' estimate "
             f"(off the truth by its error, as the camera is at k = 2), where `ours` converged; `reference` = "
             f"the paper's FPFH + FGR + 3-scale coloured ICP (always claims). Pairs: at most {d['per_bin']} per "
             f"motion bin (seed {d['seed']}), methods in alternating order.",
             "",
             f"Definitions: success = converged and E_t < {SUCCESS_T * 100:g} cm and E_R < {SUCCESS_R:g}; "
             f"silent wrong = converged and (E_t >= {WRONG_T * 100:g} cm or E_R >= {WRONG_R:g}); refused = not "
             f"converged (rates are of all pairs; E_t / E_R medians over pairs with an estimate). Floor: ours vs "
             f"truth over pairs where ours and reference agree (E_t < {AGREE_T * 100:g} cm, E_R < {AGREE_R:g} "
             f"between their estimates).", ""]
    for s in _sequences(real):
        res = real[s]
        fl, sp = res["floor"], res["speed"]
        lines += [f"### {s}", ""] + _summary_table(res) + [""] + _bin_table(res) + [""]
        lines += [f"Ground-truth floor: {fl['pairs']} of {fl['of']} pairs agree; ours vs truth E_t median "
                  f"{_f(fl['E_t_median'], 1000, 1)} mm, p90 {_f(fl['E_t_p90'], 1000, 1)} mm; E_R median "
                  f"{_f(fl['E_R_median'], 1, 4)}, p90 {_f(fl['E_R_p90'], 1, 4)}.",
                  f"Speed (median s): ours_init {_f(sp['ours_init']['0.5-2deg'], 1, 3)} on 0.5-2deg, "
                  f"{_f(sp['ours_init']['ipe_like'], 1, 3)} IPE-like; ours {_f(sp['ours']['0.5-2deg'], 1, 3)} / "
                  f"{_f(sp['ours']['ipe_like'], 1, 3)}; ours_k2 {_f(sp['ours_k2']['0.5-2deg'], 1, 3)} / "
                  f"{_f(sp['ours_k2']['ipe_like'], 1, 3)} (IPE-like: {sp['ours_k2']['ipe_like_pairs']} pairs, converged "
                  f"{_f(sp['ours_k2']['ipe_like_converged'])}, E_t median {_f(sp['ours_k2']['ipe_like_E_t_median'], 1000, 1)} mm); "
                  f"target preparation {_f(sp['prepare_s'], 1, 3)} "
                  f"(frame), {_f(sp['prepare_cloud_s'], 1, 3)} (cloud) over {sp['targets']} targets.",
                  f"Verdict agreement (ours vs ours_cloud on converged): {_f(res['verdict_agreement'])}.", ""]
    po = real.get("pooled")
    if po:
        lines += ["### all sequences", "",
                  f"{po['pairs']} pairs: frame and cloud verdicts agree on {po['verdict_agreement_n']} "
                  f"({_f(po['verdict_agreement'])}); silently wrong: ours {po['silent_wrong_n']['ours']}, ours_cloud "
                  f"{po['silent_wrong_n']['ours_cloud']}; ours_k2 median {_f(po['ours_k2_ipe_like_median_s'], 1, 3)} s over "
                  f"{po['ours_k2_ipe_like_pairs']} IPE-like pairs.", ""]
    lines += ["### calibration (held out, leave one sequence out)", "",
              "Pairs: `ours` with an estimate and a bound whose failure is none or the uncertainty gate's. The "
              "fit is made on the other sequences and reported on the held-out one.", ""]
    lines += _calibration_table(real["calibration"]) + [""]
    return "\n".join(lines) + "\n"


def plot_calibration(real: dict[str, Any], path: Path) -> None:
    """Predicted bound (x, log) against the actual error (y, log) of ``ours``: translation and rotation;
    a colour per sequence, filled converged, hollow refused; the diagonal, success and silent-wrong lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 5))
    panels = ((axes[0], "bound_t_m", "E_t", "translation: bound (m)", "E_t (m)", SUCCESS_T, WRONG_T),
              (axes[1], "bound_R", "E_R", "rotation: bound", "E_R", SUCCESS_R, WRONG_R))
    for ax, bound, err, xlabel, ylabel, ok, wrong in panels:
        drawn = False
        for c, s in enumerate(_sequences(real)):
            pts = [r["ours"] for r in real[s]["rows"] if r["ours"][bound] is not None and r["ours"][err] is not None]
            colour = f"C{c}"
            for conv in (True, False):
                sel = [p for p in pts if p["converged"] == conv]
                if not sel:
                    continue
                drawn = True
                ax.scatter([max(p[bound], 1e-5) for p in sel], [max(p[err], 1e-5) for p in sel], s=28,
                           facecolors=colour if conv else "none", edgecolors=colour,
                           label=f"{s} {'converged' if conv else 'refused'}")
        if not drawn:
            ax.text(0.5, 0.5, "no predicted bounds (uncertainty is None)", ha="center", transform=ax.transAxes)
            ax.set_xlim(1e-4, 1)
            ax.set_ylim(1e-4, 1)
        ax.set_xscale("log")
        ax.set_yscale("log")
        lo, hi = 1e-4, 1.0
        ax.plot([lo, hi], [lo, hi], "k:", lw=1, label="bound = error")
        ax.axhline(ok, color="g", ls="--", lw=1, label="success limit")
        ax.axhline(wrong, color="r", ls="--", lw=1, label="silent-wrong limit")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.suptitle("ours: predicted bound vs actual error (TUM RGB-D)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
