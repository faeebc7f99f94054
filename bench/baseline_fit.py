"""The iterative baseline the paper argues against: fit the articulated model to the observations.

A benchmark baseline, not product code. It fits the *same* 25-degree-of-freedom body model the
closed form assumes (:func:`data_tools.kinematics.forward`: rigid waist and chest joined at the
navel, shoulders at p1 +- l n1, hips at p2 +- w n2, limbs of fixed lengths) to the *same*
observations, by nonlinear least squares from an initial guess.

Residuals (metres)
    * for every segment and every view that sees it, the signed distances ``m . X - d`` of the
      model's two end joints of that segment to the view's back-projected plane (§2.1.2,
      ``Rig.segment_planes``): 2 per segment and view;
    * for every wrist / ankle and every view that sees it, the component of ``X - c`` perpendicular
      to the viewing ray (3 numbers per point and view): the distance to the ray;
    * optionally (first run only, see :class:`FitOptions`) the navel's distance to the rays of the
      rough navel guess, weighted down.

Parameters ``x`` (25,): two parametrisations of the same 25 degrees of freedom
    ``"charts"`` (default): ``x[0:3]`` pelvis p2 (world, metres); ``x[3:6]``, ``x[6:9]`` rotation
    vectors (world, radians) of the waist and the chest (absolute) applied to reference
    orientations; ``x[9:25]`` 8 x 2 tangent rotations of each segment axis about two axes
    perpendicular to a reference axis (world). References are the start pose and are re-centred on
    the current estimate between runs (a local chart of the manifold, so no parametrisation
    singularity is ever near).
    ``"angles"``: ``x[3:6]`` waist rotation vector, ``x[6:9]`` chest rotation vector relative to the
    waist, ``x[9:25]`` the 4 x 4 anatomical limb angles of :func:`data_tools.kinematics.limb_axes`.
    Measured: that parametrisation has a gimbal singularity (a limb whose proximal segment points
    along the bend reference, e.g. an arm straight forward: the bend direction is undefined and the
    Jacobian's column norm reaches ~5e5) where trust-region steps collapse; it is kept for
    comparison only.

Solver
    ``scipy.optimize.least_squares``, ``method="trf"`` by default (measured: fewer wrong minima than
    MINPACK ``"lm"`` from the same start), finite-difference Jacobian (central differences, step
    1e-6) evaluated in *one* vectorised model call on the 2 x 25 perturbed parameter vectors.

Initial guess
    A neutral standing pose (arms hanging, slightly abducted and bent; legs nearly straight) whose
    navel is at the *triangulated navel guess*, chest and waist upright, facing heading ``h``
    (yaw about +Z) for each ``h`` in ``FitOptions.headings_rad`` (default ``(0.0,)``); with several
    headings the lowest final cost wins.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from data_tools.kinematics import PoseParams, forward, limb_axes, rot_z
from solver.body import Body
from solver.camera import Rig
from solver.names import JOINT_INDEX, POINTS, SEGMENT_JOINT_INDEX
from solver.observations import Observations

N_PARAMS = 25
_END_POINTS = tuple(p for p in POINTS if p != "navel")  # wrists and ankles
_END_JOINTS = np.array([JOINT_INDEX[p] for p in _END_POINTS])
_NAVEL = JOINT_INDEX["navel"]
_SEG_JOINTS = np.array(SEGMENT_JOINT_INDEX)  # (8, 2)

_DEG = np.pi / 180.0
NEUTRAL_ANGLES = np.array([
    [0.0, 15.0, 0.0, 20.0],   # left arm: hanging, slightly out, elbow slightly bent
    [0.0, 15.0, 0.0, 20.0],   # right arm
    [5.0, 5.0, 0.0, 10.0],    # left leg: nearly straight down, knee slightly bent
    [5.0, 5.0, 0.0, 10.0],    # right leg
]) * _DEG
"""(4, 4) radians: the neutral standing pose the fit starts from, as ``limb_axes`` angles."""


@dataclass(frozen=True)
class FitOptions:
    """Options of the iterative fit.

    Attributes
    ----------
    headings_rad : tuple of float
        Initial headings (yaw about +Z, radians) to start from; the lowest final cost wins.
    parametrisation : str
        ``"charts"`` (re-centred local charts) or ``"angles"`` (``limb_axes`` angles).
    method : str
        ``"trf"`` or ``"lm"`` (``scipy.optimize.least_squares``).
    max_nfev : int
        Function-evaluation budget of each ``least_squares`` run.
    runs : int
        ``least_squares`` runs per start (charts re-centred in between; stops early when a run
        no longer lowers the cost).
    tol : float
        ``ftol = xtol = gtol``.
    fd_step : float
        Central-difference step, parameter units (metres or radians).
    navel_weight : float
        Weight of the navel-guess residual in the first run only (0 = never fitted). The guess
        is rough (~10x the noise of the other points): it steers the first run into the basin
        the guess points at (e.g. a forward or a backward bow, the upright case's two-fold
        ambiguity, which the closed form settles with the same guess, §2.3.4); the later runs,
        without it, remove its bias.
    jacobian : str
        ``"vectorised"`` (central differences in one batched model call) or any of scipy's own
        finite-difference schemes (``"2-point"``, ``"3-point"``: one model call per parameter).
    """

    headings_rad: tuple[float, ...] = (0.0,)
    parametrisation: str = "charts"
    method: str = "trf"
    max_nfev: int = 200
    runs: int = 3
    tol: float = 1e-10
    fd_step: float = 1e-6
    navel_weight: float = 0.1
    jacobian: str = "vectorised"


@dataclass(frozen=True, eq=False)
class FrameTargets:
    """The geometric targets of one frame (missing views dropped).

    Attributes
    ----------
    plane_normal : (P, 3) float64
        Unit normals of the segment planes that exist, one row per (view, segment).
    plane_offset : (P,) float64
        ``d = m . c``, metres.
    plane_segment : (P,) int
        Segment index of each plane.
    ray_dir, ray_origin : (Q, 3) float64
        Unit viewing rays of the observed wrists / ankles and their camera centres (metres).
    ray_joint : (Q,) int
        Joint index (contract order) of each ray.
    navel_dir, navel_origin : (V, 3) float64
        Viewing rays of the navel guess and their camera centres.
    navel_m : (3,) float64
        Triangulated navel guess, metres (NaN if seen in fewer than 2 views).
    """

    plane_normal: np.ndarray
    plane_offset: np.ndarray
    plane_segment: np.ndarray
    ray_dir: np.ndarray
    ray_origin: np.ndarray
    ray_joint: np.ndarray
    navel_dir: np.ndarray
    navel_origin: np.ndarray
    navel_m: np.ndarray

    @property
    def n_residuals(self) -> int:
        """Residuals that constrain the pose (the navel term not counted)."""
        return 2 * len(self.plane_offset) + 3 * len(self.ray_joint)


@dataclass(frozen=True, eq=False)
class Chart:
    """Reference orientations of one start (``"charts"``; unused by ``"angles"``).

    Attributes
    ----------
    waist0, chest0 : (3, 3) float64
        Reference orientations (columns left, forward, up; world).
    axis0 : (8, 3) float64
        Reference unit segment axes (distal -> proximal, world).
    tangent : (8, 2, 3) float64
        Two unit vectors perpendicular to each reference axis (and to each other).
    """

    waist0: np.ndarray
    chest0: np.ndarray
    axis0: np.ndarray
    tangent: np.ndarray

    @classmethod
    def at(cls, waist_rot: np.ndarray, chest_rot: np.ndarray, axes: np.ndarray) -> "Chart":
        """The chart centred on one frame's orientations (3, 3), (3, 3) and axes (8, 3)."""
        a = axes / np.linalg.norm(axes, axis=-1, keepdims=True)
        helper = np.where(np.abs(a[:, 2:3]) < 0.9, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]))
        t1 = np.cross(a, helper)
        t1 /= np.linalg.norm(t1, axis=-1, keepdims=True)
        t2 = np.cross(a, t1)
        return cls(np.asarray(waist_rot, float), np.asarray(chest_rot, float), a, np.stack([t1, t2], 1))


@dataclass(frozen=True, eq=False)
class FitResult:
    """Iterative fits of ``F`` frames.

    Attributes
    ----------
    joints_m : (F, 15, 3) float64
        Fitted joints, metres (contract order); NaN where too little was seen to fit.
    cost : (F,) float64
        Final ``0.5 * sum(residual**2)`` without the navel term, m^2.
    nfev : (F,) int
        Residual evaluations summed over runs and starts (a Jacobian counts as one evaluation:
        it is one vectorised call).
    start : (F,) int
        Index of the heading that won.
    """

    joints_m: np.ndarray
    cost: np.ndarray
    nfev: np.ndarray
    start: np.ndarray


# -- the model --------------------------------------------------------------------------------------

def _rotvec_matrix(r: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations of rotation vectors (N, 3) (Rodrigues, series near 0)."""
    t2 = np.einsum("ni,ni->n", r, r)
    t = np.sqrt(t2)
    small = t < 1e-6
    ts = np.where(small, 1.0, t)
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(ts) / ts)
    b = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(ts)) / (ts * ts))
    x, y, z = r[:, 0], r[:, 1], r[:, 2]
    K = np.zeros((len(r), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -z, y, -x
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = z, -y, x
    return np.eye(3) + a[:, None, None] * K + b[:, None, None] * (K @ K)


def pose_params(x: np.ndarray, chart: Chart | None) -> PoseParams:
    """Kinematic state (N frames) of parameter vectors ``x`` (N, 25).

    ``chart`` None means the ``"angles"`` parametrisation, else the ``"charts"`` one centred there.
    """
    x = np.atleast_2d(np.asarray(x, dtype=float))
    if chart is None:
        Rw = _rotvec_matrix(x[:, 3:6])
        Rc = Rw @ _rotvec_matrix(x[:, 6:9])
        return PoseParams(x[:, 0:3], Rw, Rc, limb_axes(Rc, Rw, x[:, 9:25].reshape(-1, 4, 4)))
    Rw = _rotvec_matrix(x[:, 3:6]) @ chart.waist0
    Rc = _rotvec_matrix(x[:, 6:9]) @ chart.chest0
    u = x[:, 9:25].reshape(-1, 8, 2)
    w = np.einsum("nsk,skj->nsj", u, chart.tangent)  # rotation vectors, perpendicular to axis0
    t = np.linalg.norm(w, axis=-1, keepdims=True)
    sinc = np.sinc(t / np.pi)  # sin(t) / t, smooth at 0
    axes = np.cos(t) * chart.axis0 + sinc * np.cross(w, chart.axis0)
    return PoseParams(x[:, 0:3], Rw, Rc, axes)


def model_joints(body: Body, x: np.ndarray, chart: Chart | None) -> np.ndarray:
    """Joints (N, 15, 3), metres, of parameter vectors (N, 25): ``kinematics.forward``."""
    return forward(body, pose_params(x, chart))


# -- observations -> targets ------------------------------------------------------------------------

def frame_targets(obs: Observations, rig: Rig, f: int) -> FrameTargets:
    """The planes and rays of frame position ``f`` of ``obs`` (cameras looked up in ``rig``)."""
    sub = rig.subset(obs.cameras)
    seg = obs.segments_px[f]  # (C, 8, 2, 2)
    n, d = sub.segment_planes(seg[:, :, 0], seg[:, :, 1])  # (C, 8, 3), (C, 8)
    c_idx, s_idx = np.nonzero(np.all(np.isfinite(n), axis=-1))
    pts = obs.points_px[f]  # (C, 5, 2)
    rays = sub.rays(pts[:, [POINTS.index(p) for p in _END_POINTS]])  # (C, 4, 3)
    rc, rp = np.nonzero(np.all(np.isfinite(rays), axis=-1))
    navel_px = pts[:, POINTS.index("navel")]
    navel, _, _ = sub.triangulate(navel_px)
    nrays = sub.rays(navel_px)
    nok = np.all(np.isfinite(nrays), axis=-1)
    return FrameTargets(n[c_idx, s_idx], d[c_idx, s_idx], s_idx, rays[rc, rp], sub.centers[rc],
                        _END_JOINTS[rp], nrays[nok], sub.centers[nok], navel)


def _perp(points: np.ndarray, origin: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """(N, Q, 3) components of ``points - origin`` perpendicular to the unit rays ``direction`` (Q, 3)."""
    v = points - origin
    return v - np.einsum("nqj,qj->nq", v, direction)[..., None] * direction


def residuals(body: Body, targets: FrameTargets, x: np.ndarray, chart: Chart | None,
              navel_weight: float = 0.0) -> np.ndarray:
    """Residuals (N, R), metres, of parameter vectors (N, 25) (see the module docstring)."""
    joints = model_joints(body, x, chart)  # (N, 15, 3)
    N = len(joints)
    ends = joints[:, _SEG_JOINTS[targets.plane_segment]]  # (N, P, 2, 3)
    plane = np.einsum("npej,pj->npe", ends, targets.plane_normal) - targets.plane_offset[None, :, None]
    perp = _perp(joints[:, targets.ray_joint], targets.ray_origin, targets.ray_dir)
    parts = [plane.reshape(N, -1), perp.reshape(N, -1)]
    if navel_weight > 0:
        nav = _perp(joints[:, [_NAVEL]], targets.navel_origin, targets.navel_dir)
        parts.append(navel_weight * nav.reshape(N, -1))
    return np.concatenate(parts, axis=1)


def _jacobian(body: Body, targets: FrameTargets, x: np.ndarray, chart: Chart | None, step: float,
              navel_weight: float) -> np.ndarray:
    """Central-difference Jacobian (R, 25) in one vectorised model call on 50 parameter vectors."""
    h = np.eye(N_PARAMS) * step
    r = residuals(body, targets, np.concatenate([x + h, x - h]), chart, navel_weight)
    return ((r[:N_PARAMS] - r[N_PARAMS:]) / (2.0 * step)).T


# -- starts -----------------------------------------------------------------------------------------

def neutral_navel(body: Body, targets: FrameTargets) -> np.ndarray:
    """Where the neutral pose's navel goes (3,): the triangulated navel guess.

    Without one, the point nearest all wrist / ankle rays (the body's middle), else 1 m up.
    """
    navel = np.asarray(targets.navel_m, dtype=float)
    if np.all(np.isfinite(navel)):
        return navel
    o, d = targets.ray_origin, targets.ray_dir
    if len(o) >= 2:
        proj = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
        A, b = proj.sum(0), np.einsum("qij,qj->i", proj, o)
        if np.linalg.cond(A) < 1e8:
            return np.linalg.solve(A, b)
    return np.array([0.0, 0.0, 1.0])


def initial_guess(body: Body, targets: FrameTargets, heading_rad: float = 0.0,
                  parametrisation: str = "charts") -> tuple[np.ndarray, Chart | None]:
    """The neutral standing pose facing ``heading_rad`` with its navel at the navel guess.

    Returns the parameters (25,) and the chart (None for ``"angles"``).
    """
    x = np.zeros(N_PARAMS)
    x[0:3] = neutral_navel(body, targets) - np.array([0.0, 0.0, body.h2])  # upright: navel = p2 + h2 z
    R = rot_z(np.array([heading_rad]))
    if parametrisation == "angles":
        x[3:6] = [0.0, 0.0, heading_rad]
        x[9:25] = NEUTRAL_ANGLES.ravel()
        return x, None
    if parametrisation != "charts":
        raise ValueError(f"unknown parametrisation {parametrisation!r}")
    axes = limb_axes(R, R, NEUTRAL_ANGLES[None])[0]
    return x, Chart.at(R[0], R[0], axes)


def start_at(params: PoseParams, f: int = 0) -> tuple[np.ndarray, Chart]:
    """Parameters (25,) and chart that reproduce frame ``f`` of ``params`` exactly (``"charts"``)."""
    x = np.zeros(N_PARAMS)
    x[0:3] = params.pelvis_m[f]
    return x, Chart.at(params.waist_rot[f], params.chest_rot[f], params.axes[f])


def _recentre(x: np.ndarray, chart: Chart | None) -> tuple[np.ndarray, Chart | None]:
    if chart is None:
        return x, None
    p = pose_params(x[None], chart)
    y = np.zeros(N_PARAMS)
    y[0:3] = x[0:3]
    return y, Chart.at(p.waist_rot[0], p.chest_rot[0], p.axes[0])


# -- fitting ----------------------------------------------------------------------------------------

def _least_squares(body: Body, targets: FrameTargets, x0: np.ndarray, chart: Chart | None,
                   options: FitOptions, navel_weight: float):
    fun = lambda x: residuals(body, targets, x[None], chart, navel_weight)[0]  # noqa: E731
    jac = lambda x: _jacobian(body, targets, x, chart, options.fd_step, navel_weight)  # noqa: E731
    if options.jacobian != "vectorised":
        jac = options.jacobian
    return least_squares(fun, x0, jac=jac, method=options.method, max_nfev=options.max_nfev,
                         ftol=options.tol, xtol=options.tol, gtol=options.tol)


def fit_frame(body: Body, targets: FrameTargets, x0: np.ndarray, chart: Chart | None,
              options: FitOptions = FitOptions()) -> tuple[np.ndarray, float, int]:
    """Fit one frame from ``x0`` (25,) in ``chart``: its joints (15, 3), final cost, evaluations.

    Up to ``options.runs`` runs, the first with the navel term (if ``navel_weight > 0``); charts
    are re-centred between runs; stops when a run (without the navel term) no longer lowers the cost.
    """
    x = np.asarray(x0, dtype=float)
    evals, cost = 0, np.inf
    for run in range(max(1, options.runs)):
        w = options.navel_weight if run == 0 else 0.0
        res = _least_squares(body, targets, x, chart, options, w)
        evals += res.nfev + (res.njev or 0)
        x = res.x
        new = res.cost if w == 0 else 0.5 * float(np.sum(residuals(body, targets, x[None], chart)[0] ** 2))
        done = w == 0 and (new >= cost * (1.0 - 1e-6) or new < 1e-24)
        cost = min(cost, new)
        if done:
            break
        x, chart = _recentre(x, chart)
    return model_joints(body, x[None], chart)[0], cost, evals


def fit(obs: Observations, rig: Rig, body: Body, *, options: FitOptions = FitOptions()) -> FitResult:
    """Fit every frame of ``obs`` independently, from the neutral pose at each heading."""
    F = obs.n_frames
    joints = np.full((F, len(JOINT_INDEX), 3), np.nan)
    cost = np.full(F, np.nan)
    nfev = np.zeros(F, dtype=int)
    start = np.zeros(F, dtype=int)
    for f in range(F):
        targets = frame_targets(obs, rig, f)
        if targets.n_residuals < N_PARAMS:
            continue  # too little seen to fit 25 parameters
        for k, h in enumerate(options.headings_rad):
            x0, chart = initial_guess(body, targets, h, options.parametrisation)
            j, c, n = fit_frame(body, targets, x0, chart, options)
            nfev[f] += n
            if not np.isfinite(cost[f]) or c < cost[f]:
                joints[f], cost[f], start[f] = j, c, k
    return FitResult(joints, cost, nfev, start)


__all__ = ["Chart", "FitOptions", "FitResult", "FrameTargets", "NEUTRAL_ANGLES", "N_PARAMS", "fit", "fit_frame",
           "frame_targets", "initial_guess", "model_joints", "neutral_navel", "pose_params", "residuals", "start_at"]
