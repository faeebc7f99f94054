"""Per-view 2D observations of many frames: the solver's input (contract "Given centre lines").

One frozen record of arrays; NaN means "not seen in this view". The JSON reading and writing
lives in ``pipeline/``; this module only holds and checks the arrays.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .names import POINTS, SEGMENTS


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Observations:
    """2D centre lines and points of ``F`` frames in ``C`` views.

    Attributes
    ----------
    cameras : tuple of str, (C,)
        Camera names, in the order of the camera axis (a :class:`solver.camera.Rig`'s order).
    frames : (F,) int64
        Frame indices (synchronised across cameras).
    segments_px : (F, C, 8, 2, 2) float64
        Per segment (:data:`solver.names.SEGMENTS` order) two image points on its 2D centre line,
        ``[..., 0, :]`` distal, ``[..., 1, :]`` proximal; raw (distorted) pixels; NaN = missing.
    points_px : (F, C, 5, 2) float64
        Wrists, ankles and the rough navel guess (:data:`solver.names.POINTS`); NaN = missing.
    segment_confidence : (F, C, 8) float64
        In [0, 1]; 0 where missing. Defaults to 1 where seen.
    point_confidence : (F, C, 5) float64
        In [0, 1]; 0 where missing. Defaults to 1 where seen.
    """

    cameras: tuple[str, ...]
    frames: np.ndarray
    segments_px: np.ndarray
    points_px: np.ndarray
    segment_confidence: np.ndarray = field(default=None)  # type: ignore[assignment]
    point_confidence: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        cams = tuple(str(c) for c in self.cameras)
        frames = np.asarray(self.frames, dtype=np.int64).reshape(-1)
        F, C = frames.size, len(cams)
        seg = np.asarray(self.segments_px, dtype=float)
        pts = np.asarray(self.points_px, dtype=float)
        if seg.shape != (F, C, len(SEGMENTS), 2, 2):
            raise ValueError(f"segments_px has shape {seg.shape}, expected {(F, C, len(SEGMENTS), 2, 2)}")
        if pts.shape != (F, C, len(POINTS), 2):
            raise ValueError(f"points_px has shape {pts.shape}, expected {(F, C, len(POINTS), 2)}")
        seen_seg = np.all(np.isfinite(seg), axis=(-1, -2))
        seen_pts = np.all(np.isfinite(pts), axis=-1)
        sc = seen_seg.astype(float) if self.segment_confidence is None else np.where(seen_seg, np.asarray(self.segment_confidence, dtype=float), 0.0)
        pc = seen_pts.astype(float) if self.point_confidence is None else np.where(seen_pts, np.asarray(self.point_confidence, dtype=float), 0.0)
        object.__setattr__(self, "cameras", cams)
        object.__setattr__(self, "frames", _readonly(frames))
        object.__setattr__(self, "segments_px", _readonly(np.where(seen_seg[..., None, None], seg, np.nan)))
        object.__setattr__(self, "points_px", _readonly(np.where(seen_pts[..., None], pts, np.nan)))
        object.__setattr__(self, "segment_confidence", _readonly(sc))
        object.__setattr__(self, "point_confidence", _readonly(pc))

    @property
    def n_frames(self) -> int:
        return int(self.frames.size)

    @property
    def n_cameras(self) -> int:
        return len(self.cameras)

    @classmethod
    def empty(cls, cameras: tuple[str, ...], frames: np.ndarray) -> "Observations":
        """All-missing observations of the given frames, to be filled by a producer."""
        F, C = len(frames), len(cameras)
        return cls(cameras, frames, np.full((F, C, len(SEGMENTS), 2, 2), np.nan), np.full((F, C, len(POINTS), 2), np.nan))

    def select_cameras(self, names: "tuple[str, ...] | list[str]") -> "Observations":
        """The same observations with the camera axis reordered / restricted to ``names``."""
        idx = [self.cameras.index(n) for n in names]
        return Observations(tuple(names), self.frames, self.segments_px[:, idx], self.points_px[:, idx],
                            self.segment_confidence[:, idx], self.point_confidence[:, idx])

    def select_frames(self, index: "slice | np.ndarray") -> "Observations":
        """The observations of a subset of frames (by position, not by frame number)."""
        return Observations(self.cameras, self.frames[index], self.segments_px[index], self.points_px[index],
                            self.segment_confidence[index], self.point_confidence[index])

    @staticmethod
    def concatenate(parts: "list[Observations]") -> "Observations":
        """Frames of several records with the same cameras, in order."""
        if not parts:
            raise ValueError("nothing to concatenate")
        cams = parts[0].cameras
        if any(p.cameras != cams for p in parts):
            raise ValueError("observations of different cameras")
        return Observations(cams, np.concatenate([p.frames for p in parts]),
                            np.concatenate([p.segments_px for p in parts]),
                            np.concatenate([p.points_px for p in parts]),
                            np.concatenate([p.segment_confidence for p in parts]),
                            np.concatenate([p.point_confidence for p in parts]))


__all__ = ["Observations"]
