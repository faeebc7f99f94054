"""The solver's output: 15 joints per frame, the torso case, reasons and diagnostics.

A frame the method cannot solve is a value here (NaN joints with a reason each), never an
exception. No joint is NaN without a non-empty reason.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from .names import JOINTS


@dataclass(frozen=True, eq=False)
class Poses:
    """Poses of ``F`` frames.

    Attributes
    ----------
    frames : (F,) int64
        Frame indices, as in the observations.
    joints_m : (F, 15, 3) float64
        World coordinates, metres, :data:`solver.names.JOINTS` order; NaN = undetermined.
    reasons : (F, 15) object (str)
        Why a joint is undetermined; ``""`` where it is determined.
    posture : (F,) object (str or None)
        ``"twisted"``, ``"lateral"``, ``"upright"``, or None when the torso was not solved.
    diagnostics : mapping of str to (F, ...) arrays
        Per-part figures (views used, eigenvalue residuals, plane residuals, corrections, ...);
        each key's meaning and unit is documented by the solver that fills it.
    """

    frames: np.ndarray
    joints_m: np.ndarray
    reasons: np.ndarray
    posture: np.ndarray
    diagnostics: Mapping[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        F = len(self.frames)
        if self.joints_m.shape != (F, len(JOINTS), 3):
            raise ValueError(f"joints_m has shape {self.joints_m.shape}, expected {(F, len(JOINTS), 3)}")
        if self.reasons.shape != (F, len(JOINTS)):
            raise ValueError(f"reasons has shape {self.reasons.shape}, expected {(F, len(JOINTS))}")
        missing = ~np.all(np.isfinite(self.joints_m), axis=-1)
        unexplained = missing & (self.reasons == "")
        if np.any(unexplained):
            f, j = np.argwhere(unexplained)[0]
            raise ValueError(f"frame {self.frames[f]}: {JOINTS[j]} is NaN without a reason")

    @property
    def n_frames(self) -> int:
        return int(len(self.frames))

    @property
    def determined(self) -> np.ndarray:
        """(F, 15) bool: the joint has finite coordinates."""
        return np.all(np.isfinite(self.joints_m), axis=-1)

    @property
    def status(self) -> np.ndarray:
        """(F,) str: ``ok`` (all 15 joints), ``partial`` (some), ``failed`` (none)."""
        n = self.determined.sum(axis=1)
        return np.where(n == len(JOINTS), "ok", np.where(n == 0, "failed", "partial")).astype(object)

    def select_frames(self, index: "slice | np.ndarray") -> "Poses":
        return Poses(self.frames[index], self.joints_m[index], self.reasons[index], self.posture[index],
                     {k: v[index] for k, v in self.diagnostics.items()})

    @staticmethod
    def concatenate(parts: "list[Poses]") -> "Poses":
        if not parts:
            raise ValueError("nothing to concatenate")
        keys = set(parts[0].diagnostics)
        return Poses(np.concatenate([p.frames for p in parts]), np.concatenate([p.joints_m for p in parts]),
                     np.concatenate([p.reasons for p in parts]), np.concatenate([p.posture for p in parts]),
                     {k: np.concatenate([p.diagnostics[k] for p in parts]) for k in keys
                      if all(k in p.diagnostics for p in parts)})


__all__ = ["Poses"]
