"""Silhouette consistency of solved limbs, and their repair from the same evidence.

The physical fact used: the silhouette of a view is the image of the whole body, so the true axis
of every limb (the line wrist -> elbow -> shoulder, ankle -> knee -> hip) projects *inside* every
camera's silhouette, occluded or not (an occluded limb is still inside the union of the parts in
front of it). A solved limb whose sampled axis projects outside some view's silhouette by more than
the silhouette's own uncertainty is therefore wrong, and that view is evidence against it even
where its centre line was mislabelled or missed.

:func:`limb_outside_px` measures, per limb and view, how far (pixels) the solved axis leaves the
silhouette. :func:`check_and_repair` re-solves the limbs that fail with one view's observations of
the limb changed (kinds :data:`VARIANTS`: the tip point dropped, the left / right labels of the pair
swapped, the limb's observations dropped), keeps a change only if the limb then passes, and nulls
(NaN with a reason) the joints of limbs that still fail. The closed form (:func:`solver.solve`) is a
black box here; the variants of all failing frames are solved in one vectorised call.

numpy only; the maps are made from the masks in ``pipeline/`` (max-pool + a distance transform).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from .camera import Rig
from .names import JOINT_INDEX, JOINTS, LIMB_JOINTS, LIMBS, POINT_INDEX
from .observations import Observations
from .pose import Poses

log = logging.getLogger(__name__)

VARIANTS: tuple[str, ...] = ("tip", "lower", "upper", "swap", "drop")
"""Repair kinds, in order of preference on ties (least data changed first):
``tip`` = the limb's end point (wrist / ankle) dropped in one view (a lost hand or foot: the tip,
not the line, is often wrong); ``lower`` / ``upper`` = the limb's lower (forearm, shank) / upper (upper arm, thigh) centre line
dropped in one view; ``swap`` = the left / right labels of the limb's pair (arms or legs)
exchanged in one view (the labeller's most common error); ``drop`` = the limb's two segments and
end point dropped in one view."""

NULL_MODES: tuple[str, ...] = ("limb", "beyond")

_LIMB_J = np.array([[JOINT_INDEX[n] for n in LIMB_JOINTS[l]] for l in LIMBS])  # (4, 3) end, middle, root
_END_POINT = np.array([POINT_INDEX[LIMB_JOINTS[l][0]] for l in LIMBS])  # (4,)
_PARTNER = np.array([1, 0, 3, 2])  # the other limb of the pair
# The torso's two checked joints and the lines through them: neck <- both shoulder lines and the
# spine's upper half, pelvis <- both hip lines and the spine's lower half (pairs of joints).
TORSO_CHECKED: tuple[str, ...] = ("neck", "pelvis")
_TORSO_LINES = np.array([
    [[JOINT_INDEX["left_shoulder"], JOINT_INDEX["neck"]], [JOINT_INDEX["right_shoulder"], JOINT_INDEX["neck"]],
     [JOINT_INDEX["navel"], JOINT_INDEX["neck"]]],
    [[JOINT_INDEX["left_hip"], JOINT_INDEX["pelvis"]], [JOINT_INDEX["right_hip"], JOINT_INDEX["pelvis"]],
     [JOINT_INDEX["navel"], JOINT_INDEX["pelvis"]]],
])  # (2, 3, 2)


class OutsideMap:
    """One view's coarse "outside distance" map of its silhouette.

    Made from a mask (H, W) by max-pooling over ``block`` x ``block`` pixels (a block counts as
    silhouette if any of its pixels is: conservative) and a Euclidean distance transform of the
    complement, scaled to full-resolution pixels (``pipeline.stages.outside_map``).

    The distance transform may be deferred (:meth:`deferred`): the map then holds the pooled
    silhouette and a function that makes the distances from it, called the first time a distance
    outside the silhouette is asked for (inside it the distance is 0 by definition). Most views'
    solved limbs project inside the silhouette, so many maps never need it (measured on whole runs:
    69 % of the views of bench4, 48 % and 37 % of two e2e sessions); the result is the same either way.

    Parameters
    ----------
    distance_px : (ceil(H / block), ceil(W / block)) uint8
        Per block: the distance, in full-resolution pixels, from the block's centre to the centre
        of the nearest block holding silhouette; 0 in such blocks; saturated at 255, rounded down.
    block : int
        The pooling factor (pixels per block side).
    """

    def __init__(self, distance_px: np.ndarray, block: int) -> None:
        self.block = int(block)
        self._distance: "np.ndarray | None" = distance_px
        self._inside: "np.ndarray | None" = None
        self._bits: "np.ndarray | None" = None
        self._width = 0
        self._make: "Callable[[np.ndarray, int], np.ndarray] | None" = None
        if self.block < 1:
            raise ValueError(f"block is {block}, expected >= 1")
        if np.ndim(distance_px) != 2:
            raise ValueError(f"distance_px has shape {np.shape(distance_px)}, expected (h, w)")

    @classmethod
    def deferred(cls, inside: np.ndarray, block: int, make: Callable[[np.ndarray, int], np.ndarray]) -> "OutsideMap":
        """A map whose distances ``make(inside, block)`` are computed when first needed.

        Parameters
        ----------
        inside : (h, w) bool
            The pooled silhouette (True = a block holding silhouette).
        block : int
        make : callable
            ``make(inside, block) -> (h, w) uint8`` distances as :attr:`distance_px` (a
            module-level function, so that the map pickles).
        """
        if np.ndim(inside) != 2:
            raise ValueError(f"inside has shape {np.shape(inside)}, expected (h, w)")
        m = cls(np.zeros((1, 1), np.uint8), block)
        inside = np.asarray(inside, bool)
        # Bit-packed: an eighth of the bytes a worker process sends (unpacked once, when looked up).
        m._distance, m._make = None, make
        m._bits, m._width = np.packbits(inside, axis=1), int(inside.shape[1])
        return m

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        if state.get("_bits") is not None:
            state["_inside"] = None  # the packed bits travel, not their unpacked copy
        return state

    @property
    def distance_px(self) -> np.ndarray:
        """(h, w) uint8 distances, full-resolution pixels (see the class docstring)."""
        if self._distance is None:
            self._distance = np.asarray(self._make(self._unpacked(), self.block), np.uint8)  # type: ignore[misc]
        return self._distance

    def _unpacked(self) -> np.ndarray:
        if self._inside is None:
            self._inside = np.unpackbits(self._bits, axis=1, count=self._width).view(bool)
        return self._inside

    @property
    def shape(self) -> tuple[int, int]:
        """(h, w): the map's size in blocks."""
        if self._distance is not None:
            return tuple(self._distance.shape)  # type: ignore[return-value]
        return (int(self._bits.shape[0]), self._width)  # type: ignore[union-attr]

    @property
    def inside(self) -> "np.ndarray | None":
        """(h, w) bool pooled silhouette while the distances are deferred, else None."""
        return self._unpacked() if self._distance is None else None

    def lookup(self, uv_px: np.ndarray) -> np.ndarray:
        """Outside distance (...) float64 at raw pixels ``uv_px`` (..., 2); NaN off the image or non-finite."""
        iv, iu, ok = _blocks(np.asarray(uv_px, float), self.block, self.shape)
        return np.where(ok, self.distance_px[iv, iu].astype(float), np.nan)


def _blocks(uv: np.ndarray, block: int, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Block row and column indices (...) of raw pixels ``uv`` (..., 2) in a map of ``shape``, and
    (...) bool whether each falls on the map (off it or non-finite: indices 0, no evidence)."""
    h, w = shape
    with np.errstate(invalid="ignore"):
        # Pixel centres are at integer coordinates: pixel (u, v) covers [u - 0.5, u + 0.5).
        bu = np.floor((uv[..., 0] + 0.5) / block)
        bv = np.floor((uv[..., 1] + 0.5) / block)
        ok = (bu >= 0) & (bu < w) & (bv >= 0) & (bv < h)
    return np.where(ok, bv, 0).astype(np.intp), np.where(ok, bu, 0).astype(np.intp), ok


@dataclass(frozen=True)
class SilhouetteOptions:
    """Options of :func:`check_and_repair`.

    Attributes
    ----------
    boundary_px : float
        How far (raw pixels) a true body point may fall outside the segmented silhouette: the
        segmentation's boundary error (about 0.5 px on average, docs/segmentation.md) plus half its
        clean-up opening (at least 3 px wide: a limb thinner than that can vanish from the mask,
        leaving its axis up to ~1.5 px outside). 2 px.
    samples : tuple of float
        Positions along each segment (0 = distal joint, 1 = proximal joint) whose projections are
        checked.
    variants : tuple of str
        Repair kinds tried, a subset of :data:`VARIANTS` (empty: check and null only). Default
        ``("tip", "drop")``: ``"swap"`` is left out because the silhouette cannot tell left from
        right (both legs of a stride, both arms at the sides lie inside it either way), so a
        swapped variant passes as easily as the right one; measured on five development sessions
        the limbs it changed got worse (docs/silhouette.md).
    null : str
        What to remove of a limb that still fails: ``"limb"`` its three joints, ``"beyond"`` only
        the joints distal to the first failing sample counted from the root (a wrong wrist alone
        leaves elbow and shoulder).
    lone_veto_views : int
        0 (default): any view's silhouette can veto a limb. N > 0: a view that holds no centre line
        and no end point of the limb cannot veto it alone when at least N other views saw both its
        centre lines (that view's mask more likely lost the part: dark clothing taken as
        background or shadow). Off by default (measured in docs/silhouette.md).
    steady_speed_m_s : float
        0 (default): off. > 0: a limb that only one view's silhouette vetoes (every other view with
        evidence passes it, at least ``steady_views`` of them) is kept when each of its three joints
        moved at most this speed times the frame step since the previous frame's solve (a lone veto
        of a limb the solver finds where it just was is more likely that view's mask having lost the
        part, e.g. dark clothing taken for shadow, than a wrong limb: wrong limbs come from
        labelling errors, which jump). m/s.
    steady_views : int
        Views with evidence, besides the vetoing one, that must pass a steady limb.
    steady_partner_pairs : tuple of str
        Pairs (``"arms"``, ``"legs"``) whose limb is not excused as steady while the other limb of
        the pair fails in some view: both legs inconsistent is the signature of their left / right
        mixed up where they pass each other (steady as well, since the labeller keeps the mix-up
        for frames). Default ``("legs",)``: with ``()`` the leg swaps kept raised the swapped frames
        on the development seeds (6.2 -> 6.6 %), with ``("arms", "legs")`` the arms gained nothing
        but lost coverage (docs/silhouette.md, session 5).
    outvoted_views : int
        0: off. N > 0 (default 4): the vetoes of a limb are set aside when few views object and many
        agree: the objecting views are at most :attr:`outvoted_share` of the views with evidence,
        at least N views pass the limb, and at least :attr:`outvoted_lines` of the views that do
        not object saw both its centre lines (the limb was triangulated from those lines and lies
        inside all their silhouettes: the objecting view's mask more likely lost the part, e.g. a
        dark shin taken for shadow, than the limb is wrong). Needs five cameras or more: on 4-camera
        rigs a lone veto was right in 12 % of cases, so it stands there. Measured on ten
        development sessions (docs/silhouette.md, session 6).
    outvoted_lines : int
        See :attr:`outvoted_views` (default 3).
    outvoted_share : float
        See :attr:`outvoted_views`: the largest share of the views with evidence that may object
        (default 0.25: one view of 4-7 passing ones, two of 6 or more).
    check_torso : bool
        Also check the neck (its lines to both shoulders and the upper half of the spine, neck ->
        navel) and the pelvis (to both hips, lower half of the spine) of the solved frame; one that
        fails is NaN with a reason (the torso is solved from the limbs' roots: a wrong shoulder
        carries the neck along even where the arm itself is removed).
    """

    boundary_px: float = 2.0
    samples: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)
    variants: tuple[str, ...] = ("tip", "drop")
    null: str = "limb"
    check_torso: bool = True
    lone_veto_views: int = 0
    steady_speed_m_s: float = 1.5
    steady_views: int = 2
    steady_partner_pairs: tuple[str, ...] = ("legs",)
    outvoted_views: int = 4
    outvoted_lines: int = 3
    outvoted_share: float = 0.25

    def __post_init__(self) -> None:
        bad = [v for v in self.variants if v not in VARIANTS]
        if bad:
            raise ValueError(f"unknown repair variant {bad[0]!r}; choose from {', '.join(VARIANTS)}")
        if not (np.isfinite(self.steady_speed_m_s) and self.steady_speed_m_s >= 0):
            raise ValueError(f"SilhouetteOptions.steady_speed_m_s is {self.steady_speed_m_s}; give a value >= 0")
        bad_pairs = [p for p in self.steady_partner_pairs if p not in ("arms", "legs")]
        if bad_pairs:
            raise ValueError(f"SilhouetteOptions.steady_partner_pairs holds {bad_pairs[0]!r}; choose from 'arms', 'legs'")
        if not 0.0 <= self.outvoted_share <= 1.0:
            raise ValueError(f"SilhouetteOptions.outvoted_share is {self.outvoted_share}; give a value in [0, 1]")
        if self.outvoted_views < 0 or self.outvoted_lines < 0:
            raise ValueError(f"SilhouetteOptions.outvoted_views / outvoted_lines are {self.outvoted_views} / "
                             f"{self.outvoted_lines}; give values >= 0")
        if self.null not in NULL_MODES:
            raise ValueError(f"SilhouetteOptions.null is {self.null!r}; choose one of {', '.join(NULL_MODES)}")

    def tolerance_px(self, block: int) -> float:
        """The outside distance (raw pixels) above which a sampled axis point is inconsistent.

        ``boundary_px + block * sqrt(2)``: a point ``d`` pixels outside the true silhouette reads
        at most ``d + block * sqrt(2)`` on the pooled map (the point and the nearest silhouette pixel
        are each up to half a block diagonal from their blocks' centres), and a point inside reads 0.
        So a true axis point (``d <= boundary_px``) never exceeds it, on any rig, lens or body; the
        check's reach in metres scales with each camera's distance and focal length by itself.
        """
        return float(self.boundary_px + block * np.sqrt(2.0))


@dataclass(frozen=True, eq=False)
class SilhouetteResult:
    """What :func:`check_and_repair` returns.

    Attributes
    ----------
    poses : Poses
        The repaired poses: joints of limbs that still fail are NaN with a reason such as
        ``"left_arm projects 23 px outside cam3's silhouette"``.
    observations : Observations
        The observations the repaired poses were solved from (the accepted changes applied).
    outside_px : (F, 4) float64
        Each limb's worst outside distance over its samples and views after the repair (NaN: no
        evidence or undetermined), raw pixels.
    checked : (F,) int64
        Per frame: limbs checked (determined and seen by at least one map).
    repaired : (F, len(VARIANTS)) int64
        Per frame and variant kind (:data:`VARIANTS` order): failing limbs that pass after it.
    nulled : (F,) int64
        Per frame: limbs nulled (still failing).
    torso_nulled : (F,) int64
        Per frame: torso joints (:data:`TORSO_CHECKED`) nulled by the torso check.
    """

    poses: Poses
    observations: Observations
    outside_px: np.ndarray
    checked: np.ndarray
    repaired: np.ndarray
    nulled: np.ndarray
    torso_nulled: np.ndarray

    def repaired_by(self, kind: str) -> np.ndarray:
        """(F,) int64: limbs repaired by variant ``kind`` per frame."""
        return self.repaired[:, VARIANTS.index(kind)]

    def frame_counts(self, i: int) -> dict[str, int]:
        """The counts of row ``i`` as a flat dict (for a frame's ``/metrics``): ``checked``,
        ``repaired_<kind>`` per :data:`VARIANTS`, ``nulled``, ``torso_nulled``."""
        return {"checked": int(self.checked[i]),
                **{f"repaired_{k}": int(self.repaired[i, n]) for n, k in enumerate(VARIANTS)},
                "nulled": int(self.nulled[i]), "torso_nulled": int(self.torso_nulled[i])}


def _sample_points(joints_m: np.ndarray, samples: Sequence[float]) -> np.ndarray:
    """(F, 4, 2, T, 3): per limb, per segment (0 = lower, 1 = upper), points along its axis."""
    t = np.asarray(samples, float)[:, None]
    J = joints_m[:, _LIMB_J]  # (F, 4, 3, 3): end, middle, root
    lower = J[:, :, 0, None] + t * (J[:, :, 1, None] - J[:, :, 0, None])  # (F, 4, T, 3)
    upper = J[:, :, 1, None] + t * (J[:, :, 2, None] - J[:, :, 1, None])
    return np.stack([lower, upper], axis=2)


def _outside(points_m: np.ndarray, rig: Rig, maps: Sequence[Sequence["OutsideMap | None"]]) -> np.ndarray:
    """Outside distance (F, C, ...) of world points (F, ...) in every view; NaN = no evidence.

    Per camera one projection of all frames' points and one gather from the stacked maps (the
    same map object may serve several rows: the repair's variants of one frame share it).
    """
    F, C = points_m.shape[0], len(rig.cameras)
    out = np.full((F, C) + points_m.shape[1:-1], np.nan)
    for c, cam in enumerate(rig.cameras):
        slot, stack = np.full(F, -1, np.intp), []
        seen: dict[int, int] = {}
        for f in range(F):
            m = maps[f][c]
            if m is not None:
                if id(m) not in seen:
                    seen[id(m)] = len(stack)
                    stack.append(m)
                slot[f] = seen[id(m)]
        if not stack:
            continue
        rows = np.flatnonzero(slot >= 0)
        uv = cam.project(points_m[rows])  # NaN for points behind the camera / undetermined
        uniform = len({(m.block,) + m.shape for m in stack}) == 1
        if not uniform:  # maps of one camera at different sizes: one frame at a time
            for k, f in enumerate(rows):
                out[f, c] = stack[slot[f]].lookup(uv[k])
            continue
        iv, iu, ok = _blocks(uv, stack[0].block, stack[0].shape)
        su = slot[rows].reshape((-1,) + (1,) * (iu.ndim - 1))
        su_b = np.broadcast_to(su, iu.shape)
        # A map whose distances are deferred needs them only if a point falls on the image outside
        # its pooled silhouette (inside, the distance is 0): the others stay zeros in the stack.
        need = np.ones(len(stack), bool)
        deferred = [u for u, m in enumerate(stack) if m.inside is not None]
        if deferred:
            idx = np.flatnonzero(ok)
            order = idx[np.argsort(su_b.ravel()[idx], kind="stable")]  # points on the image, grouped by map
            bounds = np.searchsorted(su_b.ravel()[order], np.arange(len(stack) + 1))
            fv, fu = iv.ravel(), iu.ravel()
            for u in deferred:
                pts = order[bounds[u]:bounds[u + 1]]
                need[u] = bool(pts.size) and not stack[u].inside[fv[pts], fu[pts]].all()
        data = np.zeros((len(stack),) + stack[0].shape, np.uint8)  # (U, h, w)
        for u in np.flatnonzero(need):
            data[u] = stack[u].distance_px
        out[rows, c] = np.where(ok, data[su, iv, iu].astype(float), np.nan)
    return out


def limb_outside_px(joints_m: np.ndarray, rig: Rig, maps: Sequence[Sequence["OutsideMap | None"]], *,
                    samples: Sequence[float] = SilhouetteOptions.samples) -> np.ndarray:
    """Worst outside distance per limb and view of solved joints.

    Parameters
    ----------
    joints_m : (F, 15, 3) float64
        Solved joints, metres (NaN = undetermined).
    rig : Rig
        The cameras of ``maps``' second axis, in order.
    maps : sequence (F) of sequences (C) of OutsideMap or None
        Per frame and camera the silhouette's map; None = no silhouette (no evidence).
    samples : sequence of float
        Positions along each segment that are checked.

    Returns
    -------
    (F, 4, C) float64
        Per limb (:data:`solver.names.LIMBS`) and view the largest outside distance (raw pixels)
        of its sampled axis points; NaN where no sampled point has evidence (limb undetermined,
        all points off the image or behind the camera, or no map). A segment whose ends are
        undetermined is skipped; off-image points are no evidence.
    """
    d = _outside(_sample_points(np.asarray(joints_m, float), samples), rig, maps)  # (F, C, 4, 2, T)
    with np.errstate(invalid="ignore"):
        worst = np.fmax.reduce(d.reshape(d.shape[:3] + (-1,)), axis=-1)  # (F, C, 4)
    return np.moveaxis(worst, 1, 2)


def _chain_outside(joints_m: np.ndarray, rig: Rig, maps, samples, ignore: "np.ndarray | None" = None) -> np.ndarray:
    """(F, 4, P) worst over views of the limb's samples ordered root -> tip (P = 2 T); views flagged
    in ``ignore (F, 4, C)`` are no evidence for that limb."""
    d = _outside(_sample_points(joints_m, samples), rig, maps)  # (F, C, 4, 2, T): lower end->middle, upper middle->root
    if ignore is not None:
        d[np.moveaxis(ignore, 2, 1)] = np.nan
    with np.errstate(invalid="ignore"):
        w = np.fmax.reduce(d, axis=1)  # (F, 4, 2, T)
    return np.concatenate([w[:, :, 1, ::-1], w[:, :, 0, ::-1]], axis=-1)  # root ... middle, middle ... end


def _torso_outside(joints_m: np.ndarray, rig: Rig, maps, samples) -> tuple[np.ndarray, np.ndarray]:
    """(F, 2) worst outside distance of the neck's and pelvis' lines, and (F, 2) the worst view's index."""
    t = np.asarray(samples, float)[:, None]
    a, b = joints_m[:, _TORSO_LINES[..., 0]], joints_m[:, _TORSO_LINES[..., 1]]  # (F, 2, 3, 3)
    pts = a[..., None, :] + t * (b[..., None, :] - a[..., None, :])  # (F, 2, 3, T, 3)
    d = _outside(pts.reshape(pts.shape[0], 2, -1, 3), rig, maps)  # (F, C, 2, 3T)
    with np.errstate(invalid="ignore"):
        per_view = np.fmax.reduce(d, axis=-1)  # (F, C, 2)
        worst = np.fmax.reduce(per_view, axis=1)
    view = np.argmax(np.nan_to_num(per_view, nan=-1.0), axis=1)
    return worst, view


def _lines_seen(obs: Observations) -> tuple[np.ndarray, np.ndarray]:
    """(F, C, 8) bool: each view holds the segment's line; (F, 4, C) bool: it holds both lines of the limb."""
    seg = np.isfinite(obs.segments_px).all(axis=(-1, -2))
    return seg, np.moveaxis(seg[:, :, 0::2] & seg[:, :, 1::2], 1, 2)


def _lone_vetoes(obs: Observations, per_view: np.ndarray, tau: float, n_views: int) -> np.ndarray:
    """(F, 4, C) bool: views whose veto of a limb is set aside (:attr:`SilhouetteOptions.lone_veto_views`)."""
    seg, both = _lines_seen(obs)
    pts = np.isfinite(obs.points_px).all(axis=-1)  # (F, C, 5)
    anything = np.moveaxis(seg[:, :, 0::2] | seg[:, :, 1::2] | pts[:, :, _END_POINT], 1, 2)
    with np.errstate(invalid="ignore"):
        fails = per_view > tau
    lone = fails.sum(axis=-1) == 1
    return fails & lone[..., None] & ~anything & (both.sum(axis=-1) >= n_views)[..., None]


def _outvoted_vetoes(obs: Observations, per_view: np.ndarray, tau: float, n_pass: int, n_lines: int,
                     share: float) -> np.ndarray:
    """(F, 4, C) bool: vetoes outvoted by the other views (:attr:`SilhouetteOptions.outvoted_views`).

    ``per_view`` (F, 4, C) the limbs' worst outside distances per view (NaN: no evidence), ``tau``
    the tolerance (px); a limb's vetoes are set aside when the failing views are at most ``share``
    of the views with evidence, at least ``n_pass`` views pass it and at least ``n_lines`` of the
    views that do not fail hold both its centre lines.
    """
    _, both = _lines_seen(obs)
    with np.errstate(invalid="ignore"):
        fails = per_view > tau
        passes = per_view <= tau
    nf, npass = fails.sum(axis=-1), passes.sum(axis=-1)
    few = (nf >= 1) & (nf <= share * (nf + npass)) & (npass >= n_pass)
    lines_other = (both & ~fails).sum(axis=-1)  # (F, 4): views that do not object and saw both lines
    return fails & (few & (lines_other >= n_lines))[..., None]


def _steady_vetoes(joints_m: np.ndarray, frames: np.ndarray, per_view: np.ndarray, tau: float, reach_m: float,
                   min_views: int, previous: "tuple[int, np.ndarray] | None",
                   partner_pairs: tuple[str, ...] = ()) -> np.ndarray:
    """(F, 4, C) bool: lone vetoes of steady limbs (:attr:`SilhouetteOptions.steady_speed_m_s`).

    ``joints_m`` (F, 15, 3) the solved joints of consecutive-or-not ``frames`` (F,); ``previous`` the
    frame index and (15, 3) joints solved just before the first (None: unknown); ``reach_m`` how far
    a joint may have moved in one frame step; ``partner_pairs`` the pairs (``"arms"``, ``"legs"``)
    whose limbs are not excused while the other limb of the pair fails in some view.
    """
    F = joints_m.shape[0]
    prev = np.full_like(joints_m, np.nan)
    step = np.zeros(F, bool)
    if F > 1:
        step[1:] = np.diff(frames) == 1
        prev[1:] = joints_m[:-1]
    if previous is not None and F and frames[0] - previous[0] == 1:
        prev[0], step[0] = previous[1], True
    moved = np.linalg.norm(joints_m[:, _LIMB_J] - prev[:, _LIMB_J], axis=-1)  # (F, 4, 3); NaN where unknown
    with np.errstate(invalid="ignore"):
        steady = step[:, None] & (moved <= reach_m).all(axis=-1)  # NaN compares False: unknown is not steady
        fails = per_view > tau
        passes = per_view <= tau
    lone = (fails.sum(axis=-1) == 1) & (passes.sum(axis=-1) >= min_views)
    if partner_pairs:
        # Both limbs of a pair inconsistent with the silhouettes: the pair's left / right mixed up
        # (legs passing each other), which is steady too; not a lost part.
        paired = np.array([("arms" in partner_pairs)] * 2 + [("legs" in partner_pairs)] * 2)
        lone &= ~(paired & fails[:, _PARTNER].any(axis=-1))
    return fails & (lone & steady)[..., None]


def _worst(d: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return np.fmax.reduce(d, axis=-1)


def _change(obs: Observations, kind: str, cam: int, limbs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Segments and points of ``obs`` (F frames) with ``kind`` applied in view ``cam`` to the limbs
    flagged in ``limbs (F, 4)`` (swap: to the pairs holding a flagged limb)."""
    seg, pts = obs.segments_px.copy(), obs.points_px.copy()
    for k in range(4):
        rows = np.flatnonzero(limbs[:, k])
        if rows.size == 0:
            continue
        if kind == "tip":
            pts[rows, cam, _END_POINT[k]] = np.nan
        elif kind == "lower":
            seg[rows, cam, 2 * k] = np.nan
        elif kind == "upper":
            seg[rows, cam, 2 * k + 1] = np.nan
        elif kind == "drop":
            seg[rows, cam, 2 * k:2 * k + 2] = np.nan
            pts[rows, cam, _END_POINT[k]] = np.nan
    if kind == "swap":
        for a in (0, 2):
            b = a + 1
            rows = np.flatnonzero(limbs[:, a] | limbs[:, b])
            if rows.size == 0:
                continue
            sa, sb = slice(2 * a, 2 * a + 2), slice(2 * b, 2 * b + 2)
            seg[rows, cam, sa], seg[rows, cam, sb] = obs.segments_px[rows, cam, sb], obs.segments_px[rows, cam, sa]
            pa, pb = _END_POINT[a], _END_POINT[b]
            pts[rows, cam, pa], pts[rows, cam, pb] = obs.points_px[rows, cam, pb], obs.points_px[rows, cam, pa]
    return seg, pts


def _same(a: np.ndarray, b: np.ndarray, lead: int) -> np.ndarray:
    """Whether ``a`` and ``b`` are equal (NaN equal to NaN) over all axes after the first ``lead - 1``."""
    eq = (a == b) | (np.isnan(a) & np.isnan(b))
    return eq.reshape(eq.shape[:lead - 1] + (-1,)).all(axis=-1)


def _with_arrays(obs: Observations, seg: np.ndarray, pts: np.ndarray, frames: "np.ndarray | None" = None) -> Observations:
    return Observations(obs.cameras, obs.frames if frames is None else frames, seg, pts)


def check_and_repair(obs: Observations, poses: Poses, rig: Rig, maps: Sequence[Sequence["OutsideMap | None"]], *,
                     solve_fn: Callable[..., Poses], options: SilhouetteOptions = SilhouetteOptions(),
                     previous: "tuple[int, np.ndarray] | None" = None, frame_step_s: float = 1.0 / 30.0) -> SilhouetteResult:
    """Check every solved limb against the silhouettes; repair or null the ones that leave them.

    Parameters
    ----------
    obs : Observations
        ``F`` frames, cameras in ``rig``'s order restricted to ``obs.cameras``.
    poses : Poses
        ``solve_fn(obs)``: the poses to check.
    rig : Rig
        Calibration; ``rig.subset(obs.cameras)`` is used.
    maps : sequence (F) of sequences (C) of OutsideMap or None
        The silhouettes' maps per frame and view of ``obs`` (None: no evidence).
    solve_fn : callable
        ``solve_fn(observations, independent=bool) -> Poses``: the solver with the caller's rig,
        body and options. ``independent=True`` for the repair variants (frames unrelated to each
        other: no sequence prior); the final re-solve of the changed batch gets ``False``.
    options : SilhouetteOptions
    previous : (int, (15, 3) float64 array) or None
        The frame index and the solved joints (as ``poses``: before this check) of the frame before
        the first of ``obs``, for :attr:`SilhouetteOptions.steady_speed_m_s` across batches.
    frame_step_s : float
        Seconds from one frame index to the next (for ``steady_speed_m_s``).

    Returns
    -------
    SilhouetteResult

    Notes
    -----
    A limb fails if any sampled axis point projects more than ``options.tolerance_px(block)``
    outside some view's silhouette. For the frames with a failing limb, each variant kind and
    view is one changed copy of the frame (the change applied to all its failing limbs at once:
    the limb stage solves limbs independently given the observations), all solved in one call.
    Per failing limb the passing variant with the smallest outside distance is kept (a swap only
    if both limbs of the pair pass with it); the frame is then solved again with the kept changes
    (the torso follows the repaired roots), re-checked, and the joints of limbs that still fail are
    NaN with a reason. The torso's joints are left as solved.
    """
    sub = rig.subset(obs.cameras)
    F = obs.n_frames
    if len(maps) != F or any(len(m) != len(sub.cameras) for m in maps):
        raise ValueError("maps must hold one entry per frame and camera of the observations")
    blocks = {m.block for row in maps for m in row if m is not None}
    tau = max((options.tolerance_px(b) for b in blocks), default=np.inf)
    zeros = np.zeros(F, np.int64)
    ignore = None
    outvoted = np.zeros((F, 4), bool)
    if options.lone_veto_views > 0 or options.steady_speed_m_s > 0 or options.outvoted_views > 0:
        per_view0 = limb_outside_px(poses.joints_m, sub, maps, samples=options.samples)
        tau_min = options.tolerance_px(min(blocks)) if blocks else np.inf
        ignore = np.zeros(per_view0.shape, bool)
        if options.lone_veto_views > 0:
            ignore |= _lone_vetoes(obs, per_view0, tau_min, options.lone_veto_views)
        if options.outvoted_views > 0:
            # Not views ignored: an outvoted limb is still repaired when a variant passes, only
            # not nulled when none does (measured: repairs of these limbs beat keeping them as solved).
            outvoted = _outvoted_vetoes(obs, per_view0, tau_min, options.outvoted_views, options.outvoted_lines,
                                        options.outvoted_share).any(axis=-1)  # (F, 4)
        if options.steady_speed_m_s > 0:
            ignore |= _steady_vetoes(poses.joints_m, np.asarray(obs.frames), per_view0, tau_min,
                                     options.steady_speed_m_s * frame_step_s, options.steady_views, previous,
                                     options.steady_partner_pairs)
    chain0 = _chain_outside(poses.joints_m, sub, maps, options.samples, ignore)  # (F, 4, P)
    score0 = _worst(chain0)
    checked = np.isfinite(score0).sum(axis=1).astype(np.int64)
    with np.errstate(invalid="ignore"):
        fail0 = score0 > tau
    counts = {k: zeros.copy() for k in VARIANTS}
    if not fail0.any() and not options.check_torso:
        return SilhouetteResult(poses, obs, score0, checked, np.zeros((F, len(VARIANTS)), np.int64), zeros.copy(),
                                zeros.copy())

    rows = np.flatnonzero(fail0.any(axis=1))
    sub_obs = obs.select_frames(rows)
    fl = fail0[rows]  # (R, 4)
    R, C = rows.size, len(sub.cameras)
    kinds = [(kind, c) for kind in options.variants for c in range(C)]
    seg_new, pts_new = obs.segments_px.copy(), obs.points_px.copy()
    chosen_kind = np.full((F, 4), "", dtype=object)
    if kinds and R > 0:
        segs, ptss = zip(*(_change(sub_obs, kind, c, fl) for kind, c in kinds))
        V = len(kinds)
        seg_v, pts_v = np.stack(segs), np.stack(ptss)  # (V, R, C, ...)
        # Only the copies that differ from their frame are solved (a view that saw nothing of the
        # failing limbs gives the same frame again).
        differs = (~_same(seg_v, sub_obs.segments_px[None], 3) | ~_same(pts_v, sub_obs.points_px[None], 3))  # (V, R)
        vi, ri = np.nonzero(differs)
        vs = np.full((V, R, 4), np.nan)
        if vi.size:
            # Frame numbers far apart: the variants are unrelated frames for the solver.
            var_obs = Observations(obs.cameras, np.arange(vi.size, dtype=np.int64) * 1_000_000,
                                   seg_v[vi, ri], pts_v[vi, ri])
            var_poses = solve_fn(var_obs, independent=True)
            vs[vi, ri] = _worst(_chain_outside(var_poses.joints_m, sub, [maps[rows[r]] for r in ri], options.samples,
                                               None if ignore is None else ignore[rows[ri]]))
        with np.errstate(invalid="ignore"):
            passes = np.isfinite(vs) & (vs <= tau)
        s0 = score0[rows]
        best = np.full((R, 4), np.inf)
        pick = np.full((R, 4), -1)
        for v, (kind, c) in enumerate(kinds):
            if kind == "swap":
                # The partner must pass too (or have had no evidence before either): a swap must
                # not trade one limb for the other.
                partner_ok = passes[v][:, _PARTNER] | (~np.isfinite(vs[v][:, _PARTNER]) & ~np.isfinite(s0[:, _PARTNER]))
                ok = passes[v] & partner_ok & fl
            else:
                ok = passes[v] & fl
            better = ok & (vs[v] < best - 1e-9)
            best = np.where(better, vs[v], best)
            pick = np.where(better, v, pick)
        # A pair in which one limb picked a swap takes the swap for both (it passes for both).
        is_swap = np.array([kind == "swap" for kind, _ in kinds] + [False])  # index -1 -> False
        for a in (0, 2):
            b = a + 1
            sa, sb = is_swap[pick[:, a]], is_swap[pick[:, b]]
            pick[:, b] = np.where(sa, pick[:, a], pick[:, b])
            pick[:, a] = np.where(sb & ~sa, pick[:, b], pick[:, a])
        for r, f in enumerate(rows):
            for v in np.unique(pick[r][pick[r] >= 0]):
                kind, c = kinds[v]
                which = (pick[r] == v)[None]
                cur = _with_arrays(obs, seg_new[f:f + 1], pts_new[f:f + 1], obs.frames[f:f + 1])
                s1, p1 = _change(cur, kind, c, which)
                seg_new[f], pts_new[f] = s1[0], p1[0]
                chosen_kind[f, which[0]] = kind
    changed = chosen_kind != ""
    if changed.any():
        new_obs = Observations(obs.cameras, obs.frames, seg_new, pts_new,
                               np.where(np.isfinite(seg_new).all(axis=(-1, -2)), obs.segment_confidence, 0.0),
                               np.where(np.isfinite(pts_new).all(axis=-1), obs.point_confidence, 0.0))
        # Only the frames that changed are solved again (the others had the same input).
        keep = changed.any(axis=1)
        ki = np.flatnonzero(keep)
        new_poses = solve_fn(new_obs.select_frames(ki), independent=False)
        joints, reasons, posture = poses.joints_m.copy(), poses.reasons.copy(), poses.posture.copy()
        joints[ki], reasons[ki], posture[ki] = new_poses.joints_m, new_poses.reasons, new_poses.posture
        diags = {}
        for k, v in poses.diagnostics.items():
            nv = new_poses.diagnostics.get(k)
            if nv is not None and np.shape(nv)[1:] == np.shape(v)[1:]:
                v = np.array(v, copy=True)
                v[ki] = nv
            diags[k] = v
        poses = Poses(poses.frames, joints, reasons, posture, diags)
        obs = new_obs
        chain1 = chain0.copy()
        chain1[keep] = _chain_outside(poses.joints_m[keep], sub, [maps[f] for f in np.flatnonzero(keep)], options.samples,
                                      None if ignore is None else ignore[keep])
    else:
        chain1 = chain0
    score1 = _worst(chain1)
    with np.errstate(invalid="ignore"):
        fail1 = score1 > tau
    fail1 &= ~outvoted  # outvoted vetoes do not null (SilhouetteOptions.outvoted_views)
    torso_fail = np.zeros((F, 2), bool)
    if options.check_torso:
        torso_score, torso_view = _torso_outside(poses.joints_m, sub, maps, options.samples)
        with np.errstate(invalid="ignore"):
            torso_fail = torso_score > tau
    for k in VARIANTS:
        counts[k] = ((chosen_kind == k) & fail0 & ~fail1).sum(axis=1).astype(np.int64)
    nulled = fail1.sum(axis=1).astype(np.int64)
    if fail1.any() or torso_fail.any():
        joints, reasons = poses.joints_m.copy(), poses.reasons.copy()
        # The view that saw it worst, for the reason string.
        per_view = limb_outside_px(joints, sub, maps, samples=options.samples)
        for f, k in zip(*np.nonzero(fail1)):
            c = int(np.nanargmax(per_view[f, k])) if np.isfinite(per_view[f, k]).any() else 0
            why = f"{LIMBS[k]} projects {score1[f, k]:.0f} px outside {sub.cameras[c].name}'s silhouette"
            if options.null == "beyond":
                # chain: root samples first; the first failing sample and everything distal to it.
                P = chain1.shape[-1]
                with np.errstate(invalid="ignore"):
                    first = int(np.argmax(chain1[f, k] > tau))
                T = P // 2
                # Root sample fails -> whole limb; upper segment -> middle + end; lower -> end only.
                idx = _LIMB_J[k] if first == 0 else (_LIMB_J[k, :2] if first < T else _LIMB_J[k, :1])
            else:
                idx = _LIMB_J[k]
            for j in idx:
                if np.all(np.isfinite(joints[f, j])):
                    joints[f, j] = np.nan
                    reasons[f, j] = why
        for f, i in zip(*np.nonzero(torso_fail)):
            j = JOINT_INDEX[TORSO_CHECKED[i]]
            if np.all(np.isfinite(joints[f, j])):
                joints[f, j] = np.nan
                reasons[f, j] = (f"{TORSO_CHECKED[i]}'s lines project {torso_score[f, i]:.0f} px outside "
                                 f"{sub.cameras[int(torso_view[f, i])].name}'s silhouette")
        poses = Poses(poses.frames, joints, reasons, poses.posture, dict(poses.diagnostics))
        log.debug("silhouette check: %d limbs nulled in %d frames", int(nulled.sum()), int((nulled > 0).sum()))
    return SilhouetteResult(poses, obs, score1, checked, np.stack([counts[k] for k in VARIANTS], axis=1), nulled,
                            torso_fail.sum(axis=1).astype(np.int64))


__all__ = ["OutsideMap", "SilhouetteOptions", "SilhouetteResult", "VARIANTS", "NULL_MODES",
           "limb_outside_px", "check_and_repair"]
