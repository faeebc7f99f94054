"""Temporal fills checked and corrected by what their own frame still shows.

The temporal pass (:mod:`solver.temporal`) fills a joint the solver left undetermined by
interpolating its neighbouring frames. That is blind to the frame itself: a foot swinging through a
gap of a few frames is put on the chord of its arc (a walk's filled ankles were 178 mm off on
average), and a gap between two wrong ends spreads their error over the gap. Yet the frame usually
still holds evidence on the joint: the centre line of a segment it ends, seen in one view (the
back-projected plane contains the joint, §2.1.2), the wrist / ankle point seen in one view (the joint
is on its viewing ray, §2.2.2), and the body's bone lengths to joints the frame determined (the
ankle is a shin's length from a known knee, §2.1.1; the neck is the shoulders' midpoint, §2.3).

:func:`refine_fills` makes each filled joint the least-squares point of that evidence, with the
interpolation as a prior whose spread grows with the distance to the gap's ends
(:func:`fill_prior_sigma`): robust Gauss-Newton on all the frame's filled joints together (the
determined ones fixed), one vectorised system of 45 unknowns per frame. Then it keeps a fill only if

- its posterior spread (the largest standard deviation of the solution's covariance) is at most
  ``max_sigma_m``: a joint neither the prior nor the frame pins down is not a measurement;
- the frame's evidence moved it at most ``max_move`` times the interpolation's spread: farther,
  the frame and its neighbours contradict each other, one of them is wrong, and on the
  development renders it was mostly the evidence (a mislabelled view) where the interpolation was
  wrong too (its ends were: half of such fills were more than 60 mm off before any refinement);
- optionally (``check_silhouette``, off by default: measured weak), the filled limb's axis projects
  inside every view's silhouette (the check of :mod:`solver.silhouette`).

A joint that fails becomes undetermined with a reason.

numpy only, pure; the observations, rig, body and silhouette maps come from the runner.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .body import Body
from .camera import Rig
from .names import JOINT_INDEX, JOINTS, LIMB_JOINTS, LIMBS, POINT_INDEX, SEGMENT_JOINT_INDEX
from .observations import Observations

logger = logging.getLogger(__name__)

_J = len(JOINTS)
_SEG = np.array(SEGMENT_JOINT_INDEX)  # (8, 2) distal, proximal joint of each segment
# Joints observed as image points (the navel's point is only a rough guess: not evidence).
_POINT_JOINT = np.array([JOINT_INDEX[n] for n in ("left_wrist", "right_wrist", "left_ankle", "right_ankle")])
_POINT_OF = np.array([POINT_INDEX[n] for n in ("left_wrist", "right_wrist", "left_ankle", "right_ankle")])
_LIMB_J = np.array([[JOINT_INDEX[n] for n in LIMB_JOINTS[l]] for l in LIMBS])  # (4, 3) end, middle, root
_LS, _RS, _LH, _RH = (JOINT_INDEX[n] for n in ("left_shoulder", "right_shoulder", "left_hip", "right_hip"))
_NECK, _PELVIS, _NAVEL = (JOINT_INDEX[n] for n in ("neck", "pelvis", "navel"))


@dataclass(frozen=True)
class FillOptions:
    """Settings of :func:`refine_fills` (metres, pixels, seconds).

    Attributes
    ----------
    end_sigma_m : float
        Spread of the interpolation at the gap's ends (the end frames' own error), metres.
    prior_accel_m_s2 : float
        Acceleration the interpolation's error is scaled with: linear interpolation misses a
        joint of constant acceleration ``a`` by ``a t1 t2 / 2`` at times ``t1``, ``t2`` from the
        gap's ends. 10 m/s^2: a foot's swing or a hand's wave (a fast one reaches 4 g; the
        evidence then decides).
    line_sigma_px : float
        Spread of a centre line's position across the limb's true axis in the image, pixels (the
        plane's distance from the joint is this times depth / focal length).
    point_sigma_px : float
        Spread of a wrist / ankle point, pixels.
    bone_sigma_m : float
        Spread of a limb bone's solved length about the body's, metres.
    torso_sigma_m : float
        Spread of the torso's lengths (shoulder / hip half widths, the neck and pelvis as the
        shoulders' / hips' midpoint), metres.
    navel_sigma_m : float
        Spread of the navel's distances to neck and pelvis (loose: a twisted torso stretches
        them, §2.3), metres.
    robust_k : float
        Bisquare cut-off of the image evidence, in units of its combined spread (a centre line or
        point farther than this from the solution gets weight 0: a mislabelled view).
    iterations : int
        Gauss-Newton rounds (bone lengths are relinearised, robust weights recomputed).
    max_sigma_m : float
        Largest posterior standard deviation of a kept fill, metres.
    max_move : float
        Largest move of a kept fill from its interpolation, in units of the interpolation's spread:
        beyond it the frame's evidence and the neighbouring frames contradict each other, so one
        of them is wrong (measured: mostly the evidence, a mislabelled view), and the joint is
        dropped rather than guessed (inf = off).
    check_silhouette : bool
        Also drop a fill whose limb's axis projects outside a view's silhouette (maps given).
        Off by default: measured on the 13 development seeds, the silhouette maps are often short
        of the true limb (up to 40 px and more, lost parts), so the check dropped 3 good fills for
        each bad one (docs/temporal.md).
    boundary_px : float
        Silhouette tolerance (``SilhouetteOptions.boundary_px``); plus the map's block diagonal.
    """

    end_sigma_m: float = 0.02
    prior_accel_m_s2: float = 10.0
    line_sigma_px: float = 3.0
    point_sigma_px: float = 4.0
    bone_sigma_m: float = 0.015
    torso_sigma_m: float = 0.01
    navel_sigma_m: float = 0.04
    robust_k: float = 4.0
    iterations: int = 6
    max_sigma_m: float = 0.06
    max_move: float = 2.0
    check_silhouette: bool = False
    boundary_px: float = 2.0

    def __post_init__(self) -> None:
        for name in ("end_sigma_m", "prior_accel_m_s2", "line_sigma_px", "point_sigma_px", "bone_sigma_m",
                     "torso_sigma_m", "navel_sigma_m", "robust_k", "max_sigma_m", "boundary_px", "max_move"):
            value = float(getattr(self, name))
            if not (value >= 0.0 and (math.isfinite(value) or name == "max_move")):
                raise ValueError(f"FillOptions.{name} = {value}: give a finite value >= 0")
        for name in ("end_sigma_m", "line_sigma_px", "point_sigma_px", "bone_sigma_m", "torso_sigma_m", "navel_sigma_m"):
            if float(getattr(self, name)) <= 0.0:
                raise ValueError(f"FillOptions.{name} must be > 0")
        if int(self.iterations) < 1:
            raise ValueError(f"FillOptions.iterations = {self.iterations}: give an integer >= 1")


@dataclass(frozen=True, eq=False)
class FillResult:
    """What :func:`refine_fills` returns.

    Attributes
    ----------
    joints_m : (F, 15, 3) float64
        The joints, the filled ones refined (or NaN where dropped), metres.
    kept : (F, 15) bool
        Filled joints kept (refined).
    dropped : (F, 15) bool
        Filled joints made undetermined (:attr:`reasons` says why).
    sigma_m : (F, 15) float64
        Posterior largest standard deviation of each filled joint, metres (NaN elsewhere).
    moved_m : (F, 15) float64
        How far the refinement moved each filled joint from the interpolation, metres.
    reasons : (F, 15) object (str)
        ``""`` except for dropped fills.
    """

    joints_m: np.ndarray
    kept: np.ndarray
    dropped: np.ndarray
    sigma_m: np.ndarray
    moved_m: np.ndarray
    reasons: np.ndarray


def fill_prior_sigma(filled: np.ndarray, times_s: np.ndarray, *, end_sigma_m: float = FillOptions.end_sigma_m,
                     accel_m_s2: float = FillOptions.prior_accel_m_s2) -> np.ndarray:
    """Spread of each interpolated joint: ``sqrt(end_sigma^2 + (a t1 t2 / 2)^2)``.

    Parameters
    ----------
    filled : (F, J) bool
        Joints filled by interpolation; every run of them is bracketed by unfilled frames (the
        temporal pass never extrapolates).
    times_s : (F,) float64
        Frame times, seconds.
    end_sigma_m, accel_m_s2 : float
        As :class:`FillOptions`.

    Returns
    -------
    (F, J) float64
        Metres; NaN where not filled (or a run open at an end of the frames given).
    """
    fl = np.asarray(filled, bool)
    t = np.asarray(times_s, float)
    F = fl.shape[0]
    ar = np.arange(F)[:, None]
    prev = np.maximum.accumulate(np.where(~fl, ar, -1), axis=0)
    nxt = np.minimum.accumulate(np.where(~fl, ar, F)[::-1], axis=0)[::-1]
    ok = fl & (prev >= 0) & (nxt < F)
    t1 = t[:, None] - t[np.clip(prev, 0, F - 1)]
    t2 = t[np.clip(nxt, 0, F - 1)] - t[:, None]
    s = np.sqrt(end_sigma_m ** 2 + (0.5 * accel_m_s2 * t1 * t2) ** 2)
    return np.where(ok, s, np.nan)


def _bones(body: Body, options: FillOptions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(B, 2) joint pairs, (B,) lengths, (B,) spreads of the body model's fixed distances
    (:func:`solver.gating.model_distances`): limb bones ``bone_sigma_m``, the half widths
    ``torso_sigma_m``, h1 / h2 (to the navel) ``navel_sigma_m``."""
    from .gating import model_distances

    dist = model_distances(body)
    pairs = np.array([(JOINT_INDEX[a], JOINT_INDEX[b]) for a, b, _ in dist], np.intp)
    sig = [options.navel_sigma_m if "navel" in (a, b) else
           options.torso_sigma_m if {a, b} & {"neck", "pelvis"} else options.bone_sigma_m for a, b, _ in dist]
    return pairs, np.array([L for *_, L in dist], float), np.array(sig, float)


def _bisquare(r: np.ndarray, scale: np.ndarray) -> np.ndarray:
    u = np.clip(np.abs(r) / np.maximum(scale, 1e-12), 0.0, 1.0)
    return (1.0 - u * u) ** 2


def refine_fills(joints_m: np.ndarray, filled: np.ndarray, prior_sigma_m: np.ndarray, obs: Observations,
                 rig: Rig, body: Body, maps: "Sequence[Sequence[object | None]] | None" = None, *,
                 options: FillOptions = FillOptions()) -> FillResult:
    """Refine interpolated joints with their own frame's evidence; drop those it cannot support.

    Parameters
    ----------
    joints_m : (F, 15, 3) float64
        The temporal pass's joints (filled ones interpolated), metres; NaN = undetermined.
    filled : (F, 15) bool
        Which of them were filled by interpolation (the ones refined; the others stay as given).
    prior_sigma_m : (F, 15) float64
        Spread of each filled joint's interpolation (:func:`fill_prior_sigma`), metres.
    obs : Observations
        The same F frames' observations (the labeller's; the views in ``obs.cameras`` order).
    rig : Rig
        Holds at least ``obs.cameras``.
    body : Body
    maps : sequence (F) of sequences (C) of OutsideMap or None, optional
        The views' silhouette maps (:class:`solver.silhouette.OutsideMap`, ``obs.cameras`` order),
        for :attr:`FillOptions.check_silhouette`; None: no silhouette check.
    options : FillOptions

    Returns
    -------
    FillResult
    """
    x0 = np.array(joints_m, dtype=float)
    fl = np.asarray(filled, bool) & np.isfinite(x0).all(-1)
    F = x0.shape[0]
    if x0.shape != (F, _J, 3) or fl.shape != (F, _J) or obs.n_frames != F:
        raise ValueError(f"joints (F, 15, 3), filled (F, 15) and F frames of observations expected, got "
                         f"{x0.shape}, {fl.shape}, {obs.n_frames}")
    sig_out = np.full((F, _J), np.nan)
    moved = np.full((F, _J), np.nan)
    reasons = np.full((F, _J), "", dtype=object)
    rows = np.flatnonzero(fl.any(axis=1))
    out = x0.copy()
    dropped = np.zeros((F, _J), bool)
    if rows.size == 0:
        return _result(out, fl, dropped, sig_out, moved, reasons)
    sub = rig.subset(obs.cameras)
    x, sol_sigma = _solve(x0[rows], fl[rows], np.asarray(prior_sigma_m, float)[rows],
                          obs.select_frames(rows), sub, body, options)
    out[rows] = np.where(fl[rows][..., None], x, x0[rows])
    sig_out[rows] = np.where(fl[rows], sol_sigma, np.nan)
    moved[rows] = np.where(fl[rows], np.linalg.norm(x - x0[rows], axis=-1), np.nan)
    uncertain = fl & (sig_out > options.max_sigma_m)
    for f, j in zip(*np.nonzero(uncertain)):
        reasons[f, j] = (f"{JOINTS[j]} not filled: the neighbouring frames and this frame's views leave it "
                         f"{sig_out[f, j]:.2f} m uncertain (at most {options.max_sigma_m:.2f} m)")
    dropped |= uncertain
    with np.errstate(invalid="ignore"):
        jumped = fl & ~dropped & (moved > options.max_move * np.asarray(prior_sigma_m, float))
    for f, j in zip(*np.nonzero(jumped)):
        reasons[f, j] = (f"{JOINTS[j]} not filled: this frame's views put it {moved[f, j]:.2f} m from the "
                         f"neighbouring frames' interpolation (more than {options.max_move:g} x its spread "
                         f"{prior_sigma_m[f, j]:.2f} m): one of them is wrong")
    dropped |= jumped
    if maps is not None and options.check_silhouette:
        bad = _silhouette_contradictions(np.where(dropped[..., None], np.nan, out), fl & ~dropped, sub, maps, options)
        for f, j, limb, cam, px in bad:
            dropped[f, j] = True
            reasons[f, j] = (f"{JOINTS[j]} not filled: the filled {LIMBS[limb]} projects {px:.0f} px outside "
                             f"{obs.cameras[cam]}'s silhouette")
    out[dropped] = np.nan
    return _result(out, fl & ~dropped, dropped, sig_out, moved, reasons)


def _result(out, kept, dropped, sig, moved, reasons) -> FillResult:
    for a in (out, kept, dropped, sig, moved, reasons):
        a.setflags(write=False)
    return FillResult(out, kept, dropped, sig, moved, reasons)


def _solve(x0: np.ndarray, fl: np.ndarray, prior_sigma: np.ndarray, obs: Observations, rig: Rig, body: Body,
           options: FillOptions) -> tuple[np.ndarray, np.ndarray]:
    """Robust Gauss-Newton of the filled joints of ``n`` frames: ((n, 15, 3) m, (n, 15) posterior sigma m)."""
    n, C = x0.shape[0], len(rig.cameras)
    known = np.isfinite(x0).all(-1)  # (n, 15): filled or determined
    fixed = known & ~fl
    xi = np.where(known[..., None], x0, 0.0)
    ps = np.where(fl, np.nan_to_num(prior_sigma, nan=options.end_sigma_m), 1.0)
    ps = np.maximum(ps, options.end_sigma_m)
    # Image evidence of every frame and view: segment planes and point rays.
    seg = np.moveaxis(obs.segments_px, 1, 0)  # (C, n, 8, 2, 2)
    normal, offset = rig.segment_planes(seg[..., 0, :], seg[..., 1, :])  # (C, n, 8, 3), (C, n, 8)
    has_plane = np.isfinite(normal).all(-1) & np.isfinite(offset)
    normal = np.where(has_plane[..., None], normal, 0.0)
    offset = np.where(has_plane, offset, 0.0)
    pts = np.moveaxis(obs.points_px[:, :, _POINT_OF], 1, 0)  # (C, n, 4, 2)
    with np.errstate(invalid="ignore"):
        rays = rig.rays(pts)  # (C, n, 4, 3)
    has_ray = np.isfinite(rays).all(-1)
    rays = np.where(has_ray[..., None], rays, 0.0)
    centers = rig.centers  # (C, 3)
    focal = np.array([0.5 * (c.matrix[0, 0] + c.matrix[1, 1]) for c in rig.cameras])  # (C,)
    pairs, lengths, bsig = _bones(body, options)
    eye = np.eye(3)
    pin = 1e10  # the determined joints' weight: fixed (their rows of the solution stay theirs)
    x = xi.copy()
    # The segments' planes apply to both their joints: (C, n, 8, 2) per joint end.
    plane_j = _SEG  # (8, 2)
    H = np.zeros((n, _J, 3, _J, 3))
    for it in range(int(options.iterations)):
        H = np.zeros((n, _J, 3, _J, 3))
        g = np.zeros((n, _J, 3))
        jj = np.arange(_J)
        # Prior (filled) / pin (determined); joints with no value are decoupled (pulled to 0, unused).
        wp = np.where(fl, 1.0 / ps ** 2, np.where(fixed, pin, 1.0))  # (n, 15)
        H[:, jj, :, jj, :] += wp.T[..., None, None] * eye
        g += wp[..., None] * xi
        # Robust scale of the image evidence: its own spread plus, in the first rounds, the prior's
        # (the interpolation may be far off; annealed towards the evidence's own spread).
        anneal = 1.0 if it == 0 else max(0.0, 1.0 - it / max(1, options.iterations - 2))
        # Planes: m . x_j = d for both joints of each seen segment.
        for e in (0, 1):
            j = plane_j[:, e]  # (8,)
            xj = x[:, j]  # (n, 8, 3)
            active = has_plane & fl[:, j][None]  # (C, n, 8)
            if not active.any():
                continue
            depth = np.linalg.norm(xj[None] - centers[:, None, None], axis=-1)  # (C, n, 8)
            s_obs = options.line_sigma_px * depth / focal[:, None, None]
            r = np.einsum("cnsk,nsk->cns", normal, xj) - offset
            s_all = np.sqrt(s_obs ** 2 + (anneal * ps[:, j][None]) ** 2)
            w = active * _bisquare(r, options.robust_k * s_all) / s_obs ** 2  # (C, n, 8)
            mm = np.einsum("cns,cnsa,cnsb->nsab", w, normal, normal)
            md = np.einsum("cns,cnsa,cns->nsa", w, normal, offset)
            np.add.at(H, (slice(None), j, slice(None), j, slice(None)), _block(mm))
            np.add.at(g, (slice(None), j), md)
        # Rays: (I - r r^T)(x_j - c) = 0 for wrists / ankles seen as points.
        xj = x[:, _POINT_JOINT]  # (n, 4, 3)
        active = has_ray & fl[:, _POINT_JOINT][None]
        if active.any():
            diff = xj[None] - centers[:, None, None]  # (C, n, 4, 3)
            depth = np.linalg.norm(diff, axis=-1)
            s_obs = options.point_sigma_px * depth / focal[:, None, None]
            perp = diff - np.einsum("cnpk,cnpk->cnp", diff, rays)[..., None] * rays
            r = np.linalg.norm(perp, axis=-1)
            s_all = np.sqrt(s_obs ** 2 + (anneal * ps[:, _POINT_JOINT][None]) ** 2)
            w = active * _bisquare(r, options.robust_k * s_all) / s_obs ** 2
            P = eye - rays[..., :, None] * rays[..., None, :]  # (C, n, 4, 3, 3)
            PP = np.einsum("cnp,cnpab->npab", w, P)
            Pc = np.einsum("cnp,cnpab,cb->npa", w, P, centers)
            H[:, _POINT_JOINT, :, _POINT_JOINT, :] += np.moveaxis(PP, 1, 0)
            g[:, _POINT_JOINT] += Pc
        # Bone lengths, relinearised: u . (x_a - x_b) = L with u = unit(x_a - x_b).
        a, b = pairs[:, 0], pairs[:, 1]
        both = known[:, a] & known[:, b] & (fl[:, a] | fl[:, b])  # (n, B)
        if both.any():
            d = x[:, a] - x[:, b]
            norm = np.linalg.norm(d, axis=-1, keepdims=True)
            u = np.where(norm > 1e-9, d / np.maximum(norm, 1e-12), 0.0)  # (n, B, 3)
            w = both / bsig ** 2
            uu = w[..., None, None] * u[..., :, None] * u[..., None, :]  # (n, B, 3, 3)
            for p, q, sgn in ((a, a, 1.0), (b, b, 1.0), (a, b, -1.0), (b, a, -1.0)):
                np.add.at(H, (slice(None), p, slice(None), q, slice(None)), sgn * _block(uu))
            np.add.at(g, (slice(None), a), w[..., None] * u * lengths[:, None])
            np.add.at(g, (slice(None), b), -w[..., None] * u * lengths[:, None])
        # The neck (pelvis) is the shoulders' (hips') midpoint (§2.3): r = x_m - (x_l + x_r) / 2.
        for m_, l_, r_ in ((_NECK, _LS, _RS), (_PELVIS, _LH, _RH)):
            on = known[:, m_] & known[:, l_] & known[:, r_] & (fl[:, m_] | fl[:, l_] | fl[:, r_])
            if not on.any():
                continue
            w = on / options.torso_sigma_m ** 2
            coef = ((m_, 1.0), (l_, -0.5), (r_, -0.5))
            for p, cp in coef:
                for q, cq in coef:
                    H[:, p, :, q, :] += (w * cp * cq)[:, None, None] * eye
        Hm = H.reshape(n, 3 * _J, 3 * _J)
        sol = np.linalg.solve(Hm, g.reshape(n, 3 * _J, 1))[..., 0].reshape(n, _J, 3)
        x = np.where(fl[..., None], sol, xi)
    # Posterior spread: the covariance's 3x3 block of each filled joint (the pinned ones ~0).
    cov = np.linalg.inv(H.reshape(n, 3 * _J, 3 * _J)).reshape(n, _J, 3, _J, 3)
    blocks = cov[:, np.arange(_J), :, np.arange(_J), :]  # (15, n, 3, 3)
    sigma = np.sqrt(np.clip(np.linalg.eigvalsh(np.moveaxis(blocks, 0, 1))[..., -1], 0.0, None))
    return x, sigma


def _block(m: np.ndarray) -> np.ndarray:
    """(n, S, 3, 3) blocks laid out for ``np.add.at(H, (:, j, :, j, :), .)`` on an (n, 15, 3, 15, 3) array."""
    # Advanced indices j (S,) at axes 1 and 3 are broadcast and placed first: the target is (S, n, 3, 3).
    return np.moveaxis(m, 1, 0)


def _silhouette_contradictions(joints_m: np.ndarray, fl: np.ndarray, rig: Rig, maps, options: FillOptions
                               ) -> list[tuple[int, int, int, int, float]]:
    """(frame, joint, limb, camera, px) for filled joints whose limb projects outside a silhouette."""
    from .silhouette import limb_outside_px

    rows = np.flatnonzero(fl.any(axis=1))
    if rows.size == 0:
        return []
    per = limb_outside_px(joints_m[rows], rig, [maps[r] for r in rows])  # (n, 4, C)
    blocks = [m.block for r in rows for m in maps[r] if m is not None]
    tol = options.boundary_px + (max(blocks) if blocks else 1) * math.sqrt(2.0)
    out = []
    for k, f in enumerate(rows):
        for limb in range(len(LIMBS)):
            jl = _LIMB_J[limb]
            if not fl[f, jl].any():
                continue
            v = per[k, limb]
            if not np.isfinite(v).any() or np.nanmax(v) <= tol:
                continue
            cam = int(np.nanargmax(v))
            for j in jl[fl[f, jl]]:
                out.append((int(f), int(j), limb, cam, float(v[cam])))
    return out
