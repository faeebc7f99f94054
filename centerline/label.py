"""Cross-view left / right labelling of the per-view limb candidates.

In one view a silhouette does not tell the left arm from the right one. Across calibrated views it
does: the back-projected planes of one 3D segment meet in one line (§2.2.1), and the rays of one
wrist meet in one point (§2.2.2); planes of different limbs do not. For every combination of
per-view swaps (exhaustive up to ``max_views_exhaustive`` views, greedy beyond) the labeller fits
both limbs in 3D and keeps the combination whose planes and rays disagree least (robust sum).
That fixes the labels up to one global swap, which anatomy and continuity decide:
- legs: knees bend backwards, so the bends give the body's forward direction f; the left limb's
  root (hip) lies towards f x up; the previous frame's 3D ankles are the other vote;
- arms: the shoulders' line agrees with the hips' line (the torso twists < 90 degrees), elbows
  bend forwards, and the previous frame's wrists.
Finally a view's segment whose plane misses the 3D axis fitted to the other views, or a tip whose
ray misses the triangulated point, is dropped (an occluded or mis-detected part).
Round 8 guards against the gross mistakes that passed those checks: arm candidates that are the
head (:meth:`Labeller._head_candidates`) are left out before the assignment; an arm's tip comes from
the largest agreeing set of its rays (:meth:`Labeller._tip_consensus`); a wrist out of the arm's
reach from the navel is dropped; and a limb pair whose left / right rests on nothing at a chain's
start is withheld for that frame rather than labelled by a coin's toss.
"""
from __future__ import annotations

import itertools
import logging
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from solver.body import Body
from solver.camera import Rig
from solver.names import POINTS, SEGMENTS
from solver.observations import Observations

from .config import CenterlineConfig
from .fit3d import RAY_CONDITION, CandidateArrays, fit_subsets, leave_one_out_planes
from .features import FrameObservation, LimbCandidate, ViewFeatures, ViewLabels

log = logging.getLogger(__name__)
_Z = np.array([0.0, 0.0, 1.0])


def _ok(a: np.ndarray) -> bool:
    """All entries finite: ``np.all(np.isfinite(a))`` without numpy's per-call overhead, for
    the 2-6 element arrays of the labeller's inner loops (a NaN or inf makes the sum non-finite)."""
    return math.isfinite(sum(a.ravel().tolist()))


def _norm(a: np.ndarray) -> float:
    """``np.linalg.norm`` of a 1-D vector (the same sqrt of its dot product), without the overhead."""
    return math.sqrt(float(a @ a))


def _dist(a: np.ndarray, b: np.ndarray) -> float:
    """Euclidean distance of two small vectors, in plain floats."""
    return math.sqrt(sum((x - y) * (x - y) for x, y in zip(a.tolist(), b.tolist())))


@dataclass
class _Cand:
    """Back-projected geometry of one candidate in one view."""

    view: int
    index: int
    planes: np.ndarray      # (2, 4): m (3) and d per segment; NaN if missing
    orient: np.ndarray      # (2, 3): ray(end) - ray(start) per segment (distal -> proximal in 3D)
    ray: np.ndarray         # (6,): camera centre, unit direction of the tip; NaN if missing
    toe: np.ndarray         # (6,): camera centre, unit direction of the toe; NaN if missing
    weight: np.ndarray      # (3,): confidences of the two segments and the tip
    flat: int = -1          # row in the frame's CandidateArrays of its kind


@dataclass
class _Limb3D:
    tip: np.ndarray         # (3,) or NaN
    axes: np.ndarray        # (2, 3) distal -> proximal, NaN if unknown
    root: np.ndarray        # (3,) proximal joint estimate (hip / shoulder), NaN if unknown
    bend: np.ndarray        # (3,) unit forward estimate from the bend, or zeros
    cost: float
    foot: np.ndarray        # (3,) ankle -> toe, or zeros


def _triangulate(rays: list[np.ndarray], tau2: float) -> tuple[np.ndarray, float]:
    """Least-squares point of rays (each (6,): centre, unit direction; NaN = absent) and its robust cost."""
    R = np.array([r for r in rays if _ok(r)])
    if len(R) < 2:
        return np.full(3, np.nan), 0.0
    P = np.eye(3)[None] - R[:, 3:, None] * R[:, None, 3:]
    A = P.sum(0)
    if np.linalg.eigvalsh(A)[0] <= 1.0 - np.cos(np.radians(8.0)):
        return np.full(3, np.nan), 0.0  # rays (nearly) parallel: no point
    x = np.linalg.solve(A, np.einsum("nij,nj->i", P, R[:, :3]))
    diff = x - R[:, :3]
    perp = diff - (diff * R[:, 3:]).sum(1, keepdims=True) * R[:, 3:]
    # Each ray gives 2 constraints on the point's 3 unknowns.
    return x, _score((perp ** 2).sum(1), tau2, dof=2 * len(R) - 3, weight=2.0)


def _score(r2: np.ndarray, tau2: float, *, dof: int, weight: float = 1.0) -> float:
    """Evidence-style cost of residuals: truncated quadratic per residual, minus half a unit per
    redundant constraint, so that a consistent match across more views scores *better* than
    leaving views unmatched (a plain residual sum would prefer fewer, unconstrained matches)."""
    rho = np.minimum(np.asarray(r2, float) / tau2, 1.0)
    return float(weight * rho.sum() - 0.5 * max(dof, 0) + 1e-3 * float(np.sum(np.minimum(r2, 4 * tau2))) / tau2)


class Labeller:
    """Labels the candidates of all views of a frame left / right; keeps the previous frame.

    Parameters
    ----------
    rig : Rig
        All cameras; :meth:`label` takes one ``ViewFeatures`` (or None) per rig camera, in order.
    body : Body
    config : CenterlineConfig
    """

    def __init__(self, rig: Rig, body: Body, *, config: CenterlineConfig = CenterlineConfig()) -> None:
        self.rig = rig
        self.body = body
        self.config = config
        self._prev: dict[str, np.ndarray] = {}
        self._evidence: dict[str, float] = {}
        self._prev_frame: int | None = None
        self._seen_frame: dict[str, np.ndarray] = {}
        self._frame = 0
        # Per kind, per view: the previous labelled candidates' (frame, (tip_px, bend_px)) for
        # left (0) and right (1); and this frame's two sides as (view, (tip_px, bend_px)) lists.
        self._prev2d: dict[str, dict[int, list]] = {}
        self._votes: dict[str, tuple[float, float, float]] = {}
        self._cur_sides: dict[str, list[list[tuple[int, tuple[np.ndarray, np.ndarray]]]]] = {}
        # Per kind while its labels are provisional (round 7): the summed anatomy votes (own,
        # hips) since the chain's start, for the current labels; absent = decided.
        self._provisional: dict[str, list[float]] = {}
        # Per kind: this frame's left / right rests on nothing (a chain's start without a clear
        # anatomy vote; round 8): its observations are withheld.
        self._weak_start: dict[str, bool] = {}
        # Per kind: the frame the current provisional chain started at (session 5), and this
        # frame's re-decision of a provisional chain: its start frame (see FrameObservation.relabelled).
        self._chain_start: dict[str, int] = {}
        self._relabel: dict[str, int] = {}
        self._unsure_since: dict[str, int] = {}
        # Per kind: recent frames' [anatomy, link] log-odds for the labels they were given (H5).
        self._history: dict[str, dict[int, list[float]]] = {}
        # Session 6: the decayed sum of the legs' (label-free) forward cues, and its frame.
        self._facing: tuple[int, np.ndarray] | None = None

    def reset(self) -> None:
        """Forget the previous frame (e.g. after a cut)."""
        self._prev.clear()
        self._evidence.clear()
        self._seen_frame.clear()
        self._prev2d.clear()
        self._votes.clear()
        self._provisional.clear()
        self._weak_start.clear()
        self._chain_start.clear()
        self._relabel.clear()
        self._unsure_since.clear()
        self._history.clear()
        self._facing = None
        self._prev_frame = None

    # -- geometry -----------------------------------------------------------------------------------
    def _prepare_views(self, views: Sequence[ViewFeatures | None]
                       ) -> tuple[dict[str, tuple[list[list[_Cand]], list[int]]], np.ndarray]:
        """Back-project every candidate of the frame: per kind (per-view candidate lists, their
        view indices), and the triangulated navel guess (3,) (NaN if unknown).

        All of a camera's points (segment ends, tips, toes, navel) are undistorted in one call.
        """
        out: dict[str, tuple[list[list[_Cand]], list[int]]] = {"arm": ([], []), "leg": ([], [])}
        C = len(self.rig)
        navel_rays = np.full((C, 3), np.nan)
        for c, vf in enumerate(views):
            if vf is None:
                continue
            cam = self.rig.cameras[c]
            cands = [("leg", j, cd) for j, cd in enumerate(vf.legs)] + [("arm", j, cd) for j, cd in enumerate(vf.arms)]
            px = np.full((6 * len(cands) + 1, 2), np.nan)
            for i, (_, _, cd) in enumerate(cands):
                px[6 * i:6 * i + 4] = cd.segments_px.reshape(4, 2)
                px[6 * i + 4] = cd.tip_px
                px[6 * i + 5] = cd.toe_px
            px[-1] = vf.navel_px
            if not np.any(np.isfinite(px)):
                continue
            rays = cam.rays(px)
            navel_rays[c] = rays[-1]
            if not cands:
                continue
            r = rays[:-1].reshape(len(cands), 6, 3)
            ra, rb = r[:, 0:4:2], r[:, 1:4:2]                     # (n, 2, 3) segment starts, ends
            nrm = np.empty_like(ra)             # ra x rb (np.cross's formula, without its overhead)
            nrm[..., 0] = ra[..., 1] * rb[..., 2] - ra[..., 2] * rb[..., 1]
            nrm[..., 1] = ra[..., 2] * rb[..., 0] - ra[..., 0] * rb[..., 2]
            nrm[..., 2] = ra[..., 0] * rb[..., 1] - ra[..., 1] * rb[..., 0]
            norm = np.linalg.norm(nrm, axis=-1, keepdims=True)
            with np.errstate(invalid="ignore", divide="ignore"):
                nrm = np.where(norm > 1e-12, nrm / norm, np.nan)
            off = nrm @ cam.center
            orient = rb - ra
            for i, (kind, j, cd) in enumerate(cands):
                planes = np.full((2, 4), np.nan)
                ori = np.full((2, 3), np.nan)
                for s in range(2):
                    if _ok(cd.segments_px[s]):
                        planes[s, :3], planes[s, 3] = nrm[i, s], off[i, s]
                        ori[s] = orient[i, s]
                ray = np.full(6, np.nan)
                if _ok(cd.tip_px):
                    ray[:3], ray[3:] = cam.center, r[i, 4]
                toe = np.full(6, np.nan)
                if _ok(cd.toe_px):
                    toe[:3], toe[3:] = cam.center, r[i, 5]
                w = np.array([*cd.segment_confidence.tolist(), float(cd.tip_confidence)])
                per_view, ids = out[kind]
                if not ids or ids[-1] != c:
                    per_view.append([])
                    ids.append(c)
                per_view[-1].append(_Cand(c, j, planes, ori, ray, toe, w))
        return out, self._triangulate_navel(navel_rays)

    def _triangulate_navel(self, rays: np.ndarray) -> np.ndarray:
        """:meth:`Rig.triangulate` of one point from its rays (C, 3) (NaN = not seen)."""
        seen = np.all(np.isfinite(rays), axis=-1)
        if seen.sum() < 2:
            return np.full(3, np.nan)
        rays = np.where(seen[:, None], rays, 0.0)
        centers = self.rig.centers
        proj = (np.eye(3) - rays[:, :, None] * rays[:, None, :]) * seen[:, None, None]
        A = proj.sum(axis=0)
        b = (proj @ centers[..., None]).sum(axis=0)[..., 0]
        if np.linalg.eigvalsh(A)[0] <= 1e-10:
            return np.full(3, np.nan)
        return np.linalg.solve(A, b)

    def _limb(self, cands: list[_Cand], tip: np.ndarray, axes: np.ndarray, cost: float,
              lengths: np.ndarray, *, with_foot: bool = False) -> _Limb3D:
        """The 3D limb of a fitted subset: its root (tip + segment lengths along the axes), bend and foot."""
        root = np.full(3, np.nan)
        bend = np.zeros(3)
        ax = np.where(np.isfinite(axes), axes, axes[::-1])  # a missing axis: assume a straight limb
        if _ok(tip) and _ok(ax):
            root = tip + lengths[0] * ax[0] + lengths[1] * ax[1]
        if _ok(axes):
            bend = axes[0] - axes[1]
        foot = np.zeros(3)
        if with_foot and _ok(tip):
            tau2_ray = (self.config.tip_tolerance * float(lengths[0])) ** 2
            toe, _ = _triangulate([c.toe for c in cands], tau2_ray)
            if _ok(toe):
                foot = toe - tip
                if self.config.foot_needs_shank:
                    # A foot leaves the shank at roughly a right angle (the ankle's range is ~ 60-140 deg);
                    # toe points that are not (or a shank not seen in 2 views) are no forward cue:
                    # with the legs merged in the silhouettes the "toes" are other parts.
                    n = _norm(foot)
                    if not (_ok(axes[0]) and n > 0 and abs(float(foot @ axes[0])) < 0.8 * n):
                        foot = np.zeros(3)
        return _Limb3D(tip, axes, root, bend, float(cost), foot)

    def _fit(self, cands: list[_Cand], lengths: np.ndarray, *, with_foot: bool = False) -> _Limb3D:
        """3D limb from the candidates given one label, with its disagreement cost."""
        data = _arrays(cands)
        cost, tip, axes = fit_subsets(np.ones((1, len(cands)), bool), data, lengths, self.config.tip_tolerance)
        return self._limb(cands, tip[0], axes[0], cost[0], lengths, with_foot=with_foot)

    def _assign(self, per_view: list[list[_Cand]], lengths: np.ndarray, prev: np.ndarray | None = None
                ) -> tuple[np.ndarray, float, list[_Limb3D], CandidateArrays | None]:
        """Best per-view swap bits (V,) for views holding candidates, up to a global swap.

        ``prev`` (2, 3): the previous frame's two tips; a grouping whose tip rays pass near one
        previous tip each (in either global orientation) costs less, so a limb seen in few views
        is not split off its own earlier track.

        Returns the bits, their cost, the two sides' fitted limbs (side of candidate j of a view
        with bit b: (j + b) % 2) and the candidates' arrays (rows: :attr:`_Cand.flat`).
        """
        V = len(per_view)
        if V == 0:
            return np.zeros(0, int), 0.0, [], None
        flat = [c for cs in per_view for c in cs]
        for i, c in enumerate(flat):
            c.flat = i
        data = _arrays(flat)
        vidx = np.array([v for v, cs in enumerate(per_view) for _ in cs])
        jidx = np.array([j for cs in per_view for j in range(len(cs))])
        T = None
        if prev is not None:
            tau2 = (self.config.track_tolerance * float(lengths[0])) ** 2
            T = np.zeros((len(flat), 2))
            for k in range(2):
                p = prev[k]
                if not _ok(p):
                    continue
                diff = p[None] - data.center
                perp = diff - (diff * data.direction).sum(1, keepdims=True) * data.direction
                T[:, k] = np.where(data.has_ray, np.minimum((perp ** 2).sum(1) / tau2, 1.0), 0.0)

        def evaluate(bits: np.ndarray) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
            side = (jidx[None] + bits[:, vidx]) % 2               # (K, N)
            S = np.concatenate([side == 0, side == 1])
            fit = fit_subsets(S, data, lengths, self.config.tip_tolerance)
            K = len(bits)
            total = fit[0][:K] + fit[0][K:]
            if T is not None:
                s0, s1 = (side == 0).astype(float), (side == 1).astype(float)
                total = total + np.minimum(s0 @ T[:, 0] + s1 @ T[:, 1], s0 @ T[:, 1] + s1 @ T[:, 0])
            return np.where(np.isnan(total), np.inf, total), fit

        if V - 1 <= self.config.max_views_exhaustive:
            rest = np.array(list(itertools.product((0, 1), repeat=V - 1)), int).reshape(2 ** (V - 1), V - 1)
            all_bits = np.concatenate([np.zeros((len(rest), 1), int), rest], axis=1)
            total, fit = evaluate(all_bits)
            k = int(np.argmin(total))
            best_bits, best = all_bits[k], float(total[k])
            K = len(all_bits)
            parts = [(fit[0][k], fit[1][k], fit[2][k]), (fit[0][K + k], fit[1][K + k], fit[2][K + k])]
        else:
            bits = np.zeros(V, int)
            total, fit = evaluate(bits[None])
            best = float(total[0])
            for _ in range(3):
                improved = False
                for v in range(1, V):
                    bits[v] ^= 1
                    t, _f = evaluate(bits[None])
                    if float(t[0]) < best:
                        best, improved = float(t[0]), True
                    else:
                        bits[v] ^= 1
                if not improved:
                    break
            best_bits = bits
            _, fit = evaluate(bits[None])
            parts = [(fit[0][0], fit[1][0], fit[2][0]), (fit[0][1], fit[1][1], fit[2][1])]
        sides: list[list[_Cand]] = [[], []]
        for b, cs in zip(best_bits, per_view):
            for j, cd in enumerate(cs):
                sides[(j + b) % 2].append(cd)
        fits = [self._limb(sides[i], parts[i][1], parts[i][2], parts[i][0], lengths, with_foot=True) for i in range(2)]
        return best_bits, best, fits, data

    # -- the frame ---------------------------------------------------------------------------------
    def label(self, frame: int, views: Sequence[ViewFeatures | None]) -> FrameObservation:
        """Label one frame's candidates; see the module docstring.

        Parameters
        ----------
        frame : int
            The frame index (continuity is used only if the previous call was ``frame - 1``... a few
            frames back at most).
        views : sequence of (ViewFeatures or None), (C,)
            One per rig camera, in rig order; None = no silhouette.

        Returns
        -------
        FrameObservation
        """
        C = len(self.rig)
        if len(views) != C:
            raise ValueError(f"got {len(views)} views for a rig of {C} cameras")
        seg = np.full((1, C, len(SEGMENTS), 2, 2), np.nan)
        pts = np.full((1, C, len(POINTS), 2), np.nan)
        sconf = np.zeros((1, C, len(SEGMENTS)))
        pconf = np.zeros((1, C, len(POINTS)))
        seg_reason = [[""] * len(SEGMENTS) for _ in range(C)]
        labels_out: dict[str, list[list[str]]] = {"arm": [[] for _ in range(C)], "leg": [[] for _ in range(C)]}
        frame_reasons: list[str] = []
        self._frame = frame
        self._relabel.clear()
        continuous = self._prev_frame is not None and 0 < frame - self._prev_frame <= 3
        points_m = np.full((len(POINTS), 3), np.nan)
        total_cost = 0.0
        body_cues: dict[str, np.ndarray] = {}
        for c, vf in enumerate(views):
            if vf is not None and _ok(vf.navel_px):
                pts[0, c, POINTS.index("navel")] = vf.navel_px
                pconf[0, c, POINTS.index("navel")] = vf.navel_confidence
        prepared, navel_m = self._prepare_views(views)
        points_m[POINTS.index("navel")] = navel_m
        body_cues["navel"] = navel_m
        for kind in ("leg", "arm"):
            limb0 = 0 if kind == "arm" else 2  # left limb index in LIMBS
            lengths = self.body.limb_lengths()[limb0]
            for c, vf in enumerate(views):
                labels_out[kind][c] = ["dropped"] * (0 if vf is None else len(vf.arms if kind == "arm" else vf.legs))
            per_view, view_ids = prepared[kind]
            if not per_view:
                frame_reasons.append(f"{kind}s: no candidates in any view")
                continue
            if kind == "arm" and self.config.head_like_arms:
                # Round 8: candidates whose tips meet another view's in a head-like fit (see
                # :meth:`_head_like`) are the head, not an arm: left out before the assignment
                # (with them, a view's real arm is pushed into the wrong side or a mixed one).
                # Their labels stay "dropped".
                heads = self._head_candidates(per_view, lengths, navel_m)
                if heads:
                    per_view = [[cd for cd in cs if id(cd) not in heads] for cs in per_view]
                    per_view = [cs for cs in per_view if cs]
                    frame_reasons.append(f"arms: {len(heads)} candidate(s) were the head (tip above the shoulders on "
                                         "the trunk's axis, hanging down to the navel), left out")
                    if not per_view:
                        frame_reasons.append("arms: no candidates besides the head")
                        continue
            bits, cost, fits, data = self._assign(per_view, lengths, self._prev.get(kind) if continuous else None)
            total_cost += cost
            sides: list[list[_Cand]] = [[], []]
            for b, cs in zip(bits, per_view):
                for j, cd in enumerate(cs):
                    sides[(j + b) % 2].append(cd)
            self._cur_sides[kind] = [[(cd.view, _key_points(views[cd.view], kind, cd.index)) for cd in side] for side in sides]
            if kind == "leg" and self.config.facing_decay is not None:
                body_cues["facing"] = self._update_facing(fits, continuous)
            swap, why = self._global_swap(kind, fits, body_cues, continuous)
            if why:
                frame_reasons.append(f"{kind}s: {why}")
            if kind == "leg" and why.startswith("left/right re-decided"):
                self._legs_redecided()
            if swap:
                sides, fits = sides[::-1], fits[::-1]
            store = self._prev2d.setdefault(kind, {})
            for side_i, side in enumerate(sides):
                for cd in side:
                    store.setdefault(cd.view, [None, None])[side_i] = (frame, _key_points(views[cd.view], kind, cd.index))
            # sides[0] is now the left limb.
            # Round 8: left / right resting on nothing (a chain's start without a clear anatomy
            # vote) is a coin's toss; a wrong one puts both limbs a body width off. Such a frame's
            # observations of this limb pair are withheld (the tracks still go on, so continuity
            # and the provisional sum carry the next frames), and the legs give the arms no left.
            withhold = self.config.withhold_weak_start and self._weak_start.get(kind, False)
            if withhold:
                frame_reasons.append(f"{kind}s: left/right undetermined at the start of a sequence: withheld")
            if kind == "leg":
                body_cues["forward"] = self._forward(kind, fits, weighted=self.config.forward_by_consistency)
                if all(_ok(f.root) for f in fits) and not withhold:
                    ld = fits[0].root - fits[1].root
                    ld = ld - (ld @ _Z) * _Z
                    # Only hips about a hip width apart are a trustworthy left direction.
                    if 0.5 * self.body.hip_width < _norm(ld) < 2.0 * self.body.hip_width:
                        body_cues["left"] = ld
            b = self.body
            reach = (b.h1 + b.shoulder_half + float(lengths.sum()) + float(b.hand.max())) if kind == "arm" \
                else (b.h2 + b.hip_half + float(lengths.sum()))
            margin = self.config.arm_reach_margin
            if kind == "arm" and margin is not None:
                # Round 8: a wrist lies at most the arm's length from its shoulder, and the
                # shoulder hypot(h1, shoulder half) from the navel; the margin (in chest heights)
                # covers the navel guess's own error (its 95th percentile ~0.2 m on the dev sessions).
                bound = math.hypot(b.h1, b.shoulder_half) + float(lengths.sum()) + margin * b.h1
            else:
                bound = 1.25 * reach + 0.1
            for side in range(2):
                far = None
                if self.config.tip_consensus and kind == "arm":
                    # Round 8: the tip from the largest set of agreeing rays (one other part's ray
                    # in a group of three otherwise pulls the point off and survives the check).
                    tip_c, far = self._tip_consensus(sides[side], lengths)
                    if _ok(tip_c):
                        f0 = fits[side]
                        root = np.full(3, np.nan)
                        ax = np.where(np.isfinite(f0.axes), f0.axes, f0.axes[::-1])
                        if _ok(ax):
                            root = tip_c + lengths[0] * ax[0] + lengths[1] * ax[1]
                        fits[side] = _Limb3D(tip_c, f0.axes, root, f0.bend, f0.cost, f0.foot)
                keep = self._inliers(sides[side], fits[side], lengths, data)
                if far is not None:
                    # A ray missing the agreed tip by more than the whole limb's length is not
                    # this limb at all: none of that candidate's pieces are kept.
                    keep = [(a and not x, p and not x, t and not x) for (a, p, t), x in zip(keep, far)]
                tip = fits[side].tip
                if _ok(tip) and _ok(navel_m) and _norm(tip - navel_m) > bound:
                    # A tip out of the body's reach: a wrong correspondence or an ill-conditioned
                    # triangulation; its views' points are dropped.
                    keep = [(a, p, False) for a, p, _ in keep]
                    fits[side] = _Limb3D(np.full(3, np.nan), fits[side].axes, np.full(3, np.nan),
                                         fits[side].bend, fits[side].cost, fits[side].foot)
                    frame_reasons.append(f"{('left', 'right')[side]} {kind}: tip out of reach, dropped")
                n_rays = sum(bool(_ok(c.ray)) for c in sides[side])
                if not _ok(tip) and n_rays >= 2:
                    # Rays too close to parallel to triangulate: leave one view's point only, so
                    # that no later stage triangulates them either.
                    best = max(range(len(keep)), key=lambda i: sides[side][i].weight[2] if _ok(sides[side][i].ray) else -1.0)
                    keep = [(a, p, t and i == best) for i, (a, p, t) in enumerate(keep)]
                limb = limb0 + side
                for cd, (ks0, ks1, kt) in zip(sides[side], keep):
                    vf = views[cd.view]
                    assert vf is not None
                    cand = (vf.arms if kind == "arm" else vf.legs)[cd.index]
                    if withhold:
                        for s in range(2):
                            if _ok(cand.segments_px[s]):
                                seg_reason[cd.view][2 * (limb0 + side) + s] = "left/right undetermined (sequence start)"
                        continue
                    labels_out[kind][cd.view][cd.index] = ("left", "right")[side]
                    for s, ok in ((0, ks0), (1, ks1)):
                        si = 2 * limb + s
                        if _ok(cand.segments_px[s]):
                            if ok:
                                seg[0, cd.view, si] = cand.segments_px[s]
                                sconf[0, cd.view, si] = cand.segment_confidence[s]
                            else:
                                seg_reason[cd.view][si] = "plane disagrees with the other views"
                    pi = POINTS.index(("left_" if side == 0 else "right_") + ("wrist" if kind == "arm" else "ankle"))
                    if _ok(cand.tip_px) and kt:
                        pts[0, cd.view, pi] = cand.tip_px
                        pconf[0, cd.view, pi] = cand.tip_confidence
                if not withhold:
                    points_m[POINTS.index(("left_" if side == 0 else "right_") + ("wrist" if kind == "arm" else "ankle"))] = fits[side].tip
            seen = np.array([bool(_ok(f.tip)) for f in fits])
            last = self._seen_frame.get(kind, np.full(2, frame))
            self._seen_frame[kind] = np.where(seen, frame, last)
            for key, now in ((kind, np.stack([f.tip for f in fits])), (kind + "_root", np.stack([f.root for f in fits]))):
                prev = self._prev.get(key)
                if prev is not None:
                    now = np.where(np.isfinite(now), now, prev)  # keep a side's last known point
                self._prev[key] = now
        present = np.isfinite(seg[0]).all(axis=(-1, -2)).tolist()       # (C, 8)
        for c in range(C):
            for si in range(len(SEGMENTS)):
                if not present[c][si] and not seg_reason[c][si]:
                    seg_reason[c][si] = "not seen in this view"
        self._prev_frame = frame
        obs = Observations(self.rig.names, np.array([frame]), seg, pts, sconf, pconf)
        labels = tuple(ViewLabels(self.rig.names[c], tuple(labels_out["arm"][c]), tuple(labels_out["leg"][c]),
                                  tuple(seg_reason[c])) for c in range(C))
        relabelled = tuple((kind, first) for kind, first in sorted(self._relabel.items()) if first < frame)
        return FrameObservation(obs, tuple(views), labels, points_m, total_cost, tuple(frame_reasons), relabelled)

    def _forward(self, kind: str, fits: list[_Limb3D], *, weighted: bool = False) -> np.ndarray:
        """Horizontal body-forward estimate (unnormalised; ~0 when there is no cue).

        ``weighted``: each limb's cue counts by its fit's consistency (:meth:`_fit_weight`), for
        the legs' forward passed on to the arms (the limbs' own vote is weighted as a whole in
        :meth:`_anatomy_parts`): a foot or bend from views whose planes and rays disagree is a guess.
        """
        fwd = np.zeros(3)
        w = [self._fit_weight(f) if weighted else 1.0 for f in fits]
        if kind == "leg":
            # Feet point forwards; knees bend backwards (a_lower - a_upper points forwards).
            for f, wf in zip(fits, w):
                n = _norm(f.foot)
                if n > 1e-6:
                    fwd += 2.0 * wf * f.foot / n
            fwd += w[0] * fits[0].bend + w[1] * fits[1].bend
        else:
            fwd = -(w[0] * fits[0].bend + w[1] * fits[1].bend)     # elbows bend the other way
        return fwd - (fwd @ _Z) * _Z

    def _update_facing(self, fits: list[_Limb3D], continuous: bool) -> np.ndarray:
        """The body's forward from the legs' feet and bends of the recent frames (session 6).

        This frame's label-free forward (:meth:`_forward` of both legs, each weighed by its
        fit's consistency) plus the previous sum decayed by ``facing_decay`` per frame since;
        without a recent previous frame the sum starts afresh. A horizontal (3,) vector whose
        length grows with the agreeing frames' cues.
        """
        now = self._forward("leg", fits, weighted=True)
        d = float(self.config.facing_decay)
        if continuous and self._facing is not None and 0 < self._frame - self._facing[0] <= 3:
            now = now + d ** (self._frame - self._facing[0]) * self._facing[1]
        self._facing = (self._frame, now)
        return now

    def _anatomy(self, kind: str, fits: list[_Limb3D], body_cues: dict[str, np.ndarray]) -> float:
        """Signed vote in [-1, 1] that fits[0] (not fits[1]) is the left limb.

        The roots (hips / shoulders) lie on the body's left / right: left = forward x up, with
        forward from these limbs and (for the arms) from the legs; for the arms also the hips'
        left direction (the torso twists well under 90 degrees). The sum of
        :meth:`_anatomy_parts`.
        """
        own, hips = self._anatomy_parts(kind, fits, body_cues)
        return own + hips

    def _anatomy_parts(self, kind: str, fits: list[_Limb3D],
                       body_cues: dict[str, np.ndarray]) -> tuple[float, float]:
        """The anatomy vote split into (own, hips), their sum in [-1, 1].

        *own* rests on cues that do not depend on the legs' labels (the forward direction from
        the bends and feet of both legs together); *hips* on the legs' left direction, so it is
        only as right as the legs' labels: when those are re-decided, votes already counted
        from it turn sign (see :meth:`_global_swap`).
        """
        r0, r1 = fits[0].root, fits[1].root
        navel = body_cues.get("navel")
        t0, t1 = fits[0].tip, fits[1].tip
        if kind == "leg" and self.config.leg_sep_from_ankles and _ok(t0) and _ok(t1):
            # Session 6: the ankles' own order (see CenterlineConfig.leg_sep_from_ankles).
            sep = t0 - t1
        elif _ok(r0) and _ok(r1):
            sep = r0 - r1
        elif self.config.single_root_navel and navel is not None and _ok(navel) and (_ok(r0) or _ok(r1)):
            # One side seen (the other limb hidden against the trunk or behind it): its root
            # against the body's middle, the triangulated navel guess (session 5). On the 24 dev
            # sessions a root's side of the navel along the estimated left is right in 88-93 %
            # of the fits, as often as the two roots' order (the roots lie ~0.1 m (hips) and
            # ~0.2 m (shoulders) to the side; the guess's horizontal error is smaller).
            sep = (r0 - navel) if _ok(r0) else (navel - r1)
        else:
            return 0.0, 0.0
        sep = sep - (sep @ _Z) * _Z
        ns = _norm(sep)
        if ns < 1e-6:
            return 0.0, 0.0
        own = hips = 0.0
        fwd = self._forward(kind, fits) + body_cues.get("forward", np.zeros(3))
        nf = _norm(fwd)
        facing = body_cues.get("facing") if kind == "leg" else None
        if nf > 0.1:
            if facing is not None and _norm(facing) > 0.1:
                # Session 6: the direction from the recent frames' forward (this frame's in it),
                # the vote's size from this frame's own cues: a frame without fresh cues adds no
                # vote (the carried forward would count the same old evidence frame after frame).
                fwd = facing
            left = np.cross(fwd, _Z)
            own = float(np.tanh(3.0 * (sep @ left) / (_norm(left) * ns))) * min(1.0, nf)
        ld = body_cues.get("left")
        if ld is not None:
            hips = self.config.arm_hips_weight * float(np.tanh(3.0 * (sep @ ld) / (_norm(ld) * ns)))
        # Roots from an inconsistent fit (its views' planes and rays disagree: e.g. one limb's
        # pieces grouped with the other's, an elbow seen as an extra tip) are guesses, and so
        # is the left / right they imply: the vote shrinks with the worse fit's cost (about
        # one unit per outlying plane or ray).
        w = min(self._fit_weight(fits[0]), self._fit_weight(fits[1]))
        own, hips = w * own, w * hips
        total = abs(own + hips)
        if total > 1.0:
            own, hips = own / total, hips / total
        return float(own), float(hips)

    @staticmethod
    def _fit_weight(fit: _Limb3D) -> float:
        """Trust in (0, 1] in a fit's anatomy: 1 for a consistent fit (cost <= 0)."""
        return 1.0 / (1.0 + max(float(fit.cost), 0.0))

    def _continuity(self, kind: str, fits: list[_Limb3D]) -> float:
        """Vote in [-1, 1] that the labels keep the previous frames' identities.

        The 3D vote (:meth:`_continuity_3d`: triangulated tips and roots against the previous
        ones) and the image vote (:meth:`_continuity_2d`: each view's candidates against that
        view's previous labelled ones), a weighted mean of those that have something to compare
        (``continuity_2d_weight`` for the image vote, 1 for the 3D one). The image vote needs
        no triangulation: it still speaks when a limb is seen in one view only, or its fit has
        no tip or root; measured on 12 sessions (segmented masks) it is right more often than
        the 3D vote (weak votes 77-89 % vs 70-79 %, clear ones 98-99 % vs 97-98 %).
        """
        v3, a3 = self._continuity_3d(kind, fits)
        w2 = float(self.config.continuity_2d_weight)
        if w2 <= 0.0:
            return v3
        v2, a2 = self._continuity_2d(kind)
        n = int(a3) + w2 * int(a2)
        return (v3 * a3 + w2 * v2 * a2) / n if n else 0.0

    def _continuity_2d(self, kind: str) -> tuple[float, bool]:
        """Image-space continuity vote: per view, the current candidates' tip and bend points
        against the previous frames' labelled ones in the same view (30 fps: a limb moves a
        few pixels). (vote, whether any view could compare)."""
        cur = self._cur_sides.get(kind)
        store = self._prev2d.get(kind)
        if cur is None or not store:
            return 0.0, False
        keep = swap = 0.0
        for i, side in enumerate(cur):
            for view, pts in side:
                old = store.get(view)
                if old is None:
                    continue
                d = []
                for j in range(2):
                    o = old[j]
                    if o is None or not 0 < self._frame - o[0] <= 3:
                        d.append(np.nan)
                        continue
                    parts = [_dist(a, b) for a, b in zip(pts, o[1])
                             if _ok(a) and _ok(b)]
                    d.append(sum(parts) / len(parts) if parts else math.nan)
                if np.isfinite(d[0]) and np.isfinite(d[1]):
                    keep, swap = keep + d[i], swap + d[1 - i]
        if keep + swap <= 0.0:
            return 0.0, False
        return float((swap - keep) / (swap + keep)), True

    def _continuity_3d(self, kind: str, fits: list[_Limb3D]) -> tuple[float, bool]:
        """Vote in [-1, 1] that the labels keep the previous frames' identities (tips and roots
        nearest in 3D), and whether there was anything to compare."""
        prev = self._prev.get(kind)
        if prev is None:
            return 0.0, False
        prev_root = self._prev.get(kind + "_root", np.full((2, 3), np.nan))
        # Distance of each limb to each previous limb: tips and roots (shoulders / hips move
        # little between frames, even when the hands swing past each other).
        D = np.full((2, 2), np.nan)
        for i, f in enumerate(fits):
            for j in range(2):
                parts = [_dist(a, b) for a, b in ((f.tip, prev[j]), (f.root, prev_root[j]))
                         if _ok(a) and _ok(b)]
                if parts:
                    D[i, j] = sum(parts) / len(parts)
        # A track last seen k frames ago may have moved k times as far: its distances count less.
        age = np.maximum(self._frame - self._seen_frame.get(kind, np.full(2, self._frame)), 1)
        D = D / np.sqrt(age)[None, :]
        keep = swap = 0.0
        fin = np.isfinite(D)
        # An inconsistent fit (a wrong grouping) says little about which track it continues.
        w = [self._fit_weight(f) for f in fits]
        for i in range(2):
            if fin[i, 0] and fin[i, 1]:           # this tip against both previous tips
                keep, swap = keep + w[i] * D[i, i], swap + w[i] * D[i, 1 - i]
            if fin[0, i] and fin[1, i]:           # both tips against this previous tip
                keep, swap = keep + min(w) * D[i, i], swap + min(w) * D[1 - i, i]
        if keep + swap == 0.0 and fin.sum() == 1:
            i, j = np.argwhere(fin)[0]
            near = D[i, j] < self.config.point_outlier_fraction * float(self.body.limb_lengths()[0 if kind == "arm" else 2, 0])
            return ((1.0 if i == j else -1.0) * 0.5 if near else 0.0), True
        return (float((swap - keep) / (swap + keep)), True) if keep + swap > 0 else (0.0, False)

    def _global_swap(self, kind: str, fits: list[_Limb3D], body_cues: dict[str, np.ndarray],
                     continuous: bool) -> tuple[bool, str]:
        """Whether fits[1] (not fits[0]) is the left limb, and a note when the cues are weak.

        :meth:`_swap_rule` decides; while the labels of this limb pair rest only on weak
        evidence, they are provisional (round 7): the anatomy votes of all frames since the start
        (the first frame, or a frame continuity could not link), each frame's carried to the
        current labels through the continuity links, are summed without decay, and whenever
        that sum is clear (``provisional_clear``) the labels follow its sign. They are
        established once the sum reaches ``evidence_flip`` (the contrary evidence it takes to
        overturn established labels); from then on only :meth:`_swap_rule` decides. Otherwise a weak, wrong first
        decision is held by continuity until the decayed contrary evidence passes
        ``evidence_flip`` (5-9 frames in the e2e bench), though the frames since had said so.
        """
        own, hips = self._anatomy_parts(kind, fits, body_cues)
        cont = self._continuity(kind, fits) if continuous else 0.0
        out = self._decide(kind, own, hips, cont)
        if self.config.relabel_map != "off":
            self._relabel_map(kind, own + hips, cont, out)
        return out

    def _decide(self, kind: str, own: float, hips: float, cont: float) -> tuple[bool, str]:
        """:meth:`_global_swap`'s decision from this frame's anatomy votes and continuity."""
        clear = self.config.provisional_clear
        swapped, why = self._swap_rule(kind, own, hips, cont)
        if abs(cont) <= self.config.relabel_link:
            # A link this weak may itself be the mistake: earlier frames are not redone past it.
            self._unsure_since[kind] = self._frame
        if why.startswith("left/right re-decided"):
            self._chain_start[kind] = self._frame  # the frames before had the other labels
        self._weak_start[kind] = clear is not None and cont == 0.0 and abs(own + hips) <= clear
        if clear is None:
            return swapped, why
        if cont == 0.0:
            # No link to the previous labels (the start, or nothing to compare): a new chain.
            self._provisional[kind] = [0.0, 0.0]
            self._chain_start[kind] = self._frame
        elif self.config.weak_link is not None and abs(cont) <= self.config.weak_link:
            # A weak link (session 5): continuity this unclear keeps the identities in only
            # 63-91 % of frames (24 dev sessions), so the labels after it are provisional again.
            # What the frames before it said is carried, but no more than one clear vote: the
            # link may have exchanged the limbs, and votes since then must be able to say so.
            chain = self._provisional.get(kind, [clear, 0.0])
            size = abs(chain[0] + chain[1])
            if size > clear:
                chain = [clear * chain[0] / size, clear * chain[1] / size]
            self._provisional[kind] = list(chain)
            self._chain_start[kind] = self._frame
        chain = self._provisional.get(kind)
        if chain is None:
            return swapped, why
        # The chain's sum as a vote that fits[0] is the left limb: the previous labels carried
        # by the continuity link (keep if cont >= 0), plus this frame's own vote.
        link = -1.0 if cont < 0.0 else 1.0
        s_own, s_hips = link * chain[0] + own, link * chain[1] + hips
        total = s_own + s_hips
        out = swapped, why
        if abs(total) > clear and (total < 0.0) != swapped:
            # The labels follow the summed evidence: the bookkeeping of the evidence and the
            # vote statistics turns sign, as in the flip of :meth:`_swap_rule`.
            self._store_evidence(kind, -self._evidence.get(kind, 0.0), -self._evidence.get(kind + "_hips", 0.0))
            n, tot, sq = self._votes.get(kind, (0.0, 0.0, 0.0))
            self._votes[kind] = (n, -tot, sq)
            out = not swapped, "left/right re-decided: anatomy since the start contradicted the first labels"
            # Every frame since the chain's start is linked to this one by clear continuity, so
            # it carried the same mistake: the caller may exchange those frames' sides too.
            self._relabel[kind] = max(self._chain_start.get(kind, self._frame), self._unsure_since.get(kind, self._frame))
        if abs(total) >= self.config.evidence_flip:
            # As much support as it takes to overturn established labels: established.
            del self._provisional[kind]
        else:
            sign = -1.0 if out[0] else 1.0
            self._provisional[kind] = [sign * s_own, sign * s_hips]
        return out

    def _relabel_map(self, kind: str, anat: float, cont: float, out: tuple[bool, str]) -> None:
        """Which of the recent frames to redo (session 5, H5): the most likely start of a mistake.

        Each frame of the last ``relabel_window`` is kept with two log-odds for the labels it
        was given (``relabel_logodds``, fitted to the measured reliabilities): its anatomy vote's
        (``4 tanh(|a| / 0.3)``, + when it agrees) and its continuity link's (``8 |c|``, at most 6,
        + when the labels follow it). Exchanging the labels of frames
        k .. now-1 (the current frame's stay) changes the log-likelihood by
        ``-sum(anatomy[k:now]) - link[k] - link[now]``: the block's anatomy turns, the links at
        both its ends turn. The best k (gain > 0) is reported (:attr:`FrameObservation.relabelled`)
        and the history turns with it. Only frames whose labels were just re-decided look back:
        the block then starts where the evidence says the mistake began, not at a fixed link
        threshold. (Looking back from every frame, a fixed-lag smoother, was tried: consecutive
        frames' anatomy errors are not independent, e.g. knee bends read backwards in a whole
        stretch of a T-pose, and such stretches were "corrected" into swaps: 14 -> 36 swapped
        frames on the dev replay, 18 with a margin of one clear vote.)
        """
        swapped, why = out
        hist = self._history.setdefault(kind, {})
        frame = self._frame
        wa, wl = self.config.relabel_logodds
        a_lo = wa * math.tanh(abs(anat) / 0.3) * (1.0 if (anat > 0.0) == (not swapped) else -1.0) if anat != 0.0 else 0.0
        l_lo = min(wl * abs(cont), 6.0) * (1.0 if (cont >= 0.0) == (not swapped) else -1.0) if cont != 0.0 else 0.0
        hist[frame] = [a_lo, l_lo]
        for f in [f for f in hist if f <= frame - self.config.relabel_window]:
            del hist[f]
        self._relabel.pop(kind, None)
        if not why.startswith("left/right re-decided"):
            return
        best, best_k, block = 0.0, frame, 0.0
        k = frame - 1
        while k in hist and frame - k < self.config.relabel_window:
            block += hist[k][0]
            gain = -block - hist[k][1] - hist[frame][1]
            if gain > best:
                best, best_k = gain, k
            k -= 1
        if best_k < frame:
            for f in range(best_k, frame):
                hist[f][0] = -hist[f][0]
            hist[best_k][1] = -hist[best_k][1]
            hist[frame][1] = -hist[frame][1]
            self._relabel[kind] = best_k

    def _swap_rule(self, kind: str, own: float, hips: float, cont: float) -> tuple[bool, str]:
        """Whether fits[1] (not fits[0]) is the left limb, and a note when the cues are weak,
        from this frame's anatomy votes (*own*, *hips*: :meth:`_anatomy_parts`) and continuity
        vote *cont* (:meth:`_continuity`, 0 without a previous frame).

        Continuity with the previous frame decides when it is clear; anatomy votes are summed
        over frames (decaying) in the continuity-chosen labelling, and flip it when they
        contradict it persistently (so one early mistake does not last).
        """
        anat = own + hips
        # The evidence is kept in two parts: what rests on the legs' labels (the arms' "hips"
        # vote) and the rest, so that when the legs are re-decided the arms' votes that came
        # from the wrong hips turn sign with them (a leg mistake in the first frames otherwise
        # holds the arms swapped long after the legs are fixed).
        ev_own = self._evidence.get(kind, 0.0)
        ev_hips = self._evidence.get(kind + "_hips", 0.0)
        if abs(cont) > 0.2:
            swapped = cont < 0
            sign = -1.0 if swapped else 1.0
            ev_own = self.config.evidence_decay * ev_own + sign * own
            ev_hips = self.config.evidence_decay * ev_hips + sign * hips
            n, total, square = self._vote_stats(kind, sign * anat)
            if ev_own + ev_hips < -self.config.evidence_flip or self._contradicted(n, total, square):
                swapped, ev_own, ev_hips = not swapped, -ev_own, -ev_hips
                self._votes[kind] = (n, -total, square)
                self._store_evidence(kind, ev_own, ev_hips)
                return swapped, "left/right re-decided: anatomy contradicted continuity"
            self._store_evidence(kind, ev_own, ev_hips)
            return swapped, ""
        # Continuity unclear (|vote| <= 0.2). Measured on 12 dev sessions (frames the truth
        # decides): a continuity vote of 0.1-0.2 keeps the right identities in 95 % of frames,
        # one under 0.1 in 73-80 %; the anatomy vote is right in 74-96 % whatever its size
        # (its sign matters more than its magnitude). So the two are added as log-odds: the
        # continuity vote linear, the anatomy vote saturated, tanh(a / 0.3), scaled by
        # ``weak_anatomy_weight``: anatomy overrides continuity weaker than that (round 5;
        # None: round 4's rule, anatomy decides when |a| > 0.3).
        w = self.config.weak_anatomy_weight
        if w is None:
            swapped = (anat + cont) < 0 if abs(anat) <= 0.3 else anat < 0
        else:
            swapped = cont + w * math.tanh(anat / 0.3) < 0
        sign = -1.0 if swapped else 1.0
        self._store_evidence(kind, sign * own, sign * hips)
        self._votes.pop(kind, None)
        self._vote_stats(kind, sign * anat)
        return swapped, "" if abs(anat) > 0.3 else "left/right weakly determined"

    def _vote_stats(self, kind: str, vote: float) -> tuple[float, float, float]:
        """Decayed count, sum and sum of squares of the anatomy votes for the current labels
        (a frame without a vote only ages the others)."""
        d = self.config.evidence_decay
        n, total, square = self._votes.get(kind, (0.0, 0.0, 0.0))
        n, total, square = d * n, d * total, d * square
        if vote != 0.0:
            n, total, square = n + 1.0, total + vote, square + vote * vote
        self._votes[kind] = (n, total, square)
        return n, total, square

    def _contradicted(self, n: float, total: float, square: float) -> bool:
        """Sequential test: the recent anatomy votes contradict the labels significantly.

        Many small votes of one sign (limbs whose fits are only roughly consistent vote
        weakly, but alike) are as good a reason to flip as a few clear ones: their mean is
        weighed against its standard error, t = mean / (sd / sqrt(n)), and the labels flip when
        t < -``flip_t`` over at least 3 votes. The spread is floored at 0.1 (a tenth of a clear
        vote): three identical tiny votes are not certainty.
        """
        t_crit = self.config.flip_t
        if t_crit <= 0.0 or n < 3.0:
            return False
        mean = total / n
        var = max(square / n - mean * mean, 0.01)
        return mean / np.sqrt(var / n) < -t_crit

    def _store_evidence(self, kind: str, own: float, hips: float) -> None:
        self._evidence[kind] = own
        self._evidence[kind + "_hips"] = hips

    def _legs_redecided(self) -> None:
        """The legs' labels flipped: the arms' evidence from the (old) hips' direction was wrong."""
        if "arm_hips" in self._evidence:
            self._evidence["arm_hips"] = -self._evidence["arm_hips"]
        if "arm" in self._provisional:
            self._provisional["arm"][1] = -self._provisional["arm"][1]

    def _head_like(self, fit: _Limb3D, navel_m: np.ndarray) -> bool:
        """Whether an arm side's 3D fit is the head (round 8).

        A head whose hair the segmentation lost is thin in the image and passes as an arm tip in
        several views, consistently (it is one 3D point). In 3D it differs from any arm: its tip
        lies above the shoulders (more than the chest height ``h1`` above the navel guess) within
        a shoulder width of the trunk's vertical, and the limb fitted to it hangs from there down
        the trunk: its root (tip + the arm's lengths along the axes, the shoulder for a real arm)
        lies less than half a chest height above the navel, where a real arm's shoulder is about
        ``h1`` above it whatever the arm does (a hand on the head or raised above it included).
        """
        if not (_ok(fit.tip) and _ok(fit.root) and _ok(navel_m)):
            return False
        return bool(self._head_like_rows(fit.tip[None], fit.root[None], navel_m)[0])

    def _head_like_rows(self, tip: np.ndarray, root: np.ndarray, navel_m: np.ndarray) -> np.ndarray:
        """:meth:`_head_like` of Q fits' tips and roots (Q, 3) (NaN rows: False): (Q,) bool."""
        b = self.body
        t, r = tip - navel_m, root - navel_m
        with np.errstate(invalid="ignore"):
            return (t[:, 2] > b.h1) & (np.hypot(t[:, 0], t[:, 1]) < b.shoulder_width) & (r[:, 2] < 0.5 * b.h1)

    def _head_candidates(self, per_view: list[list[_Cand]], lengths: np.ndarray, navel_m: np.ndarray) -> set[int]:
        """``id`` of the arm candidates that are the head (round 8): every pair of candidates of
        two views whose joint fit is consistent (cost < 0: rays and planes agree) and head-like
        (:meth:`_head_like`) marks both. One batched fit of all pairs."""
        flat = [c for cs in per_view for c in cs]
        if len(per_view) < 2 or not _ok(navel_m):
            return set()
        pairs = [(i, j) for i in range(len(flat)) for j in range(i + 1, len(flat))
                 if flat[i].view != flat[j].view and _ok(flat[i].ray) and _ok(flat[j].ray)]
        if not pairs:
            return set()
        S = np.zeros((len(pairs), len(flat)), bool)
        for k, (i, j) in enumerate(pairs):
            S[k, i] = S[k, j] = True
        cost, tip, axes = fit_subsets(S, _arrays(flat), lengths, self.config.tip_tolerance)
        ax = np.where(np.isfinite(axes), axes, axes[:, ::-1])       # a missing axis: straight limb
        root = tip + lengths[0] * ax[:, 0] + lengths[1] * ax[:, 1]
        with np.errstate(invalid="ignore"):
            head = (cost < 0.0) & self._head_like_rows(tip, root, navel_m)
        out: set[int] = set()
        for k in np.flatnonzero(head):
            i, j = pairs[k]
            out.update((id(flat[i]), id(flat[j])))
        return out

    def _tip_consensus(self, cands: list[_Cand], lengths: np.ndarray) -> tuple[np.ndarray, list[bool] | None]:
        """The tip from the largest set of this side's rays that meet in one point (round 8).

        With three or more rays, every pair of confident tips (>= 0.5) gives a hypothesis, its
        least-squares point; its support is the summed confidence of the rays passing within
        ``point_outlier_fraction`` of the lower segment's length (ties: the smaller squared
        misses); the best must count three rays at least and hold most of the side's
        confidence; the tip is re-triangulated from it. Returns
        the tip (NaN: fewer than 3 rays or no two that meet) and, per candidate, whether its ray
        misses that tip by more than the whole limb's length (another body part), or None.
        """
        rays = [c.ray for c in cands]
        idx = [i for i, r in enumerate(rays) if _ok(r)]
        nan = np.full(3, np.nan)
        if len(idx) < 3:
            return nan, None
        R = np.array([rays[i] for i in idx])
        c, d = R[:, :3], R[:, 3:]
        P = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
        Pc = np.einsum("nij,nj->ni", P, c)
        tol = self.config.point_outlier_fraction * float(lengths[0])

        def miss(x: np.ndarray) -> np.ndarray:
            diff = x[None] - c
            perp = diff - (diff * d).sum(1, keepdims=True) * d
            return np.sqrt((perp ** 2).sum(1))

        def solve(sel: np.ndarray) -> np.ndarray:
            A = P[sel].sum(0)
            if np.linalg.eigvalsh(A)[0] <= RAY_CONDITION:
                return nan
            return np.linalg.solve(A, Pc[sel].sum(0))

        # A tip without a clean segment (confidence ~0.3: a foreshortened part, often another
        # part's end) neither makes a hypothesis nor outvotes clear tips: the support is weighed
        # by the tips' confidences and must be the majority of the side's.
        w = np.array([cands[i].weight[2] for i in idx], float)
        ij = np.array([(i, j) for i, j in itertools.combinations(range(len(idx)), 2) if min(w[i], w[j]) >= 0.5], int)
        if ij.size == 0:
            return nan, None
        A = P[ij[:, 0]] + P[ij[:, 1]]                               # (Q, 3, 3) each pair's normal equations
        good = np.linalg.eigvalsh(A)[:, 0] > RAY_CONDITION
        if not np.any(good):
            return nan, None
        ij, A = ij[good], A[good]
        X = np.linalg.solve(A, (Pc[ij[:, 0]] + Pc[ij[:, 1]])[..., None])[..., 0]   # (Q, 3)
        diff = X[:, None, :] - c[None]
        perp = diff - (diff * d[None]).sum(-1, keepdims=True) * d[None]
        m = np.sqrt((perp ** 2).sum(-1))                            # (Q, n) each ray's miss
        sup = m <= tol
        q = np.arange(len(ij))
        ok = sup[q, ij[:, 0]] & sup[q, ij[:, 1]]
        if not np.any(ok):
            return nan, None
        weight = np.where(ok, (sup * w[None]).sum(1), -np.inf)
        spread = (np.minimum(m, tol) ** 2).sum(1)
        k = int(np.lexsort((spread, -weight))[0])                    # most support, then least spread
        best, best_w = sup[k], float(weight[k])
        # Two rays nearly always meet somewhere (a point from opposite cameras slides along the
        # line of sight): only a third ray through the same point confirms it.
        if best.sum() < 3 or best_w <= 0.5 * float(w.sum()):
            return nan, None
        x = solve(np.flatnonzero(best))
        if not _ok(x):
            return nan, None
        far = [False] * len(cands)
        limb = float(lengths.sum())
        for k, m in zip(idx, miss(x)):
            far[k] = bool(m > limb)
        return x, far

    def _inliers(self, cands: list[_Cand], fit: _Limb3D, lengths: np.ndarray,
                 data: CandidateArrays | None = None) -> list[tuple[bool, bool, bool]]:
        """Per candidate: keep (distal segment, proximal segment, tip) after leave-one-out checks."""
        cfg = self.config
        if data is None:
            data = _arrays(cands)
            member = np.arange(len(cands))
        else:
            member = np.array([c.flat for c in cands], int)
        lim = np.sin(np.radians(cfg.plane_outlier_deg))
        ks = [leave_one_out_planes(member, data, s, lim) for s in range(2)]
        out = []
        tip_ok = bool(_ok(fit.tip))
        for i, cd in enumerate(cands):
            kt = True
            if tip_ok and data.has_ray[member[i]]:
                d = data.direction[member[i]]
                diff = fit.tip - data.center[member[i]]
                perp = diff - (diff @ d) * d
                kt = bool(_norm(perp) <= cfg.point_outlier_fraction * float(lengths[0]))
            out.append((bool(ks[0][i]), bool(ks[1][i]), kt))
        return out


def _key_points(vf: ViewFeatures | None, kind: str, index: int) -> tuple[np.ndarray, np.ndarray]:
    """A candidate's (tip_px, bend_px): the image points its 2D continuity compares."""
    assert vf is not None
    cand = (vf.arms if kind == "arm" else vf.legs)[index]
    return cand.tip_px, cand.bend_px


def _arrays(cands: list[_Cand]) -> CandidateArrays:
    """The candidates' geometry as arrays (rows in list order)."""
    if not cands:
        z = np.zeros((0, 6))
        return CandidateArrays.build(z, np.zeros((0, 2, 4)), np.zeros((0, 2, 3)))
    return CandidateArrays.build(np.array([c.ray for c in cands]), np.array([c.planes for c in cands]),
                                 np.array([c.orient for c in cands]))


__all__ = ["Labeller"]
