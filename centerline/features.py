"""Records of the centre-line stage: per-view candidates (unlabelled) and a labelled frame.

All frozen dataclasses of numpy arrays and plain values, so they pickle across processes.
Pixels are raw (distorted) image coordinates ``(u, v)`` = (column, row) of the full image.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from solver.observations import Observations

NAN2 = np.array([np.nan, np.nan])


@dataclass(frozen=True, eq=False)
class LimbCandidate:
    """One arm or leg seen in one view, not yet labelled left / right.

    Attributes
    ----------
    kind : str
        ``"arm"`` or ``"leg"``.
    segments_px : (2, 2, 2) float64
        ``[distal, proximal]`` segment, each two points on its 2D centre line, distal first;
        NaN where the segment was dropped.
    segment_confidence : (2,) float64
        In [0, 1]; 0 where dropped.
    tip_px : (2,) float64
        The wrist (arms) or ankle (legs) point; NaN if unknown.
    tip_confidence : float
    bend_px : (2,) float64
        The elbow / knee estimate (the path's bend, or the length-ratio split of a straight limb).
    root_px : (2,) float64
        Where the limb's skeleton path enters the torso (or meets the other leg).
    straight : bool
        No bend found: both segments lie on one line (the solver's §2.2.3 fallback).
    path_px : (N, 2) float64
        The skeleton path, tip first, for overlays.
    reasons : tuple of str
        Why a segment or the tip is missing or weak.
    toe_px : (2,) float64
        Legs: the toe end of a foot seen bent at the ankle (its 3D direction is the body's
        forward); NaN otherwise.
    """

    kind: str
    segments_px: np.ndarray
    segment_confidence: np.ndarray
    tip_px: np.ndarray
    tip_confidence: float
    bend_px: np.ndarray
    root_px: np.ndarray
    straight: bool
    path_px: np.ndarray
    reasons: tuple[str, ...] = ()
    toe_px: np.ndarray = field(default_factory=lambda: NAN2.copy())


@dataclass(frozen=True, eq=False)
class ViewFeatures:
    """What one view's silhouette shows, before cross-view labelling.

    Attributes
    ----------
    camera : str
        The camera's name.
    arms, legs : tuple of LimbCandidate
        Zero to two candidates each ("A", "B" by position), unlabelled.
    navel_px : (2,) float64
        The rough navel guess; NaN if no torso was found.
    navel_confidence : float
    torso_px : (2,) float64
        The torso centre (deepest skeleton point).
    up_px : (2,) float64
        Unit image direction of world +Z at the subject.
    scale_px_per_m : float
        Image scale at the subject's rough position.
    skeleton_px : tuple of (N, 2) float64
        Pruned skeleton branches (for overlays).
    reasons : tuple of str
        What this view could not show, and why.
    """

    camera: str
    arms: tuple[LimbCandidate, ...] = ()
    legs: tuple[LimbCandidate, ...] = ()
    navel_px: np.ndarray = field(default_factory=lambda: NAN2.copy())
    navel_confidence: float = 0.0
    torso_px: np.ndarray = field(default_factory=lambda: NAN2.copy())
    up_px: np.ndarray = field(default_factory=lambda: NAN2.copy())
    scale_px_per_m: float = float("nan")
    skeleton_px: tuple[np.ndarray, ...] = ()
    reasons: tuple[str, ...] = ()


@dataclass(frozen=True, eq=False)
class ViewLabels:
    """The labeller's decision for one view, for overlays.

    Attributes
    ----------
    camera : str
    arm_labels, leg_labels : tuple of str
        Label given to each candidate of :attr:`ViewFeatures.arms` / ``legs`` (``"left"``,
        ``"right"``, or ``"dropped"``), in candidate order.
    segment_reasons : tuple of str, (8,)
        Per contract segment, why it is missing from the observations ("" if present).
    """

    camera: str
    arm_labels: tuple[str, ...] = ()
    leg_labels: tuple[str, ...] = ()
    segment_reasons: tuple[str, ...] = ()


@dataclass(frozen=True, eq=False)
class FrameObservation:
    """One labelled frame: the solver's input plus per-view details.

    Attributes
    ----------
    observations : Observations
        One frame, all rig cameras in rig order, contract segment / point order; NaN where missing.
    views : tuple of (ViewFeatures or None)
        The per-view features that went in (rig order).
    labels : tuple of ViewLabels
        The per-view labels that came out (rig order).
    points_m : (5, 3) float64
        Triangulated wrists, ankles and navel guess (:data:`solver.names.POINTS`), NaN if unknown.
    cost : float
        The chosen assignment's geometric disagreement (smaller is better; diagnostics).
    reasons : tuple of str
        Frame-level notes (e.g. "arms: left/right decided by continuity only").
    relabelled : tuple of (str, int)
        Limb pairs ("arm" / "leg") whose labels this frame re-decided (provisional or
        established), each with the first frame that carried the mistake: every frame from it up
        to this one (exclusive) had its left / right exchanged too (the likeliest start of the
        mistake, ``CenterlineConfig.relabel_map``); a caller still holding those frames may
        exchange their sides (session 5). Empty = nothing to redo.
    """

    observations: Observations
    views: tuple["ViewFeatures | None", ...]
    labels: tuple[ViewLabels, ...]
    points_m: np.ndarray
    cost: float = float("nan")
    reasons: tuple[str, ...] = ()
    relabelled: tuple[tuple[str, int], ...] = ()


__all__ = ["LimbCandidate", "ViewFeatures", "ViewLabels", "FrameObservation"]
