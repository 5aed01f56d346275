"""Real RGB-D sequences with motion-capture ground truth (``../shared/data``) and their pairs.

Each sequence folder is one of two layouts (see its README):

- ``frames.txt`` (fr1/plant): ``rgb_path depth_path stamp tx ty tz qx qy qz qw`` a line, the pose
  ``T_world_cam`` given at the frame;
- TUM format (fr3/teddy, fr1/desk): ``associations.txt`` (``t_rgb rgb/.. t_depth depth/..``) and
  ``groundtruth.txt`` (``t tx ty tz qx qy qz qw``, 100 Hz), interpolated to each RGB time
  (linear in position, slerp in rotation).

Depth is registered to colour (metres = value / 5000, 0 = no reading). fr1/desk's images are
not undistorted: both images are undistorted with the README's coefficients (depth by nearest
neighbour, so no depth is invented at edges) onto the same pinhole intrinsics.

Pairs are chosen by the ground-truth motion between the two cameras, in bins
(:data:`MOTION_BINS`): IPE-like (0.5-2, 2-5, 5-10 deg and <= 10 cm) and larger (10-30 deg,
<= 30 cm). The earlier frame is the target (the taught view), the later one the source;
``T_target_source = inv(T_world_cam_target) @ T_world_cam_source`` (metres).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mmpa_bt.geometry import T_from_xyz_quat, inv_T, make_T, rotation_angle_deg, translation_norm
from mmpa_bt.rgbd import Intrinsics, RGBDFrame

__all__ = ["DATA_DIR", "SEQUENCES", "MOTION_BINS", "IPE_BINS", "SequenceSpec", "RealFrame", "RealPair",
           "load_sequence", "motion_of", "motion_bin", "choose_pairs"]

DATA_DIR = Path(__file__).resolve().parents[3] / "shared" / "data"


@dataclass(frozen=True)
class SequenceSpec:
    """One sequence: its folder, pinhole intrinsics (pixels) and distortion (k1 k2 p1 p2 k3, or None)."""

    name: str
    folder: str
    intrinsics: Intrinsics
    distortion: tuple[float, float, float, float, float] | None = None


#: the sequences of ``../shared/data`` (intrinsics and distortion from each README)
SEQUENCES: dict[str, SequenceSpec] = {
    "fr1_plant": SequenceSpec("fr1_plant", "tum_fr1_plant", Intrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)),
    "fr3_teddy": SequenceSpec("fr3_teddy", "tum_fr3_teddy", Intrinsics(535.4, 539.2, 320.1, 247.6, 640, 480)),
    "fr1_desk": SequenceSpec("fr1_desk", "tum_fr1_desk", Intrinsics(517.3, 516.5, 318.6, 255.3, 640, 480),
                             distortion=(0.2624, -0.9531, -0.0054, 0.0026, 1.1633)),
}

#: motion bins: name -> (min deg, max deg, max translation m)
MOTION_BINS: dict[str, tuple[float, float, float]] = {
    "0.5-2deg": (0.5, 2.0, 0.10),
    "2-5deg": (2.0, 5.0, 0.10),
    "5-10deg": (5.0, 10.0, 0.10),
    "10-30deg": (10.0, 30.0, 0.30),
}
#: the bins of the motions IPE registers (a parked base, then the residuals of later iterations)
IPE_BINS = ("0.5-2deg", "2-5deg", "5-10deg")


@dataclass
class RealFrame:
    """A frame of a sequence: the RGB-D image, its RGB time (s) and ``T_world_cam`` (m)."""

    index: int
    frame: RGBDFrame
    stamp: float
    T_world_cam: np.ndarray


@dataclass
class RealPair:
    """A pair (target i, source j) with the truth ``T_target_source``, its motion and bin."""

    sequence: str
    target: int
    source: int
    T_target_source: np.ndarray
    angle_deg: float
    translation_m: float
    bin: str

    @property
    def name(self) -> str:
        return f"{self.sequence}:{self.target}-{self.source}"


def _read_rows(path: Path) -> list[list[str]]:
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found")
    return [r.split() for r in path.read_text().splitlines() if r.strip() and not r.lstrip().startswith("#")]


def _interpolate_pose(stamps: np.ndarray, poses: np.ndarray, t: float, source: Path) -> np.ndarray:
    """``T_world_cam`` at time ``t`` from TUM rows (t, xyz, quat xyzw): linear position, slerp rotation."""
    from scipy.spatial.transform import Rotation, Slerp

    if not stamps[0] <= t <= stamps[-1]:
        raise ValueError(f"{source}: RGB time {t:.6f} is outside the ground truth "
                         f"({stamps[0]:.6f}..{stamps[-1]:.6f})")
    k = int(np.clip(np.searchsorted(stamps, t), 1, len(stamps) - 1))
    t0, t1 = stamps[k - 1], stamps[k]
    a = 0.0 if t1 == t0 else (t - t0) / (t1 - t0)
    xyz = (1 - a) * poses[k - 1, :3] + a * poses[k, :3]
    rot = Slerp([t0, t1], Rotation.from_quat(poses[k - 1:k + 1, 3:]))([t])[0]
    return make_T(rot.as_matrix(), xyz)


def _undistorter(spec: SequenceSpec):  # noqa: ANN202  (a closure over the cv2 maps)
    import cv2

    K = spec.intrinsics
    Kmat = np.array([[K.fx, 0, K.cx], [0, K.fy, K.cy], [0, 0, 1]], dtype=np.float64)
    maps = cv2.initUndistortRectifyMap(Kmat, np.asarray(spec.distortion), None, Kmat, (K.width, K.height),
                                       cv2.CV_32FC1)

    def undistort(color: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = cv2.remap(color, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        d = cv2.remap(depth, maps[0], maps[1], cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT)
        return c, d

    return undistort


def _read_frame(folder: Path, rgb: str, depth: str, K: Intrinsics, stamp: float, undistort) -> RGBDFrame:  # noqa: ANN001
    import cv2

    bgr = cv2.imread(str(folder / rgb), cv2.IMREAD_COLOR)
    raw = cv2.imread(str(folder / depth), cv2.IMREAD_UNCHANGED)
    if bgr is None or raw is None:
        raise FileNotFoundError(f"{folder}: cannot read {rgb} or {depth}")
    if bgr.shape[:2] != (K.height, K.width) or raw.shape != (K.height, K.width):
        raise ValueError(f"{folder}: {rgb} / {depth} are not {K.width}x{K.height}")
    color = np.ascontiguousarray(bgr[..., ::-1])
    d = raw.astype(np.float32) / 5000.0
    if undistort is not None:
        color, d = undistort(color, d)
    return RGBDFrame(color=np.ascontiguousarray(color), depth=np.ascontiguousarray(d, dtype=np.float32),
                     intrinsics=K, stamp=stamp)


def load_sequence(name: str, data_dir: Path = DATA_DIR) -> list[RealFrame]:
    """The frames of sequence ``name`` (a key of :data:`SEQUENCES`) with their true poses."""
    if name not in SEQUENCES:
        raise ValueError(f"unknown sequence {name!r} (known: {', '.join(SEQUENCES)})")
    spec = SEQUENCES[name]
    folder = Path(data_dir) / spec.folder
    undistort = _undistorter(spec) if spec.distortion is not None else None
    K = spec.intrinsics
    frames: list[RealFrame] = []
    if (folder / "frames.txt").is_file():
        for i, r in enumerate(_read_rows(folder / "frames.txt")):
            if len(r) != 10:
                raise ValueError(f"{folder / 'frames.txt'} line {i + 1}: expected 10 fields, got {len(r)}")
            T = T_from_xyz_quat([float(v) for v in r[3:6]], [float(v) for v in r[6:10]])
            frames.append(RealFrame(i, _read_frame(folder, r[0], r[1], K, float(r[2]), undistort), float(r[2]), T))
        return frames
    gt = np.array([[float(v) for v in r] for r in _read_rows(folder / "groundtruth.txt")])
    if gt.ndim != 2 or gt.shape[1] != 8:
        raise ValueError(f"{folder / 'groundtruth.txt'}: expected rows of 8 numbers (t tx ty tz qx qy qz qw)")
    gt = gt[np.argsort(gt[:, 0])]
    for i, r in enumerate(_read_rows(folder / "associations.txt")):
        if len(r) != 4:
            raise ValueError(f"{folder / 'associations.txt'} line {i + 1}: expected 4 fields, got {len(r)}")
        t = float(r[0])
        T = _interpolate_pose(gt[:, 0], gt[:, 1:], t, folder / "groundtruth.txt")
        frames.append(RealFrame(i, _read_frame(folder, r[1], r[3], K, t, undistort), t, T))
    return frames


def motion_of(T: np.ndarray) -> tuple[float, float]:
    """(rotation angle in degrees, translation in metres) of a rigid transform."""
    return rotation_angle_deg(T), translation_norm(T)


def motion_bin(angle_deg: float, translation_m: float) -> str | None:
    """The bin of :data:`MOTION_BINS` a motion falls in, or None."""
    for name, (lo, hi, t_max) in MOTION_BINS.items():
        if lo <= angle_deg < hi and translation_m <= t_max:
            return name
    return None


def choose_pairs(name: str, frames: list[RealFrame], per_bin: int | None, seed: int = 0) -> list[RealPair]:
    """Every pair (i < j) in a motion bin; at most ``per_bin`` per bin (a seeded draw, kept in order)."""
    by_bin: dict[str, list[RealPair]] = {b: [] for b in MOTION_BINS}
    for a in frames:
        for b in frames:
            if b.index <= a.index:
                continue
            T = inv_T(a.T_world_cam) @ b.T_world_cam
            angle, trans = motion_of(T)
            which = motion_bin(angle, trans)
            if which is not None:
                by_bin[which].append(RealPair(name, a.index, b.index, T, angle, trans, which))
    rng = np.random.default_rng(seed)
    pairs: list[RealPair] = []
    for got in by_bin.values():
        if per_bin is not None and len(got) > per_bin:
            keep = np.sort(rng.choice(len(got), size=per_bin, replace=False))
            got = [got[k] for k in keep]
        pairs += got
    return pairs
