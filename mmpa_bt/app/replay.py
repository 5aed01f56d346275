"""``mmpa replay RUN_DIR [--config REG.yaml]``: registration and the IPE update, again, on a run's record.

The record (mmpa_bt.app.record) is checked first: the manifest must be complete (``files`` set),
every record file and every file of the bundle it names must have the sha256 the manifest gives
(:class:`ReplayError` names the first that does not: a changed capture or bundle, exit 2).

Then each recorded capture ``captures/ipe-kKK`` is registered against the bundle's taught reference
with the same initial guess, and the IPE update of that iteration is done again from the recorded
poses (``T_base_camera_k`` of the capture, ``T_base_camera_0``): ``dT_C = inv(T_target_source)``,
``dT_B = T_base_camera_k @ dT_C @ inv(T_base_camera_0)``, the plausibility bound ``max_base_offset``,
convergence against ``alpha`` (mmpa_bt.ipe), and the verdict as the IPE behaviour gives it
(behaviors.ipe). Each capture is replayed on its own: the poses are facts of the run.

With the recorded registration config every ``T_target_source`` and ``dT_C`` must come out within
:data:`EXACT` (max-abs over the 4x4) and every verdict equal: exit 0, else 1. With another config
(a YAML mapping of RegistrationConfig fields, applied over the recorded one) each iteration says
what changed (dT_C difference in mm / deg, verdict before -> after): exit 1 when a verdict changed.

Replay never writes: the bundle's cached prepared reference is read when it is valid for the
config, otherwise the reference is prepared in memory.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mmpa_bt.app.record import CAPTURES, MANIFEST, RECORD_DIR, RECORD_VERSION, sha256_path
from mmpa_bt.errors import ConfigurationError, TaughtDataError

__all__ = ["ReplayError", "EXACT", "IterationReplay", "ReplayOutcome", "load_config_overrides", "verify_record",
           "replay_run", "ipe_verdict"]

#: "reproduced": max-abs difference of T_target_source and of dT_C (4x4, m and unitless)
EXACT = 1e-9
MAX_CONFIG_BYTES = 1 << 20


class ReplayError(TaughtDataError):
    """The record cannot be replayed as it is: incomplete, changed since the run, or its bundle changed."""


@dataclass
class IterationReplay:
    """One capture replayed: the recorded and the replayed estimate and verdict."""

    k: int
    verdict_before: str
    verdict_after: str
    T_before: np.ndarray | None
    T_after: np.ndarray | None
    dT_C_before: np.ndarray | None
    dT_C_after: np.ndarray | None
    failure_after: str | None = None

    @property
    def verdict_changed(self) -> bool:
        return self.verdict_before != self.verdict_after

    @property
    def max_abs_T(self) -> float | None:
        """max |T_after - T_before| (None when either has no estimate)."""
        if self.T_before is None or self.T_after is None:
            return None
        return float(np.max(np.abs(self.T_after - self.T_before)))

    @property
    def max_abs_dT_C(self) -> float | None:
        if self.dT_C_before is None or self.dT_C_after is None:
            return None
        return float(np.max(np.abs(self.dT_C_after - self.dT_C_before)))

    def dT_C_difference(self) -> tuple[float, float] | None:
        """(mm, deg) between the recorded and the replayed camera offset (None: one has none)."""
        from mmpa_bt.geometry import inv_T, rotation_angle_deg, translation_norm

        if self.dT_C_before is None or self.dT_C_after is None:
            return None
        d = inv_T(self.dT_C_before) @ self.dT_C_after
        return translation_norm(d) * 1000.0, rotation_angle_deg(d)

    @property
    def reproduced(self) -> bool:
        """Same verdict, and the same estimate to :data:`EXACT` (or no estimate on both sides)."""
        if self.verdict_changed or (self.T_before is None) != (self.T_after is None):
            return False
        if (self.dT_C_before is None) != (self.dT_C_after is None):
            return False
        return all(v is None or v <= EXACT for v in (self.max_abs_T, self.max_abs_dT_C))

    def line(self) -> str:
        """One line for the terminal."""
        diff = self.dT_C_difference()
        d = f"dT_C diff {diff[0]:.4f} mm {diff[1]:.5f} deg" if diff is not None else "dT_C diff n/a"
        m = self.max_abs_T
        mt = f"max|dT| {m:.1e}" if m is not None else "max|dT| n/a"
        arrow = f"{self.verdict_before} -> {self.verdict_after}"
        tail = "reproduced" if self.reproduced else ("VERDICT CHANGED" if self.verdict_changed else "estimate changed")
        why = f" ({self.failure_after})" if self.failure_after and self.verdict_changed else ""
        return f"k={self.k:02d}  {arrow:<40} {d:<36} {mt:<16} {tail}{why}"


@dataclass
class ReplayOutcome:
    """All iterations of a replay and whether the config was the recorded one."""

    run_dir: Path
    same_config: bool
    iterations: list[IterationReplay] = field(default_factory=list)

    @property
    def exit_code(self) -> int:
        """0: reproduced (recorded config) / no verdict changed (another config); else 1."""
        if self.same_config:
            return 0 if all(it.reproduced for it in self.iterations) else 1
        return 1 if any(it.verdict_changed for it in self.iterations) else 0


def _load_manifest(run_dir: Path) -> dict[str, Any]:
    path = run_dir / RECORD_DIR / MANIFEST
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError:
        raise ReplayError(f"{path}: no flight record here (run with --out, without --no-record)") from None
    except (OSError, ValueError) as exc:
        raise ReplayError(f"{path}: unreadable: {exc}") from None
    if not isinstance(manifest, dict) or manifest.get("version") != RECORD_VERSION:
        raise ReplayError(f"{path}: not a version-{RECORD_VERSION} record manifest")
    if not isinstance(manifest.get("files"), dict):
        errors = "; ".join(manifest.get("errors") or []) or "the run did not finish writing it"
        raise ReplayError(f"{path}: the record is incomplete ({errors})")
    return manifest


def _check_sha(path: Path, expected: str, what: str) -> None:
    try:
        got = sha256_path(path)
    except FileNotFoundError:
        raise ReplayError(f"{path}: {what} is missing") from None
    except OSError as exc:
        raise ReplayError(f"{path}: {what} unreadable: {exc}") from None
    if got != expected:
        raise ReplayError(f"{path}: checksum mismatch: {what} changed since the run (sha256 {got[:12]}..., "
                          f"recorded {expected[:12]}...)")


def verify_record(run_dir: Path) -> dict[str, Any]:
    """The manifest of the record in ``run_dir`` once every record file and every bundle file
    matches its recorded sha256; :class:`ReplayError` naming the first that does not."""
    run_dir = Path(run_dir)
    manifest = _load_manifest(run_dir)
    record = run_dir / RECORD_DIR
    files: dict[str, str] = manifest["files"]
    for rel, sha in sorted(files.items()):
        if Path(rel).is_absolute() or ".." in Path(rel).parts:
            raise ReplayError(f"{record / MANIFEST}: files: {rel!r} is not a path inside the record")
        _check_sha(record / rel, sha, "a recorded file")
    listed = set(files)
    for p in sorted((record / CAPTURES).glob("*")):
        if p.relative_to(record).as_posix() not in listed:
            raise ReplayError(f"{p}: not in the record's manifest (added after the run)")
    bundle_dir = Path(manifest["bundle_dir"])
    for rel, sha in sorted(manifest["bundle_files"].items()):
        _check_sha(bundle_dir / rel, sha, "a file of the run's bundle")
    return manifest


def load_config_overrides(path: Path) -> dict[str, Any]:
    """The RegistrationConfig fields of a YAML mapping (``ConfigurationError`` naming the file)."""
    import yaml

    from mmpa_bt.task.safe_yaml import FileLimitError, load_limited, read_text_limited

    try:
        data = load_limited(read_text_limited(path, MAX_CONFIG_BYTES))
    except (OSError, FileLimitError, yaml.YAMLError) as exc:
        raise ConfigurationError(f"{path}: cannot read the registration config: {exc}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigurationError(f"{path}: expected a mapping of RegistrationConfig fields, got {type(data).__name__}")
    return data


def _config(recorded: dict[str, Any], overrides: dict[str, Any] | None, where: str) -> Any:
    from pydantic import ValidationError

    from mmpa_bt.registration import RegistrationConfig

    try:
        return RegistrationConfig.model_validate({**recorded, **(overrides or {})})
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors())
        raise ConfigurationError(f"{where}: {problems}") from None


def _reference(bundle: Any, cfg: Any) -> Any:
    """The prepared reference for ``cfg``: the bundle's valid cache, else prepared in memory (never written)."""
    from mmpa_bt.registration import config_fingerprint, prepare_reference
    from mmpa_bt.task.bundle_cache import cache_path, load_cached

    path = cache_path(bundle, cfg)
    if path is not None and (cached := load_cached(path, config_fingerprint(cfg))) is not None:
        return cached
    return prepare_reference(bundle.reference, cfg, frame=bundle.reference_frame)


def ipe_verdict(result: Any, T_base_camera_k: np.ndarray, T_base_camera_0: np.ndarray, alpha: dict[str, float],
                max_base_offset: dict[str, float],
                search_views_left: int | None) -> tuple[str, np.ndarray | None, np.ndarray | None]:
    """The IPE outcome of one registration, as behaviors.ipe decides it: (verdict, dT_C, dT_B)."""
    from mmpa_bt.ipe import (
        Alpha,
        camera_offset_from_registration,
        camera_offset_within,
        implausible_base_offset,
        update_base_offset,
    )
    from mmpa_bt.task.nodes import BaseOffsetLimits

    if getattr(result, "degenerate", False):
        return "degenerate", None, None
    if not result.converged:
        return ("search" if search_views_left else "registration_failed"), None, None
    dT_C = camera_offset_from_registration(np.asarray(result.T_target_source, dtype=float))
    dT_B = update_base_offset(T_base_camera_k, dT_C, T_base_camera_0)
    if implausible_base_offset(dT_B, BaseOffsetLimits(**max_base_offset)) is not None:
        return "implausible", dT_C, dT_B
    converged = camera_offset_within(dT_C, Alpha(**alpha))
    return ("converged" if converged else "not_converged"), dT_C, dT_B


def _array(v: Any) -> np.ndarray | None:
    return None if v is None else np.asarray(v, dtype=float)


def replay_run(run_dir: Path, config_overrides: dict[str, Any] | None = None, *,
               config_source: str = "--config") -> ReplayOutcome:
    """Replay the record in ``run_dir`` (module docstring). ``config_overrides``: RegistrationConfig
    fields over the recorded config (None: the recorded config). Raises :class:`ReplayError`
    (record or bundle changed, incomplete) and ``ConfigurationError`` (a bad override)."""
    from mmpa_bt.registration import register
    from mmpa_bt.task.bundle import BundleError, load_bundle
    from mmpa_bt.task.npz_frame import FrameFileError, parse_frame_npz

    run_dir = Path(run_dir)
    manifest = verify_record(run_dir)
    recorded = manifest["registration_config"]
    cfg = _config(recorded, config_overrides, config_source)
    same = cfg.model_dump(mode="json") == _config(recorded, None, "the record's registration_config").model_dump(mode="json")
    try:
        bundle = load_bundle(manifest["bundle_dir"])
    except BundleError as exc:
        raise ReplayError(f"the run's bundle: {exc}") from None
    record = run_dir / RECORD_DIR
    outcome = ReplayOutcome(run_dir=run_dir, same_config=same)
    reference: Any = None
    reference_error: str | None = None
    for rel in sorted(r for r in manifest["files"] if r.startswith(f"{CAPTURES}/") and r.endswith(".json")):
        data = json.loads((record / rel).read_text())
        npz = record / (rel[: -len(".json")] + ".npz")
        try:
            frame = parse_frame_npz(npz.read_bytes())
        except (OSError, FrameFileError) as exc:
            raise ReplayError(f"{npz}: {exc}") from None
        if reference is None and reference_error is None:
            try:
                reference = _reference(bundle, cfg)
            except ValueError as exc:          # as IPE: a reference that cannot be prepared fails registration
                reference_error = f"taught reference unusable: {exc}"
        if reference_error is not None:
            verdict, dT_C, failure, T_after = "registration_failed", None, reference_error, None
        else:
            result = register(source=frame, target=reference, init_T_target_source=_array(data["init_T_target_source"]),
                              config=cfg)
            verdict, dT_C, _ = ipe_verdict(result, _array(data["T_base_camera_k"]), _array(data["T_base_camera_0"]),
                                           data["alpha"], data["max_base_offset"], data.get("search_views_left"))
            failure, T_after = result.failure, _array(result.T_target_source)
        outcome.iterations.append(IterationReplay(
            k=int(data["k"]), verdict_before=str(data["verdict"]), verdict_after=verdict,
            T_before=_array(data.get("T_target_source")), T_after=T_after,
            dT_C_before=_array(data.get("dT_C")), dT_C_after=dT_C, failure_after=failure))
    return outcome
