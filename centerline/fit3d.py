"""Batched 3D fits of limb candidates for the labeller (:mod:`centerline.label`).

The labeller tries every per-view swap of a frame's candidates (up to 2^8 groupings) and fits
both limbs of each in 3D: each segment's axis from its back-projected planes (§2.2.1), the tip by
ray triangulation (§2.2.2). Fitted one grouping at a time that is hundreds of tiny numpy and
LAPACK calls per frame; here all groupings ("subsets" of the frame's candidates, a boolean
membership matrix) are fitted with one batched call per step. The arithmetic is the labeller's
own (:func:`centerline.label._triangulate`, ``Labeller._fit``), only vectorised.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Rays closer than this to parallel give no point: the smallest eigenvalue of sum(I - d d^T)
# is about sin^2 of the widest angle between the rays.
RAY_CONDITION = 1.0 - float(np.cos(np.radians(8.0)))


@dataclass(frozen=True, eq=False)
class CandidateArrays:
    """One limb kind's candidates of one frame (N of them), as arrays.

    Attributes
    ----------
    center, direction : (N, 3) float64
        The tip ray's camera centre and unit direction (zeros where there is no tip), metres.
    has_ray : (N,) bool
    proj : (N, 9) float64
        ``I - d d^T`` of the tip ray, flattened (zeros where there is no tip).
    proj_center : (N, 3) float64
        ``(I - d d^T) c``.
    normal : (N, 2, 3) float64
        Per segment (distal, proximal) the plane's unit normal (zeros where missing).
    offset : (N, 2) float64
        The plane's offset ``d = m . c``, metres (zeros where missing).
    outer : (N, 2, 9) float64
        ``m m^T`` of each plane, flattened.
    orient : (N, 2, 3) float64
        ``ray(end) - ray(start)`` per segment (zeros where missing): the 3D axis' sign.
    has_plane : (N, 2) bool
    """

    center: np.ndarray
    direction: np.ndarray
    has_ray: np.ndarray
    proj: np.ndarray
    proj_center: np.ndarray
    normal: np.ndarray
    offset: np.ndarray
    outer: np.ndarray
    orient: np.ndarray
    has_plane: np.ndarray

    @classmethod
    def build(cls, rays: np.ndarray, planes: np.ndarray, orient: np.ndarray) -> "CandidateArrays":
        """From per-candidate tip rays (N, 6: centre, direction; NaN = none), planes (N, 2, 4)
        and orientations (N, 2, 3), NaN where missing."""
        has_ray = np.all(np.isfinite(rays), axis=1)
        has_plane = np.all(np.isfinite(planes), axis=2)
        r = np.where(has_ray[:, None], rays, 0.0)
        c, d = r[:, :3], r[:, 3:]
        proj = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
        proj = proj * has_ray[:, None, None]
        pc = np.einsum("nij,nj->ni", proj, c)
        pl = np.where(has_plane[..., None], planes, 0.0)
        m = pl[..., :3]
        outer = (m[..., :, None] * m[..., None, :]).reshape(len(rays), 2, 9)
        o = np.where(has_plane[..., None], orient, 0.0)
        return cls(c, d, has_ray, proj.reshape(-1, 9), pc, m, pl[..., 3], outer, o, has_plane)


def score_rows(r2: np.ndarray, member: np.ndarray, tau2: float, dof: np.ndarray, weight: float = 1.0) -> np.ndarray:
    """:func:`centerline.label._score` of each row's member residuals: (Q, N) -> (Q,)."""
    r2 = np.where(member, r2, 0.0)
    rho = np.minimum(r2 / tau2, 1.0)
    return weight * rho.sum(1) - 0.5 * np.maximum(dof, 0) + 1e-3 * np.minimum(r2, 4 * tau2).sum(1) / tau2


def fit_subsets(S: np.ndarray, data: CandidateArrays, lengths: np.ndarray, tip_tolerance: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fit one limb to each subset of the candidates (``Labeller._fit`` for Q groupings at once).

    Parameters
    ----------
    S : (Q, N) bool
        Membership of each candidate in each subset.
    data : CandidateArrays
    lengths : (2,) float64
        The limb's lower and upper segment lengths, metres.
    tip_tolerance : float
        ``CenterlineConfig.tip_tolerance``.

    Returns
    -------
    cost : (Q,) float64
        Disagreement cost (evidence units, see ``_score``).
    tip : (Q, 3) float64
        Triangulated tip, NaN where fewer than 2 rays or (nearly) parallel ones.
    axes : (Q, 2, 3) float64
        Unit axes distal -> proximal, NaN where fewer than 2 planes.
    """
    Q = S.shape[0]
    L0 = float(lengths[0])
    tau2 = (0.05 * L0) ** 2
    tau2_ray = (tip_tolerance * L0) ** 2
    # Tip: least-squares point of the member rays.
    Sr = S & data.has_ray[None]
    nr = Sr.sum(1)
    A = (Sr.astype(float) @ data.proj).reshape(Q, 3, 3)
    b = Sr.astype(float) @ data.proj_center
    tip = np.full((Q, 3), np.nan)
    ok = nr >= 2
    if np.any(ok):
        idx = np.flatnonzero(ok)
        ev = np.linalg.eigvalsh(A[idx])[:, 0]
        idx = idx[ev > RAY_CONDITION]
        if idx.size:
            tip[idx] = np.linalg.solve(A[idx], b[idx][..., None])[..., 0]
    has_tip = np.all(np.isfinite(tip), axis=1)
    cost = np.zeros(Q)
    if np.any(has_tip):
        t = np.where(has_tip[:, None], tip, 0.0)
        diff = t[:, None, :] - data.center[None]
        along = (diff * data.direction[None]).sum(-1)
        perp = diff - along[..., None] * data.direction[None]
        r2 = (perp ** 2).sum(-1)
        # Each ray gives 2 constraints on the point's 3 unknowns.
        c_tip = score_rows(r2, Sr, tau2_ray, 2 * nr - 3, weight=2.0)
        cost += np.where(has_tip, c_tip, 0.0)
    axes = np.full((Q, 2, 3), np.nan)
    for s in range(2):
        Sp = S & data.has_plane[None, :, s]
        npl = Sp.sum(1)
        ok = npl >= 2
        if not np.any(ok):
            continue
        idx = np.flatnonzero(ok)
        MtM = (Sp[idx].astype(float) @ data.outer[:, s]).reshape(-1, 3, 3)
        _, v = np.linalg.eigh(MtM)
        a = v[:, :, 0]                                       # (q, 3)
        sign = (Sp[idx] * (data.orient[:, s] @ a.T).T).sum(1)
        a = np.where((sign < 0)[:, None], -a, a)
        axes[idx, s] = a
        res = (data.normal[:, s] @ a.T).T                    # (q, N): m . a
        cost[idx] += score_rows(res ** 2 * float(lengths[s]) ** 2, Sp[idx], tau2, npl[idx] - 2)
        if s == 0:
            with_tip = has_tip[idx]
            if np.any(with_tip):
                j = idx[with_tip]
                r = tip[j] @ data.normal[:, 0].T - data.offset[None, :, 0]   # (q', N)
                cost[j] += score_rows(r ** 2, Sp[j], tau2_ray, npl[j] - 1)
    return cost, tip, axes


def leave_one_out_planes(member: np.ndarray, data: CandidateArrays, s: int, lim: float) -> np.ndarray:
    """``Labeller._inliers``' plane check for the candidates ``member`` (indices into ``data``) of
    one side: (n,) bool, True = keep segment ``s`` of that candidate."""
    n = len(member)
    keep = data.has_plane[member, s].copy()
    if n == 0:
        return keep
    # Row i: the others' planes of segment s.
    others = (~np.eye(n, dtype=bool)) & data.has_plane[member, s][None, :]
    cnt = others.sum(1)
    test = np.flatnonzero(keep & (cnt >= 2))
    if test.size == 0:
        return keep
    MtM = (others[test].astype(float) @ data.outer[member, s]).reshape(-1, 3, 3)
    w, v = np.linalg.eigh(MtM)
    # Judge only against a well-conditioned axis of the others (planes from well-separated
    # views) that agree among themselves.
    weak = (w[:, 1] < np.sin(np.radians(20.0)) ** 2) | (w[:, 0] > cnt[test] * lim ** 2)
    dev = np.abs((data.normal[member[test], s] * v[:, :, 0]).sum(1))
    keep[test] = weak | (dev <= lim)
    return keep


__all__ = ["CandidateArrays", "fit_subsets", "leave_one_out_planes", "score_rows", "RAY_CONDITION"]
