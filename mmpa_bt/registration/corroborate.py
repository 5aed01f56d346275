"""The corroboration rule: below ``confident_overlap`` one method's answer is not trusted.

A partial view (e.g. a base turned by 25-35 deg) can fit the wrong place well. When the
refined estimate overlaps the target by less than ``confident_overlap``, every independent
method (``init``, ``fgr``, ``image``) has its say, every candidate is refined through all
levels, and a pose is kept only when two METHODS reach it: their refined estimates move the
finest source points by at most ``agree_distance_factor`` finest voxels (RMS). Runs of FGR
with other seeds are not a second opinion, but they are more draws: up to
``corroboration_fgr_retries`` more are made while nothing is corroborated. Transforms are
``T_target_source`` (source -> target camera frame, metres).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mmpa_bt.geometry import inv_T, rotation_angle_deg, translation_norm
from mmpa_bt.registration.candidate import FGR, IMAGE, Candidate, Method, Refined, Scored
from mmpa_bt.registration.config import RegistrationConfig
from mmpa_bt.registration.global_stage import GlobalMethods
from mmpa_bt.registration.measure import Measurer
from mmpa_bt.registration.refine import coarse_refine, refine_levels

__all__ = ["rms_displacement", "corroborated", "Corroboration", "corroborate", "small_correction", "cross_check"]


def rms_displacement(T_a: np.ndarray, T_b: np.ndarray, points: np.ndarray) -> float:
    """RMS distance (m) between ``points`` moved by ``T_a`` and by ``T_b``."""
    d = points @ (T_a[:3, :3] - T_b[:3, :3]).T + (T_a[:3, 3] - T_b[:3, 3])
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1)))) if len(points) else 0.0


def corroborated(refined: dict[Candidate, Refined], points: np.ndarray, tolerance_m: float,
                 overlap_of: Callable[[np.ndarray], float]) -> tuple[Candidate | None, list[str]]:
    """The refined candidate that another METHOD (``init``, ``fgr`` with any seed, ``image``)
    reaches too, the best overlap first: (it, the names of the methods that agree), or (None, []).

    Two estimates agree when they move ``points`` (source frame, m) by at most
    ``tolerance_m`` RMS; runs of one method with other seeds are not independent evidence."""
    best: tuple[float, Candidate, list[str]] | None = None
    for candidate, (T_a, _) in refined.items():
        groups = sorted({other.method.value for other, (T_b, _) in refined.items()
                         if rms_displacement(T_a, T_b, points) <= tolerance_m})
        if len(groups) >= 2:
            ov = overlap_of(T_a)
            if best is None or ov > best[0]:
                best = (ov, candidate, groups)
    return (best[1], best[2]) if best is not None else (None, [])


@dataclass
class Corroboration:
    """Outcome of :func:`corroborate`: the ``chosen`` candidate (None: nothing corroborated),
    the methods that agree on it, and every refined candidate."""

    chosen: Candidate | None
    groups: list[str]
    refined: dict[Candidate, Refined]


def corroborate(first: Candidate, first_refined: Refined, candidates: dict[Candidate, Scored],
                methods: GlobalMethods, measurer: Measurer, planar: bool) -> Corroboration:
    """Run the methods not run yet, refine every candidate (adding to ``candidates``), and
    look for two methods that agree (:func:`corroborated`), with more FGR draws while none do.

    ``first``: the candidate refined already (``first_refined``); ``planar``: the target is flat."""
    src, ref, cfg = methods.src, methods.ref, methods.cfg
    for candidate in (FGR, IMAGE):          # every independent method has its say
        if (candidate in candidates or candidate in methods.tried
                or (candidate == IMAGE and not methods.image_ok)):
            continue
        T_g = methods.run(candidate)
        if T_g is not None and (got := coarse_refine(T_g, src, ref, cfg,
                                                      refine=candidate.method is not Method.IMAGE)) is not None:
            candidates[candidate] = got
    refined = {first: first_refined}
    tolerance_m = cfg.agree_distance_factor * ref.fine.voxel_m
    points = src.fine.points

    def refine_once(candidate: Candidate) -> None:
        """Refine ``candidate``, or reuse the refinement of a candidate that started where it starts."""
        T_start = candidates[candidate].T
        same = next((c for c in refined
                     if rms_displacement(candidates[c].T, T_start, points) <= 0.1 * tolerance_m), None)
        if same is not None:
            refined[candidate] = refined[same]
            return
        with contextlib.suppress(RuntimeError):
            refined[candidate] = refine_levels(T_start, src, ref, cfg, planar=planar,
                                               flat_from_image=planar and candidate.method is Method.IMAGE)

    for candidate in candidates:
        if candidate not in refined:
            refine_once(candidate)
    chosen, groups = corroborated(refined, points, tolerance_m, measurer.overlap)
    # FGR samples its tuples at random: a hard view gets more draws before it is refused
    retry = cfg.fgr_retries
    while chosen is None and retry < cfg.fgr_retries + cfg.corroboration_fgr_retries:
        retry += 1
        candidate = Candidate(Method.FGR, retry)
        T_g = methods.run(candidate)
        if T_g is None or (got := coarse_refine(T_g, src, ref, cfg)) is None:
            continue
        candidates[candidate] = got
        refine_once(candidate)
        chosen, groups = corroborated(refined, points, tolerance_m, measurer.overlap)
    return Corroboration(chosen, groups, refined)


def small_correction(T_guess: np.ndarray | None, T: np.ndarray, cfg: RegistrationConfig) -> bool:
    """``T`` moved the given guess by less than ``cross_check_min_deg`` and ``cross_check_min_m``
    (IPE's later iterations: ICP from the guess stays in its basin); False without a guess."""
    if T_guess is None:
        return False
    D = inv_T(T_guess) @ T
    return rotation_angle_deg(D) < cfg.cross_check_min_deg and translation_norm(D) < cfg.cross_check_min_m


def cross_check(candidates: dict[Candidate, Scored], methods: GlobalMethods, planar: bool) -> Refined | None:
    """The image stage's estimate (run now unless run already), refined through the levels, or
    None when it finds none or ICP fails: a second, independent estimate of the pose.

    Scored as is (it is finer than the coarsest level) and added to ``candidates``."""
    src, ref, cfg = methods.src, methods.ref, methods.cfg
    if IMAGE not in candidates:
        if IMAGE in methods.tried:
            return None
        T_img = methods.run(IMAGE)
        if T_img is None or (got := coarse_refine(T_img, src, ref, cfg, refine=False)) is None:
            return None
        candidates[IMAGE] = got
    try:
        return refine_levels(candidates[IMAGE].T, src, ref, cfg, planar=planar, flat_from_image=planar)
    except RuntimeError:
        return None
