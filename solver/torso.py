"""The torso (§2.3): the connection point (navel) from the shoulders, the hips and the body model.

Two implementations, both vectorised over frames:

- :func:`solve_torso_paper`: the paper's three cases (twisted / lateral / upright) chosen by its two
  tests ``|sin theta|`` and ``|cos phi|`` against fixed thresholds, with its corrections, literally.
- :func:`solve_torso_robust` (the default): the navel on the circle where the two spheres
  ``|x - p1| = h1``, ``|x - p2| = h2`` meet (so both model distances hold by construction), at the
  point of that circle that best satisfies both mid-planes and the rough navel guess, each
  weighted by its expected uncertainty. Then the chest and the waist are turned (minimally) so
  that their mid-planes pass through it. Error grows smoothly with noise: there is no switch between
  formulas, and the navel can never leave the circle of radius <= min(h1, h2) about p0.

Notation (ALGORITHM.md): p1 neck (mid-shoulders), p2 pelvis (mid-hips), n1, n2 unit shoulder and
hip lines (left minus right), h1, h2 chest and waist heights, l shoulder half-width, p0 the centre
of the spheres' circle on segment p1p2.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from ._arrays import EYE3 as _EYE3
from ._arrays import cross as _cross
from ._arrays import nan0 as _nan0
from ._arrays import nan_pinf0 as _nan_pinf0
from ._arrays import nanto as _nanto
from ._arrays import norm as _norm
from ._arrays import unit as _unit
from .body import Body
from .names import JOINT_INDEX

J = JOINT_INDEX
_LEFT_ARM = [J["left_wrist"], J["left_elbow"], J["left_shoulder"]]
_RIGHT_ARM = [J["right_wrist"], J["right_elbow"], J["right_shoulder"]]
_LEFT_LEG = [J["left_ankle"], J["left_knee"], J["left_hip"]]
_RIGHT_LEG = [J["right_ankle"], J["right_knee"], J["right_hip"]]
_UPPER = _LEFT_ARM + _RIGHT_ARM + [J["neck"]]
_LOWER = _LEFT_LEG + _RIGHT_LEG + [J["pelvis"]]
_ROOTS = ("left_shoulder", "right_shoulder", "left_hip", "right_hip")
_ROOT_IDX = [J[n] for n in _ROOTS]



@dataclass(frozen=True)
class TorsoOptions:
    """Options of the torso stage.

    Attributes
    ----------
    parallel_threshold : float
        Paper torso: ``|sin theta|`` below this means parallel mid-planes (upright). 0.05 as measured
        in ALGORITHM.md. The robust torso uses it only for the posture label.
    line_plane_threshold : float
        Paper torso: ``|cos phi|`` below this means the mid-planes' line is parallel to the
        connection plane (lateral). The robust torso uses it only for the posture label.
    min_joint_sigma_m : float
        Robust torso: floor of the per-frame joint-noise estimate, metres (exact data would give 0).
    navel_guess_sigma : float
        Robust torso: the navel guess' uncertainty is at least this fraction of ``h1 + h2`` (it is a
        rough image guess, biased in real silhouettes, so its own ray scatter understates it).
    samples : int
        Robust torso: angles sampled on the circle before the Newton refinement (global search).
    newton_steps : int
        Robust torso: safeguarded Newton steps after the sampling. Where the mid-planes are tangent
        to the circle (the lateral posture, exactly) the minimum is quartic and Newton converges
        only linearly (ratio 2/3), hence the fixed count of 30 (cheap: (F,) vector operations).
    forward_bow_prior : bool
        Robust torso: break the front / back tie of the lateral and upright cases also by anatomy
        (trunks bend forward much more than backward), not by the rough guess alone.
    max_backward_bow, backward_bow_sigma : float
        Radians. Backward bows (trunk extension) up to ``max_backward_bow`` (20 deg; typical lumbar
        extension ranges are 20-30 deg) are free, beyond it penalised with this angular scale (5 deg).
    adaptive_labels : bool
        Robust torso: a posture test counts as "zero" below ``max(threshold, k sigma)`` with sigma
        the test's expected noise, propagated from the shoulders' / hips' covariances (else the
        fixed thresholds).
    label_k_sin, label_k_cos : float
        The ``k`` of those tests: 1 % significance (Rayleigh 3.03 for ``|sin theta|``, Gaussian 2.58
        for ``cos phi``); 1 % rather than 5 % because the propagated covariances come out about 1.4x
        too small in variance (measured), as the same planes inform both an axis and its root.
    corrections_move_limbs : bool
        Robust torso: translate each arm / leg with its corrected shoulder / hip (as the paper does).
        Default False: only the roots move; the wrists / ankles (triangulated) and elbows / knees
        (plane intersections) are better determined than the roots that hang off them, and moving
        them measured worse (1 px: mean 7.52 -> 7.35 mm without moving). Limb lengths then change by
        the correction's size (millimetres).
    width_constraint : bool
        Robust torso with root covariances: first move the shoulders / hips to the model's widths
        (covariance-weighted), see ``_width_constraint``.
    temporal : bool
        Robust torso: on sequences, choose between the navel's two mirror candidates (front /
        back of p1p2, see ``solve_torso_robust``) jointly over linked consecutive frames (and the
        optional ``prior`` of the previous call): a 2-state Viterbi whose state cost is each
        candidate's energy (chi-square units) and whose transition cost is the squared change of
        the navel's forward offset over ``temporal_sigma_m^2 * gap``. Clear frames decide by
        themselves; where the guess hardly separates the candidates, the neighbours do.
    temporal_sigma_m : float
        Metres: std of the forward offset's change per frame (motion plus measurement noise).
    link_max_gap, link_max_move, link_max_turn : int, float, float
        Two frames are linked (one motion) only if at most ``link_max_gap`` frames apart, the neck
        and the pelvis each moved less than ``link_max_move (h1 + h2)`` per frame and the shoulder
        and hip lines turned less than ``link_max_turn`` radians per frame; otherwise independent
        (random poses in one call are not a sequence).
    soft_spheres_steps : int
        Robust torso: Gauss-Newton steps from the circle solution with the spheres as soft
        constraints (0 = keep the navel on the circle); see ``_soft_sphere_refine``.
    choice_plane_variance_scale : float
        Robust torso: the choice between the two mirror candidates (and the temporal costs) weighs
        the mid-plane terms with their variances times this factor; the candidates themselves and
        the refinement keep the propagated variances. 1.4: the first-order covariances come out
        about 1.4x too small in variance (measured, the same figure behind ``label_k_*``; the
        normalised mid-plane residuals at the true navel measured 1.4-2.0x on 4,000 random frames
        at 1 px, seeds 1-4). With the planes overconfident, their noise (a second-order effect in
        upright frames, where both candidates fit them) outvoted the guess: at 1 px the mirror
        choice was wrong more often than the guess alone would choose. 1.0 = the plain energy.
    choice_guess_forward_sigma : float
        Robust torso, mirror choice only (see ``_choice_terms``): the guess' variance along the body's
        forward axis gets ``(c rms)^2`` beyond its floor added, ``rms`` its rays' scatter (the
        silhouette guess is biased forward in every view alike). 0 (default) = off. Measured on the
        16 truth-mask dev renders (seeds 5151, 2027) with 1.0: upright navel 66 -> 40 mm, pooled
        25.09 -> 25.02 mm; but on synthetic sequences with an unbiased 10 px guess the mirror errors
        beyond 50 mm rise from 10-19 to 18-25 per 600 frames (docs/solver.md, round 9), hence off.
    choice_extension_prior : bool
        Robust torso, mirror choice only: an extension (navel in front of p1p2) costs
        ``(o / o_max)^2``, ``o_max`` the offset of a ``max_backward_bow`` extension (no free zone).
        Default False (exact data with extension and an exact guess still choose right; synthetic
        sequences lose, as above).
    """

    parallel_threshold: float = 0.05
    line_plane_threshold: float = 0.05
    min_joint_sigma_m: float = 1e-3
    navel_guess_sigma: float = 0.1
    samples: int = 64
    newton_steps: int = 30
    soft_spheres_steps: int = 5
    choice_plane_variance_scale: float = 1.4
    choice_guess_forward_sigma: float = 0.0
    choice_extension_prior: bool = False
    width_constraint: bool = True
    corrections_move_limbs: bool = False
    label_k_sin: float = 3.03
    label_k_cos: float = 2.58
    forward_bow_prior: bool = True
    max_backward_bow: float = float(np.deg2rad(20.0))
    backward_bow_sigma: float = float(np.deg2rad(5.0))
    adaptive_labels: bool = True
    temporal: bool = True
    temporal_sigma_m: float = 0.02
    link_max_gap: int = 5
    link_max_move: float = 0.1
    link_max_turn: float = float(np.deg2rad(10.0))


@dataclass(frozen=True, eq=False)
class TorsoSolution:
    """The torso stage's result.

    Attributes
    ----------
    joints_m : (F, 15, 3) float64
        All joints after the torso corrections (limbs translated with their shoulders / hips),
        neck, pelvis and navel filled where determined.
    reasons : (F, 15) object
        Reasons, the limb stage's plus the torso's.
    posture : (F,) object
        ``"twisted"``, ``"lateral"``, ``"upright"``, or None where the navel is undetermined.
    diagnostics : dict of str to (F,) arrays
        ``torso_sin_theta``, ``torso_cos_phi`` (the paper's tests on the measured shoulders/hips),
        ``torso_correction_m`` (largest displacement of a shoulder or hip by the correction, m),
        ``torso_correction_chest_m``, ``torso_correction_waist_m`` (largest shoulder / hip
        displacement), ``torso_corrected`` (str: ``none``, ``chest``, ``waist``, ``both``),
        ``torso_chest_residual_m`` = |navel - neck| - h1, ``torso_waist_residual_m`` =
        |navel - pelvis| - h2, ``navel_guess_distance_m`` = |navel - triangulated guess|.
    """

    joints_m: np.ndarray
    reasons: np.ndarray
    posture: np.ndarray
    diagnostics: dict


def _quiet(fn):
    """Run ``fn`` with numpy's floating-point warnings silenced: a degenerate frame (e.g. neck and
    pelvis coinciding) comes out as NaN with a reason, not as a warning (or, under pytest's
    ``filterwarnings = error``, an exception)."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            return fn(*args, **kwargs)
    return wrapper


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a * b).sum(axis=-1)


def _solve3(rows: np.ndarray, rhs: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Solutions (F, 3) of (F, 3, 3) systems where ``ok``; NaN elsewhere or where singular."""
    good = ok & np.all(np.isfinite(rows), axis=(-1, -2)) & np.all(np.isfinite(rhs), axis=-1)
    good &= np.abs(np.linalg.det(np.where(good[:, None, None], rows, _EYE3))) > 1e-12
    x = np.linalg.solve(np.where(good[:, None, None], rows, _EYE3), np.where(good[:, None], rhs, 0.0)[..., None])[..., 0]
    return np.where(good[:, None], x, np.nan)


@dataclass(frozen=True, eq=False)
class _Frame:
    """The quantities every torso method starts from (all (F, ...) arrays)."""

    ok: np.ndarray        # (F,) shoulders and hips known
    p1: np.ndarray
    p2: np.ndarray
    n1: np.ndarray
    n2: np.ndarray
    p0: np.ndarray
    conn_normal: np.ndarray   # p2 - p1
    conn_offset: np.ndarray   # (F,) right-hand side of (3)
    m: np.ndarray             # n1 x n2
    sin_theta: np.ndarray
    cos_phi: np.ndarray


def _frame(joints: np.ndarray, body: Body) -> _Frame:
    SL, SR, HL, HR = (joints[:, J[n]] for n in _ROOTS)
    ok = np.all(np.isfinite(np.stack([SL, SR, HL, HR], 1)), axis=(1, 2))
    p1, p2 = (SL + SR) / 2.0, (HL + HR) / 2.0
    n1, n2 = _unit(SL - SR), _unit(HL - HR)
    d = p2 - p1
    D2 = _dot(d, d)
    h1, h2 = body.h1, body.h2
    with np.errstate(invalid="ignore", divide="ignore"):
        lam = 0.5 * (1.0 + (h1**2 - h2**2) / D2)
    p0 = p1 + lam[:, None] * d
    c = 0.5 * (_dot(p2, p2) - _dot(p1, p1) + h1**2 - h2**2)
    m = _cross(n1, n2)
    sin = _norm(m, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = _dot(m, p1 - p2) / (sin * np.sqrt(D2))
    cos = np.where(sin > 0, cos, 0.0)
    return _Frame(ok, p1, p2, n1, n2, p0, d, c, m, sin, cos)


def _base_reasons(joints: np.ndarray, reasons: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Neck / pelvis (midpoints) and their reasons; the navel's reason when the torso cannot start."""
    out = joints.copy()
    rs = reasons.copy()
    roots_known = np.isfinite(joints[:, _ROOT_IDX]).all(axis=-1)  # (F, 4)
    if roots_known.all():  # the usual case: no strings to build
        out[:, J["neck"]] = (joints[:, J["left_shoulder"]] + joints[:, J["right_shoulder"]]) / 2.0
        out[:, J["pelvis"]] = (joints[:, J["left_hip"]] + joints[:, J["right_hip"]]) / 2.0
        rs[:, [J["neck"], J["pelvis"], J["navel"]]] = ""
        return out, rs
    known = {n: roots_known[:, i] for i, n in enumerate(_ROOTS)}
    for mid, (a, b) in (("neck", ("left_shoulder", "right_shoulder")), ("pelvis", ("left_hip", "right_hip"))):
        out[:, J[mid]] = (joints[:, J[a]] + joints[:, J[b]]) / 2.0
        why = np.where(~known[a], np.where(~known[b], f"{a} and {b} unknown", f"{a} unknown"), f"{b} unknown")
        rs[:, J[mid]] = np.where(known[a] & known[b], "", why)
    missing = np.full(len(joints), "", dtype=object)
    for n in _ROOTS:
        missing = np.where(known[n], missing, np.where(missing == "", n, missing + ", " + n))
    rs[:, J["navel"]] = np.where(missing == "", "", "torso not solved: " + missing + " unknown")
    return out, rs


def _apply_corrections(joints: np.ndarray, fr: _Frame, body: Body, n1_new: np.ndarray, n2_new: np.ndarray,
                       d_upper: np.ndarray, d_lower: np.ndarray, sel: np.ndarray, *,
                       move_limbs: bool = True, model_widths: "bool | np.ndarray" = True
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shoulders ``p1 + d_upper +- l n1_new``, hips ``p2 + d_lower +- w n2_new`` where ``sel``.

    ``l``, ``w``: the model's half-widths where ``model_widths`` (bool or (F,) bool), else the
    measured ones (then a zero turn is a pure translation). Each arm (leg) is translated by its
    shoulder's (hip's) displacement (only the root itself when ``move_limbs`` is False), neck and
    pelvis by ``d_upper`` / ``d_lower`` (§2.3.2, §2.3.4). Returns the joints and the largest
    shoulder and hip displacement (F,), metres (0 where not ``sel``).
    """
    out = joints.copy()
    model = np.broadcast_to(np.asarray(model_widths, bool), (len(joints),))
    l_meas = _norm(joints[:, J["left_shoulder"]] - joints[:, J["right_shoulder"]], axis=-1) / 2.0
    w_meas = _norm(joints[:, J["left_hip"]] - joints[:, J["right_hip"]], axis=-1) / 2.0
    l = np.where(model, body.shoulder_half, l_meas)[:, None]
    w = np.where(model, body.hip_half, w_meas)[:, None]
    p1n, p2n = fr.p1 + d_upper, fr.p2 + d_lower
    targets = {"left_shoulder": p1n + l * n1_new, "right_shoulder": p1n - l * n1_new,
               "left_hip": p2n + w * n2_new, "right_hip": p2n - w * n2_new}
    chains = {"left_shoulder": _LEFT_ARM, "right_shoulder": _RIGHT_ARM, "left_hip": _LEFT_LEG, "right_hip": _RIGHT_LEG}
    moved = {}
    for root, chain in chains.items():
        delta = np.where(sel[:, None], targets[root] - joints[:, J[root]], 0.0)
        delta = np.where(np.isfinite(delta), delta, 0.0)
        moving = chain if move_limbs else [J[root]]
        out[:, moving] = joints[:, moving] + delta[:, None]
        moved[root] = _norm(delta, axis=-1)
    out[:, J["neck"]] = np.where(sel[:, None], p1n, joints[:, J["neck"]])
    out[:, J["pelvis"]] = np.where(sel[:, None], p2n, joints[:, J["pelvis"]])
    return out, np.maximum(moved["left_shoulder"], moved["right_shoulder"]), np.maximum(moved["left_hip"], moved["right_hip"])


def _nearer(a: np.ndarray, b: np.ndarray, guess: np.ndarray) -> np.ndarray:
    """Per frame, the one of ``a``, ``b`` (F, 3) nearer ``guess`` (F, 3); NaN where the guess is unknown
    and ``a`` and ``b`` differ."""
    da, db = _norm(a - guess, axis=-1), _norm(b - guess, axis=-1)
    same = _norm(a - b, axis=-1) <= 1e-12
    pick = np.where((da <= db)[:, None], a, b)
    return np.where(same[:, None], a, np.where(np.isfinite(da + db)[:, None], pick, np.nan))


def _finish(joints: np.ndarray, reasons: np.ndarray, fr: _Frame, navel: np.ndarray, label: np.ndarray,
            corr_chest: np.ndarray, corr_waist: np.ndarray, guess: np.ndarray, body: Body) -> TorsoSolution:
    navel_ok = np.all(np.isfinite(navel), axis=-1)
    out = joints.copy()
    out[:, J["navel"]] = navel
    posture = np.where(navel_ok, label, None).astype(object)
    eps = 1e-9
    corrected = np.where(corr_chest > eps, np.where(corr_waist > eps, "both", "chest"),
                         np.where(corr_waist > eps, "waist", "none")).astype(object)
    nan = np.where(fr.ok, 0.0, np.nan)
    diag = {
        "torso_sin_theta": np.where(fr.ok, fr.sin_theta, np.nan),
        "torso_cos_phi": np.where(fr.ok, fr.cos_phi, np.nan),
        "torso_correction_m": np.maximum(corr_chest, corr_waist) + nan,
        "torso_correction_chest_m": corr_chest + nan,
        "torso_correction_waist_m": corr_waist + nan,
        "torso_corrected": np.where(fr.ok, corrected, "").astype(object),
        "torso_chest_residual_m": _norm(navel - out[:, J["neck"]], axis=-1) - body.h1,
        "torso_waist_residual_m": _norm(navel - out[:, J["pelvis"]], axis=-1) - body.h2,
        "navel_guess_distance_m": _norm(navel - guess, axis=-1),
    }
    return TorsoSolution(out, reasons, posture, diag)


# -- the paper, literally -------------------------------------------------------------------------

@_quiet
def solve_torso_paper(joints: np.ndarray, reasons: np.ndarray, navel_guess: np.ndarray, body: Body,
                      options: TorsoOptions = TorsoOptions()) -> TorsoSolution:
    """The navel and the torso corrections by the paper's three cases (§2.3), literally.

    Parameters
    ----------
    joints : (F, 15, 3) float64
        Limb joints from :func:`solver.limbs.solve_limbs` (shoulders and hips are used), metres.
    reasons : (F, 15) object
        The limb stage's reasons.
    navel_guess : (F, 3) float64
        The triangulated rough navel; NaN = unknown.
    body : Body
    options : TorsoOptions

    Notes
    -----
    Case choice: upright if ``|sin theta| < parallel_threshold``; else lateral if
    ``|cos phi| < line_plane_threshold``; else twisted. Choices where the paper is silent:

    - twisted: the 3x3 solution is the navel; the paper asks for a correction of the shoulders /
      hips but gives none: none is applied (the sphere residuals are reported in the diagnostics).
    - lateral: ``q2`` replaces ``q1`` and ``p2`` replaces ``p1`` in the first two equations only
      (the connection plane stays (3)); the one of q1, q2 farther from p0 marks the part to correct
      (q1 farther: the chest, towards q = q2; else the waist, towards q = q1); ``n' =
      unit(r x (n x r))`` (normalised); shoulders (hips) become ``p +- l n'`` with the model's
      half-width; the line direction stays ``m = n1 x n2`` of the measured planes.
    - upright: p1' and p2' are both turned about the same p0 (of the measured p1, p2); every
      upper-body joint moves by ``p1' - p1`` and every lower-body joint by ``p2' - p2`` (a pure
      translation; the measured widths stay); if ``h1 < d1`` the navel is p0.
    - the ``+-`` choice takes the candidate nearer the triangulated navel guess; without a guess the
      navel is undetermined (NaN with a reason) unless both candidates coincide.
    """
    joints, reasons = _base_reasons(joints, reasons)
    fr = _frame(joints, body)
    F = len(joints)
    h1 = body.h1
    upright = fr.ok & (fr.sin_theta < options.parallel_threshold)
    lateral = fr.ok & ~upright & (np.abs(fr.cos_phi) < options.line_plane_threshold)
    twisted = fr.ok & ~upright & ~lateral
    label = np.where(upright, "upright", np.where(lateral, "lateral", "twisted")).astype(object)
    navel = np.full((F, 3), np.nan)
    zero3 = np.zeros((F, 3))

    # Twisted (§2.3): the three planes (1), (2), (3).
    rows = np.stack([fr.n1, fr.n2, fr.conn_normal], 1)
    rhs = np.stack([_dot(fr.n1, fr.p1), _dot(fr.n2, fr.p2), fr.conn_offset], -1)
    navel = np.where(twisted[:, None], _solve3(rows, rhs, twisted), navel)

    # Lateral (§2.3.1.1, §2.3.2).
    q1 = _solve3(np.stack([fr.n1, fr.m, fr.conn_normal], 1),
                 np.stack([_dot(fr.n1, fr.p1), _dot(fr.m, fr.p1), fr.conn_offset], -1), lateral)
    q2 = _solve3(np.stack([fr.n2, fr.m, fr.conn_normal], 1),
                 np.stack([_dot(fr.n2, fr.p2), _dot(fr.m, fr.p2), fr.conn_offset], -1), lateral)
    chest = _norm(q1 - fr.p0, axis=-1) > _norm(q2 - fr.p0, axis=-1)
    q = np.where(chest[:, None], q2, q1)
    r1, r2 = _unit(q - fr.p1), _unit(q - fr.p2)
    n1_lat = np.where(chest[:, None], _unit(_cross(r1, _cross(fr.n1, r1))), fr.n1)
    n2_lat = np.where(chest[:, None], fr.n2, _unit(_cross(r2, _cross(fr.n2, r2))))
    dist = _norm(fr.p1 - q, axis=-1)
    with np.errstate(invalid="ignore"):
        s = np.sqrt(np.maximum(h1**2 - dist**2, 0.0))
    mu = _unit(fr.m)
    lat_navel = _nearer(q + s[:, None] * mu, q - s[:, None] * mu, navel_guess)
    navel = np.where(lateral[:, None], lat_navel, navel)

    # Upright (§2.3.3, §2.3.4).
    nn1 = _unit(_cross(fr.p1 - fr.p0, fr.n1))
    nn2 = _unit(_cross(fr.p2 - fr.p0, fr.n2))
    p1u = fr.p0 + _norm(fr.p1 - fr.p0, axis=-1)[:, None] * _unit(_cross(fr.n1, nn1))
    p2u = fr.p0 + _norm(fr.p2 - fr.p0, axis=-1)[:, None] * _unit(_cross(fr.n2, nn2))
    d1 = _norm(p1u - fr.p0, axis=-1)
    with np.errstate(invalid="ignore"):
        su = np.sqrt(np.maximum(h1**2 - d1**2, 0.0))
    side = _cross(_unit(p1u - fr.p0), fr.n1)
    up_navel = _nearer(fr.p0 + su[:, None] * side, fr.p0 - su[:, None] * side, navel_guess)
    navel = np.where(upright[:, None], up_navel, navel)

    # Corrections: lateral turns one part; upright translates both halves.
    d_upper = np.where(upright[:, None], p1u - fr.p1, zero3)
    d_lower = np.where(upright[:, None], p2u - fr.p2, zero3)
    n1_new = np.where(lateral[:, None], n1_lat, fr.n1)
    n2_new = np.where(lateral[:, None], n2_lat, fr.n2)
    sel = (lateral | upright) & np.all(np.isfinite(np.concatenate([n1_new, n2_new, d_upper, d_lower], -1)), axis=-1)
    # Lateral: shoulders (hips) at p +- l n' with the model's l (§2.3.2); upright: a pure translation
    # of each half (§2.3.4), so the measured widths stay.
    joints, cc, cw = _apply_corrections(joints, fr, body, n1_new, n2_new, d_upper, d_lower, sel, model_widths=lateral)

    navel_ok = np.all(np.isfinite(navel), axis=-1)
    guess_ok = np.all(np.isfinite(navel_guess), axis=-1)
    why = np.where(~guess_ok & (lateral | upright),
                   "navel guess unknown: cannot choose between the two solutions (front / back)",
                   np.where(twisted, "twisted case: the three planes are singular",
                            np.where(lateral, "lateral case: the planes defining q1 / q2 are singular",
                                     "upright case: p1 - p0 is parallel to the shoulder line")))
    reasons = reasons.copy()
    reasons[:, J["navel"]] = np.where(fr.ok & ~navel_ok, why, reasons[:, J["navel"]])
    return _finish(joints, reasons, fr, navel, label, cc, cw, navel_guess, body)


# -- robust ---------------------------------------------------------------------------------------

def _soft_sphere_refine(x: np.ndarray, fr: _Frame, body: Body, sr1: np.ndarray, sr2: np.ndarray, s1: np.ndarray,
                        s2: np.ndarray, guess: np.ndarray, sg: np.ndarray, steps: int) -> np.ndarray:
    """Gauss-Newton steps (fixed count) on the navel with the spheres soft.

    Minimises ``sum_k (r_k / sigma_k)^2`` over x in R^3 with ``r`` = the two mid-plane distances
    (sigmas s1, s2), ``|x - p1| - h1`` and ``|x - p2| - h2`` (sigmas sr1, sr2: the uncertainty of
    p1, p2 along the torso) and ``x - g`` (sigma sg, where the guess is known), starting from the circle
    solution ``x`` (F, 3). With the spheres hard, a torso measured a few millimetres short of
    h1 + h2 would push the navel ``sqrt``-far off the line p1p2; soft, the shortfall is shared.
    A step is kept only where it lowers the cost.
    """
    h1, h2 = body.h1, body.h2
    has_g = np.isfinite(guess).all(axis=-1)
    g = np.where(has_g[:, None], guess, 0.0)
    wg = np.where(has_g, 1.0 / sg, 0.0)
    jn = np.stack([fr.n1 / s1[:, None], fr.n2 / s2[:, None]], 1)  # (F, 2, 3): the planes' rows
    Hn = np.einsum("fki,fkj->fij", jn, jn) + (wg * wg)[:, None, None] * _EYE3
    # Per-frame constants, restricted below to the frames still moving.
    const = (fr.p1, fr.p2, fr.n1, fr.n2, s1, s2, sr1, sr2, g, wg, jn, Hn)

    def evaluate(x: np.ndarray, c: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cost (A,), Gauss-Newton matrix (A, 3, 3) and gradient (A, 3) at x (A, 3)."""
        p1, p2, n1, n2, s1_, s2_, sr1_, sr2_, g_, wg_, jn_, Hn_ = c
        v1, v2 = x - p1, x - p2
        d1, d2 = _norm(v1), _norm(v2)
        with np.errstate(invalid="ignore", divide="ignore"):
            u1 = np.where((d1 > 0)[:, None], v1 / d1[:, None], 0.0)
            u2 = np.where((d2 > 0)[:, None], v2 / d2[:, None], 0.0)
        r = np.stack([_dot(n1, v1) / s1_, _dot(n2, v2) / s2_, (d1 - h1) / sr1_, (d2 - h2) / sr2_], -1)  # (A, 4)
        rg = (x - g_) * wg_[:, None]  # (A, 3): the guess' residuals (rows wg I)
        ju = np.stack([u1 / sr1_[:, None], u2 / sr2_[:, None]], 1)  # (A, 2, 3): the spheres' rows
        cost = (r * r).sum(-1) + (rg * rg).sum(-1)
        H = Hn_ + np.matmul(ju.transpose(0, 2, 1), ju)
        grad = (np.matmul(r[:, None, :2], jn_) + np.matmul(r[:, None, 2:], ju))[:, 0] + rg * wg_[:, None]
        return cost, H, grad

    x = np.array(x, dtype=float, copy=True)
    act = np.arange(len(x))
    cost, H, grad = evaluate(x, const)
    for _ in range(steps):
        good = np.isfinite(H).all(axis=(1, 2)) & np.isfinite(grad).all(axis=1)
        Hs = np.where(good[:, None, None], H, _EYE3)
        # Tiny Levenberg damping keeps the 3x3 solvable when a direction is unconstrained.
        Hs = Hs + 1e-9 * np.trace(Hs, axis1=1, axis2=2)[:, None, None] * _EYE3
        step = np.linalg.solve(Hs, np.where(good[:, None], grad, 0.0)[..., None])[..., 0]
        # Frames whose step is below 1e-13 m have converged (NaN compares False): they stop here.
        moving = (np.abs(step) > 1e-13).any(axis=1) & good
        if not moving.any():
            break
        if not moving.all():
            act, step, cost, H, grad = act[moving], step[moving], cost[moving], H[moving], grad[moving]
            const = tuple(v[moving] for v in const)
        x_new = x[act] - step
        cost_new, H_new, grad_new = evaluate(x_new, const)
        keep = cost_new < cost
        x[act[keep]] = x_new[keep]
        cost = np.where(keep, cost_new, cost)
        H = np.where(keep[:, None, None], H_new, H)
        grad = np.where(keep[:, None], grad_new, grad)
    return x


def _width_constraint(joints: np.ndarray, cov: np.ndarray, body: Body) -> tuple[np.ndarray, np.ndarray, tuple]:
    """Shoulders 2l apart and hips ``hip_width`` apart, by the covariance-weighted least change.

    For a pair (a, b) with covariances (Sa, Sb) and ``g = |a - b| - width``: with ``u = unit(a - b)``,
    ``a -= Sa u g / s``, ``b += Sb u g / s``, ``s = u^T (Sa + Sb) u`` (the linearised constrained
    least squares; two steps). The covariances are conditioned on the constraint likewise. Only the
    roots move (elbows, wrists, knees, ankles are better determined than the roots that hang off
    them). Returns the joints, the conditioned covariances and the largest shoulder / hip move (F,).
    """
    out = joints.copy()
    cov = cov.copy()
    # Both pairs at once: axis 1 = (shoulders, hips).
    ia, ib = [J["left_shoulder"], J["left_hip"]], [J["right_shoulder"], J["right_hip"]]
    ka, kb = [0, 2], [1, 3]
    width = np.array([body.shoulder_width, body.hip_width])
    a0, b0 = joints[:, ia], joints[:, ib]  # (F, 2, 3)
    a, b = a0, b0
    Sa, Sb = cov[:, ka], cov[:, kb]  # (F, 2, 3, 3)
    S = Sa + Sb
    good = np.isfinite(a0).all(-1) & np.isfinite(b0).all(-1) & np.isfinite(S).all(axis=(-1, -2))
    for _ in range(2):
        diff = a - b
        dist = _norm(diff)
        u = diff / dist[..., None]
        g = dist - width
        sq = _dot(u, np.einsum("fkij,fkj->fki", S, u))
        with np.errstate(invalid="ignore", divide="ignore"):
            lam = np.where(good & (sq > 0), g / sq, 0.0)
        a = a - _nan0(np.einsum("fkij,fkj->fki", Sa, u) * lam[..., None])
        b = b + _nan0(np.einsum("fkij,fkj->fki", Sb, u) * lam[..., None])
    u = _unit(a - b)
    sa, sb = np.einsum("fkij,fkj->fki", Sa, u), np.einsum("fkij,fkj->fki", Sb, u)
    sq = np.where(good, _dot(u, sa + sb), 1.0)[..., None, None]
    g4 = good[..., None, None]
    cov[:, ka] = np.where(g4, Sa - sa[..., :, None] * sa[..., None, :] / sq, Sa)
    cov[:, kb] = np.where(g4, Sb - sb[..., :, None] * sb[..., None, :] / sq, Sb)
    out[:, ia] = np.where(good[..., None], a, a0)
    out[:, ib] = np.where(good[..., None], b, b0)
    moved = np.where(good, np.maximum(_norm(a - a0), _norm(b - b0)), 0.0)
    return out, cov, (moved[:, 0], moved[:, 1])


def _plane_sigmas(Sa: np.ndarray, Sb: np.ndarray, n: np.ndarray, towards: np.ndarray, h: float, half: float,
                  floor: float) -> tuple[np.ndarray, np.ndarray]:
    """Std of a mid-plane's distance at the navel, and of the base point along the torso, metres.

    The base point ``p = (a + b) / 2`` has covariance ``(Sa + Sb) / 4``; the line ``n = unit(a - b)``
    turns by ``P (da - db) / (2 half)`` (P = projector orthogonal to n), which moves the plane at the
    navel (about ``y = h unit(towards)`` from p) by ``y . P (da - db) / (2 half)``.
    """
    Sp = (Sa + Sb) / 4.0
    y = h * _unit(towards)
    P = _EYE3 - n[:, :, None] * n[:, None, :]
    Py = np.einsum("fij,fj->fi", P, y)
    var_plane = np.einsum("fi,fij,fj->f", n, Sp, n) + np.einsum("fi,fij,fj->f", Py, Sa + Sb, Py) / (4 * half**2)
    u = _unit(towards)
    var_along = np.einsum("fi,fij,fj->f", u, Sp, u)
    fl = floor**2 / 2.0
    return (np.sqrt(np.maximum(_nanto(var_plane, fl), fl)),
            np.sqrt(np.maximum(_nanto(var_along, fl), fl)))


def _choice_terms(o2: np.ndarray, g_fwd: np.ndarray, g_rms: np.ndarray, sg: np.ndarray, guess_ok: np.ndarray,
                  o_max: float, sg_floor: float, options: "TorsoOptions") -> np.ndarray:
    """Energy added to the two mirror candidates (F, 2) for their choice only (chi-square units).

    ``o2 (F, 2)``: the candidates' forward offsets from p1p2 (m); ``g_fwd (F,)``: ``fwd . (p0 - g)``,
    so that ``g_fwd + o2`` is the candidate's forward distance from the guess; ``g_rms (F,)`` the
    guess' ray rms (m); ``sg_floor`` its floor ``navel_guess_sigma (h1 + h2)``.

    - ``choice_guess_forward_sigma`` (``c``): the guess' forward component is less trustworthy than
      its others. The image guess interpolates between the neck and the pelvis in each view (a point
      of the chord, in front of a bowed spine's bend) and its neck end sits where the head leaves the
      trunk, forward of the spine when the trunk bows; its per-view errors share that bias, so they
      do not average out as ``rms / sqrt(2 n - 3)``. Along the body's forward axis its variance gets
      ``c^2 max(0, rms^2 - sg_floor^2)`` added (the views' scatter beyond the floor, not divided by
      the views: exact data, rms 0, are unchanged).
    - ``choice_extension_prior``: an extension (navel in front of p1p2) costs ``(o / o_max)^2``,
      o_max the offset of a ``max_backward_bow`` extension: with no evidence either way (both
      candidates fit the mid-planes, the guess is ambiguous along forward) the flexion wins, trunks
      flexing far more often and further than they extend. One unit at ``max_backward_bow``.
    """
    add = np.zeros_like(o2)
    if options.choice_guess_forward_sigma > 0:
        sf2 = options.choice_guess_forward_sigma**2 * np.maximum(g_rms**2 - sg_floor**2, 0.0)
        wg = np.where(guess_ok, 1.0 / sg**2, 0.0)
        dw = np.where(guess_ok, 1.0 / (sg**2 + sf2), 0.0) - wg  # <= 0: part of the forward weight removed
        d = g_fwd[:, None] + o2
        add = add + dw[:, None] * d * d
    if options.choice_extension_prior and options.forward_bow_prior:
        add = add + (np.maximum(o2, 0.0) / o_max) ** 2
    return np.where(np.isfinite(add), add, 0.0)


def _circle_basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (F, 3) orthogonal to unit ``axis`` (F, 3) and to each other."""
    helper = np.where((np.abs(axis[:, 0]) < 0.9)[:, None], np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    e1 = _unit(_cross(axis, helper))
    return e1, _cross(axis, e1)


@_quiet
def solve_torso_robust(joints: np.ndarray, reasons: np.ndarray, navel_guess: np.ndarray, body: Body,
                       options: TorsoOptions = TorsoOptions(), *, joint_sigma_m: np.ndarray | None = None,
                       navel_guess_rms_m: np.ndarray | None = None,
                       navel_guess_views: np.ndarray | None = None,
                       root_cov_m2: np.ndarray | None = None, frames: np.ndarray | None = None,
                       prior: "SequencePrior | None" = None) -> TorsoSolution:
    """The navel as the model-consistent point best supported by both mid-planes and the guess.

    ``frames (F,)`` (frame numbers, in order) and ``prior`` (the previous call's last frame,
    :func:`sequence_prior`) enable the temporal choice between the mirror candidates
    (``TorsoOptions.temporal``); without them frames are independent.

    Parameters
    ----------
    joints, reasons, navel_guess, body, options
        As :func:`solve_torso_paper`.
    joint_sigma_m : (F,) float64, optional
        Per-frame estimate of the limb joints' noise, metres (e.g. the rms plane residual of the
        limbs); floored at ``options.min_joint_sigma_m``.
    navel_guess_rms_m, navel_guess_views : (F,) optional
        The guess' triangulation rms (metres) and number of views, for its uncertainty.
    root_cov_m2 : (F, 4, 3, 3) float64, optional
        Covariances of left/right shoulder, left/right hip (:attr:`solver.limbs.LimbSolution.root_cov_m2`).
        When given, (a) the shoulders (hips) are first moved to the model's width ``2l`` (hip width)
        by the covariance-weighted least change (the worse-determined joint moves more; two
        linearised steps), and (b) the mid-plane and sphere uncertainties below are propagated from
        them instead of the isotropic ``joint_sigma_m``.

    Notes
    -----
    1. With ``root_cov_m2``: shoulders to the model width 2l, hips to hip_width, by the
       covariance-weighted least change (``_width_constraint``).
    2. Model: the navel ``x`` is at ``h1`` from p1 and ``h2`` from p2, so it lies on the circle
       ``x(t) = p0 + rho (cos t e1 + sin t e2)`` in the connection plane (3), ``rho^2 = h1^2 -
       |p0 - p1|^2`` (if the spheres do not meet, the torso is stretched or squashed beyond the
       model and ``x = p0``, the point nearest both spheres on p1p2). On the circle ``t`` minimises
       ``E(t) = r1^2 / s1^2 + r2^2 / s2^2 + |x - g|^2 / sg^2`` with ``r1 = n1.(x - p1)``,
       ``r2 = n2.(x - p2)`` (mid-plane distances (1), (2); g the triangulated guess), plus the
       one-sided anatomical term (``forward_bow_prior``). ``E`` is a trigonometric polynomial of
       degree 2 in ``t``: evaluated at ``options.samples`` angles (global), refined by at most
       ``options.newton_steps`` safeguarded Newton steps. This holds the paper's three cases at
       once: twisted (the mid-planes pick one point of the circle), lateral and upright (both
       mid-planes pass through two mirror points; the guess picks one: the paper's ``+-`` rule).
    3. ``options.soft_spheres_steps`` Gauss-Newton steps with the spheres soft
       (``_soft_sphere_refine``; without the anatomical term, so exact data stay exact).
    4. Correction: each mid-plane is turned about its base point by the smallest rotation that
       makes it pass through ``x`` (``n' = unit(n - (n.r) r)``, r = unit(x - p)); shoulders become
       ``p1 +- l n1'``, hips ``p2 +- w n2'`` (the limbs follow only with
       ``options.corrections_move_limbs``).
    5. Posture label: the paper's two tests applied to the corrected torso, "zero" when not
       significant given the propagated noise (``adaptive_labels``), never below the paper's
       thresholds.

    Uncertainties: from ``root_cov_m2`` (``_plane_sigmas``), else isotropic: with joint noise
    ``s``, ``s1^2 = s^2 / 2 (1 + (h1 / l)^2)`` (p1 off the plane by ``s / sqrt 2``, the shoulder line
    turned by ``s / (sqrt 2 l)``, moving the plane at the navel by ``h1`` times that), likewise ``s2``
    with h2 and the hip half-width. ``sg``: the guess' triangulation error from its ray rms
    (``rms sqrt(3 / (2 (2 n - 3)))`` per axis), but at least ``options.navel_guess_sigma (h1 + h2)``.
    Diagnostics' correction sizes count the width step and the turn together.
    """
    F = len(joints)
    h1, h2 = body.h1, body.h2
    l, w = body.shoulder_half, body.hip_half
    limb_joints = joints
    cov = None
    if root_cov_m2 is not None and options.width_constraint:
        joints, cov, _ = _width_constraint(joints, root_cov_m2, body)
    elif root_cov_m2 is not None:
        cov = root_cov_m2
    joints, reasons = _base_reasons(joints, reasons)
    fr = _frame(joints, body)
    ok = fr.ok & np.isfinite(fr.p0).all(-1)
    axis = _unit(np.where(ok[:, None], fr.conn_normal, np.array([0.0, 0.0, 1.0])))
    e1, e2 = _circle_basis(axis)
    rho2 = h1**2 - _dot(fr.p0 - fr.p1, fr.p0 - fr.p1)
    rho = np.sqrt(np.where(ok & (rho2 > 0), rho2, 0.0))

    s = np.full(F, options.min_joint_sigma_m) if joint_sigma_m is None else \
        np.maximum(_nanto(joint_sigma_m, options.min_joint_sigma_m), options.min_joint_sigma_m)
    s1 = np.sqrt(s**2 / 2.0 * (1.0 + (h1 / l) ** 2))
    s2 = np.sqrt(s**2 / 2.0 * (1.0 + (h2 / w) ** 2))
    sr1 = sr2 = s / np.sqrt(2.0)
    if cov is not None:
        s1, sr1 = _plane_sigmas(cov[:, 0], cov[:, 1], fr.n1, fr.p2 - fr.p1, h1, l, options.min_joint_sigma_m)
        s2, sr2 = _plane_sigmas(cov[:, 2], cov[:, 3], fr.n2, fr.p1 - fr.p2, h2, w, options.min_joint_sigma_m)
    guess_ok = np.all(np.isfinite(navel_guess), axis=-1)
    sg = np.full(F, options.navel_guess_sigma * (h1 + h2))
    if navel_guess_rms_m is not None and navel_guess_views is not None:
        n = np.asarray(navel_guess_views, float)
        with np.errstate(invalid="ignore", divide="ignore"):
            est = np.asarray(navel_guess_rms_m) * np.sqrt(3.0 / (2.0 * np.maximum(2.0 * n - 3.0, 1.0)))
        sg = np.maximum(sg, _nanto(est, 0.0))
    wg = np.where(guess_ok, 1.0 / sg**2, 0.0)
    g = np.where(guess_ok[:, None], navel_guess, 0.0)

    # Residuals are affine in (cos t, sin t): r = a + b cos t + c sin t.
    def affine(nv: np.ndarray, base: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return _dot(nv, fr.p0 - base), rho * _dot(nv, e1), rho * _dot(nv, e2)

    terms = [tuple(_nan0(v)[:, None] for v in affine(fr.n1, fr.p1) + (1.0 / s1**2,)),
             tuple(_nan0(v)[:, None] for v in affine(fr.n2, fr.p2) + (1.0 / s2**2,))]
    # |x - g|^2 = |p0 - g|^2 + rho^2 - 2 rho (cos t (g - p0).e1 + sin t (g - p0).e2): linear part only.
    gx = _nan0(rho * _dot(g - fr.p0, e1) * wg)[:, None]
    gy = _nan0(rho * _dot(g - fr.p0, e2) * wg)[:, None]

    # The quadratic part as a trigonometric polynomial of degree 2 (one set of coefficients per
    # frame): sum wt (a + b cos t + c sin t)^2 - 2 (gx cos t + gy sin t)
    #   = K0 + P cos t + Q sin t + U cos 2t + V sin 2t.
    K0 = sum(wt * (a * a + (b * b + c * c) / 2.0) for a, b, c, wt in terms)
    P = sum(2.0 * wt * a * b for a, b, c, wt in terms) - 2.0 * gx
    Q = sum(2.0 * wt * a * c for a, b, c, wt in terms) - 2.0 * gy
    U = sum(wt * (b * b - c * c) / 2.0 for a, b, c, wt in terms)
    V = sum(wt * b * c for a, b, c, wt in terms)

    def energy(t: np.ndarray, c: "tuple | None" = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """E, dE/dt, d2E/dt2 at angles t (F, K) (up to a constant); ``c`` = the coefficients
        (K0, P, Q, U, V, bx, by) broadcast against t (default: all frames, (F, 1) each)."""
        K0_, P_, Q_, U_, V_, bx_, by_ = (K0, P, Q, U, V, bx[:, None], by[:, None]) if c is None else c
        ct, st = np.cos(t), np.sin(t)
        c2, s2 = ct * ct - st * st, 2.0 * st * ct
        p1, q1, u2, v2 = P_ * ct + Q_ * st, Q_ * ct - P_ * st, U_ * c2 + V_ * s2, V_ * c2 - U_ * s2
        E = K0_ + p1 + u2
        dE = q1 + 2.0 * v2
        d2E = -p1 - 4.0 * u2
        if bow_prior:
            o = bx_ * ct + by_ * st  # navel offset along "forward"
            do = by_ * ct - bx_ * st
            ex = o - o_max
            op = np.maximum(ex, 0.0)
            wop = wb * op
            E = E + wop * op
            dE = dE + 2.0 * wop * do
            d2E = d2E + 2.0 * wb * ((ex > 0) * do * do - op * o)
        return E, dE, d2E

    # Anatomical tie-break (robust torso only): a forward bow by beta puts the navel behind the line
    # p1p2 by h1 h2 sin(beta) / D (forward = up x left, D = |p1 - p2|), a backward bow in front of it,
    # and trunks extend backward much less than they flex forward. So a navel more than the offset of
    # a ``max_backward_bow`` extension in front of p1p2 is penalised (one-sided, angular scale
    # ``backward_bow_sigma``); within it the guess alone decides. The penalty only chooses the basin:
    # the soft-sphere refinement below leaves it out, so exact data stay exact.
    fwd = _unit(_cross(fr.p1 - fr.p2, fr.n1))
    bx, by = _nan0(rho * _dot(fwd, e1)), _nan0(rho * _dot(fwd, e2))
    bmax = options.max_backward_bow
    d_model = np.sqrt(h1**2 + h2**2 + 2 * h1 * h2 * np.cos(bmax))
    o_max = h1 * h2 * np.sin(bmax) / d_model
    sigma_o = h1 * h2 * np.cos(bmax) / d_model * options.backward_bow_sigma
    wb = 1.0 / sigma_o**2
    bow_prior = options.forward_bow_prior

    K = options.samples
    grid = np.linspace(0.0, 2 * np.pi, K, endpoint=False)[None, :].repeat(F, 0)
    E0, _, _ = energy(grid)
    # Two candidates per frame: the best sample in front of p1p2 and the best behind it (the
    # mirror minima of the lateral / upright cases), each refined by Newton below.
    o_grid = bx[:, None] * np.cos(grid) + by[:, None] * np.sin(grid)
    rows = np.arange(F)
    i_front = np.argmin(np.where(o_grid >= 0, E0, np.inf), axis=1)
    i_back = np.argmin(np.where(o_grid < 0, E0, np.inf), axis=1)
    i_best = np.argmin(E0, axis=1)
    i_back = np.where(np.isfinite(E0[rows, i_back]) & np.any(o_grid < 0, axis=1), i_back, i_best)
    i_front = np.where(np.any(o_grid >= 0, axis=1), i_front, i_best)
    t = np.stack([grid[rows, i_front], grid[rows, i_back]], axis=1)
    step_max = 2 * np.pi / K
    # One evaluation per step: the trial point's E, dE, d2E are kept where it is accepted. Newton
    # runs on the candidates (frame, front / back) still moving, flattened: one whose last step
    # was rejected or below 1e-15 rad would repeat it (the same state gives the same step).
    E, dE, d2E = energy(t)
    shape = t.shape
    t, E, dE, d2E = t.ravel(), E.ravel(), dE.ravel(), d2E.ravel()
    coef_all = tuple(np.repeat(np.broadcast_to(v, (F, 1)), 2, axis=1).ravel() for v in (K0, P, Q, U, V, bx[:, None], by[:, None]))
    act = np.arange(t.size)
    coef = coef_all
    ta, Ea, dEa, d2Ea = t, E, dE, d2E
    for _ in range(options.newton_steps):
        step = np.where(d2Ea > 0, -dEa / np.where(d2Ea > 0, d2Ea, 1.0), -np.sign(dEa) * step_max)
        t_new = ta + np.minimum(np.maximum(step, -step_max), step_max)
        E_new, dE_new, d2E_new = energy(t_new, coef)
        accept = E_new <= Ea
        moving = accept & (np.abs(t_new - ta) > 1e-15)
        if not moving.any():
            break  # converged everywhere (at most newton_steps steps)
        idx = act[moving]
        t[idx], E[idx], dE[idx], d2E[idx] = t_new[moving], E_new[moving], dE_new[moving], d2E_new[moving]
        if moving.all():
            ta, Ea, dEa, d2Ea = t_new, E_new, dE_new, d2E_new
        else:
            act = idx
            coef = tuple(v[act] for v in coef_all)
            ta, Ea, dEa, d2Ea = t[act], E[act], dE[act], d2E[act]
    t, E = t.reshape(shape), E.reshape(shape)
    o2 = bx[:, None] * np.cos(t) + by[:, None] * np.sin(t)  # (F, 2) forward offsets, metres
    cv = options.choice_plane_variance_scale
    if cv != 1.0:
        # The choice between the two candidates (found above with the propagated variances) weighs
        # the mid-planes with calibrated variances: the first-order propagation understates them
        # (measured ~1.4-2x, see TorsoOptions), and overconfident planes turn their noise into a
        # preference for one mirror candidate. Only the choice changes, never a candidate's position.
        wt_scale = 1.0 / cv - 1.0
        dK0 = sum(wt * (a * a + (b * b + c * c) / 2.0) for a, b, c, wt in terms)
        dP = sum(2.0 * wt * a * b for a, b, c, wt in terms)
        dQ = sum(2.0 * wt * a * c for a, b, c, wt in terms)
        dU = sum(wt * (b * b - c * c) / 2.0 for a, b, c, wt in terms)
        dV = sum(wt * b * c for a, b, c, wt in terms)
        ct_, st_ = np.cos(t), np.sin(t)
        E = E + wt_scale * (dK0 + dP * ct_ + dQ * st_ + dU * (ct_ * ct_ - st_ * st_) + dV * (2.0 * st_ * ct_))
    if options.choice_guess_forward_sigma > 0 or options.choice_extension_prior:
        g_rms = np.zeros(F) if navel_guess_rms_m is None else _nanto(np.asarray(navel_guess_rms_m, float), 0.0)
        E = E + _choice_terms(o2, _dot(fwd, fr.p0 - g), g_rms, sg, guess_ok, o_max,
                              options.navel_guess_sigma * (h1 + h2), options)
    choice = np.argmin(E, axis=1)  # the lower energy: the single-frame rule
    message = np.where(ok[:, None], _nan_pinf0(E - np.min(E, axis=1, keepdims=True)), np.nan)
    if options.temporal and (F > 1 or prior is not None) and frames is not None:
        choice, message = _temporal_choice(E, o2, choice, ok, fr, np.asarray(frames), prior, body, options)
    t = t[rows, choice]
    navel_forward = np.where(ok, o2[rows, choice], np.nan)
    x = fr.p0 + rho[:, None] * (np.cos(t)[:, None] * e1 + np.sin(t)[:, None] * e2)
    if options.soft_spheres_steps > 0:
        x = _soft_sphere_refine(x, fr, body, sr1, sr2, s1, s2, np.where(guess_ok[:, None], navel_guess, np.nan), sg,
                                options.soft_spheres_steps)
    navel = np.where(ok[:, None], x, np.nan)

    # Corrections: turn each mid-plane minimally to contain the navel.
    def turned(nv: np.ndarray, base: np.ndarray) -> np.ndarray:
        r = _unit(navel - base)
        new = _unit(nv - _dot(nv, r)[:, None] * r)
        return np.where(np.all(np.isfinite(new), axis=-1)[:, None], new, nv)

    n1_new, n2_new = turned(fr.n1, fr.p1), turned(fr.n2, fr.p2)
    zero3 = np.zeros((F, 3))
    joints, _, _ = _apply_corrections(joints, fr, body, n1_new, n2_new, zero3, zero3, ok,
                                      move_limbs=options.corrections_move_limbs)
    # Correction sizes: width step and turn together, against the limb stage's roots.
    moved = _nan0(_norm(joints - limb_joints, axis=-1))
    cc = np.where(ok, np.maximum(moved[:, J["left_shoulder"]], moved[:, J["right_shoulder"]]), 0.0)
    cw = np.where(ok, np.maximum(moved[:, J["left_hip"]], moved[:, J["right_hip"]]), 0.0)

    m_new = _cross(n1_new, n2_new)
    sin_new = _norm(m_new, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos_new = np.where(sin_new > 0, _dot(m_new, fr.p1 - fr.p2) / (sin_new * _norm(fr.p1 - fr.p2, axis=-1)), 0.0)
    thr_sin = np.full(F, options.parallel_threshold)
    thr_cos = np.full(F, options.line_plane_threshold)
    if options.adaptive_labels:
        # Noise of the shoulder / hip line directions (radians, per axis), hence of sin(theta); the
        # direction of m = n1 x n2, hence cos(phi), is as uncertain as sin(theta) relative to |m|.
        s_theta = np.sqrt((s / (np.sqrt(2.0) * l)) ** 2 + (s / (np.sqrt(2.0) * w)) ** 2)
        if cov is not None:
            # From the (width-conditioned) root covariances: a line a - b of length 2 half turns by
            # P (da - db) / (2 half); per axis orthogonal to it, tr(P (Sa + Sb) P) / 2 / (2 half)^2.
            def line_var(Sa: np.ndarray, Sb: np.ndarray, n: np.ndarray, half: float) -> np.ndarray:
                P = _EYE3 - n[:, :, None] * n[:, None, :]
                return np.trace(P @ (Sa + Sb) @ P, axis1=1, axis2=2) / 2.0 / (2.0 * half) ** 2
            s_theta = np.sqrt(_nan0(line_var(cov[:, 0], cov[:, 1], fr.n1, l) + line_var(cov[:, 2], cov[:, 3], fr.n2, w)))
        # Tests at the 1 % level: |m| of two noisy unit vectors that are parallel is Rayleigh
        # (1 % beyond 3.03 sigma); cos(phi) about Gaussian (1 % beyond 2.58 sigma).
        thr_sin = np.maximum(thr_sin, options.label_k_sin * s_theta)
        thr_cos = np.maximum(thr_cos, options.label_k_cos * s_theta / np.maximum(sin_new, s_theta))
    label = np.where(sin_new < thr_sin, "upright",
                     np.where(np.abs(cos_new) < thr_cos, "lateral", "twisted")).astype(object)
    reasons = reasons.copy()
    reasons[:, J["navel"]] = np.where(fr.ok & ~ok, "torso degenerate: neck and pelvis coincide", reasons[:, J["navel"]])
    sol = _finish(joints, reasons, fr, navel, label, cc, cw, navel_guess, body)
    sol.diagnostics["torso_spheres_meet"] = np.where(fr.ok, rho2 > 0, False)
    sol.diagnostics["navel_guess_sigma_m"] = np.where(guess_ok, sg, np.nan)
    sol.diagnostics["torso_navel_forward_m"] = navel_forward
    sol.diagnostics["torso_mirror_forward_m"] = np.where(ok[:, None], o2, np.nan)
    sol.diagnostics["torso_mirror_message"] = np.where(ok[:, None], message, np.nan)
    sol.diagnostics["torso_mirror_energy_gap"] = np.where(ok, np.abs(E[:, 0] - E[:, 1]), np.nan)
    return sol


@dataclass(frozen=True)
class SequencePrior:
    """The last solved frame of a previous :func:`solver.solve` call, for the next call's temporal
    choice of the navel's mirror candidate (see ``TorsoOptions.temporal``).

    Attributes
    ----------
    frame : int
        Its frame number.
    navel_forward_m : float
        The chosen navel's forward offset from the line p1p2 (metres, + = in front).
    candidates_m : (2,) float64
        Forward offsets of both mirror candidates of that frame, metres.
    message : (2,) float64
        Their accumulated costs (chi-square units, min 0): the Viterbi's forward message.
    neck_m, pelvis_m, shoulder_line, hip_line : (3,) float64
        p1, p2 (metres) and the unit left-minus-right shoulder / hip lines (link test).
    """

    frame: int
    navel_forward_m: float
    candidates_m: np.ndarray
    message: np.ndarray
    neck_m: np.ndarray
    pelvis_m: np.ndarray
    shoulder_line: np.ndarray
    hip_line: np.ndarray


def _linked(p1a, p2a, n1a, n2a, p1b, p2b, n1b, n2b, gap, body: Body, options: TorsoOptions) -> np.ndarray:
    """Whether two frames ``gap`` apart (arrays broadcast) belong to one smooth motion."""
    move = options.link_max_move * (body.h1 + body.h2) * gap
    cos_turn = np.cos(np.minimum(options.link_max_turn * gap, np.pi))
    with np.errstate(invalid="ignore"):
        return ((gap >= 1) & (gap <= options.link_max_gap)
                & (_norm(p1a - p1b, axis=-1) < move) & (_norm(p2a - p2b, axis=-1) < move)
                & (_dot(n1a, n1b) > cos_turn) & (_dot(n2a, n2b) > cos_turn))


def _temporal_choice(E: np.ndarray, o2: np.ndarray, choice: np.ndarray, ok: np.ndarray, fr: "_Frame",
                     frames: np.ndarray, prior: "SequencePrior | None", body: Body,
                     options: TorsoOptions) -> np.ndarray:
    """2-state Viterbi over linked consecutive frames (see ``TorsoOptions.temporal``)."""
    F = E.shape[0]
    cost = np.where(ok[:, None], E - np.min(E, axis=1, keepdims=True), 0.0)
    cost = _nan_pinf0(cost)
    gap = np.zeros(F)
    gap[1:] = np.diff(frames.astype(float))
    link = np.zeros(F, bool)
    link[1:] = ok[1:] & ok[:-1] & _linked(fr.p1[1:], fr.p2[1:], fr.n1[1:], fr.n2[1:], fr.p1[:-1], fr.p2[:-1],
                                          fr.n1[:-1], fr.n2[:-1], gap[1:], body, options)
    s2 = options.temporal_sigma_m ** 2
    start = np.zeros(2)
    if prior is not None and F and ok[0]:
        g0 = float(frames[0] - prior.frame)
        if bool(_linked(fr.p1[0], fr.p2[0], fr.n1[0], fr.n2[0], prior.neck_m, prior.pelvis_m, prior.shoulder_line,
                        prior.hip_line, g0, body, options)):
            # The previous call's forward message: both of its candidates with their accumulated
            # costs (its emitted choice is not forced on this call: later evidence may outweigh it).
            cand = np.asarray(prior.candidates_m, float)
            msg = np.asarray(prior.message, float)
            start = np.min(msg[None, :] + (o2[0][:, None] - cand[None, :]) ** 2 / (s2 * g0), axis=1)
    message = cost.copy()  # forward messages (F, 2): accumulated cost of each candidate, min 0
    if not np.any(link) and not np.any(start):
        return choice, message
    acc = cost[0] + start
    message[0] = acc - acc.min()
    back = np.zeros((F, 2), int)
    for i in range(1, F):  # two states: a few scalar operations per frame
        if link[i]:
            trans = (o2[i][:, None] - o2[i - 1][None, :]) ** 2 / (s2 * gap[i])  # [now, before]
            tot = acc[None, :] + trans
            back[i] = np.argmin(tot, axis=1)
            acc = cost[i] + tot[[0, 1], back[i]]
        else:
            back[i] = int(np.argmin(acc))
            acc = cost[i] + acc[back[i]]
        acc = acc - acc.min()
        message[i] = acc
    out = np.empty(F, int)
    out[-1] = int(np.argmin(acc))
    for i in range(F - 1, 0, -1):
        out[i - 1] = back[i, out[i]]
    # Unlinked frames keep their own best (the backtrack gives exactly that where not linked to
    # anything, up to ties).
    return out, message


def sequence_prior(poses, previous: "SequencePrior | None" = None) -> "SequencePrior | None":
    """The :class:`SequencePrior` of the last frame of ``poses`` (a :class:`solver.pose.Poses`)
    whose torso was solved; ``previous`` when none was."""
    fwd = poses.diagnostics.get("torso_navel_forward_m")
    if fwd is None:
        return previous
    j = poses.joints_m
    n1 = j[:, J["left_shoulder"]] - j[:, J["right_shoulder"]]
    n2 = j[:, J["left_hip"]] - j[:, J["right_hip"]]
    good = np.isfinite(fwd) & np.all(np.isfinite(j[:, [J["neck"], J["pelvis"], J["navel"]]]), axis=(1, 2)) \
        & np.all(np.isfinite(n1), -1) & np.all(np.isfinite(n2), -1)
    if not np.any(good):
        return previous
    k = int(np.nonzero(good)[0][-1])
    cand = poses.diagnostics["torso_mirror_forward_m"][k].copy()
    msg = poses.diagnostics["torso_mirror_message"][k].copy()
    if not (np.all(np.isfinite(cand)) and np.all(np.isfinite(msg))):
        cand, msg = np.array([fwd[k], fwd[k]]), np.zeros(2)
    return SequencePrior(int(poses.frames[k]), float(fwd[k]), cand, msg, j[k, J["neck"]].copy(), j[k, J["pelvis"]].copy(),
                         n1[k] / _norm(n1[k]), n2[k] / _norm(n2[k]))


__all__ = ["SequencePrior", "TorsoOptions", "TorsoSolution", "sequence_prior", "solve_torso_paper", "solve_torso_robust"]
