"""The colour image's misalignment against depth, from the board's outer edge seen in both.

The hand-eye's camera frame is the frame of the point clouds (depth, registered to colour);
the board is detected in colour. When the camera's colour-to-depth registration is a little
off, the colour image is displaced against depth: modelled as a small image-space warp,
``p_colour = p_depth + s + theta J (p_depth - c)`` with ``s`` = (du, dv) px, ``theta`` a
rotation (rad) about the image centre ``c`` = (cx, cy) and ``J (x, y) = (y, -x)`` (OpenCV's
``getRotationMatrix2D`` sense: a positive angle turns the image counter-clockwise as shown).

The board's outer edge is a depth step (the board's thickness above the surface it lies on).
Its colour position is the homography of the detected corners extrapolated to the outline
(``BoardOutline``: the white margin round the chessboard); its depth position is where the
depth profile across the edge (the surface's slope taken out) switches from the board's level
to the surface's. Only edges
whose side face is hidden from the camera are used (a visible side face smears the step).
Every edge sample gives one equation along the edge's normal; (du, dv, theta) come from a
least-squares fit over every sample of every view, with two passes of 3-sigma rejection.

Pixels (u, v) with pixel centres at integer coordinates; board frame as
mmpa_bt.calibration.board (metres, z into the board).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mmpa_bt.calibration.board import BoardSpec
from mmpa_bt.calibration.detect import BoardObservation, solve_board_pose
from mmpa_bt.rgbd import Intrinsics

__all__ = ["MIN_EDGE_SAMPLES", "BoardOutline", "ColourDepthMisalignment", "EdgeSamples", "board_edge_samples",
           "fit_misalignment", "observation_in_depth"]

#: fewer usable edge samples over all views than this: no misalignment is estimated
MIN_EDGE_SAMPLES = 200


@dataclass(frozen=True)
class BoardOutline:
    """The physical board round the printed chessboard: ``margin_m`` of board beyond the chessboard
    on every side, ``thickness_m`` above the surface it lies on (m)."""

    margin_m: float = 0.01
    thickness_m: float = 0.003

    def __post_init__(self) -> None:
        if not (np.isfinite(self.margin_m) and self.margin_m >= 0):
            raise ValueError(f"board outline: margin_m must be >= 0, got {self.margin_m!r}")
        if not (np.isfinite(self.thickness_m) and self.thickness_m > 0):
            raise ValueError(f"board outline: thickness_m must be > 0, got {self.thickness_m!r}")


@dataclass(frozen=True)
class EdgeSamples:
    """Edge samples of one or more views: depth-edge pixels ``p`` (N, 2), outward unit normals ``n``
    (N, 2) in the image, and ``d`` (N,) the depth edge minus the colour-predicted edge along ``n`` (px)."""

    p: np.ndarray
    n: np.ndarray
    d: np.ndarray

    @staticmethod
    def concat(parts: list[EdgeSamples]) -> EdgeSamples:
        if not parts:
            return EdgeSamples(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))
        return EdgeSamples(np.concatenate([e.p for e in parts]), np.concatenate([e.n for e in parts]),
                           np.concatenate([e.d for e in parts]))


@dataclass(frozen=True)
class ColourDepthMisalignment:
    """The fitted warp (module doc): shift ``du``, ``dv`` (px), ``rotation_deg`` about the image
    centre, their 1-sigma, the samples used and their RMS residual (px)."""

    du: float
    dv: float
    rotation_deg: float
    sigma: tuple[float, float, float]
    n_samples: int
    rms_px: float

    def depth_pixels(self, uv_colour: np.ndarray, K: Intrinsics) -> np.ndarray:
        """Depth-image pixels (N, 2) of colour-image pixels (N, 2): the warp inverted (first order
        in the rotation, exact enough for < 1 deg)."""
        uv = np.asarray(uv_colour, dtype=float)
        c = np.array([K.cx, K.cy])
        th = np.radians(self.rotation_deg)
        r = uv - np.array([self.du, self.dv]) - c
        # p_c - c - s = (I + th J) (p_d - c)  =>  p_d - c = (I + th J)^-1 (p_c - c - s)
        M = np.array([[1.0, th], [-th, 1.0]])
        return np.linalg.solve(M, r.T).T + c

    def to_dict(self) -> dict[str, float | int | list[float]]:
        return {"du_px": self.du, "dv_px": self.dv, "rotation_deg": self.rotation_deg, "sigma": list(self.sigma),
                "n_samples": self.n_samples, "rms_px": self.rms_px}


def board_edge_samples(depth_m: np.ndarray, obs: BoardObservation, spec: BoardSpec, outline: BoardOutline,
                       samples_per_edge: int = 200, half_width_px: float = 5.0) -> EdgeSamples:
    """The board's outer edges in one depth image (H, W, metres, 0 = no reading) against where the
    colour corners ``obs`` put them (module doc). Profiles with a missing reading, a step smaller
    than half the board's thickness or no clear switch are skipped."""
    import cv2

    depth = np.asarray(depth_m, dtype=np.float64)
    if depth.ndim != 2:
        raise ValueError(f"board_edge_samples: depth must be (H, W), got {depth.shape}")
    H, _ = cv2.findHomography(obs.object_points[:, :2], obs.image_points)
    if H is None:
        return EdgeSamples.concat([])
    w, h = spec.size_m
    m = outline.margin_m
    corners = np.array([[-m, -m], [w + m, -m], [w + m, h + m], [-m, h + m]])
    centre = np.array([w / 2, h / 2])
    R, t = obs.T_camera_board[:3, :3], obs.T_camera_board[:3, 3]
    camera_in_board = -R.T @ t
    offs = np.arange(-half_width_px, half_width_px + 1e-9, 0.25)
    rows, cols = depth.shape
    parts = []
    for k in range(4):
        a, b = corners[k], corners[(k + 1) % 4]
        mid = (a + b) / 2
        out = mid - centre
        out = np.where(np.abs(out) == np.abs(out).max(), np.sign(out), 0.0)
        if (camera_in_board[:2] - mid) @ out > 0:       # the side face under this edge is in view
            continue
        s = np.linspace(0.1, 0.9, samples_per_edge)[:, None]
        P = a[None] + (b - a)[None] * s
        uv = cv2.perspectiveTransform(P[None], H)[0]
        uv_out = cv2.perspectiveTransform((P + 0.002 * out)[None], H)[0]
        n = uv_out - uv
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        q = uv[:, None, :] + offs[None, :, None] * n[:, None, :]            # (S, P, 2)
        iu, iv = np.rint(q[..., 0]).astype(int), np.rint(q[..., 1]).astype(int)
        inside_img = (iu >= 0) & (iu < cols) & (iv >= 0) & (iv < rows)
        z = np.where(inside_img, depth[np.clip(iv, 0, rows - 1), np.clip(iu, 0, cols - 1)], 0.0)
        ok = np.all(z > 0, axis=1)
        # z = a + g x + S [x > 0] over the samples 2 px or more from the predicted edge: the surface's
        # slope g taken out, the step S must be at least half the board's thickness
        far = np.abs(offs) >= 2.0
        G = np.stack([np.ones(far.sum()), offs[far], (offs[far] > 0).astype(float)], axis=1)
        coef = np.linalg.lstsq(G, z[:, far].T, rcond=None)[0]                  # (3, S)
        z = z - coef[1][:, None] * offs[None]
        ok &= coef[2] > 0.5 * outline.thickness_m
        outside = z > (coef[0] + coef[2] / 2)[:, None]
        # the first outside sample past -2 px, with every sample before it inside
        cand = outside & (offs > -2)[None]
        j = np.argmax(cand, axis=1)
        ok &= cand[np.arange(len(j)), j] & (j > 0)
        before = np.arange(len(offs))[None] < j[:, None]
        ok &= ~np.any(outside & before & (offs > -2)[None], axis=1)
        jj = np.clip(j, 1, len(offs) - 1)
        e = (offs[jj - 1] + offs[jj]) / 2
        parts.append(EdgeSamples(uv[ok] + e[ok, None] * n[ok], n[ok], e[ok]))
    return EdgeSamples.concat(parts)


def fit_misalignment(samples: EdgeSamples, K: Intrinsics,
                     min_samples: int = MIN_EDGE_SAMPLES) -> ColourDepthMisalignment | None:
    """(du, dv, theta) of the warp (module doc) from edge samples, or None with fewer than
    ``min_samples`` of them (before or after the outlier rejection)."""
    if len(samples.d) < min_samples:
        return None
    r = samples.p - np.array([K.cx, K.cy])
    Jr = np.stack([r[:, 1], -r[:, 0]], axis=1)
    A = np.stack([samples.n[:, 0], samples.n[:, 1], np.sum(samples.n * Jr, axis=1)], axis=1)
    y = -samples.d                                    # n . (p_colour - p_depth)
    keep = np.ones(len(y), dtype=bool)
    for _ in range(3):
        x, *_ = np.linalg.lstsq(A[keep], y[keep], rcond=None)
        res = y - A @ x
        sd = float(np.std(res[keep]))
        keep = np.abs(res) <= 3.0 * sd + 1e-12
    if keep.sum() < min_samples:
        return None
    x, *_ = np.linalg.lstsq(A[keep], y[keep], rcond=None)
    res = (y - A @ x)[keep]
    JtJ = A[keep].T @ A[keep]
    if np.linalg.cond(JtJ) > 1e12:
        return None
    cov = np.linalg.inv(JtJ) * float(np.var(res))
    sig = np.sqrt(np.diag(cov))
    return ColourDepthMisalignment(du=float(x[0]), dv=float(x[1]), rotation_deg=float(np.degrees(x[2])),
                                   sigma=(float(sig[0]), float(sig[1]), float(np.degrees(sig[2]))),
                                   n_samples=int(keep.sum()), rms_px=float(np.sqrt(np.mean(res ** 2))))


def observation_in_depth(obs: BoardObservation, mis: ColourDepthMisalignment, K: Intrinsics) -> BoardObservation | None:
    """``obs`` with its corners moved to the depth image (``mis`` inverted) and the board pose solved
    again: the board in the depth camera's frame. None when that pose cannot be solved."""
    uv = mis.depth_pixels(obs.image_points, K)
    pose = solve_board_pose(obs.object_points, uv, K)
    if pose is None:
        return None
    T, rms = pose
    return BoardObservation(ids=obs.ids, image_points=uv, object_points=obs.object_points, T_camera_board=T, rms_px=rms)
