"""Stages ``init`` and ``global``: the candidates of one registration and the first choice among them.

The given ``init_T_target_source`` is refined at the coarsest level and scored; when it then
explains the data (score >= ``init_accept_score``) the global stage is skipped, except on a
flat target with images (its geometry cannot judge an init: any in-plane slide fits). There the
init is scored as it is, as the image estimate is, and refined only when the image stage finds
nothing. The global
stage runs FPFH + FGR first (then the ORB image stage and FGR with derived seeds while no
candidate reaches ``init_accept_score``); on a flat target the image stage first and FGR only
when it finds nothing. Each candidate is refined at the coarsest level and scored
(:mod:`~mmpa_bt.registration.refine`); the best score wins, on a flat target the image's.

The image stage reads the source's RGB-D frame, or, for a coloured source cloud, its rendering
(:func:`~mmpa_bt.registration.cloud_image.render_cloud`, made once, on first use) with the
intrinsics of the reference's image, so that a cloud and a frame of one capture go through the
same stages.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mmpa_bt.registration.candidate import FGR, IMAGE, INIT, Candidate, Method, Scored
from mmpa_bt.registration.cloud_image import render_cloud
from mmpa_bt.registration.config import RegistrationConfig
from mmpa_bt.registration.fgr import SourceFeatures, fgr_stage
from mmpa_bt.registration.image import image_stage
from mmpa_bt.registration.prepare import PreparedReference
from mmpa_bt.registration.refine import coarse_refine
from mmpa_bt.registration.result import StageFailed
from mmpa_bt.registration.source import Source
from mmpa_bt.rgbd import RGBDFrame

__all__ = ["GlobalMethods", "init_stage", "needs_global", "global_order", "global_stage", "first_choice"]


class GlobalMethods:
    """Runs the global methods of one registration call and keeps their notes.

    ``source`` is the input as given (the image stage reads its RGB-D frame), ``src`` its
    preprocessed form (a coloured source cloud is rendered from it). ``image_ok``:
    ``cfg.image_features`` is set, the reference has image features and the source is an RGB-D
    frame or a coloured cloud. ``notes`` (``"fgr#1: ok"``, ...) go into the failure text;
    ``tried`` are the runs made."""

    def __init__(self, source: Any, src: Source, ref: PreparedReference, cfg: RegistrationConfig,
                 planar: bool) -> None:
        self.source, self.src, self.ref, self.cfg = source, src, ref, cfg
        has_image = isinstance(source, RGBDFrame) or src.cloud.colors is not None
        self.image_ok = bool(cfg.image_features and ref.image is not None and has_image)
        self.notes: list[str] = []
        self.tried: set[Candidate] = set()
        self._fgr_source = SourceFeatures()     # the source's FPFH, computed once for every FGR seed
        self._view: RGBDFrame | None = None     # the source's image (rendered once for a cloud)
        if planar and not self.image_ok:
            self.notes.append("image: unavailable (needs an RGB-D frame or a coloured cloud on both sides)")

    def source_view(self) -> RGBDFrame | None:
        """The source's RGB-D frame, or its coloured cloud rendered with the intrinsics of the
        reference's image (once); None when the cloud renders to no image."""
        if isinstance(self.source, RGBDFrame):
            return self.source
        if self._view is None:
            K = self.ref.image.intrinsics if self.ref.image is not None else None
            self._view = render_cloud(self.src.cloud.points, self.src.cloud.colors, K)
        return self._view

    def run(self, candidate: Candidate) -> np.ndarray | None:
        """The raw estimate of ``candidate``'s method (FGR with its seed, or the image stage), or None."""
        cfg, ref = self.cfg, self.ref
        if candidate.method is Method.FGR:
            T, note = fgr_stage(self.src.cloud.points, ref, cfg, candidate.seed(cfg.seed), self._fgr_source)
        elif candidate.method is Method.IMAGE:
            view = self.source_view()
            if view is None:
                T, note = None, f"source cloud renders to no image ({len(self.src.cloud)} points)"
            else:
                T, note = image_stage(view, ref.image, cfg, cfg.image_inlier_factor * ref.voxel_m)
        else:
            raise ValueError(f"{candidate.name} is not a global method")
        self.notes.append(f"{candidate.name}: {note}")
        self.tried.add(candidate)
        return T

    def failure(self, has_init: bool) -> StageFailed:
        """The failure when no candidate is left."""
        why = "; ".join(self.notes) if self.notes else "no candidate"
        return StageFailed(f"no coarse alignment: {why}" + ("" if has_init else " (no init given)"))


def init_stage(T_init: np.ndarray, src: Source, ref: PreparedReference, cfg: RegistrationConfig,
               refine: bool = True) -> dict[Candidate, Scored]:
    """``{INIT: scored}`` for the coarsely refined init, or ``{}`` when ICP finds nothing from it.

    ``refine=False``: the init scored as is (a flat target with images, where the image stage
    decides: coarse ICP would slide the init in the plane, as it would the image estimate)."""
    got = coarse_refine(T_init, src, ref, cfg, refine=refine)
    return {} if got is None else {INIT: got}


def needs_global(candidates: dict[Candidate, Scored], cfg: RegistrationConfig, planar: bool,
                 image_ok: bool) -> bool:
    """No init, an init that does not explain the data, or a flat target whose image can decide."""
    return INIT not in candidates or candidates[INIT].score < cfg.init_accept_score or (planar and image_ok)


def global_order(cfg: RegistrationConfig, planar: bool) -> list[Candidate]:
    """The runs of the global stage in order (each one only while the previous ones are not enough)."""
    if planar:
        return [IMAGE, FGR]
    return [FGR, IMAGE] + [Candidate(Method.FGR, i) for i in range(1, cfg.fgr_retries + 1)]


def global_stage(methods: GlobalMethods, candidates: dict[Candidate, Scored], planar: bool) -> None:
    """Add the global candidates to ``candidates`` (in the order of :func:`global_order`).

    A run after the first is made only while no candidate scores ``init_accept_score`` (on a flat
    target: while the image stage has none)."""
    src, ref, cfg = methods.src, methods.ref, methods.cfg
    order = global_order(cfg, planar)
    for candidate in order:
        if candidate.method is Method.IMAGE and not methods.image_ok:
            continue
        best = max((c.score for c in candidates.values()), default=0.0)
        if candidate != order[0] and ((IMAGE in candidates) if planar else best >= cfg.init_accept_score):
            break
        T_g = methods.run(candidate)
        if T_g is None:
            continue
        # the image estimate is finer than the coarsest level: it is scored as is (coarse ICP slides a
        # flat target in its plane, and on real scenes its coloured term drags a right estimate away)
        got = coarse_refine(T_g, src, ref, cfg, refine=candidate.method is not Method.IMAGE)
        if got is not None:
            candidates[candidate] = got


def first_choice(candidates: dict[Candidate, Scored], planar: bool) -> Candidate:
    """The image candidate on a flat target, else the best score (the first one of equal scores)."""
    if planar and IMAGE in candidates:
        return IMAGE
    return max(candidates, key=lambda c: candidates[c].score)
