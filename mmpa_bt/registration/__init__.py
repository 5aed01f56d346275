"""Coloured registration of a capture against the taught cloud (``T_target_source``).

The public API: :func:`register` (one capture against a reference, see
:mod:`mmpa_bt.registration.pipeline` for its stages), :class:`RegistrationConfig`, the
outcome :class:`RegistrationResult`, and the reference prepared once
(:func:`prepare_reference`, :class:`PreparedReference`, identified by
:func:`config_fingerprint`). Modules import downward only: ``config``, ``result`` and
``candidate`` at the bottom; ``cloud_image``, ``color_alignment``, ``image``, ``prepare``, ``icp``, ``source``,
``measure``, ``refine``, ``uncertainty``, ``fgr``, ``global_stage``, ``corroborate``, ``verdict``;
``pipeline`` at the top.
Importing the package loads numpy and pydantic only; Open3D, OpenCV and SciPy are imported
when first used.
"""

from __future__ import annotations

from mmpa_bt.registration.candidate import Candidate, Method
from mmpa_bt.registration.config import RegistrationConfig
from mmpa_bt.registration.pipeline import register
from mmpa_bt.registration.prepare import PreparedReference, config_fingerprint, prepare_reference
from mmpa_bt.registration.result import STAGES, RegistrationResult

__all__ = ["register", "RegistrationConfig", "RegistrationResult", "STAGES", "prepare_reference",
           "PreparedReference", "config_fingerprint", "Candidate", "Method"]
