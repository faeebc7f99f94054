"""Limbs by the closed form of §2.2: segment axes from back-projected planes, joints from planes and rays.

Everything is vectorised over frames ``F``, cameras ``C`` and segments (8) / limbs (4); no loop runs
over frames. A value that cannot be determined is NaN and carries a reason string.

Shapes used throughout: ``segments_px (F, C, 8, 2, 2)`` (distal, proximal end), ``points_px (F, C, 5, 2)``
in :data:`solver.names.POINTS` order, raw (distorted) pixels, NaN = missing.
"""
from __future__ import annotations

import functools
import logging
from dataclasses import dataclass

import numpy as np

from ._arrays import EYE3 as _EYE3
from ._arrays import nan0 as _nan0
from ._arrays import nanmedian_rows
from .body import Body
from .camera import Rig, undistort_normalised
from .names import JOINT_INDEX, JOINTS, LIMB_JOINTS, LIMBS, POINT_INDEX, POINTS, SEGMENTS

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LimbOptions:
    """Conditioning limits of the limb stage (all dimensionless or radians; none is tuned to a dataset).

    Attributes
    ----------
    min_plane_angle : float
        Radians. A segment's planes must span at least this dihedral angle, else its axis is
        "parallel" (undetermined). Tested as ``lambda_1 / lambda_2 >= tan^2(angle / 2)`` on
        ``A = sum m m^T`` (exact for two planes).
    min_ray_angle : float
        Radians. A triangulated point needs rays spanning at least this angle (tested as the
        smallest eigenvalue of ``sum (I - r r^T)`` against ``1 - cos(angle)``, exact for two rays).
    straight_condition : float
        An elbow / knee plane system whose eigenvalue ratio ``lambda_min / lambda_max`` is below
        this is "straight" (§2.2.3): the planes of both segments nearly share one line.
        Default ``sin^2(2 deg)``: the ratio is about ``sin^2`` of the bend angle for a bent limb.
    reject_outliers : bool
        Drop the one worst view per segment / point when it is a gross outlier (see :func:`solve_limbs`).
    outlier_rounds : int
        Rounds of that test (each drops at most one view per segment / point, and re-solves).
    outlier_p : float
        False-alarm probability per plane / ray of that test (1e-6: the residuals' tails are heavier
        than Gaussian, and a swapped or mislabelled view is off by tens of sigmas anyway).
    outlier_max_axis_std : float
        Radians: a segment's view is tested only if the other views fix the axis to this std (the
        test is linearised; see ``_outliers``).
    fusion : str
        ``"covariance"`` (default): the elbow / knee fuses the planes of both segments with the length
        prior ``end + len_lo a_lo``, and the shoulder / hip the proximal planes with
        ``middle + len_up a_up``, each weighted by its first-order covariance estimated from the
        frame's own residuals. ``"paper"``: the paper's plane least squares with the straight-limb
        fallback, and ``root = middle + len_up a_up``.
    tip_bias : str
        How far the wrist / ankle's image points are trusted ALONG the distal axis (``"covariance"``
        fusion only). A silhouette that lost the hand (blur, sleeve, skin on a similar floor) puts
        the tip point a hand length up the forearm in every view that lost it: the rays still meet,
        on the axis, so nothing but the bone length can tell. ``"proximal"`` (default): the end point
        may be displaced by ``beta`` along the axis, towards the middle joint only (a lost hand never
        lengthens the limb); ``beta`` is estimated jointly with the middle joint from the planes of
        both segments and the length ``|end - middle| = len_lo`` (where the limb is bent the planes fix
        the middle joint; where it is straight they do not, and nothing changes), its variance by the
        positive-part estimate ``max(0, beta_hat^2 - tip_bias_k var(beta_hat))``, and the end point
        and middle joint are moved by the shrunk ``beta``. ``"both"``: displacements either way.
        ``"off"``: the tips are trusted as before (the value of earlier versions).
    tip_bias_limbs : tuple of str
        The limbs (:data:`solver.names.LIMBS`) ``tip_bias`` applies to. Default the arms: the
        model is a lost hand (the bound is the body's hand length). With the legs too (the bound
        scaled to the lower leg) seed 5151 gained 0.2 mm pooled and seed 2027 lost 0.2 mm.
    tip_bias_k : float
        The ``k`` of that estimate where the tips disagree along the axis (a sign of lost hands): a
        displacement below ``sqrt(k)`` of its own std changes nothing (6.25: a 2.5-sigma test,
        graded, not a switch; 4 gained 1 mm more on the lateral session with lost hands and lost
        0.4-0.5 mm on two sessions with intact hands, seed 5151).
    tip_bias_k_agree : float
        The ``k`` where the views' tips agree along the axis within the lines' own noise (the
        test of :func:`_tip_consensus` without ``tip_sigma``): no sign of a lost hand, so only a
        6-sigma length discrepancy moves the tip. Under pixel noise alone the planes' middle joint
        along the axis has heavier tails than its first-order variance says (measured: std 1.2,
        0.4-0.6 % beyond 4 sigma instead of 0.006 %), so 2- and 4-sigma levels there moved
        correct wrists by up to a hand.
    tip_bias_plane_ratio : float
        The length test skips a limb whose planes fit it (rms distance at the free solution) worse
        than this times the median of the frame's limbs: a wrong plane among them makes a wrong
        middle joint, which is no evidence against the tips (seen: 80 mm shifts of correct wrists).
    tip_bias_min_bend : float
        Radians: the length test needs the solved axes bent at least this much (below, the planes'
        middle joint along the axis rests on a bend that line errors of a few pixels fake: 2-16
        degrees were seen on straight arms from segmented masks).
    tip_consensus : bool
        Also set aside, per limb, the views whose tips lie proximal of the others' along the axis
        beyond ``tip_sigma`` (:func:`_tip_consensus`, the one test that also works on straight
        limbs). Default off: on segmented renders the tips' own scatter (about 0.075 of the
        segment per view, measured on truth masks) is a third of a lost hand's shift, so it rarely
        fires where hands are lost and sometimes where they are not (seed 2027: +0.1-0.2 mm
        pooled, 40 mm on single wrists; seed 5151: no gain). At ``tip_sigma`` 0.1 a hand lost in
        2 of 6 views is a 3-4 sigma disagreement and is not flagged; with 0.03 (clean tips),
        exact straight arms with 3 of 8 views lost go from 22 to 7 mm mean.
    tip_sigma : float
        Per-view error of a tip point along its segment, as a fraction of the segment (an image
        error of that fraction of the visible segment is that fraction of the 3D length in any
        view). With ``tip_bias`` on, views whose tips disagree along the axis beyond it are tested
        (see :func:`_tip_consensus`): this is what flags lost hands where the limb is straight.
        0.1: the scale of a centre-line tip found from a rounded silhouette end (a limb's radius
        is 0.2-0.3 of its length); a pixel of noise is far below it.
    tip_consensus_p : float
        False-alarm probability of that test per limb and frame.
    leg_tip_consensus : bool
        Set aside, per leg, the views whose ankle lies DISTAL of the others' along the lower leg
        beyond ``leg_tip_sigma`` (:func:`_tip_consensus` with direction -1; needs 3 views, keeps
        2), and move the ankle proximally to the others' mean (at most :func:`_tip_bound`). The
        ankle is placed a share of the lower leg above where the shank's axis leaves the
        silhouette, and two things move that exit down and never up: a foot pointing at the
        camera (the axis leaves through the toes, which a camera above sees below the heel) and a
        floor shadow still joined at the sole. Measured on development renders (seed 5151, per
        view, fraction of the lower leg, + = proximal): truth masks, views facing the toes median
        -0.05 to -0.09, side views -0.01; segmented masks, side views too (-0.05, the shadows).
    floor_ankle_fraction : float
        The lowest an ankle joint can be above the floor (the contract's z = 0), as a fraction of
        the lower leg: an ankle solved lower moves up its shank's axis to that height (shanks
        within 60 degrees of vertical only; 0 = off). 0.16: a barefoot ankle (the malleolus is
        0.039 of the stature above the sole, the lower leg 0.246 of it); shoes only raise it.
    leg_tip_consensus_z : float
        The one-sided level of that test: the most distal view's ankle against the mean of the
        other views' (leave-one-out, standardised by both variances). 2.33 = 1 % false alarms per
        leg and frame; the prior is not symmetric (about half the views facing the toes are low).
    leg_tip_sigma : float
        Per-view error of an ankle point along the lower leg, as a fraction of it, where neither
        happens: the sole is a sharp silhouette edge on the shank's axis (side views on truth
        masks: interquartile range ~0.03 of the lower leg).
    tip_disagree_p : float
        Level of the test "do the tips disagree beyond the lines' own noise" (no ``tip_sigma``)
        that chooses between ``tip_bias_k`` and ``tip_bias_k_agree``.
    confidence_power : float
        Planes are weighted by the centre-line stage's segment confidence to this power
        (``Observations.segment_confidence``; relative weights, mean 1 over a segment's views, so
        the noise scale is unchanged), on top of the depth weights. The confidence is the line
        fit's coverage by clean cross-sections times its residual term (``centerline.extract``):
        upper arms below 0.45 measured 1.1 / 7.3 deg median / p90 angle error against 0.2 / 1.0-1.3
        above (truth masks, 16 dev renders). With two views a segment's axis does not depend on the
        weights (two planes meet in one line); with three or more the doubtful view counts less.
        0 = unweighted (before session 4). Exact observations carry confidence 1: unchanged.
    leg_tip_rule : str
        How ``leg_tip_consensus`` finds the low views: ``"reference"`` (default,
        :func:`_distal_aside`): every view more than ``leg_tip_reference_k`` standard deviations
        below the leg's second most proximal view (low ankles strike several views at once, so a
        mean of the views is pulled down by them); ``"z"``: the most distal view against the
        others' mean at ``leg_tip_consensus_z`` (the first prototype; at most C - 3 views).
    leg_tip_reference_k : float
        That level, in standard deviations of the difference (each view's ``leg_tip_sigma``, line
        and ray noise). 1.0: keeping a low view costs its bias (0.05-0.09 lower legs, 1.7-3 sigma,
        in about half the views facing the toes), setting a good one aside only a view's share of
        the variance. Measured on 4-camera dev sessions among 0.75 / 1.0 / 1.64 / 2.33.
    leg_tip_high_k : float
        With 4 or more views, views more than this many standard deviations ABOVE the views'
        median (a foot lost in segmentation places the ankle too high, as a lost hand does the
        wrist) are not taken as the reference (0 = off). 1.64: one-sided 5 %. Measured need:
        arms_raised 2027 segmented masks, legs 36.8 mm without the leg rule, 44.4 with it and no
        guard, 36.7 with it (other dev pickles unchanged to 0.3 mm).
    leg_tip_resolve : bool
        Drop the ankle points of the views set aside and solve those frames again (else only shift
        the ankle along the shank): the low rays also pull the ankle across the axis and inflate
        the frame's noise estimate. They count in ``point_views_rejected``.
    """

    min_plane_angle: float = float(np.deg2rad(1.0))
    min_ray_angle: float = float(np.deg2rad(1.0))
    straight_condition: float = float(np.sin(np.deg2rad(2.0)) ** 2)
    fusion: str = "covariance"
    reject_outliers: bool = True
    outlier_p: float = 1e-6
    outlier_rounds: int = 2
    outlier_max_axis_std: float = 0.1
    tip_bias: str = "proximal"
    tip_bias_limbs: tuple = ("left_arm", "right_arm")
    tip_bias_k: float = 6.25
    tip_bias_k_agree: float = 36.0
    tip_bias_plane_ratio: float = 2.0
    tip_bias_min_bend: float = float(np.deg2rad(5.0))
    tip_consensus: bool = False
    tip_sigma: float = 0.1
    tip_consensus_p: float = 1e-3
    leg_tip_consensus: bool = True
    leg_tip_sigma: float = 0.03
    leg_tip_consensus_z: float = 2.33
    floor_ankle_fraction: float = 0.16
    tip_disagree_p: float = 0.01
    confidence_power: float = 1.0
    leg_tip_rule: str = "reference"
    leg_tip_resolve: bool = True
    leg_tip_reference_k: float = 1.0
    leg_tip_high_k: float = 1.64


@dataclass(frozen=True, eq=False)
class LimbSolution:
    """The limb stage's result for ``F`` frames.

    Attributes
    ----------
    joints_m : (F, 15, 3) float64
        Wrists, elbows, shoulders, ankles, knees, hips filled (metres); neck, pelvis, navel NaN.
    reasons : (F, 15) object
        Reason for every NaN limb joint, ``""`` elsewhere (torso joints left ``""``).
    axes : (F, 8, 3) float64
        Unit segment axes, distal -> proximal; NaN where undetermined.
    axis_reasons : (F, 8) object
        Why an axis is NaN.
    navel_guess_m : (F, 3) float64
        The triangulated rough navel (only used to choose between two torso solutions).
    navel_guess_rms_m : (F,) float64
        Its rms distance to its rays, metres (a measure of how rough the guess is).
    diagnostics : dict of str to (F, ...) arrays
        See :func:`solve_limbs`.
    root_cov_m2 : (F, 4, 3, 3) float64
        Approximate covariance of the shoulders and hips (:data:`solver.names.LIMBS` order), m^2;
        see :func:`_root_covariance`.
    """

    joints_m: np.ndarray
    reasons: np.ndarray
    axes: np.ndarray
    axis_reasons: np.ndarray
    navel_guess_m: np.ndarray
    navel_guess_rms_m: np.ndarray
    diagnostics: dict
    root_cov_m2: np.ndarray = None  # type: ignore[assignment]


# -- geometry helpers (vectorised) -----------------------------------------------------------------

_LIMB_PTS = [POINT_INDEX[LIMB_JOINTS[l][0]] for l in LIMBS]  # each limb's end point (wrist / ankle)
_LO = [2 * k for k in range(len(LIMBS))]  # distal segment of each limb
_UP = [2 * k + 1 for k in range(len(LIMBS))]  # proximal segment
_SEG_ENDS = np.array([[JOINT_INDEX[a], JOINT_INDEX[b]] for a, b in
                      (LIMB_JOINTS[l][i:i + 2] for l in LIMBS for i in (0, 1))])  # (8, 2) joints of each segment


@dataclass(frozen=True, eq=False)
class _RigArrays:
    """The cameras' parameters stacked once (a call's rig is built per call; its cameras are not)."""

    K: np.ndarray        # (C, 3, 3)
    dist: np.ndarray     # (C, 5)
    R: np.ndarray        # (C, 3, 3)
    RT: np.ndarray       # (C, 3, 3) transposes
    centers: np.ndarray  # (C, 3)
    focal: np.ndarray    # (C,) fx, pixels
    distorted: bool      # any lens distortion at all


@functools.lru_cache(maxsize=64)
def _rig_arrays_of(cameras: tuple) -> _RigArrays:
    K = np.stack([c.matrix for c in cameras])
    R = np.stack([c.R for c in cameras])
    dist = np.stack([c.distortion for c in cameras])
    out = _RigArrays(K, dist, R, np.ascontiguousarray(R.transpose(0, 2, 1)), np.stack([c.center for c in cameras]),
                     K[:, 0, 0].copy(), bool(np.any(dist)))
    for a in (out.K, out.dist, out.R, out.RT, out.centers, out.focal):
        a.setflags(write=False)
    return out


def _rig_arrays(rig: Rig) -> _RigArrays:
    # Keyed by the Camera objects (frozen, compared by identity): ``rig.subset`` makes a new Rig
    # per call from the same cameras.
    return _rig_arrays_of(tuple(rig.cameras))


def undistorted(rig: Rig, pixels: np.ndarray) -> np.ndarray:
    """Undistorted normalised image coordinates of pixels ``(F, C, ..., 2)`` (camera axis 1).

    All cameras in one call of :func:`solver.camera.undistort_normalised` (the computation of
    :meth:`solver.camera.Camera.undistort`, with per-camera intrinsics and lens broadcast).
    """
    px = np.asarray(pixels, dtype=float)
    ra = _rig_arrays(rig)
    C = len(rig)
    shape = (1, C) + (1,) * (px.ndim - 3)
    K = ra.K
    fx, fy, s, cx, cy = (K[:, 0, 0], K[:, 1, 1], K[:, 0, 1], K[:, 0, 2], K[:, 1, 2])
    yd = (px[..., 1] - cy.reshape(shape)) / fy.reshape(shape)
    xd = (px[..., 0] - cx.reshape(shape) - s.reshape(shape) * yd) / fx.reshape(shape)
    if not ra.distorted:
        return np.stack([xd, yd], axis=-1)
    x, y = undistort_normalised(xd, yd, ra.dist.reshape(shape + (5,)))
    return np.stack([x, y], axis=-1)


def undistorted_all(rig: Rig, segments_px: np.ndarray, points_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`undistorted` of segments ``(F, C, 8, 2, 2)`` and points ``(F, C, 5, 2)`` in one call."""
    F, C = segments_px.shape[:2]
    S = segments_px.shape[2]
    flat = np.concatenate([np.asarray(segments_px, float).reshape(F, C, 2 * S, 2),
                           np.asarray(points_px, float).reshape(F, C, points_px.shape[2], 2)], axis=2)
    xy = undistorted(rig, flat)
    return xy[:, :, :2 * S].reshape(F, C, S, 2, 2), xy[:, :, 2 * S:]


def world_rays(rig: Rig, xy: np.ndarray) -> np.ndarray:
    """Unit world ray directions ``(F, C, ..., 3)`` of undistorted normalised coordinates ``(F, C, ..., 2)``."""
    R = _rig_arrays(rig).R  # (C, 3, 3)
    h = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)
    shape = (1, len(rig)) + (1,) * (xy.ndim - 3) + (3, 3)
    d = np.einsum("...j,...jk->...k", h, R.reshape(shape))  # R^T h
    return d / np.sqrt((d * d).sum(axis=-1, keepdims=True))


def _world_rays2(ra: _RigArrays, xy_seg: np.ndarray, xy_pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`world_rays` of segment ends ``(F, C, S, 2, 2)`` and points ``(F, C, P, 2)`` in one product:
    ``R^T h = x R[0] + y R[1] + R[2]`` (rows of R)."""
    F, C = xy_seg.shape[:2]
    xy = np.concatenate([xy_seg.reshape(F, C, 2 * xy_seg.shape[2], 2), xy_pts], axis=2)  # (F, C, N, 2)
    R = ra.R[None, :, None]  # (1, C, 1, 3, 3)
    d = xy[..., 0:1] * R[..., 0, :] + xy[..., 1:2] * R[..., 1, :] + R[..., 2, :]
    d = d / np.sqrt((d * d).sum(axis=-1, keepdims=True))
    n_seg = xy_seg.shape[2] * 2
    return d[:, :, :n_seg].reshape(xy_seg.shape[:-1] + (3,)), d[:, :, n_seg:]


def _planes_from_rays(rays: np.ndarray, centers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Planes ``m . x = d`` of segments from their end rays ``(F, C, S, 2, 3)``: ``m = unit(r0 x r1)``."""
    a, b = rays[..., 0, :], rays[..., 1, :]
    n = np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                  a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                  a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)
    norm = np.sqrt((n * n).sum(axis=-1, keepdims=True))
    with np.errstate(invalid="ignore", divide="ignore"):
        n = np.where(norm > 1e-12, n / norm, np.nan)
    return n, (n * centers[None, :, None, :]).sum(axis=-1)


def segment_planes(rig: Rig, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Back-projected planes ``m . x = d`` (§2.1.2) of segments ``xy (F, C, S, 2, 2)`` (undistorted).

    Same construction as :meth:`solver.camera.Camera.segment_planes` (``m = unit(ray(start) x
    ray(end))``), computed from coordinates undistorted once. Returns normals ``(F, C, S, 3)``
    and offsets ``(F, C, S)``; NaN where a point is missing or both ends coincide.
    """
    return _planes_from_rays(world_rays(rig, xy), _rig_arrays(rig).centers)


def triangulate(rays: np.ndarray, centers: np.ndarray, min_ray_angle: float,
                weights: np.ndarray | None = None, *, return_info: bool = False) -> tuple:
    """Point nearest its viewing rays (§2.2.2), as :meth:`solver.camera.Rig.triangulate`.

    Parameters
    ----------
    rays : (F, C, P, 3) float64
        Unit world rays; NaN = not seen.
    centers : (C, 3) float64
        Camera centres, metres.
    min_ray_angle : float
        Radians; rays spanning less are not a triangulation (tested on the unweighted rays).
    weights : (F, C, P) float64, optional
        Per-ray weights of the squared distances (``(f / z)^2``: a pixel's error grows with depth).

    Returns
    -------
    points : (F, P, 3) metres, NaN where undetermined; views : (F, P) int; rms_m : (F, P) float;
    and with ``return_info`` the normal equations ``A (F, P, 3, 3)``, ``b (F, P, 3)`` (``A x = b``;
    ``A^-1`` times the rays' distance variance is the point's covariance).
    """
    seen = np.isfinite(rays).all(axis=-1)
    r = np.where(seen[..., None], rays, 0.0)
    c = centers[None, :, None, :]
    proj = (_EYE3 - r[..., :, None] * r[..., None, :]) * seen[..., None, None]
    A = proj.sum(axis=1)
    lam = _sym_eigvals(A)[..., 0]
    views = seen.sum(axis=1)
    ok = (views >= 2) & (lam >= 1.0 - np.cos(min_ray_angle))
    if weights is not None:
        proj = proj * np.where(seen, weights, 0.0)[..., None, None]
        A = proj.sum(axis=1)
    return _triangulate_finish(proj, A, r, seen, c, views, ok, return_info)


def _triangulate_finish(proj: np.ndarray, A: np.ndarray, r: np.ndarray, seen: np.ndarray, c: np.ndarray,
                        views: np.ndarray, ok: np.ndarray, return_info: bool) -> tuple:
    """The least squares of :func:`triangulate` from its (weighted) projectors ``proj (F, C, P, 3, 3)``."""
    b = np.einsum("fcpij,fcpj->fpi", proj, np.broadcast_to(c, r.shape))
    x = np.linalg.solve(np.where(ok[..., None, None], A, _EYE3), np.where(ok[..., None], b, 0.0)[..., None])[..., 0]
    x = np.where(ok[..., None], x, np.nan)
    diff = x[:, None] - c
    perp = diff - (diff * r).sum(-1)[..., None] * r
    d2 = np.where(seen, (perp * perp).sum(-1), 0.0)
    rms = np.where(ok, np.sqrt(d2.sum(axis=1) / np.maximum(views, 1)), np.nan)
    if return_info:
        return x, views, rms, A, b
    return x, views, rms


def _triangulate_two_pass(rays: np.ndarray, ra: "_RigArrays", min_ray_angle: float) -> tuple:
    """:func:`triangulate` unweighted, then with the depth weights ``(f / z)^2`` of that first
    solution (the same two calls, sharing the rays' projectors and the conditioning test).

    Returns the first pass' points and the second pass' ``(points, views, rms, A, b)`` and weights.
    """
    seen = np.isfinite(rays).all(axis=-1)
    r = np.where(seen[..., None], rays, 0.0)
    c = ra.centers[None, :, None, :]
    proj = (_EYE3 - r[..., :, None] * r[..., None, :]) * seen[..., None, None]
    A = proj.sum(axis=1)
    lam = _sym_eigvals(A)[..., 0]
    views = seen.sum(axis=1)
    ok = (views >= 2) & (lam >= 1.0 - np.cos(min_ray_angle))
    b = np.einsum("fcpij,fcpj->fpi", proj, np.broadcast_to(c, r.shape))
    x0 = np.linalg.solve(np.where(ok[..., None, None], A, _EYE3), np.where(ok[..., None], b, 0.0)[..., None])[..., 0]
    x0 = np.where(ok[..., None], x0, np.nan)
    w = _depth_weights(x0, ra, ra.focal)
    proj = proj * np.where(seen, w, 0.0)[..., None, None]
    return x0, _triangulate_finish(proj, proj.sum(axis=1), r, seen, c, views, ok, True), w


def _sym_eig(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigen-decomposition of symmetric (..., 3, 3) matrices; NaN-safe (NaN rows give NaN)."""
    bad = ~np.isfinite(A).all(axis=(-1, -2))
    w, v = np.linalg.eigh(np.where(bad[..., None, None], _EYE3, A))
    return np.where(bad[..., None], np.nan, w), np.where(bad[..., None, None], np.nan, v)


_CLOSED_FORM_MIN = 64  # matrices per call from which the closed form beats LAPACK's per-matrix overhead


def _eigvals3(A: np.ndarray) -> np.ndarray:
    """Eigenvalues (ascending, (..., 3)) of symmetric (..., 3, 3) matrices in closed form (the
    trigonometric solution of the characteristic cubic, O. K. Smith 1961). Absolute error about
    1e-13 |A| (measured against LAPACK on 1e5 random, plane-like and ray-like matrices): used only
    where eigenvalues are compared with conditioning thresholds or reported, never for eigenvectors."""
    a00, a11, a22 = A[..., 0, 0], A[..., 1, 1], A[..., 2, 2]
    a01, a02, a12 = A[..., 0, 1], A[..., 0, 2], A[..., 1, 2]
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    p = np.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1) / 6.0)
    det = b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.where(p > 0, np.minimum(np.maximum(det / (2.0 * p * p * p), -1.0), 1.0), 0.0)
    phi = np.arccos(r) / 3.0
    hi = q + 2.0 * p * np.cos(phi)
    lo = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    return np.stack([lo, 3.0 * q - hi - lo, hi], axis=-1)


def _sym_eigvals(A: np.ndarray) -> np.ndarray:
    """Eigenvalues (ascending) of symmetric (..., 3, 3) matrices; NaN-safe (NaN rows give NaN).

    LAPACK for a few matrices, the closed form :func:`_eigvals3` for many (same values to ~1e-13
    relative: only compared with thresholds)."""
    bad = ~np.isfinite(A).all(axis=(-1, -2))
    A = np.where(bad[..., None, None], _EYE3, A)
    w = _eigvals3(A) if A.size >= 9 * _CLOSED_FORM_MIN else np.linalg.eigvalsh(A)
    return np.where(bad[..., None], np.nan, w)


def _confidence_weights(conf: np.ndarray, seen: np.ndarray, power: float) -> np.ndarray:
    """Relative plane weights ``(F, C, 8)`` from the centre-line stage's segment confidences:
    ``conf^power`` normalised to mean 1 over each segment's seen views (1 where unseen or without a
    positive confidence), so that only the views' relative trust changes, not the noise scale."""
    conf = np.asarray(conf, float)
    good = seen & np.isfinite(conf) & (conf > 0)
    c = np.where(good, conf, 1.0) ** power
    n = good.sum(axis=1, keepdims=True)
    mean = np.where(good, c, 0.0).sum(axis=1, keepdims=True) / np.maximum(n, 1)
    return np.where(good & (n > 0), c / np.where(mean > 0, mean, 1.0), 1.0)


def _depth_weights(points: np.ndarray, rig: "Rig | _RigArrays", focal: np.ndarray) -> np.ndarray:
    """Weights ``(F, C, P)`` = ``(f_c / z_c)^2`` of points ``(F, P, 3)``, normalised to mean 1 over cameras.

    ``z_c`` is the distance of the point from camera ``c``; 1 where the point is unknown.
    """
    centers = rig.centers if isinstance(rig, _RigArrays) else _rig_arrays(rig).centers
    dz = points[:, None] - centers[None, :, None]
    w = (focal[None, :, None] ** 2 / (dz * dz).sum(axis=-1))  # (F, C, P)
    with np.errstate(invalid="ignore"):
        w = w / np.mean(w, axis=1, keepdims=True)
    return np.where(np.isfinite(w), w, 1.0)


_LIMB_JOINT_IDX = np.array([[JOINT_INDEX[n] for n in LIMB_JOINTS[l]] for l in LIMBS])  # (4, 3)


def _largest_sigma(cov: np.ndarray) -> np.ndarray:
    """sqrt of the largest eigenvalue of covariances (..., 3, 3): the worst-direction std, metres."""
    good = np.isfinite(cov).all(axis=(-1, -2))
    w = _sym_eigvals(np.where(good[..., None, None], cov, _EYE3))[..., -1]
    return np.where(good, np.sqrt(np.maximum(w, 0.0)), np.nan)


def _safe_inv(A: np.ndarray) -> np.ndarray:
    """Inverses of (..., 3, 3) matrices; NaN where singular or not finite."""
    good = np.isfinite(A).all(axis=(-1, -2))
    A = np.where(good[..., None, None], A, _EYE3)
    good &= np.abs(np.linalg.det(A)) > 0
    inv = np.linalg.inv(np.where(good[..., None, None], A, _EYE3))
    return np.where(good[..., None, None], inv, np.nan)


def _noise(ax: dict, views: np.ndarray, rms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The frame's own noise estimates (F,): rays' / planes' distance variance sd2 (m^2) and the
    planes' angular variance sm2 (rad^2).

    ``sd2`` pools the triangulations' squared rms with their degrees of freedom (``2n - 3`` of
    ``2n`` distances); ``sm2`` pools the segments' ``sum (a^T m)^2`` over their ``n - 2``. Floors
    (1e-4 m, 1e-5 rad) keep exact data finite; a frame without redundancy takes ``sm2 = sd2 / (0.3
    m)^2`` (a joint's error over a segment's length).
    """
    n = views.astype(float)
    dof_t = np.where(np.isfinite(rms) & (views >= 2), 2 * n - 3, 0.0)
    num_t = np.where(dof_t > 0, _nan0(rms) ** 2 * n, 0.0).sum(axis=1)
    den_t = dof_t.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        sd2 = np.where(den_t > 0, num_t / np.maximum(den_t, 1e-300), np.nan)
    sd2 = np.maximum(np.where(np.isnan(sd2), 1e-4**2, sd2), 1e-4**2)
    sv, resid = ax["views"], ax["weighted_residual"]
    dof = np.where(sv >= 3, sv - 2, 0)
    num = np.where(dof > 0, _nan0(resid), 0.0).sum(axis=1)
    den = dof.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        sm2 = np.where(den > 0, num / np.maximum(den, 1), np.nan)
    sm2 = np.maximum(np.where(np.isfinite(sm2), sm2, sd2 / 0.3**2), 1e-5**2)
    return sd2, sm2


def _axis_cov(ax: dict, s: "int | list[int]", sm2: np.ndarray) -> np.ndarray:
    """Covariance (F, [K,] 3, 3) of segment ``s``'s unit axis (or of the segments ``s``):
    ``sm2 (v1 v1^T / lambda_1 + v2 v2^T / lambda_2)`` with the eigenpairs of its unweighted ``A``
    (planes spanning a narrow angle: a large lambda_1^-1)."""
    w, v = ax["eigenvalues"][:, s], ax["eigenvectors"][:, s]
    w = np.where(np.isfinite(w), w, 1.0)
    v = np.where(np.isfinite(v), v, _EYE3)
    lam1, lam2 = np.maximum(w[..., 1], 1e-12), np.maximum(w[..., 2], 1e-12)
    v1, v2 = v[..., :, 1], v[..., :, 2]
    sm = sm2.reshape(sm2.shape + (1,) * (v.ndim - 1))
    return sm * (v1[..., :, None] * v1[..., None, :] / lam1[..., None, None]
                 + v2[..., :, None] * v2[..., None, :] / lam2[..., None, None])


def _tip_consensus(end: np.ndarray, a: np.ndarray, rays: np.ndarray, centers: np.ndarray, w: np.ndarray,
                   sd2: np.ndarray, length: np.ndarray, bound: np.ndarray, options: LimbOptions,
                   direction: "np.ndarray | None" = None, sigma: "np.ndarray | None" = None,
                   point_sd2: "np.ndarray | None" = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Do the views agree on the tip's position ALONG the distal axis? (``tip_bias``, any limb).

    Per view ``c`` the point of the axis line ``end + t a`` nearest the tip's ray gives ``t_c``
    (metres, + = proximal). Its variance is ``(tip_sigma len_lo)^2`` (a tip found a fraction of the
    visible segment off moves ``t_c`` by that fraction of the 3D length, whatever the
    foreshortening) plus the line noise ``sd2 / (w_c (1 - (a . r_c)^2))`` (``sd2 (F, 4)``: the
    distal planes' distance variance at the end point; the tips' own ray residuals are inflated by
    the very disagreement tested). While the views disagree
    (``sum u_c (t_c - t_mean)^2`` beyond the chi-square quantile at ``tip_consensus_p``) and at
    least 3 remain, the most proximal view is set aside when it lies proximal of the mean (a view
    that lost the hand, never one that saw too far). The shift is the change of the weighted mean,
    towards the distal end only, at most ``bound`` (4,). Consistent views (exact data, pixel noise
    small against ``tip_sigma``) change nothing.

    Arrays: ``end, a (F, 4, 3)``, ``rays (F, C, 4, 3)`` (NaN = not seen), ``centers (C, 3)``,
    ``w (F, C, 4)`` depth weights, ``sd2 (F, 4)``, ``length, bound (4,)``. Returns the shift (F, 4)
    (metres along ``a``, <= 0), the views set aside (F, C, 4) bool, and (F, 4) bool whether the
    tips disagree beyond the lines' noise alone (chi-square at ``tip_disagree_p`` without
    ``tip_sigma``: the sign of lost hands that sets the level of :func:`_tip_bias`'s test).

    ``direction (4,)`` chooses per limb which views may be set aside: +1 the proximal ones (a
    lost hand; the rule above, with ``options.tip_consensus``), -1 the distal ones (an ankle
    found too low: ``options.leg_tip_consensus``), 0 none; the shift is then towards the
    proximal end, at most ``bound``. ``sigma (4,)`` replaces ``tip_sigma`` per limb. Default:
    +1 for every limb when ``options.tip_consensus`` is on, else 0; ``tip_sigma`` everywhere.
    """
    a0 = _nan0(a)[:, None]
    r = _nan0(rays)
    w0 = _nan0(end)[:, None] - centers[None, :, None]
    bb = (a0 * r).sum(-1)
    sin2 = 1.0 - bb * bb
    seen = np.isfinite(rays).all(-1) & np.isfinite(end).all(-1)[:, None] & np.isfinite(a).all(-1)[:, None]
    seen &= sin2 > 1e-9
    if direction is None:
        direction = np.full(len(length), 1.0 if options.tip_consensus else 0.0)
    direction = np.asarray(direction, float)
    tip_var = ((options.tip_sigma if sigma is None else np.asarray(sigma, float)) * length) ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (bb * (r * w0).sum(-1) - (a0 * w0).sum(-1)) / np.where(seen, sin2, 1.0)
        var = tip_var + sd2[:, None] / np.where(seen, np.maximum(w, 1e-12) * sin2, 1.0)
    u = np.where(seen, 1.0 / var, 0.0)
    t = np.where(seen, t, 0.0)

    def mean(keep: np.ndarray) -> np.ndarray:
        uk = np.where(keep, u, 0.0)
        return (uk * t).sum(1) / np.maximum(uk.sum(1), 1e-300)

    t_all = mean(seen)
    # Do the tips disagree beyond the lines' own noise (no tip error allowed)? Then hands may be
    # lost, and the length test of _tip_bias runs at tip_bias_k (2.5 sigma); else at tip_bias_k_agree (6 sigma).
    with np.errstate(invalid="ignore", divide="ignore"):
        u_line = np.where(seen, 1.0 / (var - tip_var), 0.0)
    t_line = (u_line * t).sum(1) / np.maximum(u_line.sum(1), 1e-300)
    c2_line = (u_line * (t - t_line[:, None]) ** 2).sum(1)
    n_all = seen.sum(1)
    q_any = np.array([np.inf] + [_chi2_quantile(options.tip_disagree_p, k) for k in range(1, rays.shape[1])] + [np.inf])
    disagree = (n_all >= 2) & (c2_line > q_any[np.minimum(np.maximum(n_all - 1, 0), len(q_any) - 1)])
    if not direction.any():
        return np.zeros(t_all.shape), np.zeros(seen.shape, bool), disagree
    keep = seen & (direction != 0)
    n_all = np.where(direction != 0, n_all, 0)
    n = keep.sum(1)
    thr = {k: _chi2_quantile(options.tip_consensus_p, k) for k in range(1, rays.shape[1] + 1)}
    q = np.array([thr.get(k, np.inf) for k in range(rays.shape[1] + 1)])
    q[:2] = np.inf
    # The trimming rounds, for the limbs whose views they judge: the "reference" rule judges the
    # legs' low views below (_distal_aside) in place of these rounds.
    trim = np.where((direction < 0) & (options.leg_tip_rule == "reference"), 0.0, direction)
    for _ in range(max(rays.shape[1] - 3, 0) if trim.any() else 0):
        tm = mean(keep)
        c2 = (np.where(keep, u, 0.0) * (t - tm[:, None]) ** 2).sum(1)
        n = keep.sum(1)
        st = trim * t  # (F, C, 4): larger = farther in the direction a view may be wrong
        worst = np.argmax(np.where(keep, st, -np.inf), axis=1)  # (F, 4) the most proximal (distal) view
        tw = np.take_along_axis(st, worst[:, None], 1)[:, 0]
        drop = (trim != 0) & (n >= 3) & (c2 > q[np.minimum(n - 1, len(q) - 1)]) & (tw > trim * tm)
        if (trim < 0).any():
            # Low ankles are common (about half the views facing the toes), so each leg's most
            # distal view is tested against the mean of the OTHERS, one-sided, at
            # leg_tip_consensus_z: a chi-square over all views dilutes one view's offset.
            uw = np.take_along_axis(u, worst[:, None], 1)[:, 0]
            tw_t = np.take_along_axis(t, worst[:, None], 1)[:, 0]
            uo = np.where(keep, u, 0.0).sum(1) - uw
            to = ((np.where(keep, u, 0.0) * t).sum(1) - uw * tw_t) / np.maximum(uo, 1e-300)
            with np.errstate(invalid="ignore", divide="ignore"):
                z = (to - tw_t) / np.sqrt(1.0 / np.maximum(uw, 1e-300) + 1.0 / np.maximum(uo, 1e-300))
            drop = np.where(trim < 0, (n >= 3) & (z > options.leg_tip_consensus_z), drop)
        if not drop.any():
            break
        f_idx, k_idx = np.nonzero(drop)
        keep[f_idx, worst[f_idx, k_idx], k_idx] = False
    if options.leg_tip_rule == "reference" and (direction < 0).any():
        # The tip's own ray noise (point_sd2: the frame's ray distance variance) enters t as
        # 1 / sin^2 of the ray's angle to the axis: a view seeing the shank nearly end-on cannot
        # place the ankle along it, and must not be set aside for its noise.
        var_ref = var if point_sd2 is None else var + point_sd2[:, None, None] / np.where(seen, np.maximum(w, 1e-12) * sin2, 1.0)
        keep = np.where((direction < 0)[None, None], _distal_aside(t, var_ref, seen, options.leg_tip_reference_k,
                                                                     options.leg_tip_high_k or None), keep)
    # Towards the end the set-aside views were not on: distal for lost hands, proximal for low ankles.
    shift = np.clip(mean(keep) - t_all, np.where(direction > 0, -bound, 0.0), np.where(direction < 0, bound, 0.0))
    shift = np.where(n_all >= 3, shift, 0.0)
    return shift, seen & (direction != 0) & ~keep, disagree


def _distal_aside(t: np.ndarray, var: np.ndarray, seen: np.ndarray, k: float,
                  k_high: "float | None" = None) -> np.ndarray:
    """The views (F, C, L) bool to keep when tips can only be wrong DISTALLY (low ankles).

    ``t, var (F, C, L)``: per view the tip's position along the axis (metres, + = proximal) and
    its variance; ``seen (F, C, L)``. The reference is each limb's SECOND most proximal view: a
    view may be found too low for reasons that strike many views at once (feet pointing at two
    cameras in front, shadows at the sole in every view), so a mean of all views, or a test of
    one view against the others' mean, is pulled down by the very error it looks for; the
    second most proximal view is robust to one view found too HIGH (a foot cut off), and is
    unbiased but for order statistics when no view is low (about +0.3 sigma with 4 views). A
    view more than ``k`` standard deviations of the difference (``sqrt(var_c + var_ref)``)
    below the reference is set aside; with fewer than 3 views nothing is (two views cannot
    tell which is low).
    """
    if k_high is not None:
        # Views found far too HIGH (a foot lost in segmentation, like a lost hand) would make the
        # reference itself high: with 4 or more views, those beyond k_high standard deviations
        # above the views' median are no reference (they are kept, not judged here).
        F_, C_, L_ = t.shape
        tv = np.moveaxis(np.where(seen, t, np.nan), 1, 2).reshape(F_ * L_, C_)
        med = nanmedian_rows(tv).reshape(F_, 1, L_)
        with np.errstate(invalid="ignore"):
            high = seen & (t > med + k_high * np.sqrt(np.where(seen, var, 0.0))) & (seen.sum(1) >= 4)[:, None]
        cand = seen & ~high
    else:
        high, cand = np.zeros_like(seen), seen
    tt = np.where(cand, t, -np.inf)
    order = np.argsort(-tt, axis=1)  # (F, C, L) most proximal first
    ref_i = order[:, 1:2]
    t_ref = np.take_along_axis(t, ref_i, 1)
    v_ref = np.take_along_axis(var, ref_i, 1)
    with np.errstate(invalid="ignore"):
        low = seen & (t < t_ref - k * np.sqrt(np.where(seen, var, 0.0) + v_ref))
    low &= (cand.sum(1) >= 3)[:, None]
    return seen & ~low


@functools.lru_cache(maxsize=64)
def _chi2_quantile(p: float, k: int) -> float:
    """x with P(chi2_k > x) = p (Wilson-Hilferty; within ~1 % of the exact quantile for p >= 1e-6)."""
    from statistics import NormalDist
    z = NormalDist().inv_cdf(1.0 - p)
    return float(k * (1.0 - 2.0 / (9.0 * k) + z * np.sqrt(2.0 / (9.0 * k))) ** 3)


def _tip_bound(body: Body) -> np.ndarray:
    """(4,) metres: the largest tip displacement :func:`_tip_bias` accepts per limb: the hand for
    an arm, the same fraction of the lower leg for a leg (a lost foot / ankle region)."""
    hand = np.asarray(body.hand, float)
    lengths = body.limb_lengths()[:, 0]
    return np.array([hand[0], hand[1], hand[0] / lengths[0] * lengths[2], hand[1] / lengths[1] * lengths[3]])


def _tip_bias(mid: np.ndarray, end: np.ndarray, a: np.ndarray, cov_end: np.ndarray, cov_prior: np.ndarray,
              info_prior: np.ndarray, M: np.ndarray, b: np.ndarray, q: np.ndarray, n_planes: np.ndarray,
              sd2: np.ndarray, prior: np.ndarray, ok: np.ndarray, planes_ok: np.ndarray, bound: np.ndarray,
              k: np.ndarray, options: LimbOptions) -> tuple[np.ndarray, ...]:
    """The end point's displacement along its axis, estimated with the middle joint (``tip_bias``).

    Model: the observed end point is ``end_true + beta a`` (``a`` the distal axis, distal ->
    proximal, so ``beta > 0`` = the tip seen too far up the limb, a lost hand). Unknowns ``x``
    (middle joint) and ``beta``: the planes of both segments (``M x = b``, ``q = sum w d^2``, with
    ``n_planes`` planes) and the length prior ``x + beta a = prior`` (``prior = end + len_lo a``,
    covariance ``cov_prior``, information ``info_prior``). Free, this is a 4 x 4 least squares whose ``beta_hat`` has variance
    ``C_bb``; it is well determined only where the planes fix the middle joint along ``a`` (a bent
    limb). ``beta`` is then given the prior ``N(0, s2)``, ``s2 = max(0, beta_hat^2 - k C_bb)``
    (positive part of the moment estimate ``E beta_hat^2 = s2 + C_bb``; one-sided with
    ``"proximal"``), i.e. the shrunk ``beta = beta_hat s2 / (s2 + C_bb)`` and the middle joint
    regressed on it: the least squares of the planes and the prior whose covariance is widened by
    ``s2 a a^T``. A ``beta_hat`` beyond ``bound (4,)`` (the hand) by more than the test's margin
    rejects the model (no shift); the shift is clipped to the bound. Where ``s2 = 0`` (consistent tips, straight limbs, exact data) nothing changes.

    The planes' distance variance is the limb's own: ``sum w (m^T x - d)^2 / (n - 3)`` at their
    least squares point (at least ``(0.1 mm)^2``; the frame's ``sd2`` with fewer than 5 planes); a limb whose
    variance exceeds ``tip_bias_plane_ratio^2`` times the median of the frame's limbs is skipped. The frame's
    ``sd2`` comes from the tips' triangulation, which is inflated by exactly the views that
    disagree along the axis; the planes do not see that disagreement.

    Arrays are ``(F, 4, ...)``; ``ok (F, 4)`` marks limbs to test (planes, prior, a solution, bent),
    ``planes_ok (F, 4)`` limbs whose planes fix a point (the reference of the plane-variance check).
    Returns the middle joint, the end point, its covariance, the prior's information and the
    shift ``beta`` (F, 4) applied (metres; 0 where none, NaN where the end point is unknown).
    """
    a0 = _nan0(a)
    P = info_prior
    good = ok & np.isfinite(P).all(axis=(-1, -2))
    P = np.where(good[..., None, None], P, 0.0)
    Pa = np.einsum("fkij,fkj->fki", P, a0)
    Pp = np.einsum("fkij,fkj->fki", P, _nan0(prior))
    M0, b0 = _nan0(M), _nan0(b)
    N = np.zeros(mid.shape[:2] + (4, 4))
    N[..., :3, 3] = Pa
    N[..., 3, :3] = Pa
    N[..., 3, 3] = (Pa * a0).sum(-1)
    r = np.zeros(mid.shape[:2] + (4,))
    r[..., 3] = (Pp * a0).sum(-1)
    eye4 = np.eye(4)
    # The limb's own plane variance, from the planes alone (their least squares, 3 unknowns).
    pl = planes_ok & np.isfinite(M).all(axis=(-1, -2)) & np.isfinite(b).all(-1)
    xp = np.linalg.solve(np.where(pl[..., None, None], M0, _EYE3), np.where(pl[..., None], b0, 0.0)[..., None])[..., 0]
    res2 = np.einsum("fki,fkij,fkj->fk", xp, M0, xp) - 2.0 * (b0 * xp).sum(-1) + _nan0(q)
    dof = n_planes - 3
    pl &= dof >= 2
    sp2 = np.where(pl, np.maximum(res2 / np.maximum(dof, 1), 1e-4**2), sd2[:, None])
    sp_ref = nanmedian_rows(np.where(pl, sp2, np.nan))
    N[..., :3, :3] = M0 / sp2[..., None, None] + P
    r[..., :3] = b0 / sp2[..., None] + Pp
    good &= np.abs(np.linalg.det(np.where(good[..., None, None], N, eye4))) > 0
    # One solve for the solution and the last column of N^-1 (all of the inverse that is needed).
    rhs2 = np.zeros(mid.shape[:2] + (4, 2))
    rhs2[..., 0] = np.where(good[..., None], r, 0.0)
    rhs2[..., 3, 1] = 1.0
    sol2 = np.linalg.solve(np.where(good[..., None, None], N, eye4), rhs2)
    z, c_col = sol2[..., 0], sol2[..., 1]  # c_col = N^-1 e_4: (C_xb, C_bb)
    # Planes that fit this limb much worse than the frame's other limbs hold a wrong plane: their
    # middle joint is no evidence against the tips.
    good &= ~(sp2 > options.tip_bias_plane_ratio**2 * sp_ref[:, None])
    beta_hat, c_bb = z[..., 3], c_col[..., 3]
    good &= np.isfinite(beta_hat) & (c_bb > 0)
    s2 = np.maximum(beta_hat * beta_hat - k * c_bb, 0.0)
    if options.tip_bias == "proximal":
        s2 = np.where(beta_hat > 0, s2, 0.0)
    # The model is a lost hand: a shift beyond that bound by more than the test's margin is
    # another failure (usually planes faking a bend of a straight limb), not this one.
    s2 = np.where(np.abs(beta_hat) - bound <= np.sqrt(k * c_bb), s2, 0.0)
    s2 = np.where(good, s2, 0.0)
    move = s2 > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        beta = np.where(move, beta_hat * s2 / (s2 + c_bb), 0.0)
        beta = np.clip(beta, -bound, bound)
        x = z[..., :3] + c_col[..., :3] / np.where(move, c_bb, 1.0)[..., None] * (beta - beta_hat)[..., None]
        var_b = np.where(move, s2 * c_bb / (s2 + c_bb), 0.0)
    aa = a0[..., :, None] * a0[..., None, :]
    mid = np.where(move[..., None], x, mid)
    end_out = np.where(move[..., None], end - beta[..., None] * a0, end)
    cov_end = np.where(move[..., None, None], cov_end + var_b[..., None, None] * aa, cov_end)
    if move.any():
        info_prior = np.where(move[..., None, None], _safe_inv(cov_prior + s2[..., None, None] * aa), info_prior)
    beta = np.where(np.isfinite(end).all(-1), beta, np.nan)
    return mid, end_out, cov_end, info_prior, beta


# -- the limb stage -------------------------------------------------------------------------------

def segment_axes(rig: Rig, xy: np.ndarray, normals: np.ndarray, options: LimbOptions,
                 weights: np.ndarray | None = None, *,
                 _seen: "tuple[np.ndarray, np.ndarray] | None" = None) -> dict[str, np.ndarray]:
    """Axis directions of the 8 segments (§2.2.1) with the distal -> proximal sign (§2.2.3).

    ``a`` = eigenvector of ``A = sum_i w_i m_i m_i^T`` with the smallest eigenvalue; ``weights``
    ``w_i (F, C, 8)`` (default 1) should be ``1 / var(a^T m_i)``: :func:`solve_limbs` passes the
    depth weights ``(f / z)^2`` (the tilt of a plane about the axis under pixel noise is about
    ``sigma z / (f L)`` however foreshortened the segment is; weighting by the image length squared
    measured worse). The parallel test uses the unweighted ``A``. The sign: per view,
    the image of the 3D line ``X_distal + s a`` leaves the distal point in the image direction
    ``a_c[:2] - x_distal * a_c[2]`` (``a_c`` = a in camera coordinates); its dot product with the 2D
    segment (distal -> proximal, undistorted) is summed over the views, so that one view seeing the
    segment end-on cannot flip it; ``a`` is flipped where the sum is negative.

    Returns a dict with ``axes (F, 8, 3)``, ``views (F, 8)``, ``eigen_residual (F, 8)`` (= lambda_0,
    the sum of squared sines between ``a`` and the planes), ``plane_ratio (F, 8)`` (lambda_1 /
    lambda_2), ``ok (F, 8)``, ``parallel (F, 8)``.
    """
    if _seen is None:
        seen = np.isfinite(normals).all(axis=-1)  # (F, C, 8)
        m = np.where(seen[..., None], normals, 0.0)
    else:
        seen, m = _seen
    A = np.einsum("fcsi,fcsj->fsij", m, m)
    views = seen.sum(axis=1)
    ww = np.where(seen, 1.0 if weights is None else weights, 0.0)
    if weights is not None:
        w = _sym_eigvals(A)  # the unweighted eigenvalues for the parallel test only
        ww_eig, v = _sym_eig(np.einsum("fcsi,fcsj->fsij", m * ww[..., None], m))
    else:
        w, v = _sym_eig(A)
        ww_eig = w
    a = v[..., :, 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(w[..., 2] > 0, w[..., 1] / w[..., 2], 0.0)
    parallel = (views >= 2) & ~(ratio >= np.tan(options.min_plane_angle / 2.0) ** 2)
    ok = (views >= 2) & ~parallel
    # Sign rule, summed over views.
    R = _rig_arrays(rig).R  # (C, 3, 3)
    a_cam = np.einsum("cij,fsj->fcsi", R, a)
    start, end = xy[..., 0, :], xy[..., 1, :]  # (F, C, 8, 2)
    tangent = a_cam[..., :2] - start * a_cam[..., 2:3]
    dots = (tangent * (end - start)).sum(-1)
    s = np.where(seen, dots, 0.0).sum(axis=1)
    a = np.where((s < 0)[..., None], -a, a)
    a = np.where(ok[..., None], a, np.nan)
    sq = np.where(seen, (m * _nan0(a)[:, None]).sum(-1) ** 2, 0.0)
    resid, wresid = sq.sum(axis=1), (sq * ww).sum(axis=1)
    return {"axes": a, "views": views, "eigen_residual": np.where(views >= 2, resid, np.nan),
            "plane_ratio": np.where(views >= 2, ratio, np.nan), "ok": ok, "parallel": parallel,
            "eigenvalues": ww_eig, "eigenvectors": v, "weighted_residual": np.where(views >= 2, wresid, np.nan)}


def solve_limbs(segments_px: np.ndarray, points_px: np.ndarray, rig: Rig, body: Body,
                options: LimbOptions = LimbOptions(), *,
                segment_confidence: "np.ndarray | None" = None) -> LimbSolution:
    """Wrists, elbows, shoulders, ankles, knees, hips of ``F`` frames (§2.2), rejecting gross outliers.

    One pass of :func:`_solve_limbs_once`; then, with ``options.reject_outliers``, up to
    ``options.outlier_rounds`` rounds of: per segment, the one view whose plane disagrees most with
    the axis of the *other* views (leave-one-out, leverage included, standardised by the frame's
    robust noise) is dropped if that exceeds the 1-dof chi-square quantile at ``options.outlier_p``,
    the segment keeps >= 3 views and the others fix the axis well; likewise the worst ray of a
    wrist / ankle (2 dof, keeping >= 2 views); the frames concerned are solved again without those
    views. Frames are first screened on the full fit, so clean frames cost little. A view whose left
    and right labels are swapped is such an outlier. Diagnostics add ``segment_views_rejected
    (F, 8)`` and ``point_views_rejected (F, 5)`` (int).

    Parameters and notes: as :func:`_solve_limbs_once`.
    """
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):  # degenerate frames: NaN + reason
        return _solve_limbs(segments_px, points_px, rig, body, options, segment_confidence)


def _solve_limbs(segments_px: np.ndarray, points_px: np.ndarray, rig: Rig, body: Body,
                 options: LimbOptions, conf: "np.ndarray | None" = None) -> LimbSolution:
    """:func:`solve_limbs` without the warning guard."""
    # Undistorted once (segments and points in one call); the re-solves below reuse the coordinates.
    xy_seg, xy_pts = undistorted_all(rig, segments_px, points_px)
    sol, inner = _solve_limbs_once(segments_px, points_px, rig, body, options, (xy_seg, xy_pts), conf)
    F, C = segments_px.shape[:2]
    seg_bad = np.zeros((F, C, len(SEGMENTS)), bool)
    pt_bad = np.zeros((F, C, len(POINTS)), bool)
    todo = np.arange(F)
    if options.leg_tip_resolve and options.leg_tip_consensus and options.tip_bias != "off" and options.fusion == "covariance":
        # Low ankle views that the leg tip consensus set aside are dropped and their frames solved
        # again: shifting the ankle along the shank alone leaves those rays in the triangulation
        # (they pull it across the axis too) and in the frame's noise estimate.
        legs = [k for k, n in enumerate(LIMBS) if n.endswith("_leg")]
        aside = np.zeros((F, C, len(POINTS)), bool)
        aside[:, :, np.asarray(_LIMB_PTS)[legs]] = inner["tip_aside"][:, :, legs]
        redo = np.nonzero(aside.any(axis=(1, 2)))[0]
        if redo.size:
            pt_bad[redo] |= aside[redo]
            pts2 = np.where(pt_bad[redo][..., None], np.nan, points_px[redo])
            xy2 = (xy_seg[redo], np.where(pt_bad[redo][..., None], np.nan, xy_pts[redo]))
            again, again_inner = _solve_limbs_once(segments_px[redo], pts2, rig, body, options, xy2,
                                                   None if conf is None else conf[redo])
            sol = _merge(sol, again, redo)
            inner = {k: (v if k in ("limb_pts", "seg_ends", "centers") else _put(v, again_inner[k], redo))
                     for k, v in inner.items()}
    cur, cur_inner = sol, inner
    for _ in range(options.outlier_rounds if options.reject_outliers else 0):
        if todo.size == 0:
            break
        # Screen cheaply on the full fit (an outlier stays conspicuous there, if less than when left
        # out), then run the leave-one-out tests on the suspicious frames only.
        sus = np.nonzero(_suspicious(cur, cur_inner))[0]
        sb = np.zeros((todo.size, C, len(SEGMENTS)), bool)
        pb = np.zeros((todo.size, C, len(POINTS)), bool)
        if sus.size:
            sb[sus], pb[sus] = _outliers(_take(cur, sus), _take_inner(cur_inner, sus), options)
        redo = np.any(sb, axis=(1, 2)) | np.any(pb, axis=(1, 2))
        if not np.any(redo):
            break
        seg_bad[todo[redo]] |= sb[redo]
        pt_bad[todo[redo]] |= pb[redo]
        todo = todo[redo]
        seg2 = np.where(seg_bad[todo][..., None, None], np.nan, segments_px[todo])
        pts2 = np.where(pt_bad[todo][..., None], np.nan, points_px[todo])
        xy2 = (np.where(seg_bad[todo][..., None, None], np.nan, xy_seg[todo]),
               np.where(pt_bad[todo][..., None], np.nan, xy_pts[todo]))
        cur, cur_inner = _solve_limbs_once(seg2, pts2, rig, body, options, xy2,
                                           None if conf is None else conf[todo])
        sol = _merge(sol, cur, todo)
    sol.diagnostics["segment_views_rejected"] = seg_bad.sum(axis=1)
    sol.diagnostics["point_views_rejected"] = pt_bad.sum(axis=1)
    return sol


def _put(a: np.ndarray, b: np.ndarray, where: np.ndarray) -> np.ndarray:
    """A copy of ``a`` with the rows ``where`` replaced by ``b``."""
    out = a.copy()
    out[where] = b
    return out


def _robust_pool(values: np.ndarray, dof: np.ndarray, q: float = 0.25) -> np.ndarray:
    """Per frame, a robust pooled variance from estimates ``values (F, K)`` with ``dof (F, K)``.

    The ``q``-quantile (default the lower quartile: robust to up to 3/4 of the entries being
    contaminated) of ``values / (chi2_k quantile / k)``, the Wilson-Hilferty approximation of the
    quantile making it unbiased for Gaussian data. NaN where no entry has dof > 0.
    """
    zq = {0.25: -0.6744897501960817, 0.5: 0.0}[q]
    k = np.maximum(np.where(dof > 0, dof, 1).astype(float), 1.0)
    ratio = (1.0 - 2.0 / (9.0 * k) + zq * np.sqrt(2.0 / (9.0 * k))) ** 3
    v = np.where((dof > 0) & np.isfinite(values), values / np.maximum(ratio, 1e-3), np.nan)
    ok = np.isfinite(v)
    n = ok.sum(axis=1)
    srt = np.sort(np.where(ok, v, np.inf), axis=1)
    pos = np.maximum(q * (n - 1), 0)
    lo = np.floor(pos).astype(int)
    hi = np.minimum(lo + 1, np.maximum(n - 1, 0))
    rows = np.arange(len(v))
    frac = pos - lo
    val = srt[rows, lo] * (1 - frac) + np.where(frac > 0, srt[rows, hi], 0.0) * frac
    return np.where(n > 0, val, np.nan)


def _robust_noise(inner: dict) -> tuple[np.ndarray, np.ndarray]:
    """Robust per-frame noise (F,): planes' angular variance sm2 and rays' distance variance sd2."""
    seen, wseg = inner["seen"], inner["wseg"]
    w = np.where(seen, wseg, 0.0)
    views = seen.sum(axis=1)
    dof_s = np.where(views >= 3, views - 2, 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        seg_var = _nan0(inner["wresid"]) / np.maximum(dof_s, 1) * views / np.maximum(w.sum(axis=1), 1e-300)
    sm2 = _robust_pool(seg_var, dof_s)
    sm2 = np.maximum(np.where(np.isnan(sm2), np.inf, sm2), 1e-5**2)
    lp = inner["limb_pts"]
    pv, prms = inner["pviews"][:, lp], inner["prms"][:, lp]
    dof_p = np.where(np.isfinite(prms) & (pv >= 2), 2 * pv - 3, 0)
    sd2 = _robust_pool(_nan0(prms) ** 2 * pv / np.maximum(dof_p, 1), dof_p)
    sd2 = np.maximum(np.where(np.isnan(sd2), np.inf, sd2), 1e-4**2)
    return sm2, sd2


def _suspicious(sol: LimbSolution, inner: dict, p: float = 1e-3) -> np.ndarray:
    """(F,) bool: some plane or wrist / ankle ray misfits the full solution beyond the chi-square
    quantile at ``p`` (a screen for :func:`_outliers`; ``p`` far looser than its test)."""
    sm2, sd2 = _robust_noise(inner)
    m, seen, w = inner["m"], inner["seen"], np.where(inner["seen"], inner["wseg"], 0.0)
    z = w * np.einsum("fcsi,fsi->fcs", m, _nan0(sol.axes)) ** 2 / sm2[:, None, None]
    z = np.where(seen & np.all(np.isfinite(sol.axes), axis=-1)[:, None], z, 0.0)
    lp = inner["limb_pts"]
    X = sol.joints_m[:, [JOINT_INDEX[POINTS[k]] for k in lp]]
    r = inner["rays"][:, :, lp]
    r0 = _nan0(r)
    diff = X[:, None] - inner["centers"][None, :, None]
    perp = diff - np.einsum("fcpi,fcpi->fcp", diff, r0)[..., None] * r0
    zp = inner["wpts"][:, :, lp] * (perp**2).sum(-1) / sd2[:, None, None]
    zp = np.where(np.all(np.isfinite(r), axis=-1) & np.all(np.isfinite(X), axis=-1)[:, None], zp, 0.0)
    return (z.max(axis=(1, 2)) > _chi2_1_quantile(p)) | (zp.max(axis=(1, 2)) > -2.0 * np.log(p))


def _take(sol: LimbSolution, idx: np.ndarray) -> LimbSolution:
    """The frames ``idx`` of ``sol``."""
    return LimbSolution(sol.joints_m[idx], sol.reasons[idx], sol.axes[idx], sol.axis_reasons[idx],
                        sol.navel_guess_m[idx], sol.navel_guess_rms_m[idx],
                        {k: v[idx] for k, v in sol.diagnostics.items()}, sol.root_cov_m2[idx])


def _take_inner(inner: dict, idx: np.ndarray) -> dict:
    """The frames ``idx`` of the internals of :func:`_solve_limbs_once` (per-frame arrays only)."""
    shared = ("limb_pts", "seg_ends", "centers")
    return {k: (v if k in shared else v[idx]) for k, v in inner.items()}


def _outliers(sol: LimbSolution, inner: dict, options: LimbOptions) -> tuple[np.ndarray, np.ndarray]:
    """Views to reject (F, C, 8) and (F, C, 5), by leave-one-out tests (see :func:`solve_limbs`).

    A gross outlier drags a least-squares fit towards itself and hides among the residuals
    (masking), so each view is tested against the fit of the *other* views, with the prediction's
    own variance added (leverage). Noise levels are robust: the lower quartile of the frame's
    segments' (points') own variance estimates, made unbiased for Gaussian noise.
    """
    m, seen, wseg = inner["m"], inner["seen"], inner["wseg"]
    eye = np.eye(3)
    # Segments: A without view c, its axis, the rest's residual and the test of view c.
    w = np.where(seen, wseg, 0.0)
    A = np.einsum("fcsi,fcsj,fcs->fsij", m, m, w)
    A_lo = A[:, None] - np.einsum("fcsi,fcsj,fcs->fcsij", m, m, w)  # (F, C, 8, 3, 3)
    good = np.all(np.isfinite(A_lo), axis=(-1, -2))
    lam, vec = np.linalg.eigh(np.where(good[..., None, None], A_lo, eye))
    a = vec[..., :, 0]  # (F, C, 8, 3)
    views = seen.sum(axis=1)  # (F, 8)
    sm2, sd2 = _robust_noise(inner)
    pred = np.einsum("fcsi,fcsi->fcs", a, m)
    lev = sum(np.einsum("fcsi,fcsi->fcs", vec[..., :, k], m) ** 2 / np.maximum(lam[..., k], 1e-12) for k in (1, 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        z = pred**2 / (sm2[:, None, None] * (1.0 / np.where(w > 0, w, np.inf) + lev))
    # The test is linear only if the other views fix the axis well: its std across their planes,
    # sqrt(sm2 / lambda_1), at most ``outlier_max_axis_std`` radians. Otherwise removing a view trades
    # a suspicion for an ill-conditioned axis (nearly parallel planes), so the view stays.
    keeps_angle = lam[..., 1] >= sm2[:, None, None] / options.outlier_max_axis_std**2
    z = np.where(seen & (views[:, None] >= 4) & good & keeps_angle, z, -np.inf)
    worst = np.argmax(z, axis=1)
    zmax = np.take_along_axis(z, worst[:, None], axis=1)[:, 0]
    seg_bad = np.zeros(seen.shape, bool)
    f_idx, s_idx = np.nonzero(zmax > _chi2_1_quantile(options.outlier_p))
    seg_bad[f_idx, worst[f_idx, s_idx], s_idx] = True

    # Points (wrists, ankles): triangulate without ray c, test ray c's perpendicular distance.
    lp = inner["limb_pts"]
    r = inner["rays"][:, :, lp]  # (F, C, 4, 3)
    wp = inner["wpts"][:, :, lp]
    seen_p = np.all(np.isfinite(r), axis=-1)
    r0 = np.where(seen_p[..., None], r, 0.0)
    Pc = (eye - r0[..., :, None] * r0[..., None, :]) * (np.where(seen_p, wp, 0.0))[..., None, None]
    cen = inner["centers"][None, :, None, :]
    bc = np.einsum("fcpij,fcpj->fcpi", Pc, np.broadcast_to(cen, r0.shape))
    A_p, b_p = Pc.sum(axis=1), bc.sum(axis=1)
    A_lo_p, b_lo_p = A_p[:, None] - Pc, b_p[:, None] - bc  # (F, C, 4, ...)
    nv = seen_p.sum(axis=1)
    ok_p = seen_p & (nv[:, None] >= 3)
    ok_p &= np.abs(np.linalg.det(np.where(ok_p[..., None, None], A_lo_p, eye))) > 1e-12
    inv_lo = np.linalg.inv(np.where(ok_p[..., None, None], A_lo_p, eye))
    x_lo = np.einsum("fcpij,fcpj->fcpi", inv_lo, b_lo_p)
    diff = x_lo - cen
    perp = diff - np.einsum("fcpi,fcpi->fcp", diff, r0)[..., None] * r0
    d2 = (perp**2).sum(-1)
    lev_p = np.einsum("fcpij,fcpji->fcp", Pc / np.where(wp > 0, wp, 1.0)[..., None, None], inv_lo) / 2.0
    with np.errstate(invalid="ignore", divide="ignore"):
        zp = d2 / (sd2[:, None, None] * (1.0 / np.where(wp > 0, wp, np.inf) + lev_p))
    zp = np.where(ok_p, zp, -np.inf)
    worst_p = np.argmax(zp, axis=1)
    zpmax = np.take_along_axis(zp, worst_p[:, None], axis=1)[:, 0]
    pt_bad = np.zeros(inner["rays"].shape[:3], bool)
    f_idx, k_idx = np.nonzero(zpmax > -2.0 * np.log(options.outlier_p))
    pt_bad[f_idx, worst_p[f_idx, k_idx], np.asarray(lp)[k_idx]] = True
    return seg_bad, pt_bad


@functools.lru_cache(maxsize=16)
def _chi2_1_quantile(p: float) -> float:
    """x with P(chi2_1 > x) = p: the square of the standard normal's two-sided quantile."""
    # Inverse of erfc by bisection (numpy only; 60 halvings, exact to double precision).
    from math import erfc, sqrt
    lo, hi = 0.0, 40.0
    for _ in range(60):
        mid = (lo + hi) / 2.0
        if erfc(sqrt(mid / 2.0)) > p:
            lo = mid
        else:
            hi = mid
    return (lo + hi) / 2.0


def _merge(sol: LimbSolution, again: LimbSolution, where: np.ndarray) -> LimbSolution:
    """``sol`` with the frames ``where`` (index or mask) replaced by ``again`` (solved for those only)."""
    def put(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return _put(a, b, where)

    diag = {k: put(v, again.diagnostics[k]) for k, v in sol.diagnostics.items()}
    return LimbSolution(put(sol.joints_m, again.joints_m), put(sol.reasons, again.reasons), put(sol.axes, again.axes),
                        put(sol.axis_reasons, again.axis_reasons), put(sol.navel_guess_m, again.navel_guess_m),
                        put(sol.navel_guess_rms_m, again.navel_guess_rms_m), diag, put(sol.root_cov_m2, again.root_cov_m2))


def _solve_limbs_once(segments_px: np.ndarray, points_px: np.ndarray, rig: Rig, body: Body,
                      options: LimbOptions, xy: "tuple[np.ndarray, np.ndarray] | None" = None,
                      conf: "np.ndarray | None" = None) -> tuple[LimbSolution, dict]:
    """Wrists, elbows, shoulders, ankles, knees, hips of ``F`` frames (§2.2), one pass.

    Parameters
    ----------
    segments_px : (F, C, 8, 2, 2) float64
        Raw pixels, distal end first, NaN = missing (C = ``len(rig)``).
    points_px : (F, C, 5, 2) float64
        Wrists, ankles, navel guess; raw pixels, NaN = missing.
    rig : Rig
        The ``C`` cameras of the observations, in their order.
    body : Body
        Limb lengths.
    options : LimbOptions

    Notes
    -----
    Per limb (distal segment ``lo``, proximal ``up``):

    - end point (wrist / ankle): triangulated from its image points (§2.2.2); with
      ``"covariance"`` the distal segment's planes (which contain it) join the rays' least squares;
    - middle joint (elbow / knee), ``options.fusion == "covariance"`` (default): the point
      minimising ``sum w (m^T x - d)^2 / sd2`` over the planes of both segments (``w = (f / z)^2``
      depth weights, mean 1) plus the length prior ``|x - (end + len_lo a_lo)|^2`` in the metric of
      its covariance ``cov(end) + len_lo^2 cov(a_lo)`` (see :func:`_axis_cov`, :func:`_noise`: all
      from the frame's own residuals). Where the planes nearly share one line (straight limb,
      eigenvalue ratio below ``options.straight_condition``) the prior supplies the missing
      direction by itself: the §2.2.3 fallback, reached smoothly. ``"paper"``: the planes' least
      squares, and ``end + len_lo a_lo`` for a straight limb.
    - When the end point is not triangulated but the middle joint is, the end point is
      ``middle - len_lo a_lo``.
    - root (shoulder / hip): ``middle + len_up a_up`` (§2.2.3). With ``"covariance"`` the root also
      has to lie on the proximal segment's planes (their offsets locate the axis at the root; the
      eigenvector uses only the normals): the same information-weighted fusion gives the direction,
      and the root is put at ``len_up`` from the middle joint along it (lengths stay the model's).
      Its covariance is returned (``root_cov_m2``) for the torso.

    Diagnostics (keys, shapes): ``segment_views (F, 8)`` int; ``segment_eigen_residual (F, 8)``
    (smallest eigenvalue of ``A``, sum of squared sines); ``segment_plane_ratio (F, 8)``
    (lambda_1/lambda_2 of the unweighted ``A``, small = parallel planes); ``segment_plane_rms_m (F, 8)`` (rms
    distance of the solved end joints of the segment to its planes, metres); ``point_views (F, 5)``,
    ``point_rms_m (F, 5)`` (triangulation of :data:`solver.names.POINTS`); ``limb_joint_condition
    (F, 4)`` (lambda_min/lambda_max of the middle joint's plane system); ``limb_joint_sigma_m (F, 4,
    3)`` (predicted std in the worst direction of end, middle, root joint per limb, metres, from the
    first-order covariances: a large value flags a joint the views hardly determine); ``limb_straight (F, 4)``
    bool; ``limb_end_inferred (F, 4)`` bool (wrist / ankle from the middle joint);
    ``limb_tip_shift_m (F, 4)`` (metres the end point was moved along the distal axis by
    ``tip_bias``, negative = distally, towards a lost hand; 0 = not moved, NaN = end unknown);
    ``limb_tip_views_aside (F, 4)`` int (views whose tips :func:`_tip_consensus` set aside).

    With ``tip_bias`` on (``"covariance"`` only), before the middle joint: :func:`_tip_consensus`
    (do the views disagree along the axis; with ``tip_consensus`` the proximal ones are set
    aside); after it: :func:`_tip_bias` (the length to a middle joint the planes fix, bent limbs
    only).
    """
    if options.fusion not in ("covariance", "paper"):
        raise ValueError(f"LimbOptions.fusion is {options.fusion!r}; choose 'covariance' or 'paper'")
    if options.tip_bias not in ("proximal", "both", "off"):
        raise ValueError(f"LimbOptions.tip_bias is {options.tip_bias!r}; choose 'proximal', 'both' or 'off'")
    if options.leg_tip_rule not in ("reference", "z"):
        raise ValueError(f"LimbOptions.leg_tip_rule is {options.leg_tip_rule!r}; choose 'reference' or 'z'")
    if xy is None:
        xy = undistorted_all(rig, segments_px, points_px)
    xy_seg, xy_pts = xy
    F, C = segments_px.shape[:2]
    ra = _rig_arrays(rig)
    centers, focal = ra.centers, ra.focal
    # Rays of the segments' ends and of the points in one product.
    rays_seg, rays_pts = _world_rays2(ra, xy_seg, xy_pts)
    normals, offsets = _planes_from_rays(rays_seg, centers)
    # Two passes: unweighted, then each ray weighted by (f / z)^2 with z its point's distance from
    # the camera (a pixel's error in metres grows with depth), normalised per point.
    pts0, (pts, pviews, prms, tri_info, tri_rhs), wpts = _triangulate_two_pass(rays_pts, ra, options.min_ray_angle)
    # Plane weights: (f / z)^2, z from the limb's triangulated end (the elbow is within a forearm of
    # it), else the body's centre, else 1. A plane's distance error at the joint grows with z; so does
    # its tilt about the axis (the part that moves a): sigma_px z / (f L) whatever the foreshortening.
    known = np.isfinite(pts0).all(axis=-1)  # (F, 5)
    n_known = known.sum(axis=1)
    centre = np.where(known[..., None], pts0, 0.0).sum(axis=1) / np.maximum(n_known, 1)[:, None]
    centre = np.where((n_known > 0)[:, None], centre, np.nan)
    limb_pts = _LIMB_PTS  # not the navel guess: it is rough by design
    limb_ref = pts0[:, limb_pts]  # (F, 4, 3)
    limb_ref = np.where(np.isfinite(limb_ref), limb_ref, centre[:, None])
    wlimb = _depth_weights(limb_ref, ra, focal)  # (F, C, 4)
    wseg = np.repeat(wlimb, 2, axis=-1)  # (F, C, 8)
    seen = np.isfinite(normals).all(axis=-1)
    m = np.where(seen[..., None], normals, 0.0)
    if conf is not None and options.confidence_power > 0:
        wseg = wseg * _confidence_weights(conf, seen, options.confidence_power)
    ax = segment_axes(rig, xy_seg, normals, options, weights=wseg if options.fusion == "covariance" else None,
                      _seen=(seen, m))
    axes = ax["axes"]
    sd2, sm2 = _noise(ax, pviews[:, limb_pts], prms[:, limb_pts])

    axis_reasons = np.full((F, len(SEGMENTS)), "", dtype=object)
    few, par = ax["views"] < 2, ax["parallel"]
    if few.any() or par.any():
        for s, name in enumerate(SEGMENTS):
            axis_reasons[:, s] = np.where(few[:, s], f"{name} seen in fewer than 2 views",
                                          np.where(par[:, s], f"planes of {name} are parallel", ""))

    dd = np.where(seen, offsets, 0.0)
    mw = m * wseg[..., None]
    Ms = np.einsum("fcsi,fcsj->fsij", mw, m)  # (F, 8, 3, 3)
    bs = np.einsum("fcsi,fcs->fsi", mw, dd)
    lengths = body.limb_lengths()  # (4, 2)
    L_lo, L_up = lengths[:, 0][None, :, None], lengths[:, 1][None, :, None]  # (1, 4, 1)
    lo, up = _LO, _UP
    eye = _EYE3
    # All four limbs at once: arrays (F, 4, ...), limb k made of segments 2k (distal), 2k + 1.
    a_lo, a_up = axes[:, lo], axes[:, up]
    end = pts[:, limb_pts]
    end_info = tri_info[:, limb_pts]
    Ms_lo, Ms_up, bs_lo, bs_up = Ms[:, lo], Ms[:, up], bs[:, lo], bs[:, up]
    if options.fusion == "covariance":
        # The end point lies on the distal segment's axis, so on all its planes too.
        tri_ok = np.isfinite(end).all(axis=-1)
        fused_info = end_info + Ms_lo
        end = np.linalg.solve(np.where(tri_ok[..., None, None], fused_info, eye),
                              np.where(tri_ok[..., None], tri_rhs[:, limb_pts] + bs_lo, 0.0)[..., None])[..., 0]
        end = np.where(tri_ok[..., None], end, np.nan)
        end_info = np.where(tri_ok[..., None, None], fused_info, end_info)
        if options.tip_bias != "off":
            # Views that disagree along the axis: set the proximal ones aside (a lost hand).
            # Line noise (m^2) of the distal segment at the end point: what its planes miss it by.
            r_lo = np.einsum("fcki,fki->fck", m[:, :, lo], _nan0(end)) - dd[:, :, lo]
            n_lo = ax["views"][:, lo]
            s_line = np.where(seen[:, :, lo], wseg[:, :, lo] * r_lo * r_lo, 0.0).sum(1) / np.maximum(n_lo - 2, 1)
            s_line = np.maximum(np.where(n_lo >= 3, s_line, sd2[:, None]), 1e-4**2)
            tip_limbs = np.array([n in options.tip_bias_limbs for n in LIMBS])
            tip_bound = np.where(tip_limbs, _tip_bound(body), 0.0)
            legs = np.array([n.endswith("_leg") for n in LIMBS])
            direction = np.where(tip_limbs & options.tip_consensus, 1.0, 0.0)
            direction = np.where(legs & options.leg_tip_consensus, -1.0, direction)
            tip_bound = np.where(legs, _tip_bound(body), tip_bound)
            sigma = np.where(legs, options.leg_tip_sigma, options.tip_sigma)
            tip_trim, tip_aside, tip_disagree = _tip_consensus(end, a_lo, rays_pts[:, :, limb_pts], centers, wpts[:, :, limb_pts],
                                                 s_line, lengths[:, 0], tip_bound, options, direction, sigma, sd2)
            tip_aside &= (tip_limbs | legs)
            end = end + tip_trim[..., None] * _nan0(a_lo)  # zero without tip_consensus
            if options.floor_ankle_fraction > 0:
                # Not in the paper. The contract's world has +Z up and its origin on the floor, and
                # no ankle joint comes closer to the floor than a barefoot ankle height: an ankle
                # solved lower is a tip found too low (a foot pointing at a camera, a shadow joined
                # at the sole), so it moves up its own shank's axis to that height. Only shanks
                # within 60 degrees of vertical (a_lo, distal -> proximal, points up): a leg lying
                # on the floor may put the ankle lower.
                h_min = options.floor_ankle_fraction * lengths[:, 0]  # (4,)
                az = _nan0(a_lo)[..., 2]
                with np.errstate(invalid="ignore"):
                    lift = np.where(legs & (az > 0.5), (h_min - end[..., 2]) / np.maximum(az, 0.5), 0.0)
                lift = np.clip(np.nan_to_num(lift), 0.0, _tip_bound(body))
                end = end + lift[..., None] * _nan0(a_lo)
                tip_trim = tip_trim + lift
    M = Ms_lo + Ms_up
    b = bs_lo + bs_up
    w = _sym_eigvals(M)
    cond = np.where(w[..., 2] > 0, w[..., 0] / w[..., 2], 0.0)
    n_planes = ax["views"][:, lo] + ax["views"][:, up]
    planes_ok = (n_planes >= 3) & (cond >= options.straight_condition)
    prior = end + L_lo * a_lo  # NaN when the end or the lower axis is unknown
    prior_ok = np.isfinite(prior).all(axis=-1)
    sd2_ = sd2[:, None, None, None]
    # Covariances (first order): the end point's from its rays, the axes' from their planes.
    cov_end = sd2_ * _safe_inv(end_info)
    cov_prior = cov_end + L_lo[..., None] ** 2 * _axis_cov(ax, lo, sm2)
    info_prior = np.where(prior_ok[..., None, None], _safe_inv(cov_prior), 0.0)
    info_planes = M / sd2_
    info = info_planes + info_prior
    rhs = b / sd2[:, None, None] + np.einsum("fkij,fkj->fki", info_prior, _nan0(prior))
    if options.fusion == "covariance":
        # Planes and length prior, each by its information: smooth through straight limbs.
        solvable = planes_ok | prior_ok
        mid = np.linalg.solve(np.where(solvable[..., None, None], info, eye),
                              np.where(solvable[..., None], rhs, 0.0)[..., None])[..., 0]
        mid = np.where(solvable[..., None], mid, np.nan)
        if options.tip_bias != "off":
            q = np.einsum("fcs,fcs->fs", np.where(seen, wseg, 0.0), dd * dd)
            mid, end, cov_end, info_prior, tip_beta = _tip_bias(
                mid, end, a_lo, cov_end, cov_prior, info_prior, M, b, q[:, lo] + q[:, up], n_planes, sd2, prior,
                planes_ok & prior_ok & solvable & ((a_lo * a_up).sum(-1) < np.cos(options.tip_bias_min_bend)) & tip_limbs,
                planes_ok, tip_bound, np.where(tip_disagree, options.tip_bias_k, options.tip_bias_k_agree), options)
            info = info_planes + info_prior
    else:
        # The paper: planes' least squares; the length fallback where they share one line.
        Msafe = np.where(planes_ok[..., None, None], M, eye)
        x_ls = np.linalg.solve(Msafe, np.where(planes_ok[..., None], b, 0.0)[..., None])[..., 0]
        mid = np.where(planes_ok[..., None], x_ls, np.where(prior_ok[..., None], prior, np.nan))
    cov_mid = _safe_inv(np.where(planes_ok[..., None, None], info,
                                 info + np.where(prior_ok[..., None, None], 0.0, eye)))
    straight = ~planes_ok & (n_planes >= 2)
    mid_ok = np.isfinite(mid).all(axis=-1)
    # End point from the middle joint when its own triangulation failed.
    end_ok = np.isfinite(end).all(axis=-1)
    infer = ~end_ok & mid_ok & np.isfinite(a_lo).all(axis=-1)
    end = np.where(infer[..., None], mid - L_lo * _nan0(a_lo), end)
    root = mid + L_up * a_up
    root_ok0 = np.isfinite(root).all(axis=-1)
    cov_rp = cov_mid + L_up[..., None] ** 2 * _axis_cov(ax, up, sm2)
    info_rp = _safe_inv(cov_rp)
    info_r = info_rp + Ms_up / sd2_
    if options.fusion == "covariance":
        # The root also lies on every plane of the proximal segment: their offsets fix it across
        # the axis (the eigenvector used only the normals). The model's length is kept: only
        # the direction middle -> root is taken from the fusion.
        rhs_r = np.einsum("fkij,fkj->fki", info_rp, _nan0(root)) + bs_up / sd2[:, None, None]
        xr = np.linalg.solve(np.where(root_ok0[..., None, None], info_r, eye),
                             np.where(root_ok0[..., None], rhs_r, 0.0)[..., None])[..., 0]
        dx = xr - mid
        xr = mid + L_up * dx / np.sqrt((dx * dx).sum(-1, keepdims=True))
        root = np.where(root_ok0[..., None], xr, np.nan)
    root_cov = _safe_inv(info_r)
    sig_all = _largest_sigma(np.stack([cov_end, cov_mid, root_cov], axis=2))  # (F, 4, 3)
    joints = np.full((F, len(JOINTS), 3), np.nan)
    joints[:, _LIMB_JOINT_IDX[:, 0]] = end
    joints[:, _LIMB_JOINT_IDX[:, 1]] = mid
    joints[:, _LIMB_JOINT_IDX[:, 2]] = root
    cond_all, straight_all, inferred_all = cond, straight & mid_ok, infer
    if options.fusion != "covariance" or options.tip_bias == "off":
        tip_beta = np.where(np.isfinite(end).all(-1), 0.0, np.nan)
        tip_trim = np.zeros(tip_beta.shape)
        tip_aside = np.zeros((F, C, len(LIMBS)), bool)

    reasons = np.full((F, len(JOINTS)), "", dtype=object)
    end_now = np.isfinite(end).all(axis=-1)
    root_ok = np.isfinite(root).all(axis=-1)
    if not (end_now.all() and mid_ok.all() and root_ok.all()):
        # Reasons, one per NaN joint (only where some joint is NaN: strings are slow).
        for k, limb in enumerate(LIMBS):
            end_n, mid_n, root_n = LIMB_JOINTS[limb]
            J = JOINT_INDEX
            lo_name, up_name = SEGMENTS[2 * k], SEGMENTS[2 * k + 1]
            end_reason = np.where(pviews[:, POINT_INDEX[end_n]] < 2, f"{end_n} seen in fewer than 2 views",
                                  f"rays of {end_n} are parallel")
            lo_reason = axis_reasons[:, 2 * k]
            why_planes = np.where(n_planes[:, k] < 3, f"fewer than 3 planes of {lo_name} and {up_name}",
                                  f"planes of {lo_name} and {up_name} share one line (straight limb)")
            why_fallback = np.where(~end_ok[:, k], end_reason, lo_reason)
            mid_reason = np.char.add(np.char.add(np.char.add(f"{mid_n} undetermined: ", why_planes),
                                                 " and the length fallback lacks its input: "), why_fallback)
            reasons[:, J[mid_n]] = np.where(mid_ok[:, k], "", mid_reason)
            reasons[:, J[end_n]] = np.where(end_now[:, k], "", np.where(mid_ok[:, k], np.char.add(end_reason, f" and {lo_name} axis unknown"), end_reason))
            root_reason = np.where(~mid_ok[:, k], f"{mid_n} unknown", axis_reasons[:, 2 * k + 1])
            reasons[:, J[root_n]] = np.where(root_ok[:, k], "", root_reason)

    # Plane residual: rms distance of each segment's solved end joints to its planes (metres).
    seg_ends = _SEG_ENDS
    ends = joints[:, seg_ends]  # (F, 8, 2, 3)
    res = np.einsum("fcsi,fsei->fcse", m, _nan0(ends)) - dd[..., None]
    res = np.where(seen[..., None], res, 0.0)
    plane_rms = np.sqrt((res * res).sum(axis=(1, 3)) / (2 * np.maximum(ax["views"], 1)))
    ends_ok = np.isfinite(ends).all(axis=(-1, -2))
    plane_rms = np.where(ends_ok & (ax["views"] >= 1), plane_rms, np.nan)

    diagnostics = {
        "segment_views": ax["views"], "segment_eigen_residual": ax["eigen_residual"],
        "segment_plane_ratio": ax["plane_ratio"], "segment_plane_rms_m": plane_rms,
        "point_views": pviews, "point_rms_m": prms,
        "limb_joint_condition": cond_all,
        "limb_tip_shift_m": tip_trim - tip_beta, "limb_tip_views_aside": tip_aside.sum(axis=1),
        "limb_joint_sigma_m": np.where(np.isfinite(joints[:, _LIMB_JOINT_IDX]).all(-1), sig_all, np.nan), "limb_straight": straight_all, "limb_end_inferred": inferred_all,
    }
    navel = POINT_INDEX["navel"]
    inner = {"m": m, "dd": dd, "seen": seen, "wseg": wseg, "wresid": ax["weighted_residual"], "pviews": pviews,
             "prms": prms, "limb_pts": limb_pts, "seg_ends": seg_ends, "rays": rays_pts, "centers": centers,
             "wpts": wpts, "tip_aside": tip_aside}
    return LimbSolution(joints, reasons, axes, axis_reasons, pts[:, navel], prms[:, navel], diagnostics, root_cov), inner


__all__ = ["LimbOptions", "LimbSolution", "solve_limbs", "segment_axes", "segment_planes", "triangulate",
           "undistorted", "world_rays"]
