"""Coloured point-to-plane ICP against a prepared target level, its information and degeneracy.

Objective (Park, Zhou, Koltun 2017, "Colored Point Cloud Registration Revisited"):
``lambda * sum r_G^2 + (1 - lambda) * sum r_C^2`` with the geometric residual
``r_G = n_q . (T p - q)`` and the colour residual ``r_C = I_q + g_q . (T p - q) - I_p``
(``g_q`` the target's tangent-plane intensity gradient), linearised in a left twist
``xi = (omega, t)`` (rotation first, Open3D's order): ``T <- exp(xi) T``. Gauss-Newton
with a small Levenberg damping, so a rank-deficient problem (a plane) stays finite;
correspondences are nearest neighbours in the target's prebuilt KD-tree within a
distance. All in the target (camera 0) frame, metres.

:func:`analyse_constraints` normalises the final Gauss-Newton information (points
centred, rotations scaled by the cloud radius, colour gradients times the voxel) so that
its eigenvalues are comparable across scenes and scales; a small one names a direction
the data do not constrain (a plane of one colour: in-plane translation and rotation
about the normal).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mmpa_bt.registration.prepare import Level

__all__ = ["IcpOutcome", "Constraints", "icp", "evaluate", "analyse_constraints", "twist_to_T", "CYCLE_COSINE",
           "CYCLE_RATIO"]

#: two successive updates form a cycle when they point opposite ways (cosine at most this) ...
CYCLE_COSINE = -0.9
#: ... with lengths within this factor of each other (an overshoot that converges shrinks faster)
CYCLE_RATIO = 2.0


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product (faster than np.cross for (N, 3) arrays)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def twist_to_T(xi: np.ndarray) -> np.ndarray:
    """exp of a twist ``(omega, t)`` (rad, m) as a 4x4 (rotation by Rodrigues, translation as is)."""
    w, t = xi[:3], xi[3:]
    theta = float(np.linalg.norm(w))
    T = np.eye(4)
    if theta > 1e-12:
        k = w / theta
        Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        T[:3, :3] = np.eye(3) + np.sin(theta) * Kx + (1 - np.cos(theta)) * Kx @ Kx
    T[:3, 3] = t
    return T


@dataclass
class Correspondences:
    """Matched pairs at one transform: transformed source points, target indices, residual mask.

    ``moved`` is every source point in the target frame. ``nearest_m`` is, per source point, the
    distance to its nearest target point (m), or a lower bound of it that already exceeds the
    search distance; a later search from a nearby transform uses them to skip points that cannot
    have come within reach (see :func:`correspond`)."""

    p: np.ndarray           # (M, 3) source points in the target frame
    src_index: np.ndarray   # (M,)
    tgt_index: np.ndarray   # (M,)
    distance: np.ndarray    # (M,)
    n_source: int
    moved: np.ndarray       # (N, 3)
    nearest_m: np.ndarray   # (N,)


#: relative margin on the skip test of :func:`correspond` (rounding of the distances)
_SKIP_MARGIN = 1e-9


def correspond(src_pts: np.ndarray, tgt: Level, T: np.ndarray, max_distance_m: float,
               previous: Correspondences | None = None) -> Correspondences:
    """The pairs of ``src_pts`` (source frame, m) moved by ``T`` with their nearest ``tgt`` points
    within ``max_distance_m``.

    ``previous``: the answer for the same points at an earlier transform (the ICP iteration
    before). A point's nearest distance changes by at most how far the point moved, so a point
    whose earlier distance minus its move still exceeds ``max_distance_m`` is not searched again:
    it cannot have a pair. The pairs are exactly those of a full search.

    The last two answers of a level are kept (read-only): the verdict asks the finest level again
    at the final estimate (precision, constraints, the re-estimate's first iteration), and the same
    question gets the same pairs without a search."""
    key = (T.tobytes(), float(max_distance_m))
    recent = tgt.recent_correspondences
    for points, k, c in recent:
        if points is src_pts and k == key:
            return c
    P = src_pts @ T[:3, :3].T + T[:3, 3]
    n = len(P)
    index = tgt.nearest_index()
    if previous is not None and len(previous.moved) == n:
        nearest_m = previous.nearest_m - np.sqrt(np.sum((P - previous.moved) ** 2, axis=1))
        ask = np.flatnonzero(~(nearest_m > max_distance_m * (1.0 + _SKIP_MARGIN)))
        nearest_idx = np.full(n, len(tgt.points), dtype=np.int64)
        nearest_m[ask], nearest_idx[ask] = index.nearest(P[ask])
    else:
        nearest_m, nearest_idx = index.nearest(P)
    m = nearest_m <= max_distance_m
    si = np.flatnonzero(m)
    c = Correspondences(p=P[m], src_index=si, tgt_index=nearest_idx[m], distance=nearest_m[m], n_source=n,
                        moved=P, nearest_m=nearest_m)
    for a in (c.p, c.src_index, c.tgt_index, c.distance, c.moved, c.nearest_m):
        a.flags.writeable = False
    tgt.recent_correspondences = [(src_pts, key, c)] + recent[:1]
    return c


def evaluate(src: Level, tgt: Level, T: np.ndarray, max_distance_m: float, color_tolerance: float | None = None
             ) -> tuple[float, float, float | None]:
    """(fitness, inlier rmse m, colour fitness or None): the fraction of source points with a
    target point within ``max_distance_m`` (and, coloured, whose colours agree within tolerance)."""
    c = correspond(src.points, tgt, T, max_distance_m)
    if c.n_source == 0:
        return 0.0, 0.0, None
    fitness = len(c.p) / c.n_source
    rmse = float(np.sqrt(np.mean(c.distance ** 2))) if len(c.p) else 0.0
    cfit = None
    if color_tolerance is not None and src.colors is not None and tgt.colors is not None:
        dc = np.linalg.norm(src.colors[c.src_index] - tgt.colors[c.tgt_index], axis=1)
        cfit = float(np.count_nonzero(dc < color_tolerance) / c.n_source)
    return fitness, rmse, cfit


def _weighted_system(c: Correspondences, src: Level, tgt: Level, colored: bool, wg: float, wc: float,
                     depth_noise_per_m2: float) -> tuple[np.ndarray, np.ndarray]:
    """The weighted Gauss-Newton rows ``J`` (geometric rows, then colour rows when ``colored``) and
    residuals ``r`` of the pairs ``c``, written into one array each (no stacking copies).

    Geometric row ``wg * s * [p x n, n]``, residual ``wg * s * n . (p - q)``; colour row
    ``wc * s * [p x g, g]``, residual ``wc * s * (I_q + g . (p - q) - I_p)``; ``s`` the pair's
    depth-noise weight (see :func:`icp`)."""
    m = len(c.p)
    J = np.empty((2 * m if colored else m, 6))
    r = np.empty(len(J))
    q = tgt.points[c.tgt_index]
    n = tgt.normals[c.tgt_index]
    diff = c.p - q
    # per-pair weight sqrt(v^2 / (v^2 + sigma(z)^2)); 1 everywhere when depth_noise_per_m2 is 0
    sigma = depth_noise_per_m2 * np.square(q[:, 2])
    sw = np.sqrt(tgt.voxel_m ** 2 / (tgt.voxel_m ** 2 + sigma * sigma))
    w = wg * sw
    Jg = J[:m]
    Jg[:, :3] = _cross(c.p, n)
    Jg[:, 3:] = n
    Jg *= w[:, None]
    r[:m] = w * np.einsum("ij,ij->i", diff, n)
    if colored:
        g = tgt.gradient[c.tgt_index]
        w = wc * sw
        Jc = J[m:]
        Jc[:, :3] = _cross(c.p, g)
        Jc[:, 3:] = g
        Jc *= w[:, None]
        r[m:] = w * (tgt.intensity[c.tgt_index] + np.einsum("ij,ij->i", diff, g) - src.intensity[c.src_index])
    return J, r


@dataclass
class IcpOutcome:
    """One ICP level's result: transform, iterations run, and the final linear system."""

    T: np.ndarray
    iterations: int
    converged_early: bool
    n_correspondences: int
    information: np.ndarray        # 6x6, lambda-weighted Gauss-Newton J^T J at the last iterate
    cycled: bool = False           # stopped midway in a cycle (see :func:`icp`)


def icp(src: Level, tgt: Level, T_init: np.ndarray, max_distance_m: float, max_iterations: int, colored: bool,
        lambda_geometric: float, tolerance: float, min_correspondences: int = 6,
        weak_eigenvalue: float | None = None, depth_noise_per_m2: float = 0.0) -> IcpOutcome:
    """Gauss-Newton coloured (or point-to-plane) ICP of ``src`` onto ``tgt`` from ``T_init``.

    The update is solved in normalised coordinates (about the matched points' centroid,
    rotations scaled by their RMS radius). ``weak_eigenvalue``: when set, update components
    along eigen-directions of the normalised per-pair information below it are dropped
    (degeneracy-aware ICP: a flat scene keeps its in-plane pose from the initial estimate).
    Stops when an update moves less than ``tolerance`` (rad and m) or after
    ``max_iterations``, or in a cycle: when an update undoes the previous one (opposite
    directions, :data:`CYCLE_COSINE`, similar lengths, :data:`CYCLE_RATIO`), the correspondences
    alternate between two sets whose solutions are each other's start, and further iterations
    only swap the two poses (on real frames for up to all 30 iterations of a coarse level); it
    then takes half the update, the pose midway, and stops. Raises ``RuntimeError`` when fewer than ``min_correspondences``
    pairs are found (the caller turns it into a status). ``depth_noise_per_m2``: each pair is
    weighted by ``v^2 / (v^2 + sigma(z)^2)``, ``v`` the target level's voxel and
    ``sigma(z) = depth_noise_per_m2 * z^2`` the depth noise at the target point's depth (m): far,
    noisy points (a wall metres behind the scene) pull less than near ones (0: unweighted)."""
    T = np.array(T_init, dtype=float)
    lam = float(lambda_geometric) if colored else 1.0
    wg, wc = np.sqrt(lam), np.sqrt(max(1.0 - lam, 0.0))
    A = np.zeros((6, 6))
    n_corr = 0
    it = 0
    early = cycled = False
    previous_xi: np.ndarray | None = None
    c = None
    for it in range(1, max_iterations + 1):  # noqa: B007  (`it` is reported after the loop)
        c = correspond(src.points, tgt, T, max_distance_m, previous=c)
        n_corr = len(c.p)
        if n_corr < min_correspondences:
            raise RuntimeError(f"only {n_corr} correspondences within {max_distance_m * 1000:.1f} mm")
        J, r = _weighted_system(c, src, tgt, colored, wg, wc, depth_noise_per_m2)
        A = J.T @ J
        b = J.T @ r
        # normalised twist (omega * L, t + omega x c): S maps it to the plain one
        centroid = c.p.mean(axis=0)
        L = float(np.sqrt(np.mean(np.sum((c.p - centroid) ** 2, axis=1)))) or 1.0
        S = np.eye(6)
        S[:3, :3] /= L
        Cx = np.array([[0, -centroid[2], centroid[1]], [centroid[2], 0, -centroid[0]], [-centroid[1], centroid[0], 0]])
        S[3:, :3] = Cx / L                       # t = t' - omega x c = t' + [c]x omega
        An = S.T @ A @ S
        bn = S.T @ b
        damping = 1e-9 * max(np.trace(An) / 6.0, 1e-12)
        if weak_eigenvalue is not None:
            w, V = np.linalg.eigh(An / n_corr)
            keep = V[:, w >= weak_eigenvalue]
            xn = -keep @ ((keep.T @ bn) / np.maximum(w[w >= weak_eigenvalue] * n_corr, 1e-18))
        else:
            xn = -np.linalg.solve(An + damping * np.eye(6), bn)
        xi = S @ xn
        if not np.all(np.isfinite(xi)):
            raise RuntimeError("ICP update is not finite")
        if previous_xi is not None and _undoes(xi, previous_xi):
            T = twist_to_T(0.5 * xi) @ T
            early = cycled = True
            break
        T = twist_to_T(xi) @ T
        if np.max(np.abs(xi)) < tolerance:
            early = True
            break
        previous_xi = xi
    return IcpOutcome(T=T, iterations=it, converged_early=early, n_correspondences=n_corr, information=A,
                      cycled=cycled)


def _undoes(xi: np.ndarray, previous: np.ndarray) -> bool:
    """The update ``xi`` points back along ``previous`` with a similar length (see :func:`icp`)."""
    a, b = float(np.linalg.norm(xi)), float(np.linalg.norm(previous))
    if a == 0.0 or b == 0.0:
        return False
    return float(xi @ previous) <= CYCLE_COSINE * a * b and 1.0 / CYCLE_RATIO <= a / b <= CYCLE_RATIO


@dataclass
class Constraints:
    """How well the data constrain the 6 DoF at the estimate.

    ``eigenvalues`` (ascending) of the normalised information (dimensionless, per point);
    ``weak_directions`` names the eigenvectors below the threshold (target camera frame);
    ``geometric_min`` the smallest eigenvalue of the geometric part alone.
    """

    eigenvalues: np.ndarray
    weak_directions: list[str]
    geometric_min: float
    radius_m: float

    @property
    def degenerate(self) -> bool:
        return bool(self.weak_directions)


def _describe(v: np.ndarray) -> str:
    rot, trans = v[:3], v[3:]
    if np.linalg.norm(rot) >= np.linalg.norm(trans):
        a = rot / np.linalg.norm(rot)
        return f"rotation about [{a[0]:+.2f}, {a[1]:+.2f}, {a[2]:+.2f}]"
    a = trans / np.linalg.norm(trans)
    return f"translation along [{a[0]:+.2f}, {a[1]:+.2f}, {a[2]:+.2f}]"


def analyse_constraints(geo: tuple[Level, Level, float], col: tuple[Level, Level, float] | None, T: np.ndarray,
                        color_weight: float, min_eigenvalue: float) -> Constraints:
    """Normalised information at ``T``; eigen-directions below ``min_eigenvalue`` are weak.

    ``geo`` and ``col``: (source level, target level, correspondence distance) for the
    geometric and (None: colourless) the colour part; the geometric part is best taken at
    a level whose normals are smooth (noise in normals looks like in-plane constraint),
    the colour part at the finest level (fine print vanishes in coarse voxels).
    Rows per pair: geometric ``[(p' x n), n]`` and colour ``sqrt(color_weight) * v *
    [(p' x g), g]`` with ``p' = (p - centroid) / radius`` and ``v`` the colour level's voxel
    (a colour edge counts as the intensity change per voxel); each part is divided by its
    number of pairs."""
    src, tgt, dist = geo
    c = correspond(src.points, tgt, T, dist)
    if len(c.p) < 6:
        return Constraints(np.zeros(6), ["all: fewer than 6 correspondences"], 0.0, 0.0)
    centroid = c.p.mean(axis=0)
    radius = float(np.sqrt(np.mean(np.sum((c.p - centroid) ** 2, axis=1)))) or 1.0
    pn = (c.p - centroid) / radius
    n = tgt.normals[c.tgt_index]
    Jg = np.hstack([_cross(pn, n), n])
    Hg = Jg.T @ Jg / len(pn)
    H = Hg.copy()
    if col is not None:
        cs, ct, cd = col
        cc = correspond(cs.points, ct, T, cd)
        if len(cc.p) >= 6 and ct.gradient is not None:
            pc = (cc.p - centroid) / radius
            g = ct.gradient[cc.tgt_index] * ct.voxel_m
            Jc = np.hstack([_cross(pc, g), g])
            H += color_weight * (Jc.T @ Jc) / len(pc)
    w, V = np.linalg.eigh(H)
    weak = [_describe(V[:, i]) for i in range(6) if w[i] < min_eigenvalue]
    return Constraints(eigenvalues=w, weak_directions=weak, geometric_min=float(np.linalg.eigvalsh(Hg)[0]),
                       radius_m=radius)
