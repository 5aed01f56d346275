"""Coloured global registration that is fast, accurate and says when it cannot see.

``register(source, target)`` estimates ``T_target_source``: the rigid transform that brings
points of the *source* (the current capture, camera k) into the frame of the *target* (the
taught reference, camera 0): ``p_target = T_target_source @ p_source``. Inputs are
:class:`~mmpa_bt.rgbd.RGBDFrame`, coloured or colourless Open3D clouds in their camera optical
frame (x right, y down, z forward, metres), or, for the target, a
:class:`~mmpa_bt.registration.prepare.PreparedReference` made once by
:func:`~mmpa_bt.registration.prepare.prepare_reference`.

Pipeline (seconds per stage in ``RegistrationResult.stages``; the modules named do the work):

1. ``prepare`` (:mod:`.prepare`, :mod:`.source`): the target's voxel levels, normals, colour
   gradients, FPFH, KD-trees and image features (0 when a prepared reference is passed; its
   one-off cost is ``PreparedReference.seconds``). Voxel sizes follow the data: the finest is
   ``max(voxel_per_depth * median depth, min_spacing_factor * point spacing)``.
2. ``preprocess`` (:mod:`.color_alignment`, :mod:`.source`): the source's colour moved onto its
   depth where a shift between them is measured (the reference's at preparation), then, cheaply: a pixel stride from the voxel and the
   depth, one voxel grid per level, seeded caps on the point count.
3. ``init`` (:mod:`.global_stage`, :mod:`.refine`): the given ``init_T_target_source`` refined
   at the coarsest level; when it then explains the data (score >= ``init_accept_score``) the
   global stage is skipped (not on a flat target with images: there the init is scored as is and
   the image stage decides).
4. ``global`` (:mod:`.global_stage`, :mod:`.fgr`, :mod:`.image`): FPFH + FGR (geometric); the
   image stage (ORB keypoints lifted to 3D, RANSAC) when the target is flat (geometrically
   unreliable) or FGR scores low, and both inputs have an image: an RGB-D frame, or a coloured cloud
   rendered from its origin (:mod:`.cloud_image`). Each candidate
   (:mod:`.candidate`) is refined at the coarsest level and scored; the best wins.
5. ``icp`` (:mod:`.refine`, :mod:`.corroborate`): the remaining levels of coloured
   point-to-plane ICP (:mod:`.icp`: Gauss-Newton, early exit). When the result overlaps the
   target by less than ``confident_overlap`` (a partial view, e.g. a base turned by 25-35 deg),
   one method's answer is not trusted: every method runs, every candidate is refined, and a
   pose is kept only when two independent methods (init, FGR, image) reach it
   (``corroborated_by``); otherwise the result fails.
6. ``verdict`` (:mod:`.verdict`): overlap (fitness or target coverage), colour agreement,
   fitness collapse between scales, and the conditioning of the information matrix.

The score of a transform is the fraction of source points (second level) that have a target
point within the level's correspondence distance and, for coloured data, agree in colour
(:mod:`.measure`).

Outcomes are result objects: ``converged=False`` with a ``failure`` text when the estimate is
not trustworthy; ``degenerate=True`` (and ``converged=False``) when the overlap is fine but the
view does not constrain all six degrees of freedom (``weak_directions`` names them).
``T_target_source`` is ``None`` when there is no estimate; it is never silently the identity.
``ValueError`` only for programmer errors (wrong input type, malformed init or config).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from mmpa_bt.registration.candidate import IMAGE, INIT, Candidate, Method, Refined, Scored
from mmpa_bt.registration.color_alignment import aligned_input
from mmpa_bt.registration.config import RegistrationConfig, config_or_default
from mmpa_bt.registration.corroborate import corroborate, cross_check, small_correction
from mmpa_bt.registration.global_stage import (
    GlobalMethods,
    first_choice,
    global_stage,
    init_stage,
    needs_global,
)
from mmpa_bt.registration.measure import Measurer
from mmpa_bt.registration.prepare import PreparedReference
from mmpa_bt.registration.refine import refine_levels
from mmpa_bt.registration.reprojection import arbitrate, reprojection_score
from mmpa_bt.registration.result import STAGES, RegistrationResult, StageFailed
from mmpa_bt.registration.source import (
    Source,
    check_enough_points,
    check_frames,
    check_init,
    check_inputs,
    preprocess_source,
    sample_cloud,
    target_reference,
)
from mmpa_bt.registration.verdict import verdict

__all__ = ["register"]


class _Run:
    """The record of one :func:`register` call: seconds per stage and the result fields so far."""

    def __init__(self) -> None:
        self.t_start = time.perf_counter()
        self.stages = {s: 0.0 for s in STAGES}
        self.fields: dict[str, Any] = {}

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Add the seconds of the block to stage ``name`` (also when it fails)."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.stages[name] += time.perf_counter() - t0

    def note_candidates(self, candidates: dict[Candidate, Scored], transforms: bool = False) -> None:
        """Report the candidates' coarse scores (and their transforms) under their names."""
        self.fields["candidates"] = {c.name: float(s.score) for c, s in candidates.items()}
        if transforms:
            self.fields["candidate_transforms"] = {c.name: s.T for c, s in candidates.items()}

    def result(self, T: np.ndarray | None, failure: str | None, **fields: Any) -> RegistrationResult:
        values = {"fitness": 0.0, "inlier_rmse": 0.0} | self.fields | fields
        return RegistrationResult(T_target_source=T, converged=failure is None, failure=failure,
                                  seconds=time.perf_counter() - self.t_start, stages=self.stages, **values)


def register(source: Any, target: Any, init_T_target_source: np.ndarray | None = None,
             config: RegistrationConfig | None = None) -> RegistrationResult:
    """Estimate ``T_target_source`` (source camera frame -> target camera frame).

    ``source``: RGBDFrame or Open3D cloud (camera k). ``target``: RGBDFrame, Open3D cloud or
    PreparedReference (camera 0). ``init_T_target_source``: an optional 4x4 guess, evaluated,
    never trusted blindly. Never raises for bad data; ``ValueError`` for a wrong input type,
    a malformed init, a config of the wrong type, or a PreparedReference made with another
    configuration.
    """
    run = _Run()
    cfg = config_or_default(config)
    T_init = check_init(init_T_target_source)
    check_inputs(source, target, cfg)          # programmer errors first, then data problems as statuses
    try:
        return _register(run, source, target, T_init, cfg)
    except StageFailed as failed:
        return run.result(failed.T_target_source, failed.failure)


def _register(run: _Run, source: Any, target: Any, T_init: np.ndarray | None,
              cfg: RegistrationConfig) -> RegistrationResult:
    """The stages of :func:`register`; a stage that cannot go on raises ``StageFailed``."""
    check_frames(source, target)
    with run.stage("prepare"):
        ref = target_reference(target, cfg)
    run.fields["voxel_m"] = ref.voxel_m
    with run.stage("preprocess"):
        source, alignment = aligned_input(source, cfg)
        run.fields["color_alignment"] = alignment.to_dict()
        src = preprocess_source(source, ref, cfg)
    run.fields["colored"] = src.colored
    check_enough_points(src, ref, cfg)

    planar = ref.planarity < cfg.planar_eigenvalue
    methods = GlobalMethods(source, src, ref, cfg, planar)
    flat_with_image = planar and methods.image_ok        # the image stage decides (see global_stage)
    candidates: dict[Candidate, Scored] = {}
    if T_init is not None:
        with run.stage("init"):
            candidates = init_stage(T_init, src, ref, cfg, refine=not flat_with_image)
    if needs_global(candidates, cfg, planar, methods.image_ok):
        with run.stage("global"):
            global_stage(methods, candidates, planar)
    if flat_with_image and T_init is not None and IMAGE not in candidates:
        with run.stage("init"):                        # no image estimate after all: the init refined
            candidates.pop(INIT, None)
            candidates.update(init_stage(T_init, src, ref, cfg))
    if INIT in candidates:
        run.fields["init_score"] = candidates[INIT].score
    run.note_candidates(candidates)
    if not candidates:
        raise methods.failure(has_init=T_init is not None)
    chosen = first_choice(candidates, planar)

    measurer = Measurer(src, ref, cfg)
    with run.stage("icp"):
        try:
            refined = refine_levels(candidates[chosen].T, src, ref, cfg, planar=planar,
                                    flat_from_image=planar and chosen.method is Method.IMAGE)
        except RuntimeError as exc:
            raise StageFailed(f"ICP failed {exc} (from the {chosen.method.value} estimate)",
                              candidates[chosen].T) from None
        confident = planar or measurer.overlap(refined.T) >= cfg.confident_overlap
    if not confident:                          # a partial view can fit the wrong place well
        with run.stage("icp"):
            agreed = corroborate(chosen, refined, candidates, methods, measurer, planar)
            run.note_candidates(candidates, transforms=True)
        if agreed.chosen is None:
            summary = ", ".join(f"{c.name}: overlap {measurer.overlap(r.T):.2f}"
                                for c, r in agreed.refined.items())
            raise StageFailed(f"low overlap {measurer.overlap(refined.T):.3f} < confident_overlap "
                              f"{cfg.confident_overlap:.2f} and no two independent methods (init, fgr, "
                              f"image) agree on the pose ({summary})", refined.T)
        chosen, refined = agreed.chosen, agreed.refined[agreed.chosen]
        run.fields["corroborated_by"] = agreed.groups
    run.fields["used_global"] = chosen.method is not Method.INIT
    run.fields["global_method"] = None if chosen.method is Method.INIT else chosen.method.value

    image = None
    if (methods.image_ok and chosen.method is not Method.IMAGE and "image" not in run.fields.get("corroborated_by", [])
            and not small_correction(T_init, refined.T, cfg)):
        with run.stage("verdict"):
            image = cross_check(candidates, methods, planar)
    with run.stage("verdict"):
        judge = lambda T, method, cross=None: verdict(T, method, src, ref, cfg, measurer, planar=planar,  # noqa: E731
                                                     image_ok=methods.image_ok, cross=cross)
        judged = judge(refined.T, chosen.method, None if image is None else ("image", image.T))
        if image is not None and judged.uncertainty is not None and judged.failure is not None:
            decided = _arbitrate(run, src, ref, cfg, (chosen.method, refined), (Method.IMAGE, image))
            if decided is not None:
                (method, refined), lost = decided
                run.fields["global_method"] = method.value
                judged = judge(refined.T, method)
                if judged.failure is not None:
                    judged.failure += f" (chosen over the {lost.value} estimate by the target's image)"
    return run.result(refined.T, judged.failure, information=refined.information, **judged.result_fields())


def _arbitrate(run: _Run, src: Source, ref: PreparedReference, cfg: RegistrationConfig,
               *estimates: tuple[Method, Refined]) -> tuple[tuple[Method, Refined], Method] | None:
    """Two refined estimates that disagree beyond the bound, scored in the target's own image
    (:mod:`.reprojection`): ((method, estimate) of the winner, the loser's method), or None when
    the reference has no image or the data prefer neither. The scores go to ``arbitration``."""
    if ref.view is None or src.cloud.colors is None:
        return None
    points, intensity = sample_cloud(src, cfg)
    scores = [reprojection_score(points, intensity, r.T, ref.view, cfg, ref.fine.voxel_m) for _, r in estimates]
    winner = arbitrate(scores[0], scores[1], cfg)
    run.fields["arbitration"] = {
        "methods": [m.value for m, _ in estimates], "winner": None if winner is None else estimates[winner][0].value,
        "agreement": [s.agreement for s in scores], "correlation": [s.correlation for s in scores]}
    if winner is None:
        return None
    return estimates[winner], estimates[1 - winner][0]
