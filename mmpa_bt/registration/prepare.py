"""Registration inputs made ready once: voxel levels, normals, colour gradients, FPFH, KD-trees.

A :class:`PreparedReference` is the taught cloud (target, camera 0 frame) prepared for
:func:`~mmpa_bt.registration.pipeline.register`: one :class:`Level` per ICP voxel size (points,
normals oriented toward the camera centre, grey intensity and its tangent-plane gradient
(Park et al. 2017), a nearest-neighbour index), FPFH features at the global voxel, and the ORB
keypoints lifted to 3D (:mod:`mmpa_bt.registration.image`) of the reference RGB-D frame, or,
when only a coloured cloud is given, of its rendering from the cloud's origin
(:mod:`mmpa_bt.registration.cloud_image`; the features keep the virtual intrinsics, so a source
cloud is rendered the same way). It is built once (at bundle load or teach time) and reused by
every IPE iteration.

Voxel sizes are derived from the data when not given (:func:`derive_voxel_m`): the finest
voxel grows with the median depth and is never finer than twice the point spacing, so a
wrist camera at 0.3-0.8 m and a room-scale capture at 3 m both work untuned.

Frames: every array is in the cloud's own camera optical frame (x right, y down, z
forward), metres. Intensities in [0, 1]; gradients in intensity per metre.
"""

from __future__ import annotations

import hashlib
import json
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mmpa_bt.registration.cloud_image import render_cloud
from mmpa_bt.registration.color_alignment import align_frame, aligned_input
from mmpa_bt.registration.config import RegistrationConfig
from mmpa_bt.registration.image import ImageFeatures, extract_image_features
from mmpa_bt.registration.reprojection import ReprojectionView, view_of_frame
from mmpa_bt.rgbd import RGBDFrame, frame_points

__all__ = ["Level", "NearestIndex", "PreparedReference", "CleanCloud", "as_points", "clean_cloud", "derive_voxel_m",
           "level_from_points", "fpfh_of", "geometric_planarity", "prepare_reference", "config_fingerprint",
           "PREPARE_VERSION"]

#: bump when the prepared content changes meaning (invalidates on-disk caches);
#: 2: image features of a coloured cloud (rendered) and the intrinsics of the features' image;
#: 3: the reference's view for the reprojection check; 4: colour aligned to depth (color_alignment)
PREPARE_VERSION = 4


@dataclass
class CleanCloud:
    """Finite points with ``0 < z <= max_depth`` (camera frame, m) and optional RGB in [0, 1]."""

    points: np.ndarray                 # (N, 3) float64
    colors: np.ndarray | None          # (N, 3) float64 or None

    def __len__(self) -> int:
        return len(self.points)


class NearestIndex:
    """Nearest-neighbour queries on fixed points (m), bounded by a distance: Open3D's KD-tree
    (``open3d.core.nns`` k=1 search, nanoflann), built once, for every distance.

    ICP asks one bounded query per iteration, thousands per registration; on real 640x480
    frames this index answers them 1.3-2x faster than a scipy ``cKDTree`` or Open3D's hash
    grid (which needs one grid per radius), with the same nearest points: the nearest point
    within a distance is the nearest point, kept when it lies within the distance."""

    def __init__(self, points: np.ndarray) -> None:
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self._index: Any = None
        self._lock = threading.Lock()

    @property
    def ready(self) -> bool:
        """The index is built (or there are no points to index)."""
        return self._index is not None or not len(self.points)

    def prepare(self) -> None:
        """Build the index now (the reference's preparation, not the first query)."""
        with self._lock:
            if self._index is None and len(self.points):
                import open3d as o3d

                index = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(self.points))
                if not index.knn_index():
                    raise RuntimeError(f"open3d could not index {len(self.points)} points")
                self._index = index

    def nearest(self, query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(distance m, index) of the nearest point to each row of ``query``, however far;
        ``inf`` and ``len(points)`` when there are no points."""
        n = len(query)
        if n == 0 or len(self.points) == 0:
            return np.full(n, np.inf), np.full(n, len(self.points), dtype=np.int64)
        import open3d as o3d

        self.prepare()
        found, d2 = self._index.knn_search(o3d.core.Tensor(np.ascontiguousarray(query, dtype=np.float64)), 1)
        return np.sqrt(d2.numpy()[:, 0]), found.numpy()[:, 0].astype(np.int64)

    def query(self, query: np.ndarray, max_distance_m: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(distance m, index) of the nearest point to each row of ``query`` when it lies within
        ``max_distance_m`` (one for all, or one per query row); ``inf`` and ``len(points)`` where
        none does, as scipy's bounded ``cKDTree.query``."""
        d, found = self.nearest(query)
        hit = d <= max_distance_m
        dist = np.full(len(query), np.inf)
        idx = np.full(len(query), len(self.points), dtype=np.int64)
        dist[hit] = d[hit]
        idx[hit] = found[hit]
        return dist, idx


@dataclass
class Level:
    """One voxel level of a cloud (camera frame, metres).

    ``intensity`` (grey, [0, 1]) and ``gradient`` (intensity per metre, in the tangent
    plane) are None for colourless clouds; ``gradient`` is only computed for targets.
    """

    voxel_m: float
    points: np.ndarray
    normals: np.ndarray | None = None
    intensity: np.ndarray | None = None
    colors: np.ndarray | None = None
    gradient: np.ndarray | None = None
    _tree: Any = field(default=None, repr=False)
    _near: NearestIndex | None = field(default=None, repr=False)
    #: the last answers of :func:`~mmpa_bt.registration.icp.correspond` on this level
    recent_correspondences: list[Any] = field(default_factory=list, repr=False, compare=False)

    def __len__(self) -> int:
        return len(self.points)

    @property
    def tree(self) -> Any:
        """scipy ``cKDTree`` of ``points`` (built on first use; k-nearest queries of preparation)."""
        if self._tree is None:
            from scipy.spatial import cKDTree

            self._tree = cKDTree(self.points)
        return self._tree

    def nearest(self, query: np.ndarray, max_distance_m: float) -> tuple[np.ndarray, np.ndarray]:
        """The nearest point of this level to each ``query`` point (same frame, m) within
        ``max_distance_m``: (distance m, index), ``inf`` and ``len(self)`` where there is none,
        as scipy's bounded ``cKDTree.query``. See :class:`NearestIndex`."""
        return self.nearest_index().query(query, max_distance_m)

    def nearest_index(self) -> NearestIndex:
        """The :class:`NearestIndex` of ``points`` (made on first use)."""
        if self._near is None:
            self._near = NearestIndex(self.points)
        return self._near


@dataclass
class PreparedReference:
    """The taught reference ready for registration (see the module docstring).

    ``levels`` coarse to fine (voxel sizes ``voxel_m * f`` for ``f`` in the config's
    ``level_factors``); ``global_level`` (voxel ``voxel_m * global_voxel_factor``) with its
    FPFH ``fpfh`` (33 x N); ``image`` the ORB features of the reference frame (or of the
    rendered coloured cloud, ``image.rendered``; ``image.intrinsics`` its camera) or None;
    ``planarity`` the smallest normalised eigenvalue of its geometric information (0 for
    a plane). ``fingerprint`` identifies the configuration it was prepared with.
    """

    voxel_m: float
    median_depth_m: float
    levels: list[Level]
    global_level: Level
    fpfh: np.ndarray
    image: ImageFeatures | None
    colored: bool
    n_points: int
    fingerprint: str
    planarity: float = 0.0
    seconds: float = 0.0
    view: ReprojectionView | None = None
    color_alignment: dict[str, Any] | None = None
    _o3d_global: Any = field(default=None, repr=False)

    @property
    def fine(self) -> Level:
        return self.levels[-1]

    def o3d_global(self) -> tuple[Any, Any]:
        """(Open3D cloud, Open3D Feature) of the global level for FGR (built on first use)."""
        if self._o3d_global is None:
            import open3d as o3d

            cloud = o3d.geometry.PointCloud()
            cloud.points = o3d.utility.Vector3dVector(self.global_level.points)
            cloud.normals = o3d.utility.Vector3dVector(self.global_level.normals)
            feat = o3d.pipelines.registration.Feature()
            feat.data = np.asarray(self.fpfh, dtype=np.float64)
            self._o3d_global = (cloud, feat)
        return self._o3d_global

    # --------------------------------------------------------------- (de)serialisation
    def to_arrays(self) -> dict[str, np.ndarray]:
        """Flat ``name -> array`` dict (for ``np.savez``); inverse of :meth:`from_arrays`."""
        out: dict[str, np.ndarray] = {
            "meta": np.frombuffer(json.dumps({
                "version": PREPARE_VERSION, "voxel_m": self.voxel_m, "median_depth_m": self.median_depth_m,
                "colored": self.colored, "n_points": self.n_points, "fingerprint": self.fingerprint,
                "planarity": self.planarity,
                "n_levels": len(self.levels), "has_image": self.image is not None,
                "has_view": self.view is not None, "color_alignment": self.color_alignment,
            }).encode(), dtype=np.uint8),
            "fpfh": self.fpfh.astype(np.float32),
        }
        for name, lv in [(f"level{i}", lv) for i, lv in enumerate(self.levels)] + [("global", self.global_level)]:
            out[f"{name}.voxel"] = np.array([lv.voxel_m])
            for attr in ("points", "normals", "intensity", "colors", "gradient"):
                value = getattr(lv, attr)
                if value is not None:
                    out[f"{name}.{attr}"] = value
        if self.image is not None:
            for k, v in self.image.to_arrays().items():
                out[f"image.{k}"] = v
        if self.view is not None:
            for k, v in self.view.to_arrays().items():
                out[f"view.{k}"] = v
        return out

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> PreparedReference:
        """Rebuild from :meth:`to_arrays` output; ``ValueError`` when the content is not one."""
        try:
            meta = json.loads(bytes(np.asarray(arrays["meta"], dtype=np.uint8)).decode())
            if meta.get("version") != PREPARE_VERSION:
                raise ValueError(f"prepared reference version {meta.get('version')} != {PREPARE_VERSION}")

            def level(name: str) -> Level:
                get = lambda a: np.asarray(arrays[f"{name}.{a}"]) if f"{name}.{a}" in arrays else None  # noqa: E731
                return Level(voxel_m=float(arrays[f"{name}.voxel"][0]), points=get("points").astype(np.float64),
                             normals=get("normals"), intensity=get("intensity"), colors=get("colors"),
                             gradient=get("gradient"))

            levels = [level(f"level{i}") for i in range(int(meta["n_levels"]))]
            for lv in levels:                  # as prepare_reference does: not in IPE's first iteration
                lv.nearest_index().prepare()
            image = None
            if meta["has_image"]:
                image = ImageFeatures.from_arrays({k[len("image."):]: v for k, v in arrays.items()
                                                   if k.startswith("image.")})
            view = None
            if meta.get("has_view"):
                view = ReprojectionView.from_arrays({k[len("view."):]: v for k, v in arrays.items()
                                                     if k.startswith("view.")})
            return cls(voxel_m=float(meta["voxel_m"]), median_depth_m=float(meta["median_depth_m"]), levels=levels,
                       global_level=level("global"), fpfh=np.asarray(arrays["fpfh"], dtype=np.float64), image=image,
                       colored=bool(meta["colored"]), n_points=int(meta["n_points"]),
                       fingerprint=str(meta["fingerprint"]), planarity=float(meta["planarity"]), view=view,
                       color_alignment=meta.get("color_alignment"))
        except (KeyError, TypeError, AttributeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"not a prepared reference: {exc!r}") from None


# --------------------------------------------------------------------------- helpers


def as_points(x: Any, name: str, cfg: RegistrationConfig,
              stride: int = 1) -> tuple[np.ndarray, np.ndarray | None]:
    """RGBDFrame or Open3D cloud -> (points (N, 3), colours (N, 3) or None), in its camera frame (m).

    A wrong type raises ``ValueError`` naming ``name``; so does a malformed frame (image sizes
    not matching its intrinsics)."""
    import open3d as o3d

    if isinstance(x, RGBDFrame):
        pts, cols = frame_points(x, stride=stride)
        return pts, cols
    if isinstance(x, o3d.geometry.PointCloud):
        pts = np.asarray(x.points)
        cols = np.asarray(x.colors) if x.has_colors() and len(x.colors) == len(x.points) else None
        return pts, cols
    raise ValueError(f"{name}: expected RGBDFrame or open3d.geometry.PointCloud, got {type(x).__name__}")


def clean_cloud(points: np.ndarray, colors: np.ndarray | None, max_depth_m: float) -> CleanCloud:
    """Keep finite points with ``0 < z <= max_depth_m``; colours clipped to [0, 1]."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    with np.errstate(invalid="ignore"):
        keep = np.all(np.isfinite(pts), axis=1) & (pts[:, 2] > 0) & (pts[:, 2] <= max_depth_m)
    cols = None
    if colors is not None and len(colors) == len(pts) and len(pts) > 0:
        cols = np.clip(np.nan_to_num(np.asarray(colors, dtype=np.float64)[keep]), 0.0, 1.0)
    return CleanCloud(points=pts[keep], colors=cols)


def median_spacing_m(points: np.ndarray, sample: int = 2000, seed: int = 0) -> float:
    """Median nearest-neighbour distance (m) over a seeded sample of ``points``."""
    from scipy.spatial import cKDTree

    if len(points) < 2:
        return 0.0
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(points), size=min(sample, len(points)), replace=False)
    d, _ = cKDTree(points).query(points[idx], k=2)
    return float(np.median(d[:, 1]))


def derive_voxel_m(points: np.ndarray, cfg: RegistrationConfig) -> tuple[float, float]:
    """(finest voxel, median depth) for a cloud: ``cfg.voxel_m`` or
    ``max(voxel_per_depth * median_z, min_spacing_factor * spacing)``."""
    median_z = float(np.median(points[:, 2])) if len(points) else 0.0
    if cfg.voxel_m is not None:
        return float(cfg.voxel_m), median_z
    spacing = median_spacing_m(points, seed=cfg.seed)
    return max(cfg.voxel_per_depth * median_z, cfg.min_spacing_factor * spacing, 1e-4), median_z


def voxel_downsample(points: np.ndarray, colors: np.ndarray | None,
                     voxel_m: float) -> tuple[np.ndarray, np.ndarray | None]:
    """Voxel-grid average of points (and colours) with Open3D."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(points)
    if colors is not None:
        pc.colors = o3d.utility.Vector3dVector(colors)
    down = pc.voxel_down_sample(voxel_m)
    return np.asarray(down.points), (np.asarray(down.colors) if colors is not None else None)


def estimate_normals(points: np.ndarray, radius_m: float, max_nn: int) -> np.ndarray:
    """Unit normals (Open3D hybrid search), oriented toward the camera centre (origin)."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(points)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius_m, max_nn=max_nn))
    n = np.asarray(pc.normals).copy()
    flip = np.einsum("ij,ij->i", n, points) > 0          # toward the origin: n . (0 - p) > 0
    n[flip] *= -1
    return n


def intensity_of(colors: np.ndarray | None) -> np.ndarray | None:
    """Grey level (mean of R, G, B) in [0, 1]."""
    return None if colors is None else colors.mean(axis=1)


def color_gradients(level: Level, k: int = 12) -> np.ndarray:
    """Tangent-plane intensity gradient at every point (least squares over ``k`` neighbours)."""
    pts, nrm, inten = level.points, level.normals, level.intensity
    k = int(min(k, len(pts)))
    _, idx = level.tree.query(pts, k=k)
    idx = idx.reshape(len(pts), k)
    off = pts[idx] - pts[:, None, :]                          # (N, k, 3)
    off -= np.einsum("nkj,nj->nk", off, nrm)[..., None] * nrm[:, None, :]
    ref = np.where(np.abs(nrm[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    u = np.cross(nrm, ref)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(nrm, u)
    a = np.einsum("nkj,nj->nk", off, u)
    b = np.einsum("nkj,nj->nk", off, v)
    dI = inten[idx] - inten[:, None]
    saa, sab, sbb = (a * a).sum(1), (a * b).sum(1), (b * b).sum(1)
    sai, sbi = (a * dI).sum(1), (b * dI).sum(1)
    det = saa * sbb - sab * sab
    ok = det > 1e-18
    det = np.where(ok, det, 1.0)
    ga = np.where(ok, (sbb * sai - sab * sbi) / det, 0.0)
    gb = np.where(ok, (saa * sbi - sab * sai) / det, 0.0)
    return ga[:, None] * u + gb[:, None] * v


def level_from_points(points: np.ndarray, colors: np.ndarray | None, voxel_m: float, cfg: RegistrationConfig,
                      *, normals: bool, gradients: bool, max_points: int | None = None,
                      rng: np.random.Generator | None = None) -> Level:
    """Downsample to ``voxel_m``, optionally cap (seeded), normals, intensity, gradients."""
    pts, cols = voxel_downsample(points, colors, voxel_m)
    if max_points is not None and len(pts) > max_points:
        rng = rng if rng is not None else np.random.default_rng(cfg.seed)
        keep = np.sort(rng.choice(len(pts), size=max_points, replace=False))
        pts = pts[keep]
        cols = cols[keep] if cols is not None else None
    lv = Level(voxel_m=voxel_m, points=pts, colors=cols, intensity=intensity_of(cols))
    if normals and len(pts) >= 3:
        lv.normals = estimate_normals(pts, cfg.normal_radius_factor * voxel_m, cfg.normal_max_nn)
    if gradients and lv.intensity is not None and lv.normals is not None and len(pts) >= 3:
        lv.gradient = color_gradients(lv)
    return lv


def fpfh_of(level: Level, cfg: RegistrationConfig) -> np.ndarray:
    """FPFH (33 x N) of a level with normals."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(level.points)
    pc.normals = o3d.utility.Vector3dVector(level.normals)
    f = o3d.pipelines.registration.compute_fpfh_feature(pc, o3d.geometry.KDTreeSearchParamHybrid(
        radius=cfg.fpfh_radius_factor * level.voxel_m, max_nn=cfg.fpfh_max_nn))
    return np.asarray(f.data)


def geometric_planarity(lv: Level) -> float:
    """Smallest normalised eigenvalue of a level's own geometric (point-to-plane) information
    (0 for a plane; about 0.05-0.1 for a cluttered workbench)."""
    if lv.normals is None or len(lv) < 6:
        return 0.0
    c = lv.points.mean(axis=0)
    radius = float(np.sqrt(np.mean(np.sum((lv.points - c) ** 2, axis=1)))) or 1.0
    J = np.hstack([np.cross((lv.points - c) / radius, lv.normals), lv.normals])
    return float(np.linalg.eigvalsh(J.T @ J / len(J))[0])


def config_fingerprint(cfg: RegistrationConfig) -> str:
    """Hash of the configuration fields that change what :func:`prepare_reference` builds."""
    keys = ("max_depth_m", "min_points", "voxel_m", "voxel_per_depth", "min_spacing_factor", "level_factors",
            "global_voxel_factor",
            "normal_radius_factor", "normal_max_nn", "fpfh_radius_factor", "fpfh_max_nn", "colored",
            "image_features", "orb_features", "seed", "reprojection_view_width", "align_color",
            "color_alignment_max_px", "color_alignment_min_correlation", "color_alignment_max_ambiguity")
    blob = json.dumps({k: getattr(cfg, k) for k in keys} | {"version": PREPARE_VERSION}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


# --------------------------------------------------------------------------- entry point


def prepare_reference(reference: Any, config: RegistrationConfig | None = None,
                      frame: RGBDFrame | None = None) -> PreparedReference:
    """Prepare the taught reference (target) once.

    ``reference``: an :class:`~mmpa_bt.rgbd.RGBDFrame` or an Open3D cloud in the camera 0
    frame. ``frame``: the reference RGB-D frame when ``reference`` is a cloud (its image gives
    the image features); without it a coloured cloud is rendered from its origin
    (:func:`~mmpa_bt.registration.cloud_image.render_cloud`) and the features are the render's;
    a colourless one has none. The colour of each is first moved onto its depth where a shift is
    measured (:mod:`~mmpa_bt.registration.color_alignment`; ``color_alignment`` records the
    reference's). Raises ``ValueError`` when the reference has too few
    usable points (a reference that cannot be registered against is a bad bundle).
    """
    cfg = config if config is not None else RegistrationConfig()
    t0 = time.perf_counter()
    same = frame is None or frame is reference
    reference, alignment = aligned_input(reference, cfg)
    if isinstance(reference, RGBDFrame) and same:
        frame = reference
    elif frame is not None:
        frame, _ = align_frame(frame, cfg)
    pts, cols = as_points(reference, "reference", cfg, stride=1)
    cloud = clean_cloud(pts, cols, cfg.max_depth_m)
    if len(cloud) < cfg.min_points:
        raise ValueError(f"reference has {len(cloud)} usable points (< min_points {cfg.min_points})")
    image_colors = cloud.colors                 # the image stage sees colour also when ICP does not
    if not cfg.colored:
        cloud.colors = None
    voxel, median_z = derive_voxel_m(cloud.points, cfg)
    levels = [level_from_points(cloud.points, cloud.colors, voxel * f, cfg, normals=True, gradients=True)
              for f in cfg.level_factors]
    g = level_from_points(cloud.points, None, voxel * cfg.global_voxel_factor, cfg, normals=True, gradients=False)
    fpfh = fpfh_of(g, cfg) if len(g) >= 3 else np.zeros((33, 0))
    image = None
    seen = frame if frame is not None else render_cloud(cloud.points, image_colors)
    if cfg.image_features and seen is not None:
        image = extract_image_features(seen, cfg)
    view = view_of_frame(seen, cfg.reprojection_view_width) if seen is not None else None
    for lv in levels:
        lv.nearest_index().prepare()
    return PreparedReference(voxel_m=voxel, median_depth_m=median_z, levels=levels, global_level=g, fpfh=fpfh,
                             image=image, colored=cloud.colors is not None, n_points=len(cloud),
                             fingerprint=config_fingerprint(cfg), planarity=geometric_planarity(levels[-1]),
                             seconds=time.perf_counter() - t0, view=view, color_alignment=alignment.to_dict())
