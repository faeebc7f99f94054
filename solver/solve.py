"""``solve``: observations of many frames -> 15 joints per frame, by the closed form of §2.2-§2.3.

Vectorised over frames (no per-frame Python loop): limbs first (:mod:`solver.limbs`), then the
torso (:mod:`solver.torso`, ``"robust"`` by default or the paper's ``"paper"``).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from .body import Body
from .camera import Rig
from .errors import InputError
from .gating import GatingOptions, fix_swapped_pairs, gate_reach
from .limbs import _LIMB_JOINT_IDX, LimbOptions, solve_limbs
from .names import JOINTS
from .observations import Observations
from .pose import Poses
from .torso import TorsoOptions, solve_torso_paper, solve_torso_robust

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
    """

    torso: str = "robust"
    limbs: LimbOptions = field(default_factory=LimbOptions)
    torso_options: TorsoOptions = field(default_factory=TorsoOptions)
    gating: GatingOptions = field(default_factory=GatingOptions)

    def __post_init__(self) -> None:
        if self.torso not in TORSO_METHODS:
            raise ValueError(f"SolverOptions.torso is {self.torso!r}; choose one of {', '.join(TORSO_METHODS)}")


def _finite_rms(values: np.ndarray) -> np.ndarray:
    """Row-wise rms (F,) of the finite entries of (F, K); NaN for rows without any."""
    ok = np.isfinite(values)
    n = ok.sum(axis=1)
    sq = np.where(ok, values, 0.0) ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.sqrt(sq.sum(axis=1) / np.maximum(n, 1)), np.nan)


def solve(obs: Observations, rig: Rig, body: Body, *, options: SolverOptions = SolverOptions()) -> Poses:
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
        - ``torso_*`` and ``navel_guess_distance_m`` (F,): see :class:`solver.torso.TorsoSolution`;
          the robust torso adds ``torso_spheres_meet`` (bool) and ``navel_guess_sigma_m``.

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
    limbs = solve_limbs(obs.segments_px, obs.points_px, sub, body, options.limbs)
    sigma = _finite_rms(limbs.diagnostics["segment_plane_rms_m"])
    F = obs.n_frames
    limb_joints, limb_reasons, root_cov = limbs.joints_m, limbs.reasons, limbs.root_cov_m2
    # Predicted std per joint: the limb stage's worst-direction std, at least the frame's noise.
    joint_sig = np.repeat(np.nan_to_num(sigma, nan=0.0)[:, None], len(JOINTS), axis=1)
    lsig = np.nan_to_num(limbs.diagnostics["limb_joint_sigma_m"], nan=0.0)
    joint_sig[:, _LIMB_JOINT_IDX.ravel()] = np.maximum(joint_sig[:, _LIMB_JOINT_IDX.ravel()], lsig.reshape(F, 12))
    swapped = np.zeros((F, 2), int)
    gated = np.zeros((F, len(JOINTS)), bool)
    gate = options.gating
    if gate.enabled:
        if gate.fix_swaps:
            limb_joints, limb_reasons, swapped = fix_swapped_pairs(limb_joints, limb_reasons, joint_sig, body, gate)
            if root_cov is not None and np.any(swapped == 1):
                root_cov = root_cov.copy()
                for pair, (a, b) in ((0, (0, 1)), (1, (2, 3))):
                    sw = swapped[:, pair] == 1
                    root_cov[sw, a], root_cov[sw, b] = root_cov[sw, b].copy(), root_cov[sw, a].copy()
        limb_joints, limb_reasons, gated = gate_reach(limb_joints, limb_reasons, joint_sig, body, gate, axes=limbs.axes)
    if options.torso == "paper":
        torso = solve_torso_paper(limb_joints, limb_reasons, limbs.navel_guess_m, body, options.torso_options)
    else:
        navel_views = limbs.diagnostics["point_views"][:, -1]
        torso = solve_torso_robust(limb_joints, limb_reasons, limbs.navel_guess_m, body, options.torso_options,
                                   joint_sigma_m=sigma, navel_guess_rms_m=limbs.navel_guess_rms_m,
                                   navel_guess_views=navel_views, root_cov_m2=root_cov)
    joints = torso.joints_m
    finite = np.all(np.isfinite(joints), axis=-1)
    joints = np.where(finite[..., None], joints, np.nan)
    reasons = np.where(finite, "", torso.reasons).astype(object)
    if gate.enabled:
        joints, reasons, gated2 = gate_reach(joints, reasons, joint_sig, body, gate, axes=limbs.axes)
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
    posture = np.where(finite[:, JOINTS.index("navel")], torso.posture, None).astype(object)
    return Poses(obs.frames.copy(), joints, reasons, posture, diagnostics)


__all__ = ["SolverOptions", "solve", "TORSO_METHODS"]
