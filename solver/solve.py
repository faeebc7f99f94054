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
from .limbs import LimbOptions, solve_limbs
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
    """

    torso: str = "robust"
    limbs: LimbOptions = field(default_factory=LimbOptions)
    torso_options: TorsoOptions = field(default_factory=TorsoOptions)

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
    if options.torso == "paper":
        torso = solve_torso_paper(limbs.joints_m, limbs.reasons, limbs.navel_guess_m, body, options.torso_options)
    else:
        navel_views = limbs.diagnostics["point_views"][:, -1]
        torso = solve_torso_robust(limbs.joints_m, limbs.reasons, limbs.navel_guess_m, body, options.torso_options,
                                   joint_sigma_m=sigma, navel_guess_rms_m=limbs.navel_guess_rms_m,
                                   navel_guess_views=navel_views, root_cov_m2=limbs.root_cov_m2)
    joints = torso.joints_m
    finite = np.all(np.isfinite(joints), axis=-1)
    joints = np.where(finite[..., None], joints, np.nan)
    reasons = np.where(finite, "", torso.reasons).astype(object)
    unexplained = ~finite & (reasons == "")
    if np.any(unexplained):  # a safety net: the stages give every NaN its reason
        log.warning("%d joints undetermined without a specific reason", int(unexplained.sum()))
        reasons = np.where(unexplained, "undetermined", reasons).astype(object)
    diagnostics = dict(limbs.diagnostics)
    diagnostics["joint_sigma_m"] = sigma
    diagnostics["navel_guess_m"] = limbs.navel_guess_m
    diagnostics.update(torso.diagnostics)
    posture = np.where(finite[:, JOINTS.index("navel")], torso.posture, None).astype(object)
    return Poses(obs.frames.copy(), joints, reasons, posture, diagnostics)


__all__ = ["SolverOptions", "solve", "TORSO_METHODS"]
