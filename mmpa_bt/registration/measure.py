"""How well a transform explains the data: the coarse score of a candidate and the overlap
measurements of an estimate (fitness, coverage, colour agreement).

All transforms are ``T_target_source`` (4x4, source camera frame -> target camera frame);
distances in metres, colours in [0, 1]. ``score_index`` is the level the scores and the
coverage are taken at: the second (the capped source is denser than its correspondence
distance there), or the only one.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from mmpa_bt.registration.config import RegistrationConfig
from mmpa_bt.registration.icp import evaluate
from mmpa_bt.registration.prepare import Level, PreparedReference
from mmpa_bt.registration.source import Source

__all__ = ["score_index", "score", "source_fitness", "target_coverage", "Measurement", "Measurer"]


def score_index(ref: PreparedReference) -> int:
    """The level scores and coverage are taken at: 1 (the second), or 0 with a single level."""
    return 1 if len(ref.levels) > 1 else 0


def score(src: Source, ref: PreparedReference, cfg: RegistrationConfig, T: np.ndarray) -> float:
    """The fraction of source points (score level) with a target point within the level's
    correspondence distance and, coloured, agreeing in colour within ``color_tolerance``."""
    i = score_index(ref)
    tol = cfg.color_tolerance if src.colored else None
    fit, _, cfit = evaluate(src.levels[i], ref.levels[i], T, cfg.icp_distance(ref.levels[i].voxel_m), tol)
    return cfit if cfit is not None else fit


def _within(dist: np.ndarray, distance_m: float | np.ndarray) -> np.ndarray:
    """The matches of a bounded KD-tree query that lie within their (per-point) distance."""
    return np.isfinite(dist) & (dist <= distance_m)


def source_fitness(src: Level, tgt: Level, T: np.ndarray, distance_m: float | np.ndarray) -> tuple[float, float]:
    """(fitness, inlier rmse m): the fraction of source points with a target point within
    ``distance_m`` (m; one per source point, or one for all) after ``T``, and their RMS distance."""
    if len(src.points) == 0:
        return 0.0, 0.0
    P = src.points @ T[:3, :3].T + T[:3, 3]
    dist, _ = tgt.nearest(P, distance_m)
    near = np.isfinite(dist)
    rmse = float(np.sqrt(np.mean(dist[near] ** 2))) if near.any() else 0.0
    return float(near.mean()), rmse


def target_coverage(src: Level, tgt: Level, distance_m: float | np.ndarray, T_target_source: np.ndarray,
                    colored: bool, color_tolerance: float) -> tuple[float, float | None, float]:
    """Fraction of target points with a transformed source point within ``distance_m`` (m; one
    per target point, or one for all), and (coloured) the fraction whose nearest such point also
    matches in colour, and the correlation of target and source intensities over those pairs
    (0 when undefined)."""
    from scipy.spatial import cKDTree

    src_pts = src.points @ T_target_source[:3, :3].T + T_target_source[:3, 3]
    if len(src_pts) == 0 or len(tgt.points) == 0:
        return 0.0, (0.0 if colored else None), 0.0
    # the source is capped: judge coverage on target points at the source's sampling density
    dist, idx = cKDTree(src_pts).query(tgt.points, k=1, distance_upper_bound=float(np.max(distance_m)),
                                       workers=-1)
    near = _within(dist, distance_m)
    coverage = float(near.mean())
    if not colored:
        return coverage, None, 0.0
    dc = np.linalg.norm(tgt.colors[near] - src.colors[idx[near]], axis=1)
    corr = 0.0
    if np.count_nonzero(near) > 10:
        a, b = tgt.intensity[near], src.intensity[idx[near]]
        if a.std() > 1e-6 and b.std() > 1e-6:
            corr = float(np.corrcoef(a, b)[0, 1])
    color_coverage = float(np.count_nonzero(dc < color_tolerance) / len(tgt.points))
    return coverage, color_coverage, corr


class Measurement(NamedTuple):
    """The overlap of an estimate. ``fitness``: fraction of finest source points with a target
    point within the finest distance, ``inlier_rmse`` (m) their RMS distance; ``coverage``,
    ``color_coverage`` (None colourless), ``color_correlation``: see :func:`target_coverage`."""

    fitness: float
    inlier_rmse: float
    coverage: float
    color_coverage: float | None
    color_correlation: float

    @property
    def overlap(self) -> float:
        """The larger of fitness and coverage (a wide view that contains the taught scene overlaps)."""
        return max(self.fitness, self.coverage)


class Measurer:
    """:class:`Measurement` of transforms for one source and reference, each transform measured once."""

    def __init__(self, src: Source, ref: PreparedReference, cfg: RegistrationConfig) -> None:
        self.src, self.ref, self.cfg = src, ref, cfg
        self._measured: dict[bytes, Measurement] = {}

    def __call__(self, T: np.ndarray) -> Measurement:
        key = T.tobytes()
        if key not in self._measured:
            src, ref, cfg = self.src, self.ref, self.cfg
            # noise-aware: a far point counts within its depth noise (cfg.overlap_distance)
            fit, rmse = source_fitness(src.fine, ref.fine, T,
                                       cfg.overlap_distance(ref.fine.voxel_m, src.fine.points[:, 2]))
            # the finest (capped) source against the target at the score level
            lv = ref.levels[score_index(ref)]
            self._measured[key] = Measurement(fit, rmse, *target_coverage(
                src.fine, lv, cfg.overlap_distance(lv.voxel_m, lv.points[:, 2]), T, src.colored,
                cfg.color_tolerance))
        return self._measured[key]

    def overlap(self, T: np.ndarray) -> float:
        """The overlap of ``T`` (see :attr:`Measurement.overlap`)."""
        return self(T).overlap
