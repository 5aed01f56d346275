"""How far an estimate may be from the truth: a bound that can be checked against real ground truth.

Two parts, combined as ``raw = sqrt(sigma^2 + disagreement^2)`` and made a 95 % bound
``floor + scale x raw`` by the config's ``uncertainty_floor_*`` and ``uncertainty_scale_*``
(fitted on real sequences, see :class:`~mmpa_bt.registration.config.RegistrationConfig`):

- *precision* ``sigma``: the covariance ``s^2 A^-1`` of point-to-plane ICP at the estimate, ``A``
  the Gauss-Newton information of the finest level's correspondences and ``s^2`` their mean
  squared plane residual. It is what the data's noise allows, and it is optimistic (neighbouring
  residuals are correlated), hence the scale.
- *agreement* ``disagreement``: the estimate is re-estimated from itself with the cue its final
  level did not use: colour (coloured ICP, Park et al. 2017) when it ended geometric, geometry
  (along the directions it constrains) when it ended coloured. A right pose satisfies both, so
  they stay together; a pose that fits one cue in the wrong place (a partial view slid along
  the scene, a near-miss of a repeated structure) is pulled away by the other. When the
  pipeline also refined an independent method's estimate (the image stage beside FGR), their
  distance counts too (the larger of the two).

Errors are stated as the paper's metrics of ``T_target_source``: translation E_t (metres, the
source camera origin in the target frame, so rotation uncertainty counts with its lever arm)
and rotation E_R (``||I - R_gt R^T||_F``, about sqrt(2) x the angle in radians).
"""

from __future__ import annotations

import numpy as np

from mmpa_bt.geometry import E_R, E_t
from mmpa_bt.registration.config import RegistrationConfig
from mmpa_bt.registration.icp import correspond, icp
from mmpa_bt.registration.prepare import PreparedReference
from mmpa_bt.registration.result import PoseUncertainty
from mmpa_bt.registration.source import Source

__all__ = ["pose_uncertainty", "precision"]


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def precision(src: Source, ref: PreparedReference, cfg: RegistrationConfig, T: np.ndarray) -> tuple[float, float]:
    """(sigma of E_t in m, sigma of E_R) of point-to-plane ICP at ``T`` on the finest level.

    The twist ``(omega, t)`` is about the target frame origin (left perturbation
    ``T <- exp(xi) T``), so the translation of ``T`` moves by ``t - [t_T]x omega``."""
    lv = ref.fine
    c = correspond(src.fine.points, lv, T, cfg.icp_distance(lv.voxel_m))
    if len(c.p) < 12:
        return float("inf"), float("inf")
    n = lv.normals[c.tgt_index]
    r = np.einsum("ij,ij->i", c.p - lv.points[c.tgt_index], n)
    J = np.hstack([np.cross(c.p, n), n])
    A = J.T @ J
    s2 = float(np.sum(r * r) / max(len(r) - 6, 1))
    try:
        cov = s2 * np.linalg.inv(A)
    except np.linalg.LinAlgError:
        return float("inf"), float("inf")
    J_t = np.hstack([-_skew(T[:3, 3]), np.eye(3)])
    var_t = float(np.trace(J_t @ cov @ J_t.T))
    var_w = float(np.trace(cov[:3, :3]))
    if not (np.isfinite(var_t) and np.isfinite(var_w)) or var_t < 0 or var_w < 0:
        return float("inf"), float("inf")
    return float(np.sqrt(var_t)), float(np.sqrt(2.0 * var_w))


def _re_estimate(src: Source, ref: PreparedReference, cfg: RegistrationConfig, T: np.ndarray,
                 final_colored: bool) -> np.ndarray | None:
    """``T`` re-estimated at the finest level with the other cue (see the module docstring);
    None when there is no other cue (colourless data ending geometric) or ICP finds too little."""
    lv = ref.fine
    if not final_colored and not src.colored:
        return None
    try:
        out = icp(src.fine, lv, T, cfg.icp_distance(lv.voxel_m), cfg.uncertainty_iterations,
                  not final_colored, cfg.lambda_geometric, cfg.icp_tolerance,
                  weak_eigenvalue=cfg.flat_refine_eigenvalue if final_colored else None)
    except RuntimeError:
        return None
    return out.T


def pose_uncertainty(src: Source, ref: PreparedReference, cfg: RegistrationConfig, T: np.ndarray,
                     final_colored: bool, cross: tuple[str, np.ndarray] | None = None) -> PoseUncertainty:
    """The predicted error bound of the estimate ``T`` (``T_target_source``).

    ``final_colored``: the finest ICP level that produced ``T`` used the colour term; ``cross``:
    (method name, its refined estimate) of an independent method, when one was run."""
    sigma_t, sigma_R = precision(src, ref, cfg, T)
    other = _re_estimate(src, ref, cfg, T, final_colored)
    d_t, d_R = (0.0, 0.0) if other is None else (E_t(T, other), E_R(T, other))
    m_t, m_R = (0.0, 0.0) if cross is None else (E_t(T, cross[1]), E_R(T, cross[1]))
    raw_t = float(np.hypot(sigma_t, max(d_t, m_t)))
    raw_R = float(np.hypot(sigma_R, max(d_R, m_R)))
    return PoseUncertainty(sigma_t_m=sigma_t, sigma_R=sigma_R, disagreement_t_m=d_t, disagreement_R=d_R,
                           method_disagreement_t_m=m_t, method_disagreement_R=m_R,
                           cross_checked_by=None if cross is None else cross[0],
                           raw_t_m=raw_t, raw_R=raw_R,
                           bound_t_m=cfg.uncertainty_floor_t_m + cfg.uncertainty_scale_t * raw_t,
                           bound_R=cfg.uncertainty_floor_R + cfg.uncertainty_scale_R * raw_R)
