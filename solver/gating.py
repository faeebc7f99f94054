"""Plausibility gating: no joint far outside the body model leaves the solver.

Automatic centre lines (segmented masks) bring occasional wrong segments, mislabelled or missing
views. The closed form of §2.2-§2.3 then returns joints that no body of the model's dimensions could
take (a wrist metres from its elbow). This module checks every determined joint against the body
model and the frame's own noise estimate, and removes (NaN + reason) or recomputes what is
inconsistent. Vectorised over frames; a few passes over 15 joints, no loop over frames.

Checks
------
1. Left / right of the arms against the legs (:func:`fix_swapped_pairs`): a shoulder line turned more
   than 90 deg against the hip line is anatomically impossible (axial trunk rotation is well below
   that), so either the arms' or the legs' left / right labels are swapped in every view. The knees
   tell which: a knee bends forward only, so the knees' offsets from their hip-ankle lines show the
   body's forward direction whatever the labels. The pair that disagrees with it is swapped back;
   with no clear knee bend both pairs are NaN with a reason.
2. Reach (:func:`gate_reach`): for every pair of determined joints, their distance must not exceed
   the body model's path length between them (sum of bones along the kinematic tree: limbs, half
   widths, h1, h2) plus a tolerance; adjacent joints (bones) must not be shorter than the bone minus
   the tolerance. The joint taking part in the most violations is removed, then the check repeats
   (greedy, at most 15 rounds). A removed wrist / ankle whose elbow / knee and distal axis remain is
   recomputed as ``middle - len_lo a_lo`` (§2.2.3's relation, used the other way round).

3. Widths (:func:`gate_widths`): the two shoulders (hips) of the limb stage must lie the model's
   shoulder (hip) width apart within ``width_rel_tol`` of it (plus ``k_sigma sqrt 2`` times the
   frame's noise, so that pixel noise alone never trips it). Each root hangs off its elbow / knee along
   the upper segment's axis; an upper segment seen in two views whose planes meet at a narrow angle
   (opposite cameras) or carry one wrong line still gives a root, with nothing in its own data to
   show it. The width is then a direct measurement of that error (at least ``|d - width|``), so no
   noise term widens this tolerance (a root the frame's covariances call uncertain is exactly the
   one to drop). Of the pair, the root whose upper segment has fewer views (ties: the narrower
   plane angle, ``segment_plane_ratio``) is removed with a reason; the torso then lacks it and the
   temporal pass (:mod:`solver.temporal`) may fill it from the neighbouring frames.

Tolerances: ``rel_tol`` of the model length (bodies differ from their model by centimetres, limbs
bend within the lengths) plus ``k_sigma`` times the joints' predicted noise (the frame's own
estimate), so clean data, exact or noisy, are untouched.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .body import Body
from .names import JOINT_INDEX, JOINTS, LIMB_JOINTS, LIMBS
from .temporal import exchange_reasons, swap_permutation

J = JOINT_INDEX


@dataclass(frozen=True)
class GatingOptions:
    """Options of the plausibility gate.

    Attributes
    ----------
    enabled : bool
        Run the checks at all (``False`` = the raw closed form).
    rel_tol : float
        Tolerance as a fraction of the model's path length between two joints (0.2: a body may
        differ from its model by that much before the joints are called inconsistent).
    abs_tol_m : float
        Metres added to every tolerance (centre-line offsets of real silhouettes).
    k_sigma : float
        Times the joints' predicted noise (combined std of the two joints) added to the tolerance.
    fix_swaps : bool
        Swap back arms or legs whose left / right labels contradict the other pair (check 1).
    widths : bool
        Check 3 (:func:`gate_widths`): of two shoulders (hips) whose distance differs from the
        model's shoulder (hip) width by more than ``width_rel_tol`` of it (plus the frame's noise),
        the one resting on the weaker upper segment is removed.
    width_rel_tol : float
        That tolerance as a fraction of the width (0.3: shoulder girdles
        move, and the model's widths are the subject's within centimetres; chosen on the dev seeds
        5151 / 2027 among 0.2 / 0.3 / 0.4, end to end: docs/solver.md, session 4).
    """

    enabled: bool = True
    rel_tol: float = 0.2
    abs_tol_m: float = 0.03
    k_sigma: float = 5.0
    fix_swaps: bool = True
    widths: bool = True
    width_rel_tol: float = 0.3


def model_distances(body: Body) -> list[tuple[str, str, float]]:
    """The body model's fixed joint distances (metres): each limb's two bones (end -> middle,
    middle -> root, in :data:`solver.names.LIMBS` order), the shoulders and hips to the neck and
    pelvis (half widths), neck -> navel (h1) and navel -> pelvis (h2)."""
    ll = body.limb_lengths()
    e = []
    for k, limb in enumerate(LIMBS):
        end, mid, root = LIMB_JOINTS[limb]
        e += [(end, mid, float(ll[k, 0])), (mid, root, float(ll[k, 1]))]
    l, w = body.shoulder_half, body.hip_half
    e += [("left_shoulder", "neck", l), ("right_shoulder", "neck", l), ("left_hip", "pelvis", w),
          ("right_hip", "pelvis", w), ("neck", "navel", body.h1), ("navel", "pelvis", body.h2)]
    return e


def _body_key(body: Body) -> tuple[float, ...]:
    return tuple(float(v) for v in body.limb_lengths().ravel()) + (body.shoulder_half, body.hip_half, body.h1, body.h2)


_PATHS: dict = {}


def _path_tables(body: Body) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`path_lengths` and its extension by the navel guess as a 16th point (read-only, cached
    per body dimensions: a few bodies per process)."""
    key = _body_key(body)
    hit = _PATHS.get(key)
    if hit is None:
        D, adj = path_lengths(body)
        D16 = np.block([[D, D[:, J["navel"]][:, None]], [D[J["navel"]][None, :], np.zeros((1, 1))]])
        adj16 = np.pad(adj, ((0, 1), (0, 1)))
        hit = (D, adj, D16, adj16)
        for a in hit:
            a.setflags(write=False)
        if len(_PATHS) > 64:
            _PATHS.clear()
        _PATHS[key] = hit
    return hit


def path_lengths(body: Body) -> tuple[np.ndarray, np.ndarray]:
    """Model path lengths (15, 15) between joints along the kinematic tree, metres, and the
    adjacency mask (15, 15) bool (bones)."""
    n = len(JOINTS)
    D = np.full((n, n), np.inf)
    np.fill_diagonal(D, 0.0)
    adj = np.zeros((n, n), bool)
    for a, b, L in model_distances(body):
        D[J[a], J[b]] = D[J[b], J[a]] = L
        adj[J[a], J[b]] = adj[J[b], J[a]] = True
    for k in range(n):  # Floyd-Warshall on 15 nodes
        D = np.minimum(D, D[:, k:k + 1] + D[k:k + 1, :])
    # neck-pelvis: the spine folds, but never straighter than h1 + h2 (already the path length).
    return D, adj


# Priority on ties: ends before middles before roots before the torso (see gate_reach).
_TIE_ORDER = np.zeros(len(JOINTS))
for _limb in LIMBS:
    for _rank, _name in enumerate(LIMB_JOINTS[_limb]):
        _TIE_ORDER[J[_name]] = 0.3 - 0.1 * _rank
_TIE_ORDER.setflags(write=False)


def _fmt(x: float) -> str:
    return f"{x:.2f}"


def gate_reach(joints: np.ndarray, reasons: np.ndarray, sigma_m: np.ndarray, body: Body, options: GatingOptions,
               *, axes: np.ndarray | None = None, restore_ends: bool = True,
               suspicion: np.ndarray | None = None, anchor_m: np.ndarray | None = None,
               anchor_sigma_m: np.ndarray | None = None, anchor_trusted: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Remove joints that no body of the model could reach (check 2 of the module docstring).

    Parameters
    ----------
    joints : (F, 15, 3) float64
        Metres, NaN = undetermined.
    reasons : (F, 15) object
        Reasons of the NaN joints (kept); removed joints get theirs.
    sigma_m : (F, 15) float64
        Predicted std of each joint, metres (NaN = unknown, taken as 0).
    body : Body
    options : GatingOptions
    axes : (F, 8, 3) float64, optional
        Segment axes (distal -> proximal) for recomputing removed wrists / ankles.
    restore_ends : bool
        Recompute a removed wrist / ankle from its elbow / knee and distal axis.
    suspicion : (F, 15) float64, optional
        Per joint, the residual of the data it rests on in units of the frame's noise (wrists /
        ankles: their rays' rms; elbows / knees and roots: their segments' plane rms). Among joints
        in equally many violations, the more suspicious is removed (a bone too long says only that
        one of its two ends is wrong). Without it: ends before middles before roots.
    anchor_m : (F, 3) float64, optional
        The triangulated rough navel: checked as a 16th point at the navel's path lengths.
    anchor_sigma_m : (F,) float64, optional
        Its uncertainty, metres (with ``anchor_m``).
    anchor_trusted : (F,) bool, optional
        Frames where the anchor wins ties against a joint (default: all).

    Returns
    -------
    joints, reasons, and ``gated (F, 15)`` bool (removed or recomputed by this check).
    """
    D, adj, D16, adj16 = _path_tables(body)
    joints = joints.copy()
    reasons = reasons.copy()
    F = joints.shape[0]
    n = len(JOINTS)
    # A joint's predicted noise widens its tolerance only up to the model's own slack at the trunk's
    # scale: a joint predicted to be decimetres uncertain is no evidence against anything.
    sig_cap = (options.rel_tol * (body.h1 + body.h2) + options.abs_tol_m) / options.k_sigma
    sig = np.minimum(np.where(np.isnan(sigma_m), 0.0, sigma_m), sig_cap)
    gated = np.zeros((F, n), bool)
    names = list(JOINTS)
    # Priority on ties: ends before middles before roots before the torso (ends are single
    # triangulations; roots and the torso rest on more views).
    order = np.broadcast_to(_TIE_ORDER, (F, n))
    if suspicion is not None:
        sus = np.where(np.isnan(suspicion), 0.0, suspicion)
        order = 0.5 * sus / (1.0 + sus) + 0.1 * order  # in [0, 0.53): never outweighs one violation
    pts = joints
    if anchor_m is not None:
        # The rough navel guess as a 16th point, at the navel's path lengths, with its own
        # uncertainty: an independent anchor where few joints are determined. On ties it wins when
        # ``anchor_trusted`` (seen in 3 or more views: its rays agree with each other), else it is
        # removed first (it is rough). Never emitted.
        D, adj = D16, adj16
        sig = np.concatenate([sig, np.where(np.isnan(anchor_sigma_m), 0.0, anchor_sigma_m)[:, None]], axis=1)
        trusted = np.ones(F, bool) if anchor_trusted is None else np.asarray(anchor_trusted, bool)
        order = np.concatenate([order, np.where(trusted, -0.5, 0.55)[:, None]], axis=1)
        pts = np.concatenate([joints, anchor_m[:, None]], axis=1)
        names.append("the navel guess")
    pair_sig = np.sqrt(sig[:, :, None] ** 2 + sig[:, None, :] ** 2)
    tol = options.rel_tol * D[None] + options.abs_tol_m + options.k_sigma * pair_sig  # (F, n, n)
    upper, lower = D[None] + tol, D[None] - tol
    act = np.arange(F)  # frames that may still violate: one without a violation never gets one
    for _ in range(len(names)):
        pa = pts[act]
        ok = np.isfinite(pa).all(axis=-1)
        # Component by component (a reduction over a last axis of 3 is slow on large batches).
        d0 = pa[:, :, None, 0] - pa[:, None, :, 0]
        d1 = pa[:, :, None, 1] - pa[:, None, :, 1]
        d2 = pa[:, :, None, 2] - pa[:, None, :, 2]
        dist = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        pair_ok = ok[:, :, None] & ok[:, None, :]
        with np.errstate(invalid="ignore"):
            too_far = pair_ok & (dist > upper[act])
            too_short = pair_ok & adj[None] & (dist < lower[act])
        bad = too_far | too_short
        count = bad.sum(axis=2)
        viol = count.max(axis=1) > 0
        if not viol.any():
            break
        score = np.where(count > 0, count + order[act], -1.0)
        worst = np.argmax(score, axis=1)
        fl = np.nonzero(viol)[0]  # local rows
        f = act[fl]
        j = worst[fl]
        # The partner with the largest excess, for the reason.
        excess = np.where(bad[fl, j], np.abs(dist[fl, j] - D[j]) - tol[f, j], -np.inf)
        p = np.argmax(excess, axis=1)
        for fli, fi, ji, pi in zip(fl, f, j, p):  # only frames with a violation; reasons are strings
            if ji >= n:
                continue  # the anchor: not a joint
            d, model = dist[fli, ji, pi], D[ji, pi]
            if adj[ji, pi]:
                what = f"{names[ji]} inconsistent with the bone to {names[pi]} ({_fmt(d)} m from it, model {_fmt(model)} m)"
            else:
                what = f"{names[ji]} out of the body's reach ({_fmt(d)} m from {names[pi]}, at most {_fmt(model)} m)"
            reasons[fi, ji] = what
        pts[f, j] = np.nan
        real = j < n
        gated[f[real], j[real]] = True
        act = f
    joints = pts[:, :n]
    if not gated.any():
        return joints, reasons, gated
    # A root hangs off its middle joint (root = middle + len_up a_up): it goes with it.
    for limb in LIMBS:
        _, mid, root = LIMB_JOINTS[limb]
        drop = gated[:, J[mid]] & np.all(np.isfinite(joints[:, J[root]]), -1)
        joints[drop, J[root]] = np.nan
        reasons[drop, J[root]] = f"{mid} inconsistent with the body model ({root} is placed from it)"
        gated[:, J[root]] |= drop
    if restore_ends and axes is not None:
        lengths = body.limb_lengths()
        for k, limb in enumerate(LIMBS):
            end, mid, _ = LIMB_JOINTS[limb]
            redo = gated[:, J[end]] & np.all(np.isfinite(joints[:, J[mid]]), -1) & np.all(np.isfinite(axes[:, 2 * k]), -1)
            if np.any(redo):
                cand = joints[:, J[mid]] - lengths[k, 0] * np.nan_to_num(axes[:, 2 * k])
                joints[redo, J[end]] = cand[redo]
                reasons[redo, J[end]] = ""
        # The recomputed ends must pass the same test (one more pass, without restoring).
        if np.any(gated):
            joints2, reasons2, gated2 = gate_reach(joints, reasons, sigma_m, body, options, restore_ends=False,
                                                   suspicion=suspicion, anchor_m=anchor_m, anchor_sigma_m=anchor_sigma_m,
                                                   anchor_trusted=anchor_trusted)
            return joints2, reasons2, gated | gated2
    return joints, reasons, gated


def fix_swapped_pairs(joints: np.ndarray, reasons: np.ndarray, sigma_m: np.ndarray, body: Body,
                      options: GatingOptions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Check 1 of the module docstring: arms vs legs left / right.

    Returns joints, reasons, and ``swapped (F, 2)`` int: per pair (arms, legs) 1 = swapped back,
    -1 = removed (undecidable), 0 = consistent or not testable.
    """
    joints = joints.copy()
    reasons = reasons.copy()
    F = joints.shape[0]
    out = np.zeros((F, 2), int)
    x = lambda n: joints[:, J[n]]  # noqa: E731
    n1 = x("left_shoulder") - x("right_shoulder")
    n2 = x("left_hip") - x("right_hip")
    up = (x("left_shoulder") + x("right_shoulder")) / 2 - (x("left_hip") + x("right_hip")) / 2
    with np.errstate(invalid="ignore", divide="ignore"):
        n1u = n1 / np.linalg.norm(n1, axis=-1, keepdims=True)
        n2u = n2 / np.linalg.norm(n2, axis=-1, keepdims=True)
        upu = up / np.linalg.norm(up, axis=-1, keepdims=True)
        # Horizontal parts (across the trunk axis) of the two lines.
        h1v = n1u - np.sum(n1u * upu, -1, keepdims=True) * upu
        h2v = n2u - np.sum(n2u * upu, -1, keepdims=True) * upu
        cos_twist = np.sum(h1v * h2v, -1) / (np.linalg.norm(h1v, axis=-1) * np.linalg.norm(h2v, axis=-1))
    testable = np.isfinite(cos_twist)
    # Significant: the lines' direction noise is about sigma / half-width radians.
    sig = np.nan_to_num(sigma_m, nan=0.0)
    s_ang = np.sqrt((sig[:, J["left_shoulder"]] ** 2 + sig[:, J["right_shoulder"]] ** 2) / body.shoulder_width ** 2
                    + (sig[:, J["left_hip"]] ** 2 + sig[:, J["right_hip"]] ** 2) / body.hip_width ** 2)
    opposed = testable & (cos_twist < -np.minimum(options.k_sigma * s_ang, 0.5))
    if not np.any(opposed):
        return joints, reasons, out
    # Forward from the hip line and the knees: a knee points forward of its hip-ankle line.
    fwd = np.cross(upu, n2u)  # forward = up x left (x left, y forward, z up)
    vote = np.zeros(F)
    noise = np.zeros(F)
    for limb in ("left_leg", "right_leg"):
        end, mid, root = LIMB_JOINTS[limb]
        bend = x(mid) - (x(root) + x(end)) / 2
        v = np.sum(bend * fwd, -1)
        vote += np.nan_to_num(v)
        noise += np.nan_to_num(sig[:, J[mid]] ** 2 + (sig[:, J[root]] ** 2 + sig[:, J[end]] ** 2) / 4)
    thr = options.k_sigma * np.sqrt(noise) + options.abs_tol_m
    legs_swapped = opposed & (vote < -thr)
    arms_swapped = opposed & (vote > thr)
    undecided = opposed & ~legs_swapped & ~arms_swapped
    swapped = np.stack([arms_swapped, legs_swapped], axis=1)
    perm = swap_permutation(swapped)
    joints = np.take_along_axis(joints, perm[..., None], axis=1)
    reasons = exchange_reasons(reasons, perm)  # each reason names its own joint's side
    out[swapped] = 1
    swaps = ((0, ("left_arm", "right_arm")), (1, ("left_leg", "right_leg")))
    for pair, (a, b) in swaps:
        ia, ib = [J[n] for n in LIMB_JOINTS[a]], [J[n] for n in LIMB_JOINTS[b]]
        for idx in ia + ib:
            joints[undecided, idx] = np.nan
            reasons[undecided, idx] = ("left and right contradict between arms and legs (shoulder line turned "
                                       "more than 90 deg against the hip line) and the knees are too straight "
                                       "to tell which pair is swapped")
        out[undecided, pair] = -1
    return joints, reasons, out


_WIDTH_PAIRS = (("left_shoulder", "right_shoulder", 1, 3), ("left_hip", "right_hip", 5, 7))  # roots, upper segments


def gate_widths(joints: np.ndarray, reasons: np.ndarray, body: Body, options: GatingOptions, *,
                segment_views: np.ndarray, segment_plane_ratio: np.ndarray,
                noise_m: "np.ndarray | None" = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Check 3 of the module docstring: shoulders (hips) the model's width apart.

    Parameters
    ----------
    joints : (F, 15, 3) float64
        Metres, NaN = undetermined (the limb stage's joints, before the torso).
    reasons : (F, 15) object
    body : Body
    options : GatingOptions
        ``width_rel_tol`` is the tolerance, as a fraction of the width; ``k_sigma`` scales ``noise_m``.
    segment_views, segment_plane_ratio : (F, 8)
        Views of each segment's planes and their ``lambda_1 / lambda_2`` (the limb stage's
        diagnostics): the weaker upper segment's root goes.
    noise_m : (F,) float64, optional
        The frame's joint noise (the median segment's plane rms, metres): ``k_sigma sqrt(2)`` times it
        widens the tolerance (pixel noise alone moves two roots apart by that much).

    Returns
    -------
    joints, reasons, and ``gated (F, 15)`` bool (removed here).
    """
    joints, reasons = joints.copy(), reasons.copy()
    gated = np.zeros(joints.shape[:2], bool)
    views = np.asarray(segment_views, float)
    ratio = np.nan_to_num(np.asarray(segment_plane_ratio, float), nan=0.0)
    for (a, b, sa, sb), width, what in zip(_WIDTH_PAIRS, (body.shoulder_width, body.hip_width), ("shoulder", "hip")):
        ia, ib = J[a], J[b]
        with np.errstate(invalid="ignore"):
            d = np.sqrt(((joints[:, ia] - joints[:, ib]) ** 2).sum(-1))
            tol = options.width_rel_tol * width + (0.0 if noise_m is None else options.k_sigma * np.sqrt(2.0) * np.nan_to_num(noise_m))
            bad = np.isfinite(d) & (np.abs(d - width) > tol)
        if not np.any(bad):
            continue
        a_weaker = (views[:, sa] < views[:, sb]) | ((views[:, sa] == views[:, sb]) & (ratio[:, sa] <= ratio[:, sb]))
        for f in np.nonzero(bad)[0]:
            drop, seg_v = (ia, views[f, sa]) if a_weaker[f] else (ib, views[f, sb])
            joints[f, drop] = np.nan
            gated[f, drop] = True
            reasons[f, drop] = (f"{JOINTS[drop]} dropped: {a} and {b} {d[f]:.2f} m apart, the model's {what} width "
                                f"{width:.2f} m (tolerance {np.broadcast_to(tol, d.shape)[f]:.2f} m); its upper segment is the weaker "
                                f"({int(seg_v)} views)")
    return joints, reasons, gated


__all__ = ["GatingOptions", "fix_swapped_pairs", "gate_reach", "gate_widths", "model_distances", "path_lengths"]
