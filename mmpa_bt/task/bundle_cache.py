"""The prepared registration reference of a bundle, cached in ``<bundle>/cache/`` (DESIGN.md §4).

``prepared_reference_for(bundle, config)`` returns the bundle's
:class:`~mmpa_bt.registration.prepare.PreparedReference`: read from
``cache/prepared-<key>.npz`` when that file is there, its checksum sidecar
(``.npz.sha256``) matches its bytes, and its key (the sha256 of the bundle files it
derives from and the configuration fingerprint) is the current one; otherwise prepared
anew and written back atomically (best effort: a read-only bundle is used uncached).
A stale or corrupted cache is never trusted, only replaced.
"""

from __future__ import annotations

import hashlib
import io
import os
import tempfile
import zipfile
import zlib
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from mmpa_bt.registration import PreparedReference, RegistrationConfig
    from mmpa_bt.task.bundle import Bundle

__all__ = ["prepared_reference_for", "cache_path", "load_cached", "save_cached"]


def _key(bundle: Bundle, cfg: RegistrationConfig) -> str | None:
    from mmpa_bt.registration import config_fingerprint
    from mmpa_bt.task.bundle import REFERENCE, REFERENCE_FRAME

    shas = bundle.file_sha256 or {}
    if REFERENCE not in shas:
        return None
    blob = "|".join([shas[REFERENCE], shas.get(REFERENCE_FRAME, "-"), config_fingerprint(cfg)])
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


def cache_path(bundle: Bundle, cfg: RegistrationConfig) -> Path | None:
    """Where the prepared reference of ``bundle`` under ``cfg`` is cached (None: not from disk)."""
    from mmpa_bt.task.bundle import CACHE_DIR

    key = _key(bundle, cfg)
    if bundle.source_dir is None or key is None:
        return None
    return Path(bundle.source_dir) / CACHE_DIR / f"prepared-{key}.npz"


def load_cached(path: Path, fingerprint: str) -> PreparedReference | None:
    """The cached reference, or None when missing, corrupted (checksum) or made otherwise."""
    from mmpa_bt.registration import PreparedReference

    side = path.with_name(path.name + ".sha256")
    try:
        data = path.read_bytes()
        expected = side.read_text().strip()
    except OSError:
        return None
    if hashlib.sha256(data).hexdigest() != expected:
        return None
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            prep = PreparedReference.from_arrays({k: z[k] for k in z.files})
    except (ValueError, OSError, KeyError, EOFError, TypeError, zipfile.BadZipFile, zlib.error, NotImplementedError):
        return None                       # a damaged or foreign cache file is a miss, never trusted
    return prep if prep.fingerprint == fingerprint else None


def save_cached(prep: PreparedReference, path: Path) -> bool:
    """Write ``prep`` and its checksum atomically; False (nothing written) when that fails."""
    buf = io.BytesIO()
    np.savez(buf, **prep.to_arrays())
    data = buf.getvalue()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        for target, content in ((path, data), (path.with_name(path.name + ".sha256"),
                                               (hashlib.sha256(data).hexdigest() + "\n").encode())):
            fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=path.parent)
            try:
                with os.fdopen(fd, "wb") as f:
                    f.write(content)
                os.replace(tmp, target)
            except BaseException:
                Path(tmp).unlink(missing_ok=True)
                raise
        for old in path.parent.glob("prepared-*.npz*"):       # drop stale entries
            if not old.name.startswith(path.name):
                old.unlink(missing_ok=True)
    except OSError:
        return False
    return True


def prepared_reference_for(bundle: Bundle, config: RegistrationConfig | None = None) -> PreparedReference:
    """The bundle's prepared reference (cached on disk when the bundle was loaded from one)."""
    from mmpa_bt.registration import RegistrationConfig, config_fingerprint, prepare_reference

    cfg = config if config is not None else RegistrationConfig()
    path = cache_path(bundle, cfg)
    if path is not None:
        cached = load_cached(path, config_fingerprint(cfg))
        if cached is not None:
            return cached
    prep = prepare_reference(bundle.reference, cfg, frame=bundle.reference_frame)
    if path is not None:
        save_cached(prep, path)
    return prep
