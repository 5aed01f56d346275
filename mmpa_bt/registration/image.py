"""Image-feature global registration: ORB keypoints lifted to 3D with depth, RANSAC + Kabsch.

The geometric global stage (FPFH + FGR) needs shape; a flat plane with printed texture
(the paper's scene A.3) has none, but its colour image has plenty of corners. This stage
detects ORB keypoints in the colour image of each RGB-D frame, keeps those with a depth
reading, lifts them to 3D in the camera frame (x right, y down, z forward, metres),
matches descriptors (Hamming, Lowe ratio test, mutual best) and estimates the rigid
``T_target_source`` with seeded RANSAC over 3-point Kabsch fits, refined on the inliers.
A coloured cloud has no image of its own: :mod:`mmpa_bt.registration.cloud_image` renders one
(a virtual pinhole RGB-D frame at the cloud's origin), and features keep the intrinsics of the
image they were found in, so that a source cloud is rendered at the scale of its reference.

OpenCV (``cv2``) is imported lazily.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mmpa_bt.registration.config import RegistrationConfig
from mmpa_bt.rgbd import Intrinsics, RGBDFrame

__all__ = ["ImageFeatures", "ImageMatch", "extract_image_features", "estimate_from_images", "kabsch",
           "image_stage"]


@dataclass
class ImageFeatures:
    """ORB keypoints with depth: pixel ``uv`` (N, 2), 3D ``points`` (N, 3, camera frame, m),
    binary ``descriptors`` (N, 32) uint8; ``intrinsics`` of the image they were found in (None when
    unknown) and whether that image was ``rendered`` from a cloud (:mod:`.cloud_image`)."""

    uv: np.ndarray
    points: np.ndarray
    descriptors: np.ndarray
    intrinsics: Intrinsics | None = None
    rendered: bool = False

    def __len__(self) -> int:
        return len(self.points)

    def to_arrays(self) -> dict[str, np.ndarray]:
        out = {"uv": self.uv, "points": self.points, "descriptors": self.descriptors,
               "rendered": np.array([self.rendered], dtype=bool)}
        if self.intrinsics is not None:
            K = self.intrinsics
            out["intrinsics"] = np.array([K.fx, K.fy, K.cx, K.cy, K.width, K.height], dtype=np.float64)
        return out

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> ImageFeatures:
        K = None
        if "intrinsics" in arrays:
            fx, fy, cx, cy, w, h = np.asarray(arrays["intrinsics"], dtype=np.float64).tolist()
            K = Intrinsics(fx=fx, fy=fy, cx=cx, cy=cy, width=int(w), height=int(h))
        rendered = bool(np.asarray(arrays["rendered"]).ravel()[0]) if "rendered" in arrays else False
        return cls(uv=np.asarray(arrays["uv"], dtype=np.float32), points=np.asarray(arrays["points"], dtype=np.float64),
                   descriptors=np.asarray(arrays["descriptors"], dtype=np.uint8), intrinsics=K, rendered=rendered)


@dataclass
class ImageMatch:
    """Outcome of :func:`estimate_from_images`: ``T_target_source`` or None, counts, and why."""

    T_target_source: np.ndarray | None
    matches: int
    inliers: int
    message: str


def extract_image_features(frame: RGBDFrame, cfg: RegistrationConfig) -> ImageFeatures:
    """ORB keypoints of ``frame.color`` with a valid depth (median of the 3x3 neighbourhood); a frame
    with ``meta["rendered"]`` (:func:`~mmpa_bt.registration.cloud_image.render_cloud`) marks them rendered."""
    import cv2

    K = frame.intrinsics
    rendered = bool(frame.meta.get("rendered", False))

    grey = cv2.cvtColor(np.ascontiguousarray(frame.color), cv2.COLOR_RGB2GRAY)
    orb = cv2.ORB_create(nfeatures=int(cfg.orb_features), scaleFactor=1.2, nlevels=8, edgeThreshold=15,
                         patchSize=31, fastThreshold=10)
    valid_mask = ((frame.depth > 0) & np.isfinite(frame.depth)).astype(np.uint8) * 255
    kps, desc = orb.detectAndCompute(grey, valid_mask)
    if desc is None or len(kps) == 0:
        return ImageFeatures(uv=np.zeros((0, 2), np.float32), points=np.zeros((0, 3)),
                             descriptors=np.zeros((0, 32), np.uint8), intrinsics=K, rendered=rendered)
    uv = np.array([kp.pt for kp in kps], dtype=np.float32)
    H, W = frame.depth.shape
    ui = np.clip(np.rint(uv[:, 0]).astype(int), 1, W - 2)
    vi = np.clip(np.rint(uv[:, 1]).astype(int), 1, H - 2)
    patches = np.stack([frame.depth[vi + dv, ui + du] for dv in (-1, 0, 1) for du in (-1, 0, 1)],
                       axis=1).astype(np.float64)
    patches[~(np.isfinite(patches) & (patches > 0) & (patches <= cfg.max_depth_m))] = np.nan
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            z = np.nanmedian(patches, axis=1)
            spread = np.nanmax(patches, axis=1) - np.nanmin(patches, axis=1)
    ok = np.isfinite(z) & (spread < 0.05 * np.nan_to_num(z, nan=1.0) + 0.01)   # not on a depth edge
    x = (uv[:, 0] - K.cx) / K.fx * z
    y = (uv[:, 1] - K.cy) / K.fy * z
    pts = np.stack([x, y, z], axis=1)
    return ImageFeatures(uv=uv[ok], points=pts[ok], descriptors=np.asarray(desc)[ok], intrinsics=K,
                         rendered=rendered)


def kabsch(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Rigid 4x4 minimising ``sum |R p + t - q|^2`` (batched: P, Q of shape (..., n, 3))."""
    cp, cq = P.mean(axis=-2, keepdims=True), Q.mean(axis=-2, keepdims=True)
    H = np.swapaxes(P - cp, -1, -2) @ (Q - cq)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, -1, -2) @ np.swapaxes(U, -1, -2)))
    D = np.zeros(H.shape)
    D[..., 0, 0] = 1.0
    D[..., 1, 1] = 1.0
    D[..., 2, 2] = d
    R = np.swapaxes(Vt, -1, -2) @ D @ np.swapaxes(U, -1, -2)
    t = cq[..., 0, :] - np.einsum("...ij,...j->...i", R, cp[..., 0, :])
    T = np.zeros(H.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def _match(src: ImageFeatures, tgt: ImageFeatures, ratio: float) -> np.ndarray:
    """(M, 2) index pairs (source, target): ratio test and mutual best match."""
    import cv2

    if len(src) < 2 or len(tgt) < 2:
        return np.zeros((0, 2), dtype=int)
    bf = cv2.BFMatcher(cv2.NORM_HAMMING)
    fwd = bf.knnMatch(src.descriptors, tgt.descriptors, k=2)
    back = bf.match(tgt.descriptors, src.descriptors)
    best_back = {m.queryIdx: m.trainIdx for m in back}
    pairs = [(m[0].queryIdx, m[0].trainIdx) for m in fwd
             if len(m) == 2 and m[0].distance < ratio * m[1].distance and best_back.get(m[0].trainIdx) == m[0].queryIdx]
    return np.asarray(pairs, dtype=int).reshape(-1, 2)


def estimate_from_images(src: ImageFeatures, tgt: ImageFeatures, cfg: RegistrationConfig, inlier_m: float,
                         rng: np.random.Generator) -> ImageMatch:
    """Seeded RANSAC rigid estimate from matched 3D keypoints; None with a message when unreliable."""
    pairs = _match(src, tgt, cfg.orb_ratio)
    n = len(pairs)
    if n < cfg.image_min_inliers:
        return ImageMatch(None, n, 0, f"{n} image matches (< {cfg.image_min_inliers})")
    P, Q = src.points[pairs[:, 0]], tgt.points[pairs[:, 1]]
    samples = np.stack([rng.choice(n, size=3, replace=False) for _ in range(cfg.image_ransac_iterations)])
    Ps, Qs = P[samples], Q[samples]
    # reject degenerate (near-collinear) samples
    area = np.linalg.norm(np.cross(Ps[:, 1] - Ps[:, 0], Ps[:, 2] - Ps[:, 0]), axis=1)
    Ts = kabsch(Ps, Qs)
    # every hypothesis applied to every match at once: (S, n, 3) by one batched matmul (einsum was 10x slower)
    diff = P @ np.swapaxes(Ts[:, :3, :3], 1, 2) + Ts[:, None, :3, 3] - Q[None]
    inliers = np.einsum("sni,sni->sn", diff, diff) < inlier_m * inlier_m
    counts = inliers.sum(axis=1)
    counts[area < (4 * inlier_m) ** 2] = 0
    best = int(np.argmax(counts))
    inl = inliers[best]
    if counts[best] < cfg.image_min_inliers:
        return ImageMatch(None, n, int(counts[best]), f"{int(counts[best])} RANSAC inliers of {n} image matches "
                                                      f"(< {cfg.image_min_inliers})")
    T = kabsch(P[inl], Q[inl])
    for _ in range(2):                                   # re-collect inliers under the refit
        inl = np.linalg.norm(P @ T[:3, :3].T + T[:3, 3] - Q, axis=1) < inlier_m
        if inl.sum() < 3:
            break
        T = kabsch(P[inl], Q[inl])
    return ImageMatch(T, n, int(inl.sum()), "ok")


def image_stage(source: RGBDFrame, target: ImageFeatures, cfg: RegistrationConfig, inlier_m: float
                ) -> tuple[np.ndarray | None, str]:
    """The global stage from images: ORB features of the ``source`` frame matched against the
    reference frame's (``target``), RANSAC with inlier distance ``inlier_m`` (m) seeded by ``cfg.seed``.

    (``T_target_source`` or None, a note for the failure text)."""
    feats = extract_image_features(source, cfg)
    match = estimate_from_images(feats, target, cfg, inlier_m, np.random.default_rng(cfg.seed))
    return match.T_target_source, (match.message if match.T_target_source is None
                                   else f"{match.inliers} inliers of {match.matches} matches")
