"""Figures of a set of bench trials, as the paper reports them (Experiment section, Appendix A).

A trial is *successful* when its run ended in success: IPE converged within alpha in at
most beta iterations and the adapted path was planned and executed. ``L`` is the number
of IPE iterations of a successful trial. ``E_R``, ``E_t`` (paper eq. 23-24, E_t in m)
and the per-axis error ``[x, y, z, roll, pitch, yaw]`` (m, deg; estimate minus truth)
compare the estimated with the TRUE ``dT_B``; they are taken over successful trials only
(Appendix A). The path error of a trial is the world-frame distance (mm) between taught
and executed TCP positions over all path samples; ``path_error_mm.mean`` / ``.std`` are
over the successful trials' per-trial means, ``.max`` over every sample of every
successful trial. The tip error of a trial is the 3-D distance (mm) between the TRUE taught
and the TRUE executed needle tip at the contact sample (the paper's needle test;
:func:`mmpa_bt.bench.paper_trials.tip_error_mm`); ``tip_error_mm.{mean, max, std}`` are over the
successful trials. ``ipe_time_s``: medians over the successful trials of the IPE time from
parked to path start, robot (sim s of the arm's motions) and compute (registration wall s)
apart. Standard deviations are population ones (``ddof = 0``).
"""

from __future__ import annotations

from typing import Any

import numpy as np


def _mean_std(values: list[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    a = np.asarray(values, dtype=float)
    return float(a.mean()), float(a.std())


def path_error_figures(records: list[dict[str, Any]]) -> dict[str, Any]:
    """``{mean, max, std, trials}`` over records that succeeded and carry a path error (mm)."""
    done = [r["path_error_mm"] for r in records if r.get("success") and r.get("path_error_mm")]
    if not done:
        return {"mean": None, "max": None, "std": None, "trials": 0}
    means = np.asarray([p["mean"] for p in done])
    return {"mean": float(means.mean()), "max": float(max(p["max"] for p in done)), "std": float(means.std()),
            "trials": len(done)}


def tip_error_figures(records: list[dict[str, Any]]) -> dict[str, Any]:
    """``{mean, max, std, trials}`` (mm) of the tip errors of records that succeeded and carry one."""
    tips = [float(r["tip_error_mm"]) for r in records if r.get("success") and r.get("tip_error_mm") is not None]
    if not tips:
        return {"mean": None, "max": None, "std": None, "trials": 0}
    a = np.asarray(tips)
    return {"mean": float(a.mean()), "max": float(a.max()), "std": float(a.std()), "trials": len(tips)}


def ipe_time_figures(records: list[dict[str, Any]]) -> dict[str, Any]:
    """``{robot_median, compute_median, total_median, trials}`` (s) over records that succeeded
    and carry ``ipe_time_s``."""
    times = [r["ipe_time_s"] for r in records if r.get("success") and r.get("ipe_time_s")]
    if not times:
        return {"robot_median": None, "compute_median": None, "total_median": None, "trials": 0}
    return {f"{k}_median": float(np.median([t[f"{k}_s"] for t in times])) for k in ("robot", "compute", "total")} | {
        "trials": len(times)}


def _failures(records: list[dict[str, Any]]) -> dict[str, int]:
    out: dict[str, int] = {}
    for r in records:
        if not r.get("success"):
            key = r.get("reason") or "UNKNOWN"
            out[key] = out.get(key, 0) + 1
    return dict(sorted(out.items()))


def per_iteration(trials: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per IPE iteration k: mean/std of E_R and E_t of the estimate after k, over all trials that reached k."""
    by_k: dict[int, list[dict[str, Any]]] = {}
    for t in trials:
        for it in t["ipe"]["iterations"]:
            by_k.setdefault(int(it["k"]), []).append(it)
    out = []
    for k in sorted(by_k):
        rows = by_k[k]
        er_m, er_s = _mean_std([r["E_R"] for r in rows])
        et_m, et_s = _mean_std([r["E_t"] for r in rows])
        out.append({"k": k, "n": len(rows), "E_R_mean": er_m, "E_R_std": er_s, "E_t_mean": et_m, "E_t_std": et_s})
    return out


def wilson95(successes: int, n: int) -> list[float] | None:
    """The 95 % Wilson score interval ``[low, high]`` of a success rate (scipy's binomtest); None for n = 0."""
    from scipy.stats import binomtest

    if n <= 0:
        return None
    ci = binomtest(int(successes), int(n)).proportion_ci(confidence_level=0.95, method="wilson")
    return [float(ci.low), float(ci.high)]


def site_figures(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """The results.json figures of one site (or one ablation variant) from its trial records."""
    n = len(trials)
    ipe = [t["ipe"] for t in trials]
    ok = [r for r in ipe if r["success"]]
    er_m, er_s = _mean_std([r["E_R"] for r in ok])
    et_m, et_s = _mean_std([r["E_t"] for r in ok])
    axis = np.asarray([r["axis_error"] for r in ok], dtype=float).reshape(-1, 6)
    register_s = [it["register_s"] for r in ipe for it in r["iterations"]]
    parking = np.asarray([t["parking_error_xyzrpy"] for t in trials], dtype=float).reshape(-1, 6)
    p_er_m, p_er_s = _mean_std([t["parking"]["E_R"] for t in trials])
    p_et_m, p_et_s = _mean_std([t["parking"]["E_t"] for t in trials])
    executed_max = [r["path_error_mm"]["max"] for r in ipe if r.get("executed_path") and r.get("path_error_mm")]
    L = [r["L"] for r in ok]
    out: dict[str, Any] = {
        "trials": n,
        "suc": (len(ok) / n) if n else None,
        "suc_wilson95": wilson95(len(ok), n),
        "L_mean": float(np.mean(L)) if L else None,
        "L_histogram": {str(k): L.count(k) for k in sorted(set(L))},
        "E_R_mean": er_m, "E_R_std": er_s,
        "E_t_mean": et_m, "E_t_std": et_s,
        "axis_error_mean": axis.mean(axis=0).tolist() if len(axis) else None,
        "axis_error_std": axis.std(axis=0).tolist() if len(axis) else None,
        "path_error_mm": path_error_figures(ipe),
        "tip_error_mm": tip_error_figures(ipe),
        "ipe_time_s": ipe_time_figures(ipe),
        "executed_path_error_max_mm": float(max(executed_max)) if executed_max else None,
        "register_s_median": float(np.median(register_s)) if register_s else None,
        "failures": _failures(ipe),
        "parking": {
            "mean": parking.mean(axis=0).tolist() if n else None,
            "std": parking.std(axis=0).tolist() if n else None,
            "E_R_mean": p_er_m, "E_R_std": p_er_s, "E_t_mean": p_et_m, "E_t_std": p_et_s,
        },
        "per_iteration": per_iteration(trials),
    }
    if trials and "baselines" in trials[0]:
        out["baselines"] = {}
        for name in trials[0]["baselines"]:
            recs = [t["baselines"][name] for t in trials]
            ok_b = [r for r in recs if r["success"]]
            b_er, _ = _mean_std([r["E_R"] for r in ok_b if r.get("E_R") is not None])
            b_et, _ = _mean_std([r["E_t"] for r in ok_b if r.get("E_t") is not None])
            out["baselines"][name] = {"suc": len(ok_b) / n, "suc_wilson95": wilson95(len(ok_b), n),
                                      "path_error_mm": path_error_figures(recs),
                                      "tip_error_mm": tip_error_figures(recs),
                                      "E_R_mean": b_er, "E_t_mean": b_et, "failures": _failures(recs)}
    return out


#: keys whose values are wall-clock timings (left out when two runs are compared)
TIMING_KEYS = frozenset({"register_s_median", "register_s", "seconds", "teach_seconds", "wall_s", "started", "finished",
                         "compute_s", "total_s", "compute_median", "total_median", "prepare_seconds",
                         "control_reclaims", "reclaimed_control"})   # the last two: the machine's load, not the method


def strip_timings(obj: Any) -> Any:
    """A copy of a results structure without timing keys (for the determinism check)."""
    if isinstance(obj, dict):
        return {k: strip_timings(v) for k, v in obj.items() if k not in TIMING_KEYS}
    if isinstance(obj, list):
        return [strip_timings(v) for v in obj]
    return obj
