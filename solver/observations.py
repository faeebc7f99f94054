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




# -- the contract's "Given centre lines" JSON, as plain dicts (file I/O is the caller's) ------------

def observations_to_json(obs: Observations) -> dict:
    """The contract's JSON document (a dict) of ``obs``; missing items are left out.

    Confidences other than 1 are written under an extra per-view ``"confidence"`` key
    (``{"segments": {name: c}, "points": {name: c}}``), which readers may ignore.
    """
    frames = []
    for f in range(obs.n_frames):
        views = {}
        for c, cam in enumerate(obs.cameras):
            segs, pts, conf_s, conf_p = {}, {}, {}, {}
            for s, name in enumerate(SEGMENTS):
                v = obs.segments_px[f, c, s]
                if np.all(np.isfinite(v)):
                    segs[name] = v.tolist()
                    if obs.segment_confidence[f, c, s] != 1.0:
                        conf_s[name] = round(float(obs.segment_confidence[f, c, s]), 4)
            for p, name in enumerate(POINTS):
                v = obs.points_px[f, c, p]
                if np.all(np.isfinite(v)):
                    pts[name] = v.tolist()
                    if obs.point_confidence[f, c, p] != 1.0:
                        conf_p[name] = round(float(obs.point_confidence[f, c, p]), 4)
            if segs or pts:
                view: dict = {"segments": segs, "points": pts}
                if conf_s or conf_p:
                    view["confidence"] = {"segments": conf_s, "points": conf_p}
                views[cam] = view
        frames.append({"frame": int(obs.frames[f]), "views": views})
    return {"frames": frames}


def _xy(value: object, where: str, source: str, n: int) -> "np.ndarray | None":
    from .errors import InputError

    if value is None or (isinstance(value, list) and len(value) == 0):
        return None
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(source, f"{where} is not numeric", "write pixel coordinates as numbers") from None
    shape = (2,) if n == 1 else (n, 2)
    if arr.shape != shape:
        want = "[u, v]" if n == 1 else "[[u0, v0], [u1, v1]] (distal first)"
        raise InputError(source, f"{where} has shape {list(arr.shape)}", f"write it as {want}")
    if not np.all(np.isfinite(arr)):
        raise InputError(source, f"{where} is not finite", "drop the item instead of writing NaN")
    return arr


def observations_from_json(doc: object, *, source: str = "observations.json",
                           cameras: "tuple[str, ...] | None" = None) -> Observations:
    """Observations from the contract's JSON document (already parsed).

    Cameras are ``cameras`` if given (a view naming another camera is an error), else every camera
    named in the document, in order of first appearance. Raises :class:`solver.errors.InputError`
    naming the frame, camera and item that is wrong: unknown names, wrong shapes, non-numbers,
    a segment whose two ends coincide, repeated frame numbers.
    """
    from .errors import InputError

    if not isinstance(doc, dict) or not isinstance(doc.get("frames"), list):
        raise InputError(source, "no \"frames\" list at the top level", "write {\"frames\": [{\"frame\": 0, \"views\": {...}}]}")
    raw = doc["frames"]
    names: list[str] = list(cameras) if cameras is not None else []
    for i, fr in enumerate(raw):
        if not isinstance(fr, dict) or not isinstance(fr.get("views", {}), dict):
            raise InputError(source, f"frames[{i}] is not an object with \"frame\" and \"views\"", "see the contract's format")
        for cam in fr.get("views", {}):
            if cam not in names:
                if cameras is not None:
                    raise InputError(source, f"frame {fr.get('frame')} names camera {cam!r}, which the calibration lacks",
                                     f"use one of {', '.join(cameras)} or add it to calibration.toml")
                names.append(cam)
    F, C = len(raw), len(names)
    frames = np.empty(F, dtype=np.int64)
    seg = np.full((F, C, len(SEGMENTS), 2, 2), np.nan)
    pts = np.full((F, C, len(POINTS), 2), np.nan)
    sconf = np.ones((F, C, len(SEGMENTS)))
    pconf = np.ones((F, C, len(POINTS)))
    cam_index = {n: i for i, n in enumerate(names)}
    seen_frames: set[int] = set()
    for i, fr in enumerate(raw):
        number = fr.get("frame", i)
        if isinstance(number, bool) or not isinstance(number, int) or number < 0:
            raise InputError(source, f"frames[{i}].frame is {number!r}", "frame numbers are non-negative integers")
        if number in seen_frames:
            raise InputError(source, f"frame {number} appears twice", "give each frame once")
        seen_frames.add(number)
        frames[i] = number
        for cam, view in fr.get("views", {}).items():
            c = cam_index[cam]
            if not isinstance(view, dict):
                raise InputError(source, f"frame {number}, camera {cam!r}: the view is not an object", "write {\"segments\": {...}, \"points\": {...}}")
            unknown = sorted(set(view) - {"segments", "points", "confidence"})
            if unknown:
                raise InputError(source, f"frame {number}, camera {cam!r}: unknown key {unknown[0]!r}", "a view has \"segments\" and \"points\"")
            for name, value in (view.get("segments") or {}).items():
                if name not in SEGMENTS:
                    raise InputError(source, f"frame {number}, camera {cam!r}: unknown segment {name!r}",
                                     f"segments are {', '.join(SEGMENTS)}")
                arr = _xy(value, f"frame {number}, camera {cam!r}, segment {name}", source, 2)
                if arr is None:
                    continue
                if np.linalg.norm(arr[1] - arr[0]) < 1e-6:
                    raise InputError(source, f"frame {number}, camera {cam!r}: segment {name} has coincident ends {arr[0].tolist()}",
                                     "give two distinct points on the centre line, or leave the segment out")
                seg[i, c, SEGMENTS.index(name)] = arr
            for name, value in (view.get("points") or {}).items():
                if name not in POINTS:
                    raise InputError(source, f"frame {number}, camera {cam!r}: unknown point {name!r}",
                                     f"points are {', '.join(POINTS)}")
                arr = _xy(value, f"frame {number}, camera {cam!r}, point {name}", source, 1)
                if arr is not None:
                    pts[i, c, POINTS.index(name)] = arr
            conf = view.get("confidence") or {}
            for name, value in (conf.get("segments") or {}).items():
                if name in SEGMENTS and isinstance(value, (int, float)):
                    sconf[i, c, SEGMENTS.index(name)] = float(np.clip(value, 0.0, 1.0))
            for name, value in (conf.get("points") or {}).items():
                if name in POINTS and isinstance(value, (int, float)):
                    pconf[i, c, POINTS.index(name)] = float(np.clip(value, 0.0, 1.0))
    return Observations(tuple(names), frames, seg, pts, sconf, pconf)


__all__ = ["Observations", "observations_to_json", "observations_from_json"]
