"""``solve``: observations of many frames -> 15 joints per frame, by the closed form of §2.2-§2.3.

Vectorised over frames (no per-frame Python loop): limbs first (:mod:`solver.limbs`), then the
torso (:mod:`solver.torso`, ``"robust"`` by default or the paper's ``"paper"``).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from ._arrays import nan0 as _nan0
from ._arrays import nanmedian_rows
from .body import Body
from .camera import Rig
from .errors import InputError
from .gating import GatingOptions, fix_swapped_pairs, gate_reach, gate_widths
from .limbs import _LIMB_JOINT_IDX, LimbOptions, solve_limbs
from .names import JOINT_INDEX, JOINTS, LIMB_JOINTS, LIMBS, POINT_INDEX, SEGMENTS
from .observations import Observations
from .pose import Poses
from .torso import SequencePrior, TorsoOptions, solve_torso_paper, solve_torso_robust
from .torso3 import ThreeRootOptions, solve_three_roots

log = logging.getLogger(__name__)

TORSO_METHODS = ("robust", "paper")


@dataclass(frozen=True)
class SolverOptions:
    """Options of :func:`solve`.

    Attributes
    ----------
    torso : str
        ``"robust"`` (default; :func:`solver.torso.solve_torso_robust`) or ``"paper"`` (the paper's
        three cases with fixed thresholds, :func:`solver.torso.solve_torso_paper`).
    limbs : LimbOptions
        Conditioning limits and length priors of the limb stage.
    torso_options : TorsoOptions
        Thresholds (paper) and uncertainties (robust) of the torso stage.
    gating : GatingOptions
        Plausibility checks against the body model (:mod:`solver.gating`), run on the limbs before
        the torso and on all 15 joints after it.
    three_roots : ThreeRootOptions
        The torso of frames with one shoulder or hip unknown (:mod:`solver.torso3`; robust torso only).
    """

    torso: str = "robust"
    limbs: LimbOptions = field(default_factory=LimbOptions)
    torso_options: TorsoOptions = field(default_factory=TorsoOptions)
    gating: GatingOptions = field(default_factory=GatingOptions)
    three_roots: ThreeRootOptions = field(default_factory=ThreeRootOptions)

    def __post_init__(self) -> None:
        if self.torso not in TORSO_METHODS:
            raise ValueError(f"SolverOptions.torso is {self.torso!r}; choose one of {', '.join(TORSO_METHODS)}")


_LIMB_IDX_FLAT = _LIMB_JOINT_IDX.ravel()
_END_PTS = [POINT_INDEX[LIMB_JOINTS[l][0]] for l in LIMBS]  # each limb's end point (wrist / ankle)


def _finite_rms(values: np.ndarray) -> np.ndarray:
    """Row-wise rms (F,) of the finite entries of (F, K); NaN for rows without any."""
    ok = np.isfinite(values)
    n = ok.sum(axis=1)
    sq = np.where(ok, values, 0.0) ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.sqrt(sq.sum(axis=1) / np.maximum(n, 1)), np.nan)


def _three_root_torso(joints: np.ndarray, reasons: np.ndarray, guess: np.ndarray, guess_sig: np.ndarray, body: Body,
                      options: ThreeRootOptions, noise: np.ndarray) -> tuple:
    """Fill the navel (and the missing root with its pair's midpoint) of the frames whose torso
    stage lacked exactly one shoulder / hip (:func:`solver.torso3.solve_three_roots`).

    Returns the joints, the reasons, per frame 0 (not used), 1 (navel only) or 2 (navel, root and
    neck / pelvis) for the diagnostics' ``torso_three_roots``, and the
    :class:`solver.torso3.ThreeRootSolution` (None where no frame needed it).
    """
    used = np.zeros(len(joints), int)
    nav = JOINT_INDEX["navel"]
    todo = ~np.all(np.isfinite(joints[:, nav]), -1)
    if not todo.any():
        return joints, reasons, used, None
    sol = solve_three_roots(np.where(todo[:, None, None], joints, np.nan), guess, guess_sig, body, options,
                            noise_m=noise)
    three = sol.missing >= 0
    if not three.any():
        return joints, reasons, used, sol
    joints, reasons = joints.copy(), reasons.copy()
    got_navel = three & np.all(np.isfinite(sol.navel_m), -1)
    got_root = got_navel & np.all(np.isfinite(sol.root_m), -1)
    joints[got_navel, nav] = sol.navel_m[got_navel]
    reasons[got_navel, nav] = ""
    fail = three & ~got_navel
    reasons[fail, nav] = sol.reason[fail]
    roots = ("left_shoulder", "right_shoulder", "left_hip", "right_hip")
    for i in np.nonzero(got_root)[0]:
        r = roots[sol.missing[i]]
        m = "neck" if sol.missing[i] < 2 else "pelvis"
        joints[i, JOINT_INDEX[r]] = sol.root_m[i]
        joints[i, JOINT_INDEX[m]] = sol.pair_mid_m[i]
        reasons[i, JOINT_INDEX[r]] = ""
        reasons[i, JOINT_INDEX[m]] = ""
    used[got_navel] = 1
    used[got_root] = 2
    return joints, reasons, used, sol


def solve(obs: Observations, rig: Rig, body: Body, *, options: SolverOptions = SolverOptions(),
          prior: SequencePrior | None = None) -> Poses:
    """The 15 joints of every frame of ``obs``.

    Parameters
    ----------
    obs : Observations
        ``F`` frames of ``C`` views (raw pixels, NaN = missing).
    rig : Rig
        The calibration; may hold more cameras than ``obs.cameras`` (the solver uses
        ``rig.subset(obs.cameras)``).
    body : Body
        The subject's dimensions.
    options : SolverOptions
    prior : SequencePrior, optional
        The previous call's last solved frame (``solver.sequence_prior(previous_poses, prior)``):
        on a sequence solved in batches, the robust torso's choice between the navel's mirror
        candidates continues across the batch boundary (``TorsoOptions.temporal``).

    Returns
    -------
    Poses
        ``joints_m (F, 15, 3)`` metres (NaN with a reason where undetermined), ``posture (F,)``,
        ``reasons (F, 15)`` and ``diagnostics``, a flat mapping of (F, ...) arrays:

        - ``segment_views (F, 8)`` int: views whose plane of the segment was used;
        - ``segment_eigen_residual (F, 8)``: ``sum_i (a^T m_i)^2`` (squared sines, dimensionless);
        - ``segment_plane_ratio (F, 8)``: lambda_1 / lambda_2 of ``sum m m^T`` (small = parallel planes);
        - ``segment_plane_rms_m (F, 8)``: rms distance of the segment's solved end joints to its planes, m;
        - ``point_views (F, 5)``, ``point_rms_m (F, 5)``: triangulation of wrists, ankles, navel guess
          (:data:`solver.names.POINTS`), views and rms distance to the rays, m;
        - ``limb_joint_condition (F, 4)``: lambda_min / lambda_max of the elbow / knee plane system;
        - ``limb_straight (F, 4)`` bool: the elbow / knee came from the length fallback (§2.2.3);
        - ``limb_end_inferred (F, 4)`` bool: the wrist / ankle came from the elbow / knee;
        - ``limb_joint_sigma_m (F, 4, 3)``: predicted worst-direction std of (end, middle, root) joint
          per limb, m (first-order covariances; large = the views hardly determine the joint);
        - ``segment_views_rejected (F, 8)``, ``point_views_rejected (F, 5)`` int: views dropped as
          gross outliers (leave-one-out test, :func:`solver.limbs.solve_limbs`);
        - ``joint_sigma_m (F,)``: the frame's joint-noise estimate (rms of the plane residuals), m;
        - ``joint_gated (F, 15)`` bool: removed (NaN, reason given) or recomputed by the plausibility
          gate (:mod:`solver.gating`);
        - ``limb_pairs_swapped (F, 2)`` int: per pair (arms, legs) 1 = its left / right labels
          contradicted the other pair's and were swapped back, -1 = removed as undecidable;
        - ``navel_guess_m (F, 3)``: the triangulated rough navel;
        - with ``options.three_roots.enabled`` (off by default): ``torso_three_roots (F,)`` int, 0 =
          not used, 1 = the navel, 2 = also the missing root and its pair's midpoint came from
          :func:`solver.torso3.solve_three_roots` (they rest on the body model more than a four-root
          torso); ``torso_three_roots_navel_sigma_m``, ``torso_three_roots_root_sigma_m``,
          ``torso_three_roots_chi2`` (F,): its first-order stds (m) and normalised cost;
        - ``torso_*`` and ``navel_guess_distance_m`` (F,): see :class:`solver.torso.TorsoSolution`;
          the robust torso adds ``torso_spheres_meet`` (bool), ``navel_guess_sigma_m``,
          ``torso_navel_forward_m`` (the navel's offset in front of p1p2, m; what
          :func:`solver.sequence_prior` passes on) and ``torso_mirror_energy_gap`` (chi-square
          difference between the two mirror candidates: small = the frame alone cannot tell).

    Raises
    ------
    InputError
        When ``obs`` names a camera that ``rig`` lacks.
    """
    missing = [n for n in obs.cameras if n not in rig.names]
    if missing:
        raise InputError("calibration", f"the observations name camera {missing[0]!r}, which the calibration lacks",
                         f"use a calibration with cameras {', '.join(obs.cameras)}")
    sub = rig.subset(obs.cameras)
    limbs = solve_limbs(obs.segments_px, obs.points_px, sub, body, options.limbs,
                        segment_confidence=obs.segment_confidence)
    sigma = _finite_rms(limbs.diagnostics["segment_plane_rms_m"])
    F = obs.n_frames
    limb_joints, limb_reasons, root_cov = limbs.joints_m, limbs.reasons, limbs.root_cov_m2
    # Predicted std per joint: the limb stage's worst-direction std, at least the frame's noise. The
    # frame's noise here is the median over segments (one wrong segment inflates the rms by itself).
    robust_sigma = nanmedian_rows(limbs.diagnostics["segment_plane_rms_m"])
    robust_sigma0 = np.where(np.isnan(robust_sigma), 0.0, robust_sigma)
    joint_sig = np.repeat(robust_sigma0[:, None], len(JOINTS), axis=1)
    lsig = limbs.diagnostics["limb_joint_sigma_m"]
    lsig = np.where(np.isnan(lsig), 0.0, lsig)
    joint_sig[:, _LIMB_IDX_FLAT] = np.maximum(joint_sig[:, _LIMB_IDX_FLAT], lsig.reshape(F, 12))
    # Suspicion per joint: residuals of its data over the frame's (robust) noise.
    sus = np.zeros((F, len(JOINTS)))
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.maximum(robust_sigma0, options.torso_options.min_joint_sigma_m)[:, None]
        prms = limbs.diagnostics["point_rms_m"] / scale
        srms = limbs.diagnostics["segment_plane_rms_m"] / scale
    # Per limb: end <- its rays' rms, middle <- the worse of both segments' planes, root <- the upper's.
    sus[:, _LIMB_JOINT_IDX[:, 0]] = prms[:, _END_PTS]
    sus[:, _LIMB_JOINT_IDX[:, 1]] = np.fmax(srms[:, 0::2], srms[:, 1::2])
    sus[:, _LIMB_JOINT_IDX[:, 2]] = srms[:, 1::2]
    sus = _nan0(sus)
    # The navel guess' uncertainty as the robust torso takes it (at least a tenth of the trunk).
    guess_sig = np.full(F, options.torso_options.navel_guess_sigma * (body.h1 + body.h2))
    swapped = np.zeros((F, 2), int)
    gated = np.zeros((F, len(JOINTS)), bool)
    gate = options.gating
    axes = limbs.axes
    if gate.enabled:
        # Plane residuals against the frame's noise: a segment whose planes miss its own solved ends
        # by far more than the frame's other segments do has a wrong plane among them; its middle
        # joint (the planes' intersection) and the root placed from it are not emitted.
        limb_joints, limb_reasons = limb_joints.copy(), limb_reasons.copy()
        with np.errstate(invalid="ignore"):
            plane_bad = srms > gate.k_sigma  # srms is in units of the frame's median segment rms
            point_bad = prms[:, _END_PTS] > gate.k_sigma
        for k, limb in enumerate(LIMBS if (plane_bad.any() or point_bad.any()) else ()):
            end_n, mid_n, root_n = LIMB_JOINTS[limb]
            for s_ in (2 * k, 2 * k + 1):
                bad = plane_bad[:, s_] & np.all(np.isfinite(limb_joints[:, JOINT_INDEX[mid_n]]), -1)
                if not np.any(bad):
                    continue
                rms_m = limbs.diagnostics["segment_plane_rms_m"][bad, s_]
                for f_, r_ in zip(np.nonzero(bad)[0], rms_m):
                    why = (f"planes of {SEGMENTS[s_]} disagree with its joints (rms {r_:.3f} m, frame noise "
                           f"{robust_sigma[f_]:.3f} m)")
                    for n_ in (mid_n, root_n):
                        if np.all(np.isfinite(limb_joints[f_, JOINT_INDEX[n_]])):
                            limb_joints[f_, JOINT_INDEX[n_]] = np.nan
                            limb_reasons[f_, JOINT_INDEX[n_]] = why
                            gated[f_, JOINT_INDEX[n_]] = True
            # Likewise a wrist / ankle whose rays miss it by far more: from its elbow / knee instead.
            pb = point_bad[:, k].copy()
            e_, m_ = JOINT_INDEX[end_n], JOINT_INDEX[mid_n]
            pb &= np.all(np.isfinite(limb_joints[:, e_]), -1)
            if np.any(pb):
                lo_axis = limbs.axes[:, 2 * k]
                redo = pb & np.all(np.isfinite(limb_joints[:, m_]), -1) & np.all(np.isfinite(lo_axis), -1)
                L_lo = body.limb_lengths()[k, 0]
                limb_joints[redo, e_] = limb_joints[redo, m_] - L_lo * lo_axis[redo]
                drop = pb & ~redo
                limb_joints[drop, e_] = np.nan
                limb_reasons[drop, e_] = f"rays of {end_n} disagree (rms far above the frame's noise)"
                gated[pb, e_] = True
        # Left / right of arms vs legs, on what the residual checks left (a view that corrupts one
        # arm turns the shoulder line too; its joints are gone by now).
        axes = limbs.axes
        if gate.fix_swaps:
            limb_joints, limb_reasons, swapped = fix_swapped_pairs(limb_joints, limb_reasons, joint_sig, body, gate)
            if np.any(swapped == 1):
                root_cov = None if root_cov is None else root_cov.copy()
                axes, sus, joint_sig, gated = axes.copy(), sus.copy(), joint_sig.copy(), gated.copy()
                for pair, (a, b) in ((0, (0, 1)), (1, (2, 3))):
                    sw = swapped[:, pair] == 1
                    if not np.any(sw):
                        continue
                    if root_cov is not None:
                        root_cov[sw, a], root_cov[sw, b] = root_cov[sw, b].copy(), root_cov[sw, a].copy()
                    sa, sb = [2 * a, 2 * a + 1], [2 * b, 2 * b + 1]
                    axes[np.ix_(sw, sa)], axes[np.ix_(sw, sb)] = axes[np.ix_(sw, sb)].copy(), axes[np.ix_(sw, sa)].copy()
                    ja, jb = list(_LIMB_JOINT_IDX[a]), list(_LIMB_JOINT_IDX[b])
                    for arr in (sus, joint_sig, gated):
                        arr[np.ix_(sw, ja)], arr[np.ix_(sw, jb)] = arr[np.ix_(sw, jb)].copy(), arr[np.ix_(sw, ja)].copy()
        limb_joints, limb_reasons, gated1 = gate_reach(limb_joints, limb_reasons, joint_sig, body, gate, axes=axes, suspicion=sus,
                                              anchor_m=limbs.navel_guess_m, anchor_sigma_m=guess_sig,
                                              anchor_trusted=limbs.diagnostics["point_views"][:, -1] >= 3)
        gated |= gated1
        if gate.widths:
            sv, sr = limbs.diagnostics["segment_views"].copy(), limbs.diagnostics["segment_plane_ratio"].copy()
            for pair, segs in ((0, [1, 3]), (1, [5, 7])):  # the segments follow a swapped pair's labels
                sw = swapped[:, pair] == 1
                sv[np.ix_(sw, segs)], sr[np.ix_(sw, segs)] = sv[np.ix_(sw, segs[::-1])], sr[np.ix_(sw, segs[::-1])]
            limb_joints, limb_reasons, gated3 = gate_widths(limb_joints, limb_reasons, body, gate,
                                                            segment_views=sv, segment_plane_ratio=sr,
                                                            noise_m=robust_sigma0)
            gated |= gated3
    if options.torso == "paper":
        torso = solve_torso_paper(limb_joints, limb_reasons, limbs.navel_guess_m, body, options.torso_options)
    else:
        navel_views = limbs.diagnostics["point_views"][:, -1]
        torso = solve_torso_robust(limb_joints, limb_reasons, limbs.navel_guess_m, body, options.torso_options,
                                   joint_sigma_m=sigma, navel_guess_rms_m=limbs.navel_guess_rms_m,
                                   navel_guess_views=navel_views, root_cov_m2=root_cov,
                                   frames=obs.frames, prior=prior)
    joints = torso.joints_m
    three_used, three = np.zeros(F, int), None
    if options.torso == "robust" and options.three_roots.enabled:
        joints, torso_reasons, three_used, three = _three_root_torso(joints, torso.reasons, limbs.navel_guess_m, guess_sig,
                                                              body, options.three_roots, robust_sigma0)
    else:
        torso_reasons = torso.reasons
    finite = np.all(np.isfinite(joints), axis=-1)
    joints = np.where(finite[..., None], joints, np.nan)
    reasons = np.where(finite, "", torso_reasons).astype(object)
    if gate.enabled:
        joints, reasons, gated2 = gate_reach(joints, reasons, joint_sig, body, gate, axes=axes, suspicion=sus,
                                              anchor_m=limbs.navel_guess_m, anchor_sigma_m=guess_sig,
                                              anchor_trusted=limbs.diagnostics["point_views"][:, -1] >= 3)
        gated |= gated2
        finite = np.all(np.isfinite(joints), axis=-1)
    unexplained = ~finite & (reasons == "")
    if np.any(unexplained):  # a safety net: the stages give every NaN its reason
        log.warning("%d joints undetermined without a specific reason", int(unexplained.sum()))
        reasons = np.where(unexplained, "undetermined", reasons).astype(object)
    diagnostics = dict(limbs.diagnostics)
    diagnostics["joint_sigma_m"] = sigma
    diagnostics["navel_guess_m"] = limbs.navel_guess_m
    diagnostics["joint_gated"] = gated
    diagnostics["limb_pairs_swapped"] = swapped
    diagnostics.update(torso.diagnostics)
    if options.torso == "robust" and options.three_roots.enabled:
        nanF = np.full(F, np.nan)
        diagnostics["torso_three_roots"] = three_used
        diagnostics["torso_three_roots_navel_sigma_m"] = nanF if three is None else three.navel_sigma_m
        diagnostics["torso_three_roots_root_sigma_m"] = nanF if three is None else three.root_sigma_m
        diagnostics["torso_three_roots_chi2"] = nanF if three is None else three.chi2
    posture = np.where(finite[:, JOINTS.index("navel")], torso.posture, None).astype(object)
    return Poses(obs.frames.copy(), joints, reasons, posture, diagnostics)


__all__ = ["SolverOptions", "solve", "TORSO_METHODS"]
