"""Candidate estimates of ``T_target_source``: which method made one, and its coarse score.

A :class:`Candidate` names one run of one method: the given ``init``, FPFH + ``fgr`` (each
retry draws other random tuples: seed ``cfg.seed + 1000 * retry``) or the ORB ``image``
stage. Its :attr:`~Candidate.name` (``"init"``, ``"fgr"``, ``"fgr#2"``, ``"image"``) is what
results and reports show (``RegistrationResult.candidates``); runs of one method with other
seeds share the :attr:`~Candidate.method` (``corroborated_by`` lists methods, not runs).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import NamedTuple

import numpy as np

__all__ = ["Method", "Candidate", "Scored", "Refined", "INIT", "FGR", "IMAGE"]


class Method(str, Enum):
    """An independent way to reach an estimate (the corroboration rule counts these)."""

    INIT = "init"
    FGR = "fgr"
    IMAGE = "image"


@dataclass(frozen=True)
class Candidate:
    """One run of a method; ``retry`` > 0 only for FGR runs with derived seeds."""

    method: Method
    retry: int = 0

    def __post_init__(self) -> None:
        if self.retry < 0 or (self.retry and self.method is not Method.FGR):
            raise ValueError(f"candidate {self.method.value}: retry {self.retry} (only FGR retries, from 1)")

    @property
    def name(self) -> str:
        """``"fgr#2"`` for retry 2 of FGR, else the method's name."""
        return self.method.value if self.retry == 0 else f"{self.method.value}#{self.retry}"

    def seed(self, base_seed: int) -> int:
        """The random seed of this run (FGR samples its tuples at random)."""
        return base_seed + 1000 * self.retry

    def __str__(self) -> str:
        return self.name


INIT = Candidate(Method.INIT)
FGR = Candidate(Method.FGR)
IMAGE = Candidate(Method.IMAGE)


class Scored(NamedTuple):
    """A candidate after the coarsest ICP level: ``T`` (4x4, source -> target) and its score in [0, 1]."""

    T: np.ndarray
    score: float


class Refined(NamedTuple):
    """A candidate after the remaining ICP levels: ``T`` (4x4) and the 6x6 information there (or None)."""

    T: np.ndarray
    information: np.ndarray | None
