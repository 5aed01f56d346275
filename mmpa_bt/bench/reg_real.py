"""The ``real`` suite of ``mmpa bench registration``: four methods on real RGB-D pairs with mocap truth.

Sequences: every one of :data:`~mmpa_bt.bench.real_data.SEQUENCES` (TUM RGB-D, Sturm et al.
2012, CC BY 4.0), pairs from :func:`~mmpa_bt.bench.real_data.choose_pairs` (the earlier frame is
the target, the taught view; truth ``T_target_source`` in metres). Per pair, in alternating
order:

- ``ours``: :func:`~mmpa_bt.registration.pipeline.register` of the source frame against the
  target prepared once per target frame (``prepare_reference(frame, cfg, frame=frame)``), no guess;
- ``ours_cloud``: the same with coloured clouds (``frame_to_cloud``) for source and target (the
  target prepared once from its cloud, no frame: no image-feature stage);
- ``ours_init``: as ``ours`` with ``init_T_target_source = I`` (what IPE passes once the camera is
  sent back to the taught view);
- ``ours_k2`` (row field, not a method: only where ``ours`` converged): IPE's second iteration.
  There the camera has been moved by the first correction, so the capture is off the taught view
  by the first estimate's error, and IPE passes I. A real pair cannot be recaptured; the same
  registration problem is the source frame with ``init_T_target_source`` = ``ours``' estimate
  (the guess is off the truth by that error). It shows the speed and the verdict IPE gets at
  k >= 2;
- ``reference``: :func:`~mmpa_bt.bench.reg_reference.register_reference`, the paper's pipeline,
  finest voxel = ours. It always claims its estimate (``converged`` = it has one).

Figures (:func:`summary`): success = converged, E_t < :data:`SUCCESS_T` and E_R < :data:`SUCCESS_R`;
silent wrong = converged and (E_t >= :data:`WRONG_T` or E_R >= :data:`WRONG_R`); refused = not
converged. E_t in metres (paper eq. 24), E_R = ``||I - R_gt R^T||_F`` (eq. 23).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict
from typing import Any

import numpy as np

from mmpa_bt.geometry import E_R, E_t

__all__ = ["METHODS", "SUCCESS_T", "SUCCESS_R", "WRONG_T", "WRONG_R", "AGREE_T", "AGREE_R", "CAL_QUANTILE",
           "UNCERTAINTY_FIELDS", "run_real", "summary", "sequence_figures", "floor", "calibration", "pooled_figures"]

METHODS = ("ours", "ours_cloud", "ours_init", "reference")
#: a success: converged and E_t < SUCCESS_T (m) and E_R < SUCCESS_R
SUCCESS_T, SUCCESS_R = 0.04, 0.07
#: a silent wrong: converged and (E_t >= WRONG_T (m) or E_R >= WRONG_R)
WRONG_T, WRONG_R = 0.05, 0.1
#: ours and reference agree (ground-truth floor): E_t between the estimates < AGREE_T (m), E_R < AGREE_R
AGREE_T, AGREE_R = 0.01, 0.02
#: the quantile (percent) of E / raw fitted as the held-out calibration scale
CAL_QUANTILE = 95.0
UNCERTAINTY_FIELDS = ("sigma_t_m", "sigma_R", "disagreement_t_m", "disagreement_R", "raw_t_m", "raw_R",
                      "bound_t_m", "bound_R")


# --------------------------------------------------------------------------- running


def _judge(T: np.ndarray | None, T_gt: np.ndarray, converged: bool) -> dict[str, Any]:
    if T is None:
        return {"E_t": None, "E_R": None, "converged": bool(converged), "success": False, "silent_wrong": False,
                "refused": not converged}
    et, er = float(E_t(T_gt, T)), float(E_R(T_gt, T))
    return {"E_t": et, "E_R": er, "converged": bool(converged),
            "success": bool(converged and et < SUCCESS_T and er < SUCCESS_R),
            "silent_wrong": bool(converged and (et >= WRONG_T or er >= WRONG_R)), "refused": not converged}


def _uncertainty(u: Any) -> dict[str, float | None]:
    if u is None:
        return {k: None for k in UNCERTAINTY_FIELDS}
    d = asdict(u)
    return {k: float(d[k]) for k in UNCERTAINTY_FIELDS}


def _ours_row(r: Any, T_gt: np.ndarray, seconds: float) -> tuple[dict[str, Any], np.ndarray | None]:
    row = {"seconds": float(seconds), "failure": r.failure, "global": r.global_method, "degenerate": bool(r.degenerate),
           "fitness": float(r.fitness), **_judge(r.T_target_source, T_gt, r.converged), **_uncertainty(r.uncertainty)}
    shift = r.color_alignment or {}
    # the source's colour-to-depth shift (px) when it was applied, else None (mmpa_bt.registration.color_alignment)
    row["color_shift_px"] = shift.get("shift_px") if shift.get("applied") else None
    return row, r.T_target_source


def _sequence_rows(name: str, per_bin: int | None, seed: int, first: int,
                   progress: Callable[[str], None]) -> tuple[list[dict[str, Any]], dict[str, list[float]]]:
    """Rows (one per pair, a dict per method) of sequence ``name``; seconds of the target preparations."""
    from mmpa_bt.bench.real_data import choose_pairs, load_sequence
    from mmpa_bt.bench.reg_reference import register_reference
    from mmpa_bt.registration import RegistrationConfig, prepare_reference, register
    from mmpa_bt.rgbd import frame_to_cloud

    cfg = RegistrationConfig()
    frames = load_sequence(name)
    pairs = choose_pairs(name, frames, per_bin, seed=seed)
    prepared: dict[int, Any] = {}
    prepared_cloud: dict[int, Any] = {}
    prepare_s: dict[str, list[float]] = {"frame": [], "cloud": []}
    rows: list[dict[str, Any]] = []
    for n, pair in enumerate(pairs):
        target, source = frames[pair.target].frame, frames[pair.source].frame
        if pair.target not in prepared:
            t0 = time.perf_counter()
            prepared[pair.target] = prepare_reference(target, cfg, frame=target)
            prepare_s["frame"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            prepared_cloud[pair.target] = prepare_reference(frame_to_cloud(target, max_depth_m=cfg.max_depth_m), cfg)
            prepare_s["cloud"].append(time.perf_counter() - t0)
        prep, T_gt = prepared[pair.target], pair.T_target_source
        row: dict[str, Any] = {"pair": pair.name, "bin": pair.bin, "angle_deg": float(pair.angle_deg),
                               "translation_m": float(pair.translation_m)}
        estimates: dict[str, np.ndarray | None] = {}
        for method in (METHODS if (first + n) % 2 == 0 else METHODS[::-1]):
            t0 = time.perf_counter()
            if method == "ours":
                r = register(source, prep, config=cfg)
                row[method], estimates[method] = _ours_row(r, T_gt, time.perf_counter() - t0)
            elif method == "ours_init":
                r = register(source, prep, init_T_target_source=np.eye(4), config=cfg)
                row[method], estimates[method] = _ours_row(r, T_gt, time.perf_counter() - t0)
            elif method == "ours_cloud":
                r = register(frame_to_cloud(source, max_depth_m=cfg.max_depth_m), prepared_cloud[pair.target],
                             config=cfg)
                row[method], estimates[method] = _ours_row(r, T_gt, time.perf_counter() - t0)
            else:
                q = register_reference(source, target, prep.voxel_m, max_depth_m=cfg.max_depth_m, seed=cfg.seed)
                row[method] = {"seconds": float(time.perf_counter() - t0), "failure": q.failure,
                               **_judge(q.T_target_source, T_gt, q.T_target_source is not None)}
                estimates[method] = q.T_target_source
        row["ours_k2"] = None
        if row["ours"]["converged"]:
            t0 = time.perf_counter()
            r = register(source, prep, init_T_target_source=estimates["ours"], config=cfg)
            row["ours_k2"], _ = _ours_row(r, T_gt, time.perf_counter() - t0)
        To, Tf = estimates["ours"], estimates["reference"]
        row["ours_vs_reference"] = (None if To is None or Tf is None
                                    else {"E_t": float(E_t(Tf, To)), "E_R": float(E_R(Tf, To))})
        rows.append(row)
        progress(f"real {pair.name} {pair.bin} {pair.angle_deg:.1f} deg {pair.translation_m * 100:.1f} cm: "
                 + " | ".join(f"{m} {_brief(row[m])}" for m in METHODS))
    return rows, prepare_s


def _brief(d: dict[str, Any]) -> str:
    e = "-" if d["E_t"] is None else f"{d['E_t'] * 1000:.1f} mm"
    return f"{e} {'OK' if d['converged'] else 'NO'} {d['seconds']:.2f} s"


# --------------------------------------------------------------------------- figures


def _median(values: Sequence[float]) -> float | None:
    return float(np.median(values)) if len(values) else None


def _pct(values: Sequence[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if len(values) else None


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """``pairs, estimates, success_rate, silent_wrong, refused`` (fractions of pairs, with counts),
    ``E_t_median`` (m), ``E_R_median`` (over pairs with an estimate), ``median_s`` of one method's rows."""
    n = len(rows)
    est = [r for r in rows if r["E_t"] is not None]

    def rate(key: str) -> float | None:
        return float(sum(bool(r[key]) for r in rows) / n) if n else None

    return {"pairs": n, "estimates": len(est), "success_rate": rate("success"), "silent_wrong": rate("silent_wrong"),
            "refused": rate("refused"), "silent_wrong_n": int(sum(bool(r["silent_wrong"]) for r in rows)),
            "refused_n": int(sum(bool(r["refused"]) for r in rows)),
            "E_t_median": _median([r["E_t"] for r in est]), "E_R_median": _median([r["E_R"] for r in est]),
            "median_s": _median([r["seconds"] for r in rows])}


def _method_figures(rows: list[dict[str, Any]], method: str) -> dict[str, Any]:
    from mmpa_bt.bench.real_data import IPE_BINS, MOTION_BINS

    out = summary([r[method] for r in rows])
    out["by_bin"] = {b: summary([r[method] for r in rows if r["bin"] == b]) for b in MOTION_BINS}
    out["ipe_like"] = summary([r[method] for r in rows if r["bin"] in IPE_BINS])
    return out


def floor(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The ground-truth floor: E_t (m) / E_R of ours vs truth (median, 90th percentile) over pairs
    where ours and reference agree (E_t between them < AGREE_T, E_R < AGREE_R)."""
    agree = [r for r in rows if r["ours_vs_reference"] is not None and r["ours_vs_reference"]["E_t"] < AGREE_T
             and r["ours_vs_reference"]["E_R"] < AGREE_R]
    et, er = [r["ours"]["E_t"] for r in agree], [r["ours"]["E_R"] for r in agree]
    return {"pairs": len(agree), "of": int(sum(r["ours_vs_reference"] is not None for r in rows)),
            "E_t_median": _median(et), "E_t_p90": _pct(et, 90), "E_R_median": _median(er), "E_R_p90": _pct(er, 90)}


def _speed(rows: list[dict[str, Any]], prepare_s: dict[str, list[float]]) -> dict[str, Any]:
    from mmpa_bt.bench.real_data import IPE_BINS

    def med(method: str, bins: Sequence[str]) -> float | None:
        return _median([r[method]["seconds"] for r in rows if r["bin"] in bins])

    k2 = [r["ours_k2"] for r in rows if r["ours_k2"] is not None and r["bin"] in IPE_BINS]
    return {m: {"0.5-2deg": med(m, ("0.5-2deg",)), "ipe_like": med(m, IPE_BINS)} for m in ("ours_init", "ours")} | {
        "ours_k2": {"0.5-2deg": _median([r["ours_k2"]["seconds"] for r in rows
                                         if r["ours_k2"] is not None and r["bin"] == "0.5-2deg"]),
                    "ipe_like": _median([r["seconds"] for r in k2]), "ipe_like_pairs": len(k2),
                    "ipe_like_converged": float(np.mean([r["converged"] for r in k2])) if k2 else None,
                    "ipe_like_E_t_median": _median([r["E_t"] for r in k2 if r["E_t"] is not None])},
        "prepare_s": _median(prepare_s["frame"]), "prepare_cloud_s": _median(prepare_s["cloud"]),
        "targets": len(prepare_s["frame"])}


def sequence_figures(rows: list[dict[str, Any]], prepare_s: dict[str, list[float]]) -> dict[str, Any]:
    """All figures of one sequence (per method, per bin, IPE-like; agreement, floor, speed) and its rows."""
    out: dict[str, Any] = {m: _method_figures(rows, m) for m in METHODS}
    out["verdict_agreement"] = (float(np.mean([r["ours"]["converged"] == r["ours_cloud"]["converged"] for r in rows]))
                                if rows else None)
    out["floor"] = floor(rows)
    out["speed"] = _speed(rows, prepare_s)
    out["rows"] = rows
    return out


def pooled_figures(by_sequence: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """Figures over every sequence's pairs together: their number, the frame / cloud verdict agreement,
    the silent wrongs of ours and ours_cloud, and ours_k2's median seconds on IPE-like pairs."""
    from mmpa_bt.bench.real_data import IPE_BINS

    rows = [r for rs in by_sequence.values() for r in rs]
    agree = [r["ours"]["converged"] == r["ours_cloud"]["converged"] for r in rows]
    k2 = [r["ours_k2"]["seconds"] for r in rows if r["ours_k2"] is not None and r["bin"] in IPE_BINS]
    return {"pairs": len(rows), "verdict_agreement": float(np.mean(agree)) if rows else None,
            "verdict_agreement_n": int(sum(agree)),
            "silent_wrong_n": {m: int(sum(bool(r[m]["silent_wrong"]) for r in rows)) for m in ("ours", "ours_cloud")},
            "ours_k2_ipe_like_median_s": _median(k2), "ours_k2_ipe_like_pairs": len(k2)}


def _calibration_points(rows: list[dict[str, Any]], axis: str) -> list[tuple[float, float, float]]:
    """(E, raw, bound) of ``ours`` rows with an estimate and a bound whose failure is None or the
    uncertainty gate's (``uncertain...``); ``axis`` "t" (E_t, m) or "R" (E_R)."""
    err, raw, bound = ("E_t", "raw_t_m", "bound_t_m") if axis == "t" else ("E_R", "raw_R", "bound_R")
    out = []
    for r in rows:
        o = r["ours"]
        if o[err] is None or o[raw] is None or o[bound] is None:
            continue
        if o["failure"] is None or str(o["failure"]).startswith("uncertain"):
            out.append((o[err], o[raw], o[bound]))
    return out


#: the floors tried by the fit (E_t in m, E_R): bound = floor + scale x raw
FLOOR_GRID = {"t": [0.0025 * i for i in range(13)], "R": [0.005 * i for i in range(11)]}


def _fit(points: list[tuple[float, float, float]], axis: str) -> tuple[float, float] | None:
    """(floor, scale) of the bound ``floor + scale x raw`` that covers CAL_QUANTILE % of
    ``points`` with the smallest median bound (floors from FLOOR_GRID); None without points."""
    pts = [(e, raw) for e, raw, _ in points if raw > 0]
    if not pts:
        return None
    best: tuple[float, float, float] | None = None
    for a in FLOOR_GRID[axis]:
        k = float(np.percentile([max(e - a, 0.0) / raw for e, raw in pts], CAL_QUANTILE))
        width = float(np.median([a + k * raw for _, raw in pts]))
        if best is None or width < best[0]:
            best = (width, a, k)
    return best[1], best[2]


def _within(points: list[tuple[float, float, float]], fit: tuple[float, float] | None) -> float | None:
    """Fraction with E <= floor + scale x raw, or (``fit`` None) E <= the shipped bound."""
    if not points:
        return None
    return float(np.mean([e <= (b if fit is None else fit[0] + fit[1] * raw) for e, raw, b in points]))


def calibration(by_sequence: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """Held-out calibration of the predicted bound of ``ours``, leave one sequence out.

    For each sequence S and each of translation (``raw_t_m``, ``bound_t_m``, E_t) and rotation
    (``raw_R``, ``bound_R``, E_R): (``floor``, ``k``) of ``floor + k x raw`` fitted by
    :func:`_fit` on the other sequences' eligible pairs (an estimate with a bound, failure None or
    ``uncertain...``); ``within_k`` = fraction of S's eligible pairs inside that bound;
    ``within_bound`` = the same with the shipped bound. ``pooled``: the fit and within_bound over
    all sequences, and ``fit_<train>``: the fit on every sequence but fr1_plant (how the shipped
    config values were chosen)."""
    out: dict[str, Any] = {"quantile": CAL_QUANTILE, "by_sequence": {s: {} for s in by_sequence}, "pooled": {}}
    for axis in ("t", "R"):
        pts = {s: _calibration_points(rows, axis) for s, rows in by_sequence.items()}
        for s, held in pts.items():
            fit_on = [p for other, ps in pts.items() if other != s for p in ps]
            fit = _fit(fit_on, axis)
            out["by_sequence"][s] |= {f"n_{axis}": len(held), f"n_fit_{axis}": len(fit_on),
                                      f"floor_{axis}": None if fit is None else fit[0],
                                      f"k_{axis}": None if fit is None else fit[1],
                                      f"within_k_{axis}": None if fit is None else _within(held, fit),
                                      f"within_bound_{axis}": _within(held, None)}
        every = [p for ps in pts.values() for p in ps]
        pooled = _fit(every, axis)
        train = _fit([p for s, ps in pts.items() if s != "fr1_plant" for p in ps], axis)
        out["pooled"] |= {f"n_{axis}": len(every), f"fit_{axis}": None if pooled is None else list(pooled),
                          f"fit_without_plant_{axis}": None if train is None else list(train),
                          f"within_bound_{axis}": _within(every, None)}
    return out


def run_real(per_bin: int | None, sequences: Sequence[str] | None = None, seed: int = 0,
             progress: Callable[[str], None] = print) -> dict[str, Any]:
    """Run the suite over ``sequences`` (default: all of SEQUENCES); ``{sequence: figures, "pooled",
    "calibration", "definitions"}``, JSON-serialisable."""
    from mmpa_bt.bench.real_data import SEQUENCES

    names = list(SEQUENCES) if sequences is None else list(sequences)
    unknown = [s for s in names if s not in SEQUENCES]
    if unknown or not names:
        raise ValueError(f"real suite: unknown or no sequences {unknown or names} (known: {', '.join(SEQUENCES)})")
    out: dict[str, Any] = {}
    all_rows: dict[str, list[dict[str, Any]]] = {}
    first = 0
    for name in names:
        rows, prepare_s = _sequence_rows(name, per_bin, seed, first, progress)
        first += len(rows)
        all_rows[name] = rows
        out[name] = sequence_figures(rows, prepare_s)
    out["pooled"] = pooled_figures(all_rows)
    out["calibration"] = calibration(all_rows)
    out["definitions"] = {"SUCCESS_T": SUCCESS_T, "SUCCESS_R": SUCCESS_R, "WRONG_T": WRONG_T, "WRONG_R": WRONG_R,
                          "AGREE_T": AGREE_T, "AGREE_R": AGREE_R, "per_bin": per_bin, "seed": seed,
                          "sequences": names}
    return out
