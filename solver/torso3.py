"""The torso from three of its four roots (session 6): the navel, and where the views allow, the
missing shoulder / hip, from the body model's rigid chest and waist (§2.3's model, not its cases).

The paper's torso (§2.3, :mod:`solver.torso`) needs both shoulders and both hips. With one of them
unknown (its arm / leg unseen or gated), the body model still says a lot:

- the complete pair (say the hips ``A``, ``B``, midpoint ``M``, unit line ``n``) puts the navel ``N``
  on the circle ``|N - M| = h_other``, ``n . (N - M) = 0`` (its sphere and its mid-plane);
- the known root ``K`` of the incomplete pair and the missing one ``X`` are ``2 half`` apart, their
  midpoint is ``h_own`` from the navel and their mid-plane contains it; so ``|N - K|^2 = h_own^2 +
  half^2``: a sphere that cuts the circle in two points (front / back, the mirror pair of §2.3);
- the rough navel guess (triangulated, ``navel_guess_sigma``) chooses between them and pins the
  navel where the two points nearly coincide;
- ``X`` itself: the chest (waist) may still turn about the axis ``K - N``; only an observation of
  its own limb fixes that: the middle joint (elbow / knee) at the upper segment's length, plus a soft
  prior that the two lines are roughly parallel (trunk twist, ``twist_sigma``).

All of it is one small weighted least-squares problem in ``(X, N)`` (6 unknowns) per frame, solved
by Gauss-Newton vectorised over frames from two starts (the mirror candidates). Its first-order
covariance decides what is emitted: the navel where its worst-direction std is below
``max_navel_sigma_m``, the root and its pair's midpoint (neck / pelvis) where the root's is below
``max_root_sigma_m``, each also only where the two starts do not end in two different, similarly
good solutions. Everything else stays NaN with a reason naming what is missing. The results rest on
the body model more than a four-root torso does: ``torso_three_roots`` in the diagnostics flags them.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ._arrays import EYE3 as _EYE3
from ._arrays import norm as _norm
from ._arrays import unit as _unit
from .body import Body
from .names import JOINT_INDEX, LIMB_JOINTS
from .torso import TorsoOptions, solve_torso_robust

J = JOINT_INDEX
_ROOTS = ("left_shoulder", "right_shoulder", "left_hip", "right_hip")
_ROOT_IDX = np.array([J[n] for n in _ROOTS])
_PARTNER = (1, 0, 3, 2)
_MID_OF_PAIR = ("neck", "neck", "pelvis", "pelvis")
_LIMB_OF_ROOT = ("left_arm", "right_arm", "left_leg", "right_leg")


@dataclass(frozen=True)
class ThreeRootOptions:
    """Options of :func:`solve_three_roots`.

    Attributes
    ----------
    enabled : bool
        Off = the torso needs all four roots (the earlier behaviour).
    model_sigma_m : float
        Metres: std of the body model's distances (widths, chest / waist heights, upper segment
        length) and of the navel's distance to a mid-plane: a subject differs from its measured
        body.toml by about a centimetre, and the known roots carry the frame's noise on top.
    twist_sigma : float
        Std (per component of the unit-vector difference, ~radians) of the soft prior that the
        shoulder line and the hip line are parallel. Trunk twist reaches 30-45 deg, so 0.5: it only
        breaks ties the observations leave (a root fixed by it alone fails ``max_root_sigma_m``).
    max_navel_sigma_m, max_root_sigma_m : float
        Metres: emit the navel / the missing root only where the first-order std in its worst
        direction is below these.
    max_chi2 : float
        Emit nothing where the solution's normalised cost (chi-square per residual) exceeds this:
        the model and the three roots do not fit together (a wrong root or a wrong guess).
    ambiguity_m : float
        Metres: the two starts ending in navels (roots) farther apart than this with costs within
        ``ambiguity_chi2`` of each other = two solutions the frame cannot tell apart: not emitted.
    ambiguity_chi2 : float
    steps : int
        Gauss-Newton steps per start (fixed count; a step is kept only where it lowers the cost).
    """

    enabled: bool = False
    model_sigma_m: float = 0.012
    twist_sigma: float = 0.5
    max_navel_sigma_m: float = 0.035
    max_root_sigma_m: float = 0.03
    max_chi2: float = 4.0
    ambiguity_m: float = 0.03
    ambiguity_chi2: float = 4.0
    steps: int = 12


@dataclass(frozen=True, eq=False)
class ThreeRootSolution:
    """Result of :func:`solve_three_roots` (all (F, ...) arrays).

    Attributes
    ----------
    navel_m, root_m, pair_mid_m : (F, 3) float64
        The navel, the missing root and its pair's midpoint (neck or pelvis); NaN where not emitted.
    missing : (F,) int
        Index (0..3 in left_shoulder, right_shoulder, left_hip, right_hip) of the missing root, -1
        where the frame does not have exactly three roots.
    navel_sigma_m, root_sigma_m : (F,) float64
        First-order std in the worst direction, metres (NaN where not solved).
    chi2 : (F,) float64
        Normalised cost at the solution.
    reason : (F,) object
        Why the navel was not emitted ("" where it was or where the frame was not a three-root one).
    root_reason : (F,) object
        Why the missing root was not emitted ("" where it was).
    """

    navel_m: np.ndarray
    root_m: np.ndarray
    pair_mid_m: np.ndarray
    missing: np.ndarray
    navel_sigma_m: np.ndarray
    root_sigma_m: np.ndarray
    chi2: np.ndarray
    reason: np.ndarray
    root_reason: np.ndarray


def _residuals(z: np.ndarray, c: dict) -> np.ndarray:
    """Weighted residuals (A, R) at z = (X, N) (A, 6); see the module docstring."""
    X, N = z[:, :3], z[:, 3:]
    K, M, n_o, s = c["K"], c["M"], c["n_other"], c["sigma"]
    u = X - K
    du = _norm(u, axis=-1)
    P = (X + K) / 2.0
    r = [
        (du - 2.0 * c["half"]) / s,                               # own pair's width
        (_norm(N - M, axis=-1) - c["h_other"]) / s,               # complete pair's sphere
        ((N - M) * n_o).sum(-1) / s,                              # complete pair's mid-plane
        (_norm(N - P, axis=-1) - c["h_own"]) / s,                 # own pair's sphere
        ((N - P) * u).sum(-1) / np.maximum(du, 1e-9) / s,         # own pair's mid-plane
        c["w_mid"] * (_norm(X - c["mid"], axis=-1) - c["L_up"]) / s,  # upper segment's length
    ]
    # Soft twist prior: the own line (left minus right) roughly parallel to the complete pair's.
    own_dir = c["sign"][:, None] * u / np.maximum(du, 1e-9)[:, None]
    tw = (own_dir - n_o) / c["twist_sigma"]
    g = c["w_guess"][:, None] * (N - c["guess"]) / c["guess_sigma"][:, None]
    return np.concatenate([np.stack(r, -1), tw, g], -1)


def _jacobian(z: np.ndarray, c: dict, r0: np.ndarray) -> np.ndarray:
    """Forward-difference Jacobian (A, R, 6) (the residuals are smooth; 1e-7 m steps)."""
    h = 1e-7
    cols = []
    for k in range(6):
        zk = z.copy()
        zk[:, k] += h
        cols.append((_residuals(zk, c) - r0) / h)
    return np.stack(cols, -1)


def _take(c: dict, idx: np.ndarray) -> dict:
    return {k: (v[idx] if isinstance(v, np.ndarray) and v.ndim >= 1 else v) for k, v in c.items()}


def _gauss_newton(z: np.ndarray, c: dict, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Damped Gauss-Newton from z (A, 6); returns z, cost (A,) and the information matrix (A, 6, 6)."""
    lam = np.full(len(z), 1e-3)
    r = _residuals(z, c)
    cost = (r * r).sum(-1)
    for _ in range(steps):
        Jm = _jacobian(z, c, r)
        H = np.einsum("ari,arj->aij", Jm, Jm)
        gvec = np.einsum("ari,ar->ai", Jm, r)
        Hd = H + lam[:, None, None] * np.eye(6) * (np.einsum("aii->ai", H)[:, :, None] + 1e-9)
        ok = np.all(np.isfinite(Hd), axis=(1, 2)) & np.all(np.isfinite(gvec), -1)
        step = np.zeros_like(z)
        if ok.any():
            step[ok] = -np.linalg.solve(Hd[ok], gvec[ok][..., None])[..., 0]
        zn = z + step
        rn = _residuals(zn, c)
        cn = (rn * rn).sum(-1)
        better = np.isfinite(cn) & (cn < cost)
        z = np.where(better[:, None], zn, z)
        r = np.where(better[:, None], rn, r)
        cost = np.where(better, cn, cost)
        lam = np.where(better, lam / 3.0, lam * 4.0)
    Jm = _jacobian(z, c, r)
    H = np.einsum("ari,arj->aij", Jm, Jm)
    return z, cost, H


def solve_three_roots(joints: np.ndarray, navel_guess: np.ndarray, guess_sigma_m: np.ndarray, body: Body,
                      options: ThreeRootOptions = ThreeRootOptions(), *,
                      noise_m: "np.ndarray | None" = None) -> ThreeRootSolution:
    """The navel (and the missing root) of frames with exactly three of the four torso roots.

    Parameters
    ----------
    joints : (F, 15, 3) float64
        Joints after the limb stage and its gates, metres (NaN = unknown); the roots, the middle
        joints (elbows / knees) of the incomplete pair's limb are read.
    navel_guess : (F, 3) float64
        The triangulated rough navel, metres; NaN = unknown (then only the model and the roots).
    guess_sigma_m : (F,) float64
        The guess' std, metres.
    body : Body
    options : ThreeRootOptions
    noise_m : (F,) float64, optional
        The frame's joint noise (metres); added in quadrature to ``model_sigma_m``.

    Returns
    -------
    ThreeRootSolution
    """
    F = len(joints)
    nan3 = np.full((F, 3), np.nan)
    empty = np.full(F, "", dtype=object)
    out = ThreeRootSolution(nan3.copy(), nan3.copy(), nan3.copy(), np.full(F, -1), np.full(F, np.nan),
                            np.full(F, np.nan), np.full(F, np.nan), empty.copy(), empty.copy())
    roots = joints[:, _ROOT_IDX]  # (F, 4, 3)
    known = np.all(np.isfinite(roots), -1)
    three = known.sum(1) == 3
    if not options.enabled or not three.any():
        return out
    idx = np.nonzero(three)[0]
    miss = np.argmin(known[idx], axis=1)  # the one unknown root
    partner = np.array(_PARTNER)[miss]
    shoulder = miss < 2
    rows = np.arange(len(idx))
    K = roots[idx, partner]
    # The complete pair: hips when a shoulder is missing, else shoulders.
    oa = np.where(shoulder, 2, 0)
    A, B = roots[idx, oa], roots[idx, oa + 1]
    M = (A + B) / 2.0
    n_other = _unit(A - B)
    half = np.where(shoulder, body.shoulder_half, body.hip_half)
    h_own = np.where(shoulder, body.h1, body.h2)
    h_other = np.where(shoulder, body.h2, body.h1)
    L_up = np.array([body.limb_lengths()[k, 1] for k in range(4)])[miss]
    mid_idx = np.array([J[LIMB_JOINTS[l][1]] for l in _LIMB_OF_ROOT])[miss]
    mid = joints[idx, mid_idx]
    has_mid = np.all(np.isfinite(mid), -1)
    guess = navel_guess[idx]
    has_g = np.all(np.isfinite(guess), -1)
    gs = np.asarray(guess_sigma_m, float)[idx]
    has_g &= np.isfinite(gs) & (gs > 0)
    noise = np.zeros(len(idx)) if noise_m is None else np.nan_to_num(np.asarray(noise_m, float)[idx])
    sigma = np.sqrt(options.model_sigma_m ** 2 + noise ** 2)
    # Left minus right: a missing left root is X - K's direction, a missing right one K - X's.
    sign = np.where(miss % 2 == 0, 1.0, -1.0)
    c = {"K": K, "M": M, "n_other": n_other, "sigma": sigma, "half": half, "h_own": h_own, "h_other": h_other,
         "mid": np.where(has_mid[:, None], mid, 0.0), "L_up": L_up, "w_mid": has_mid.astype(float),
         "sign": sign, "twist_sigma": options.twist_sigma,
         "guess": np.where(has_g[:, None], guess, 0.0), "w_guess": has_g.astype(float),
         "guess_sigma": np.where(has_g, gs, 1.0)}
    # Two starts: the own line parallel to the complete one, the navel on the segment between the
    # pairs' midpoints, pushed to the front and to the back of the trunk (the mirror candidates).
    X0 = K + sign[:, None] * 2.0 * half[:, None] * n_other
    P0 = (X0 + K) / 2.0
    axis = _unit(P0 - M)
    fwd = _unit(np.cross(axis, n_other)) * np.where(shoulder, -1.0, 1.0)[:, None]
    frac = (h_other / (h_own + h_other))[:, None]
    N_mid = M + frac * (P0 - M)
    offs = 0.5 * np.minimum(h_own, h_other)[:, None]
    # The own line also turned by +-40 deg about the trunk axis (the mirror solutions of the root).
    starts = []
    for turn in (0.0, 0.7, -0.7):
        ct, st = np.cos(turn), np.sin(turn)
        dirn = ct * n_other + st * np.cross(axis, n_other)
        Xs = K + sign[:, None] * 2.0 * half[:, None] * dirn
        for o in (1.0, -1.0):
            starts.append(np.concatenate([Xs, N_mid + o * offs * fwd], -1))
    sols = [_gauss_newton(z0, c, options.steps) for z0 in starts]
    Z = np.stack([s_[0] for s_ in sols], 1)        # (A, S, 6)
    C = np.stack([np.nan_to_num(s_[1], nan=np.inf) for s_ in sols], 1)
    best = np.argmin(C, axis=1)
    z, cost = Z[rows, best], C[rows, best]
    H = np.stack([s_[2] for s_ in sols], 1)[rows, best]
    # The most different of the other ends whose cost is close: the frame's alternative solution.
    close_s = (C - cost[:, None]) < options.ambiguity_chi2
    dN = np.where(close_s, _norm(Z[..., 3:] - z[:, None, 3:], axis=-1), 0.0).max(1)
    dX = np.where(close_s, _norm(Z[..., :3] - z[:, None, :3], axis=-1), 0.0).max(1)
    good_H = np.all(np.isfinite(H), axis=(1, 2))
    cov = np.full_like(H, np.nan)
    with np.errstate(invalid="ignore", over="ignore"):
        if good_H.any():
            Hg = H[good_H] + 1e-12 * np.eye(6)
            cond_ok = np.linalg.cond(Hg) < 1e14
            cg = np.full_like(Hg, np.nan)
            cg[cond_ok] = np.linalg.inv(Hg[cond_ok])
            cov[good_H] = cg
    def worst(S: np.ndarray) -> np.ndarray:
        ev = np.full(len(S), np.nan)
        fin = np.all(np.isfinite(S), axis=(1, 2))
        if fin.any():
            ev[fin] = np.sqrt(np.maximum(np.linalg.eigvalsh(S[fin])[:, -1], 0.0))
        return ev
    s_root, s_navel = worst(cov[:, :3, :3]), worst(cov[:, 3:, 3:])
    n_res = 6 + 3 + 3 * has_g + has_mid - 1  # rows that carry information (the mid row only with a mid)
    chi2 = cost / np.maximum(n_res - 0, 1)
    X, N = z[:, :3], z[:, 3:]
    with np.errstate(invalid="ignore"):
        amb_navel = dN > options.ambiguity_m
        amb_root = dX > options.ambiguity_m
        fits = np.isfinite(chi2) & (chi2 <= options.max_chi2)
        navel_ok = fits & ~amb_navel & (s_navel < options.max_navel_sigma_m)
        root_ok = navel_ok & ~amb_root & (s_root < options.max_root_sigma_m)
    names = np.array(_ROOTS, dtype=object)[miss]
    why = np.where(~fits, "three-root torso: the body model does not fit the known roots",
                   np.where(amb_navel, "three-root torso: two navel solutions (front / back) fit alike",
                            "three-root torso: the navel is not determined well enough"))
    why = np.where(navel_ok, "", why)
    why = np.where(why == "", "", why + " (" + names + " unknown)")
    root_why = np.where(~navel_ok, why,
                        np.where(amb_root, "three-root torso: two solutions of " + names + " fit alike",
                                 names + " not determined by its limb and the body model"))
    root_why = np.where(root_ok, "", root_why)
    navel = np.where(navel_ok[:, None], N, np.nan)
    root = np.where(root_ok[:, None], X, np.nan)
    pmid = np.where(root_ok[:, None], (X + K) / 2.0, np.nan)
    out.navel_m[idx], out.root_m[idx], out.pair_mid_m[idx] = navel, root, pmid
    out.missing[idx] = miss
    out.navel_sigma_m[idx], out.root_sigma_m[idx], out.chi2[idx] = s_navel, s_root, chi2
    out.reason[idx], out.root_reason[idx] = why, root_why
    return out


@dataclass(frozen=True, eq=False)
class CompletedTorso:
    """Result of :func:`complete_torso` (all (F, ...) arrays).

    Attributes
    ----------
    joints_m : (F, 15, 3) float64
        The input joints with the derived ones filled, metres.
    derived : (F, 15) bool
        The joints this function filled (neck, pelvis, navel; with ``three_roots`` also a root).
    posture : (F,) object
        The robust torso's label where it derived the navel, else None.
    """

    joints_m: np.ndarray
    derived: np.ndarray
    posture: np.ndarray


@dataclass(frozen=True)
class CompletionOptions:
    """Model-consistency tests of :func:`complete_torso` (the roots it builds on were filled by a
    sequence stage, in frames the solver found hard: they are trusted only where they still fit the
    body model).

    Attributes
    ----------
    width_tol_m : float
        Metres: the shoulders (hips) must be the model's width apart within this. The solver's own
        roots of a solved torso are at the model's widths exactly (``TorsoOptions.width_constraint``),
        so a larger deviation means the fill (or one of its ends) is off.
    trunk_tol_m : float
        Metres: with both pairs known, ``|neck - pelvis|`` must lie between the model's trunk at a
        ``max_bow`` bow and its straight length ``h1 + h2``, each widened by this.
    max_bow : float
        Radians (60 deg: trunk flexion between the chest and the waist beyond that is rare).
    max_twist : float
        Radians: the shoulder line turned against the hip line by more than this = not one body
        (60 deg: the angle between the lines combines the trunk's axial rotation, up to about 45-50
        deg, and its lateral lean, up to about 30 deg; arccos(cos 50 cos 30) = 56 deg).
    navel : bool
        Also derive the navel (the robust torso on the four roots and the frame's guess). Off by
        default: on the 13 dev seeds the navels derived so were 56 mm off on average (neck 24,
        pelvis 27) and the pooled p95 rose 69.9 -> 70.9 mm on the first 47 sessions (docs/solver.md,
        session 6); the neck and pelvis alone left it unchanged.
    min_noise_m : float
        Metres: floor of the roots' noise given to the navel's robust torso (filled roots are
        interpolations, good to about a centimetre; overconfident mid-planes would decide the
        front / back choice on their noise).
    """

    width_tol_m: float = 0.02
    min_mirror_gap: float = 0.0
    need_guess: bool = False
    trunk_tol_m: float = 0.03
    max_bow: float = float(np.deg2rad(60.0))
    max_twist: float = float(np.deg2rad(60.0))
    navel: bool = False
    min_noise_m: float = 0.01


def _consistent(x: np.ndarray, body: Body, options: CompletionOptions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per frame (F,) bool: the shoulders fit the model's width, the hips do, and the trunk between
    them fits (length and twist)."""
    SL, SR, HL, HR = (x[:, J[n]] for n in _ROOTS)
    with np.errstate(invalid="ignore"):
        ws, wh = _norm(SL - SR, axis=-1), _norm(HL - HR, axis=-1)
        sh_ok = np.abs(ws - body.shoulder_width) <= options.width_tol_m
        hp_ok = np.abs(wh - body.hip_width) <= options.width_tol_m
        D = _norm((SL + SR) / 2.0 - (HL + HR) / 2.0, axis=-1)
        h1, h2 = body.h1, body.h2
        d_min = np.sqrt(h1 ** 2 + h2 ** 2 + 2.0 * h1 * h2 * np.cos(options.max_bow))
        cos_tw = ((SL - SR) * (HL - HR)).sum(-1) / (ws * wh)
        both = (D <= h1 + h2 + options.trunk_tol_m) & (D >= d_min - options.trunk_tol_m) & (cos_tw >= np.cos(options.max_twist))
    return sh_ok, hp_ok, both


def complete_torso(joints: np.ndarray, navel_guess: np.ndarray, body: Body, *,
                   allowed: "np.ndarray | None" = None, noise_m: "np.ndarray | None" = None,
                   options: TorsoOptions = TorsoOptions(),
                   completion: CompletionOptions = CompletionOptions(),
                   three_roots: "ThreeRootOptions | None" = None) -> CompletedTorso:
    """Neck, pelvis and navel derived from roots that a later stage filled in.

    A sequence stage that fills gaps joint by joint (:func:`solver.temporal.temporal_pass`) fills
    a shoulder or a hip whose own gap is short, but not the neck / pelvis / navel: their gaps are the
    union of their roots' gaps (the torso needs all four), hence longer. This derives them again
    from the completed roots, as the solver would have: the neck (pelvis) is the midpoint of the
    shoulders (hips), §2.3; with ``completion.navel`` (off by default) the navel comes from :func:`solver.torso.solve_torso_robust` on the four
    roots and the frame's navel guess (single-frame mirror choice; the roots themselves are not
    changed). Only where the roots fit the body model (:class:`CompletionOptions`): a filled root
    that does not is left as it is, but nothing more is built on it. With ``three_roots`` the frames that still lack one root get the navel of
    :func:`solve_three_roots` (only where it passes its tests; off by default, see docs/solver.md).

    Parameters
    ----------
    joints : (F, 15, 3) float64
        Joints after the fill, metres; NaN = undetermined.
    navel_guess : (F, 3) float64
        The solver's triangulated rough navel of each frame (``Poses.diagnostics["navel_guess_m"]``),
        metres; NaN where unknown.
    body : Body
    allowed : (F, 15) bool, optional
        Joints that may be derived (default: every undetermined one). A joint removed on purpose
        (e.g. a temporal outlier) should not be: pass False there.
    noise_m : (F,) float64, optional
        The roots' noise per frame, metres (e.g. the solver's ``joint_sigma_m``); floored at
        ``completion.min_noise_m``.
    options : TorsoOptions
        Of the navel's robust torso (``temporal`` is not used: frames are taken one by one).
    completion : CompletionOptions
    three_roots : ThreeRootOptions, optional

    Returns
    -------
    CompletedTorso
    """
    x = np.array(joints, dtype=float, copy=True)
    F = len(x)
    derived = np.zeros(x.shape[:2], bool)
    posture = np.full(F, None, dtype=object)
    if F == 0:
        return CompletedTorso(x, derived, posture)
    missing = ~np.all(np.isfinite(x), axis=-1)
    may = missing if allowed is None else missing & np.asarray(allowed, bool)
    sh_ok, hp_ok, trunk_ok = _consistent(x, body, completion)
    four_known = np.all(np.isfinite(x[:, _ROOT_IDX]), axis=(1, 2))
    # A pair must fit its width; where all four roots are known, the trunk between them too.
    fits = {"neck": sh_ok & (trunk_ok | ~four_known), "pelvis": hp_ok & (trunk_ok | ~four_known)}
    for mid, (a, b) in (("neck", ("left_shoulder", "right_shoulder")), ("pelvis", ("left_hip", "right_hip"))):
        both = np.all(np.isfinite(x[:, [J[a], J[b]]]), axis=(1, 2)) & may[:, J[mid]] & fits[mid]
        x[both, J[mid]] = (x[both, J[a]] + x[both, J[b]]) / 2.0
        derived[both, J[mid]] = True
    nav = J["navel"]
    four = four_known & sh_ok & hp_ok & trunk_ok & may[:, nav] & completion.navel
    if four.any():
        idx = np.nonzero(four)[0]
        sub = x[idx].copy()
        reasons = np.full(sub.shape[:2], "", dtype=object)
        opts = dataclasses.replace(options, temporal=False)
        sig = np.full(len(idx), completion.min_noise_m)
        if noise_m is not None:
            sig = np.fmax(sig, np.asarray(noise_m, float)[idx])
        sol = solve_torso_robust(sub, reasons, np.asarray(navel_guess, float)[idx], body, opts, joint_sigma_m=sig)
        n_ok = np.all(np.isfinite(sol.joints_m[:, nav]), -1)
        if completion.min_mirror_gap > 0:
            # The front / back choice must be clear from this frame alone (no sequence to help).
            with np.errstate(invalid="ignore"):
                n_ok &= sol.diagnostics["torso_mirror_energy_gap"] >= completion.min_mirror_gap
        if completion.need_guess:
            n_ok &= np.all(np.isfinite(np.asarray(navel_guess, float)[idx]), -1)
        x[idx[n_ok], nav] = sol.joints_m[n_ok, nav]
        derived[idx[n_ok], nav] = True
        posture[idx[n_ok]] = sol.posture[n_ok]
    if three_roots is not None and three_roots.enabled:
        still = may[:, nav] & ~np.all(np.isfinite(x[:, nav]), -1)
        if still.any():
            sg = np.full(F, 0.1 * (body.h1 + body.h2))
            s3 = solve_three_roots(np.where(still[:, None, None], x, np.nan), navel_guess, sg, body, three_roots)
            got = still & np.all(np.isfinite(s3.navel_m), -1)
            x[got, nav] = s3.navel_m[got]
            derived[got, nav] = True
    return CompletedTorso(x, derived, posture)


__all__ = ["CompletedTorso", "CompletionOptions", "ThreeRootOptions", "ThreeRootSolution", "complete_torso", "solve_three_roots"]
