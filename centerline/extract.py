"""One view: silhouette mask -> unlabelled limb candidates with 2D centre lines (paper §4's future work).

Steps (all in pixels of the full image unless said):
1. the largest component's bounding box; the subject's rough 3D position from the camera (the
   mask's lowest pixel back-projected to the floor, the subject centre above it), hence the image
   *up* (projection of world +Z) and scale (pixels per metre);
2. the skeleton (scikit-image) of the cropped mask, downscaled for speed, as a pixel graph
   (:mod:`centerline.graph`: skan's graph and branches, vectorised), spurs pruned;
3. shortest paths on the skeleton graph from the torso centre (the deepest skeleton pixel) to every
   tip; tips classified as head, legs (lowest, far below the torso) and arms (the rest);
4. each limb path split at its bend (two-line fit), or, if straight, by the body's length ratio;
5. each segment's centre line refitted on the full-resolution mask from cross-section midpoints,
   rejecting sections whose width shows another part touching; oriented distal -> proximal;
6. wrist / ankle points from the limb tip; the navel guess on the torso at h2/(h1+h2) from the
   pelvis to the neck.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from skimage.morphology import skeletonize

from solver.body import Body
from solver.camera import Camera

from .config import CenterlineConfig
from .features import NAN2, LimbCandidate, ViewFeatures
from .graph import branches_csr, pixel_graph_arrays

log = logging.getLogger(__name__)
_sum = np.add.reduce  # ndarray.sum's reduction, without the method's wrapper


def _median(x: np.ndarray) -> float:
    """np.median of a 1-D array (NaN if it holds a NaN or is empty), without np.median's
    per-call overhead (~20 us; this stage calls it ~30 times per view on short arrays)."""
    v = np.sort(np.asarray(x, float).ravel())
    n = v.size
    if n == 0 or v[-1] != v[-1]:
        return float("nan")
    h = n // 2
    return float(v[h]) if n % 2 else 0.5 * (float(v[h - 1]) + float(v[h]))


def _arc(path: np.ndarray) -> np.ndarray:
    """Cumulative arc length (N,) of a polyline (N, 2), from 0: ``np.r_[0.0, np.cumsum(np.linalg.norm(
    np.diff(path, axis=0), axis=1))]``, the same operations without their wrappers' overhead."""
    return np.concatenate((_ZERO1, np.cumsum(_steps(path))))


def _steps(path: np.ndarray) -> np.ndarray:
    """Step lengths (N - 1,) of a polyline (N, 2): ``np.linalg.norm(np.diff(path, axis=0), axis=1)``'s
    operations (squares, their row sums, square roots)."""
    d = path[1:] - path[:-1]
    d = d * d
    return np.sqrt(d[:, 0] + d[:, 1])


def _norm(x: np.ndarray) -> float:
    """``np.linalg.norm`` of a vector: the square root of its dot product with itself, without the
    wrapper (~3 us a call, ~25 calls a view)."""
    return math.sqrt(float(x.dot(x)))


_ZERO1 = np.zeros(1)
_ZERO1I = np.zeros(1, np.int64)


# -- geometry of the subject in this view -----------------------------------------------------------

def subject_frame(pix: np.ndarray, camera: Camera, body: Body, config: CenterlineConfig,
                  hint_m: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """Rough subject position (3,) m, image up (2,) unit, scale px/m at the subject.

    ``pix`` (N, 2) are the silhouette's pixels (u, v).
    """
    z0 = config.subject_height_m if config.subject_height_m is not None else \
        float(body.upper_leg.mean() + body.lower_leg.mean() + body.waist_height)
    # (Column-major pixels, matrix products for the sums: numpy's axis-0 reductions of an
    # (N, 2) array are ~30x slower on the ~10^4 pixels.)
    pix = np.asfortranarray(pix, float)
    centroid = np.ones(len(pix)) @ pix / len(pix)
    fx = float(camera.matrix[0, 0])
    if hint_m is not None:
        X = np.asarray(hint_m, float)
    else:
        ray = _ray(camera, centroid)
        c = camera.center
        # First guess: depth from the silhouette's extent (a standing body ~ its height).
        height_m = z0 + body.chest_height + 0.3
        ext = float(np.hypot(np.ptp(pix[:, 0]), np.ptp(pix[:, 1])))  # contiguous columns
        X = c + ray * fx * height_m / max(ext, 1.0)
        up0 = _up_at(camera, X)
        # Better: the lowest pixel is the foot on the floor (z = 0).
        h = pix @ up0
        # (np.quantile(h, 0.002), linear, from a partial sort: cheaper on ~10^4 pixels.)
        q = 0.002 * (len(h) - 1)
        i = int(q)
        part = np.partition(h, [i, min(i + 1, len(h) - 1)])
        h_low = float(part[i]) + (q - i) * (float(part[min(i + 1, len(h) - 1)]) - float(part[i]))
        low = pix[h <= h_low + 0.5].mean(0)
        r_low = _ray(camera, low)
        if r_low[2] < -0.05:
            t = -c[2] / r_low[2]
            foot = c + t * r_low
            cand = foot + np.array([0.0, 0.0, z0])
            # The subject stands on that spot: keep the centroid's ray, at that depth.
            depth = float(camera.world_to_camera(cand)[2])
            if depth > 0.2:
                dc = float(camera.world_to_camera(c + ray)[2])
                X = c + ray * depth / max(dc, 1e-6)
    up = _up_at(camera, X)
    depth = float(camera.world_to_camera(X)[2])
    return X, up, fx / max(depth, 1e-3)


def _ray(camera: Camera, px: np.ndarray) -> np.ndarray:
    """Unit world ray (3,) through raw pixel ``px`` (2,), for the rough subject frame only.

    ``Camera.rays`` to ~1e-10: the distortion is inverted by OpenCV's fixed-point iteration
    (``cv2.undistortPoints`` run to convergence, on normalised coordinates, so any skew is kept) instead of
    ``Camera.undistort``'s Newton steps in numpy (~10 us against ~170 us for one point; the
    exact version matters for the solver's planes, not for a rough position).
    """
    K = camera.matrix
    yd = (float(px[1]) - K[1, 2]) / K[1, 1]
    xd = (float(px[0]) - K[0, 2] - K[0, 1] * yd) / K[0, 0]
    if np.any(camera.distortion):
        xy = cv2.undistortPoints(np.array([[[xd, yd]]]), np.eye(3), np.asarray(camera.distortion, float), None, None, None,
                                 (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-14))
        xd, yd = float(xy[0, 0, 0]), float(xy[0, 0, 1])
    d = np.array([xd, yd, 1.0]) @ camera.R
    return d / _norm(d)


def _up_at(camera: Camera, X: np.ndarray) -> np.ndarray:
    a, b = camera.project(np.stack([X, X + np.array([0.0, 0.0, 0.5])]))
    d = b - a
    n = float(_norm(d))
    return d / n if n > 1e-9 and np.all(np.isfinite(d)) else np.array([0.0, -1.0])


# -- skeleton graph -----------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class _Graph:
    """The pruned skeleton as a pixel graph (skan's csgraph, :func:`centerline.graph.pixel_graph`,
    with the spur pixels removed)."""

    graph: csr_matrix          # (P, P) edge lengths, pixels of the small image
    coordinates: np.ndarray    # (P, 2) row, col of the small image
    degrees: np.ndarray        # (P,) int
    paths: tuple[np.ndarray, ...]  # kept branches (pixel indices), for overlays
    on_loop: np.ndarray        # (P,) bool: pixel on a cycle of the skeleton (parts touching)


def _skeleton(crop: np.ndarray, factor: float, spur_px: float) -> _Graph | None:
    """Skeleton graph of the (downscaled) crop, with short tip-to-junction branches (spurs) pruned."""
    if factor < 1.0:
        small = cv2.resize(crop.view(np.uint8) * 255, None, fx=factor, fy=factor, interpolation=cv2.INTER_AREA) > 127
    else:
        small = crop
    skel = skeletonize(small)
    if np.count_nonzero(skel) < 3:
        return None
    # skan's pixel graph and branches (centerline.graph: same result, a fifth of the CPU, no numba),
    # as CSR arrays: one csr_matrix, of the pruned graph, at the end.
    data, indices, indptr, coordinates = pixel_graph_arrays(skel)
    deg = np.diff(indptr)
    keep = np.ones(len(deg), bool)
    paths = []
    all_paths = branches_csr(indptr, indices, deg)
    # Spurs: paths from a tip to a junction, short (skan's branch type 1). One pass, on the graph.
    sqrt2 = np.sqrt(2.0)
    rr, cc = coordinates[:, 0], coordinates[:, 1]
    for idx in all_paths:
        a, b = int(deg[idx[0]]), int(deg[idx[-1]])
        if len(all_paths) > 1 and min(a, b) == 1 and max(a, b) >= 3:
            # Its length: consecutive pixels are 8-neighbours, 1 or sqrt 2 apart (G's weights).
            r, c = rr[idx], cc[idx]
            diag = (r[1:] != r[:-1]) & (c[1:] != c[:-1])
            if float(np.where(diag, sqrt2, 1.0).sum()) < spur_px * factor:
                keep[idx[deg[idx] <= 2]] = False
                continue
        paths.append(idx)
    n = len(deg)
    if not keep.all():
        new_index = np.cumsum(keep) - 1
        src = np.repeat(np.arange(len(deg)), deg)
        e = keep[src] & keep[indices]
        n = int(keep.sum())
        indptr = np.concatenate((_ZERO1I, np.cumsum(np.bincount(new_index[src[e]], minlength=n))))
        data, indices = data[e], new_index[indices[e]]
        paths = [new_index[p[keep[p]]] for p in paths]
    G = csr_matrix((data, indices, indptr), shape=(n, n))
    degrees = np.diff(G.indptr)
    return _Graph(G, coordinates[keep], degrees, tuple(paths), _loop_pixels(paths, len(degrees)))


def _loop_pixels(paths: list[np.ndarray], n: int) -> np.ndarray:
    """Pixels of branches on cycles (the branch graph's 2-core): limbs touching each other or
    the torso close loops in a silhouette, and a path through a loop may go either way round."""
    ends = [(int(p[0]), int(p[-1])) for p in paths]
    alive = [a != b or len(p) > 2 for (a, b), p in zip(ends, paths)]
    while True:
        deg: dict[int, int] = {}
        for (a, b), ok in zip(ends, alive):
            if ok:
                deg[a] = deg.get(a, 0) + 1
                deg[b] = deg.get(b, 0) + 1
        peel = [i for i, ((a, b), ok) in enumerate(zip(ends, alive)) if ok and (deg[a] == 1 or deg[b] == 1)]
        if not peel:
            break
        for i in peel:
            alive[i] = False
    out = np.zeros(n, bool)
    for p, ok in zip(paths, alive):
        if ok:
            out[p] = True
    return out


def _fill_small_holes_from(crop: np.ndarray, holes: list[np.ndarray], max_area_px: float) -> np.ndarray:
    """The crop with holes (background enclosed by the silhouette) smaller than ``max_area_px``
    filled: segmentation specks would otherwise close loops in the skeleton. From the holes'
    contours (``cv2.findContours``' inner contours of ``crop``): each hole's pixels are the
    background pixels inside its contour (exactly the 4-connected background component it
    bounds), counted in its bounding box only."""
    out = crop
    for c in holes:
        x, y, w, h = cv2.boundingRect(c)
        roi = np.zeros((h, w), np.uint8)
        cv2.drawContours(roi, [c], -1, 1, -1, offset=(-x, -y))
        hole = roi.view(bool) & ~crop[y:y + h, x:x + w]
        if np.count_nonzero(hole) < max_area_px:
            if out is crop:
                out = crop.copy()
            out[y:y + h, x:x + w] |= hole
    return out


def _open_slivers(crop: np.ndarray, radius_px: float) -> np.ndarray:
    """The crop without the streaks a Euclidean opening of ``radius_px`` cuts off (< 1 px: unchanged).

    Removes streaks whose half-width is at most ``radius_px`` (a cast shadow's edge or
    segmentation noise along a limb) that would grow skeleton tips longer than a spur; limbs,
    several times wider, keep their outline. The disc is Euclidean for any radius, to a tenth of a
    pixel (two 5x5-mask distance transforms; OpenCV's small elliptic kernels are coarse squares):
    the pixels deeper than the radius, grown back by it. Pieces the opening cuts off the subject
    are left for the skeleton's reachability from the torso to ignore.
    """
    if radius_px < 1.0:
        return crop
    u8 = crop.view(np.uint8)
    deep = cv2.distanceTransform(u8, cv2.DIST_L2, 5) > radius_px
    if not deep.any():
        return crop
    grown = cv2.distanceTransform((~deep).view(np.uint8), cv2.DIST_L2, 5) <= radius_px
    return grown & crop


def _trace(pred: list[int], start: int, stop: int) -> np.ndarray:
    """Pixel indices from ``start`` back to ``stop`` along the predecessors ``pred`` (a list:
    plain ints are much cheaper to follow than numpy scalars)."""
    out = [start]
    i = start
    while i != stop and i >= 0:
        i = pred[i]
        out.append(i)
    return np.array(out if out[-1] == stop else out[:-1], dtype=int)


# -- lines on the full-resolution mask -------------------------------------------------------------

def _sample(mask: np.ndarray, pts: np.ndarray) -> np.ndarray:
    h, w = mask.shape
    c = np.rint(pts[..., 0]).astype(int)
    r = np.rint(pts[..., 1]).astype(int)
    ok = (c >= 0) & (c < w) & (r >= 0) & (r < h)
    out = np.zeros(pts.shape[:-1], bool)
    out[ok] = mask[r[ok], c[ok]]
    return out


_STEP = 0.25  # cross-section sampling step across the line, pixels


def _section_runs(m8: np.ndarray, p0: np.ndarray, d: np.ndarray, S: int, ds: float,
                  half_w: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The mask's cross-sections at S stations p0 + i ds d (i = 0..S-1), perpendicular to d.

    Each section is sampled every 1/4 px (nearest pixel) out to ``half_w`` on either side: the
    grid of stations x offsets is an affine image of the mask, so one ``cv2.warpAffine`` per side
    samples it (the same samples as indexing the mask at the rounded points, in C).

    Returns
    -------
    ok : (S,) bool
        The station lies inside and its run is closed on both sides within ``half_w``.
    mid : (S,) float64
        The run's midpoint, pixels along the normal n = (-d_y, d_x) from the station.
    width : (S,) float64
        The run's width, pixels (meaningless where not ``ok``).
    """
    n0, n1 = -float(d[1]), float(d[0])
    k = math.ceil(half_w / _STEP)
    x0, y0 = float(p0[0]), float(p0[1])
    flags = cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP
    # Output (column j, row i) samples p0 + i ds d +- j step n: column 0 is the station.
    right = cv2.warpAffine(m8, np.array([[_STEP * n0, ds * d[0], x0], [_STEP * n1, ds * d[1], y0]]), (k + 1, S),
                           flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0).reshape(S, k + 1)
    left = cv2.warpAffine(m8, np.array([[-_STEP * n0, ds * d[0], x0], [-_STEP * n1, ds * d[1], y0]]), (k + 1, S),
                          flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0).reshape(S, k + 1)
    nl = left.argmin(1)   # first outside sample on each side (0 if none)
    nr = right.argmin(1)
    rows = np.arange(S)
    ok = (right[:, 0] != 0) & (left[rows, nl] == 0) & (right[rows, nr] == 0)
    mid = (nr - nl) * (0.5 * _STEP)
    width = (nl + nr - 1.0) * _STEP
    return ok, mid, width


def _mask8(mask: np.ndarray) -> np.ndarray:
    return mask.view(np.uint8) if mask.dtype == bool and mask.flags.c_contiguous else np.ascontiguousarray(mask, np.uint8)


def _sections(mask: np.ndarray, p0: np.ndarray, d: np.ndarray, s: np.ndarray, half_w: float) -> tuple[np.ndarray, np.ndarray]:
    """Midpoints (S, 2) and widths (S,) of the mask's cross-sections at stations ``s`` (S,),
    evenly spaced, along p0 + s d; NaN where the section's run around the line is not closed
    within ``half_w`` pixels (:func:`_section_runs`)."""
    S = len(s)
    ds = float(s[1] - s[0]) if S > 1 else 1.0
    ok, mid, width = _section_runs(_mask8(mask), p0 + float(s[0]) * d, d, S, ds, half_w)
    n = np.array([-d[1], d[0]])
    mids = p0[None] + s[:, None] * d + mid[:, None] * n
    mids[~ok] = np.nan
    return mids, np.where(ok, width, np.nan)


def fit_segment_line(mask: np.ndarray, a: np.ndarray, b: np.ndarray, radius_px: float,
                     config: CenterlineConfig) -> tuple[np.ndarray, np.ndarray, float, int, str]:
    """Refit the centre line of the part of ``mask`` between image points a, b (distal, proximal).

    Cross-sections perpendicular to a -> b every pixel; sections whose run is not closed, whose
    width departs from the median by ``width_tolerance`` or from the linear taper fitted to the
    central sections by ``taper_tolerance`` are rejected (another part touches there); the line is
    the principal axis of the accepted midpoints; then once more along that line.

    Returns the line's two points (the projections of a and b), a confidence in [0, 1], the
    number of cross-sections used, and a reason ("" if the line is good).
    """
    d = b - a
    L = float(np.hypot(d[0], d[1]))
    if not math.isfinite(L) or L < 2.0:
        return NAN2, NAN2, 0.0, 0, "too short in this view"
    d = d / L
    p0 = a
    half_w = 3.0 * max(radius_px, 1.0) + 3.0
    m8 = _mask8(mask)
    wt, tt, n_min = config.width_tolerance, config.taper_tolerance, config.min_sections
    hidden = "no clean cross-sections (touches another part)"
    for _ in range(2):
        S = int(np.ceil(L + 1e-9))  # stations 0, 1, ..., <= L (np.arange(0, L + 1e-9, 1))
        ok, mid, width = _section_runs(m8, p0, d, S, 1.0, half_w)
        ng = int(np.count_nonzero(ok))
        if ng < n_min:
            return NAN2, NAN2, 0.0, ng, hidden
        med = _median(width[ok])
        good = ok & (np.abs(width - med) <= wt * med + 1.0)
        si = np.flatnonzero(good)
        if si.size < n_min:
            return NAN2, NAN2, 0.0, int(si.size), hidden
        # Limbs taper linearly; where another part touches, the width departs from that line
        # (and the midpoints are pulled towards the other part): keep sections near the line
        # fitted to the central sections (least squares, closed form).
        lo_s, span = int(si[0]), int(si[-1] - si[0])
        # (si is sorted: the sections between 20 % and 80 % of the span are a slice of it.)
        core = si[int(np.searchsorted(si, lo_s + 0.2 * span, "left")):int(np.searchsorted(si, lo_s + 0.8 * span, "right"))]
        if core.size >= 3:
            x, y = core.astype(float), width[core]
            xm, ym = float(_sum(x)) / x.size, float(_sum(y)) / y.size
            dx = x - xm
            slope = float(dx @ (y - ym)) / max(float(dx @ dx), 1e-12)
            pred = ym + slope * (np.arange(S) - xm)
            good &= np.abs(width - pred) <= tt * pred + 1.0
            si = np.flatnonzero(good)
            if si.size < n_min:
                return NAN2, NAN2, 0.0, int(si.size), hidden
        # Principal axis of the midpoints, in the station frame (along d, along n): the
        # midpoint of station i is p0 + i d + mid_i n.
        t, q = si.astype(float), mid[si]
        tm, qm = float(_sum(t)) / t.size, float(_sum(q)) / q.size
        t, q = t - tm, q - qm
        ang = 0.5 * np.arctan2(2.0 * float(t @ q), float(t @ t) - float(q @ q))
        ca, sa = float(np.cos(ang)), float(np.sin(ang))   # cos >= 0: along d
        n = np.array([-d[1], d[0]])
        c = p0 + tm * d + qm * n
        nd = ca * d + sa * n
        # New station frame: along the refitted line, same extent.
        ta, tb = float((a - c) @ nd), float((b - c) @ nd)
        p0 = c + ta * nd
        L = tb - ta
        n_used = int(si.size)
        resid = math.sqrt(float(_sum((ca * q - sa * t) ** 2)) / t.size)   # distances to the new line (np.mean)
        d = nd
        if L < 2.0:
            return NAN2, NAN2, 0.0, n_used, "too short in this view"
    start, end = p0, p0 + L * d
    coverage = n_used / max(L, 1.0)
    if coverage < config.min_coverage:
        return NAN2, NAN2, 0.0, n_used, "mostly hidden (few clean cross-sections)"
    conf = float(min(max(coverage, 0.0), 1.0) * np.exp(-resid / 2.0) * min(1.0, n_used / (3.0 * n_min)))
    return start, end, conf, n_used, ""


def _principal(x: np.ndarray) -> np.ndarray:
    """Unit principal direction (2,) of centred points x (N, 2) (the first right-singular vector,
    from the 2x2 scatter matrix in closed form)."""
    sxx, syy, sxy = float(x[:, 0] @ x[:, 0]), float(x[:, 1] @ x[:, 1]), float(x[:, 0] @ x[:, 1])
    t = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    return np.array([np.cos(t), np.sin(t)])


# -- one limb --------------------------------------------------------------------------------------

def _two_line_split(path: np.ndarray, lo: int, hi: int) -> tuple[int, float]:
    """Index in [lo, hi) splitting ``path`` (N, 2) into two best-fitting lines, and the total residual."""
    N = len(path)
    k0, k1 = max(lo, 2), min(hi, N - 2)
    if k1 <= k0:
        return N // 2, np.inf
    # The running moments (n, sx, sy, sxx, sxy, syy) from either end, as rows (6, N): cumulative
    # sums along contiguous rows, and the candidate split points a slice [k0, k1).
    X, Y = path[:, 0], path[:, 1]
    mom = np.stack([np.ones(N), X, Y, X * X, X * Y, Y * Y])
    fwd = np.cumsum(mom, axis=1)[:, k0:k1]
    bwd = np.cumsum(mom[:, ::-1], axis=1)[:, ::-1][:, k0:k1]

    def resid(m: np.ndarray) -> np.ndarray:
        n, sx, sy, sxx, sxy, syy = m
        cxx = sxx / n - (sx / n) ** 2
        cyy = syy / n - (sy / n) ** 2
        cxy = sxy / n - (sx / n) * (sy / n)
        tr, det = cxx + cyy, cxx * cyy - cxy ** 2
        lam = tr / 2 - np.sqrt(np.maximum(tr * tr / 4 - det, 0))
        return n * np.maximum(lam, 0)
    cost = resid(fwd) + resid(bwd)
    i = int(np.argmin(cost))
    return k0 + i, float(cost[i])


def _outer_upper_arm(cand: LimbCandidate, contour: np.ndarray, cc: np.ndarray, axis: np.ndarray, top: np.ndarray,
                     r_elbow: float, body: Body, scale: float, config: CenterlineConfig) -> LimbCandidate:
    """Recover a hidden upper arm from the silhouette's outer edge (the arm alongside the torso).

    When the upper arm lies against the torso its inner edge is lost in the silhouette but its
    outer edge is still the silhouette's contour, from the elbow up to the shoulder. The centre
    line is that edge moved inwards by the arm's radius (measured on the lower arm at the
    elbow) and turned by the upper arm's taper (``config.upper_arm_taper``).
    """
    lower = cand.segments_px[0]
    if not np.all(np.isfinite(lower)) or np.all(np.isfinite(cand.segments_px[1])) or len(contour) < 20:
        return cand
    e = lower[1]
    dl = (lower[1] - lower[0]) / _norm(lower[1] - lower[0])
    n = np.array([-dl[1], dl[0]])
    off = lambda q: abs(float((q - cc) @ np.array([-axis[1], axis[0]])))  # distance to the torso axis
    if off(e + n * r_elbow) < off(e - n * r_elbow):
        n = -n
    # Only the case this is for: a forearm along the torso (hanging or raised beside it), its
    # outer side clearly away from the torso's axis.
    if abs(float(dl @ axis)) < np.cos(np.radians(45.0)) or off(e + n * r_elbow) - off(e - n * r_elbow) < r_elbow:
        return cand
    i0 = int(np.argmin(np.linalg.norm(contour - (e + n * r_elbow), axis=1)))
    if _norm(contour[i0] - (e + n * r_elbow)) > 2.0 * r_elbow + 2.0:
        return cand
    # Session 6: the inward offset is the arm's outer half width measured at the elbow end of the
    # forearm's line (its outer side is the free contour there), not the forearm's median radius
    # (``r_elbow``, dominated by the thinner wrist half): an arm is thickest at the elbow and the
    # upper arm is at least that thick, so the forearm's median put the upper arm's centre line
    # outwards of its axis by the difference (measured on walk renders' truth masks: +2.5 px median,
    # both ends, the whole bias of those lines; 20-40 mm at the shoulder).
    r_out = float((contour[i0] - e) @ n)
    r_up = min(max(r_out, r_elbow), 1.5 * r_elbow) if config.upper_arm_edge_radius == "elbow" else r_elbow
    span = int(1.3 * float(body.upper_arm.mean()) * scale) + 2
    M = len(contour)
    best = None
    for step in (1, -1):
        idx = (i0 + step * np.arange(span)) % M
        w = contour[idx].astype(float)
        if float(_norm(w[-1] - top)) >= float(_norm(w[0] - top)):
            continue  # this way goes down the forearm, not up to the shoulder
        best = w
    if best is None:
        return cand
    arc = _arc(best)
    s0 = config.trim_radii * r_elbow
    L_up = float(body.upper_arm.mean()) * scale
    for frac in (0.7, 0.55, 0.4):
        sel = (arc >= s0) & (arc <= s0 + frac * L_up)
        pts = best[sel]
        if len(pts) < 2 * config.min_sections:
            continue
        c = pts.mean(0)
        _, sv, vt = np.linalg.svd(pts - c, full_matrices=False)
        d = vt[0] if (pts[-1] - pts[0]) @ vt[0] > 0 else -vt[0]
        rms = float(sv[1] / np.sqrt(len(pts)))
        # Session 6: an arm's straight outer edge fits a line to the pixel grid's own scatter; an rms
        # above ``upper_arm_edge_rms_px`` means the span bends into the shoulder's or the torso's outline
        # (those lines measured 3.5 deg median / 12 deg p90 off the axis on walk truth masks): try the
        # shorter span.
        if rms > config.upper_arm_edge_rms_px:
            continue
        if float(d @ dl) > np.cos(np.radians(10.0)) and not cand.straight:
            pass  # nearly collinear with the forearm: a straight arm, still the upper arm's edge
        ne = np.array([-d[1], d[0]])
        if (e - c) @ ne > 0:  # ne points from the edge into the arm
            pass
        else:
            ne = -ne
        # The centre line: the edge moved inwards by the radius, turned inwards by the taper
        # (the arm is thicker at the shoulder, so its edge diverges from the axis).
        if abs(float(d @ axis)) < np.cos(np.radians(45.0)):
            return cand  # not alongside the torso: the contour is not the arm's edge
        t = config.upper_arm_taper
        dc = d + t * ne
        dc = dc / _norm(dc)
        start = pts[0] + ne * r_up
        end = start + dc * float((pts[-1] - pts[0]) @ d)
        segs = cand.segments_px.copy()
        segs[1] = [start, end]
        conf = cand.segment_confidence.copy()
        conf[1] = 0.5 * float(np.exp(-rms))
        reasons = tuple(r for r in cand.reasons if not r.startswith("upper arm")) + ("upper arm: from the outer edge",)
        return LimbCandidate(cand.kind, segs, conf, cand.tip_px, cand.tip_confidence, cand.bend_px, cand.root_px,
                             cand.straight, cand.path_px, reasons, cand.toe_px)
    return cand


def _limb(kind: str, mask: np.ndarray, path: np.ndarray, radii: np.ndarray, body: Body, scale: float,
          config: CenterlineConfig, *, reaches_root: bool = False, on_loop: np.ndarray | None = None,
          root_at_shoulder: bool = False) -> LimbCandidate:
    """A limb candidate from its skeleton path (N, 2) tip -> root and the local radii (N,) px.

    ``on_loop`` (N,) bool marks path pixels on a skeleton cycle: a segment running along one is
    ambiguous (the path may have gone round the wrong way) and is dropped. ``root_at_shoulder``
    (arms, round 8): the path enters the torso where the shoulder is (:func:`_root_at_shoulder`),
    so a straight path shorter than ``straight_min_fraction`` of the arm is the whole arm
    foreshortened, not a forearm whose upper arm is hidden.
    """
    if on_loop is None:
        on_loop = np.zeros(len(path), bool)
    reasons: list[str] = []
    lengths = body.limb_lengths()[0 if kind == "arm" else 2]  # (distal, proximal), left side
    extra = float(body.hand[0]) if kind == "arm" else 0.0
    N = len(path)
    seg_len = _arc(path)
    ankle = None
    toe = NAN2
    if kind == "leg" and N >= 8:
        # A foot at the tip bends the path at the ankle: cut it there (the foot is not the shank).
        foot_max = config.foot_fraction * lengths[0] * scale
        n_sub = int(np.searchsorted(seg_len, min(0.6 * seg_len[-1], 2.0 * foot_max)))
        if n_sub >= 8:
            ka, _ = _two_line_split(path[:n_sub], 2, n_sub - 2)
            if 3 <= ka and seg_len[ka] <= foot_max:
                d1, d2 = _direction(path[:ka + 1]), _direction(path[ka:n_sub])
                if abs(float(d1 @ d2)) < np.cos(np.radians(config.foot_bend_deg)):
                    ankle = path[ka].copy()
                    toe = path[0].copy()
                    path, radii, on_loop = path[ka:], radii[ka:], on_loop[ka:]
                    N = len(path)
                    seg_len = seg_len[ka:] - seg_len[ka]
    total = float(seg_len[-1])
    chord = path[-1] - path[0]
    cl = float(_norm(chord))
    segs = np.full((2, 2, 2), np.nan)
    conf = np.zeros(2)
    if N < 6 or cl < 4:
        return LimbCandidate(kind, segs, conf, NAN2, 0.0, NAN2, path[-1], False, path, ("path too short",))
    # Bend analysis on the path without its root end, where the skeleton curves into the
    # junction with the torso or the other leg (about two radii).
    r_end = float(_median(radii[-max(3, N // 5):]))
    n_eff = int(np.searchsorted(seg_len, total - 2.0 * min(r_end, 3.0 * float(_median(radii)))))
    n_eff = min(max(n_eff, min(N, 6)), N)
    sub = path[:n_eff]
    chord_e = sub[-1] - sub[0]
    cl_e = max(float(_norm(chord_e)), 1e-9)
    cn = np.array([-chord_e[1], chord_e[0]]) / cl_e
    dev = np.abs((sub - sub[0]) @ cn)
    straight = float(dev.max()) < config.straight_fraction * cl_e + 1.0
    full = (lengths[0] + lengths[1] + extra) * scale
    # A straight path shorter than the whole limb is a limb whose proximal part is hidden (crosses
    # the torso, overlaps the other leg): only its distal segment is known.
    hidden = straight and cl < config.straight_min_fraction * full and not reaches_root
    whole_short = hidden and root_at_shoulder
    if whole_short:
        # Round 8: the straight path runs into the torso at the shoulder, so the proximal part of
        # the line is the upper arm (the arm straight, or its elbow bent along the line of sight);
        # split by the length ratio like a long straight limb. The 2D line is the whole arm's, the
        # split point a guess: lower confidence for the upper segment below.
        hidden = False
    ratio = (lengths[0] + extra) / (lengths[0] + lengths[1] + extra)
    if straight:
        k = int(np.searchsorted(seg_len, ratio * total))
    else:
        lo = int(np.searchsorted(seg_len, 0.15 * seg_len[n_eff - 1]))
        hi = int(np.searchsorted(seg_len, 0.9 * seg_len[n_eff - 1]))
        if kind == "leg" and config.knee_reach_tolerance > 0:
            # The knee lies where both parts can reach: |tip - knee| >= |tip - root| - upper leg
            # and |knee - root| >= |tip - root| - lower leg (image lengths at most the body's,
            # times the scale, within the tolerance). A kink at the foot of a straight leg is
            # otherwise the sharpest "bend" (the shank and thigh then fitted as one line).
            tol = config.knee_reach_tolerance
            lo = max(lo, int(np.searchsorted(seg_len, cl - tol * lengths[1] * scale)))
            hi = min(hi, int(np.searchsorted(seg_len, total - (cl - tol * lengths[0] * scale))))
            if hi - lo < 3:
                lo = int(np.searchsorted(seg_len, 0.15 * seg_len[n_eff - 1]))
                hi = int(np.searchsorted(seg_len, 0.9 * seg_len[n_eff - 1]))
        k, _ = _two_line_split(sub, lo, hi)
        if kind == "leg" and config.knee_reach_tolerance > 0 and 2 <= k < n_eff - 2:
            # Without the foot's kink the leg may be straight after all: the test on the
            # chord's deviation in terms of the two parts' angle (a bend of angle t deviates
            # from the chord by ~ t / 4 of it), then split by the length ratio.
            t = float(np.arccos(np.clip(_direction(sub[: k + 1]) @ _direction(sub[k:]), -1.0, 1.0)))
            if t < 4.0 * config.straight_fraction:
                straight = True
                k = int(np.searchsorted(seg_len, ratio * total))
    k = min(max(int(k), 1), N - 2)
    bend = path[k]
    r_bend = float(radii[k])
    r_tip = float(_median(radii[: max(2, k // 3)]))
    trim_joint = config.trim_radii * r_bend
    # Distal segment: from the tip (its round end skipped) to the bend (trimmed).
    r_root = float(_median(radii[k:])) if N - k > 2 else r_bend
    r_root = min(r_root, 2.0 * r_bend)
    # The root end is not a joint (the path stops where it meets the torso or the other leg):
    # sections there that touch the torso fail the width test anyway, so trim little.
    root_trim = config.trim_radii * r_root
    s_tip = r_tip
    if kind == "leg" and ankle is None and config.knee_reach_tolerance > 0:
        # No foot cut off: the shank starts at the ankle, about a foot's height above the
        # path's end (the ankle estimate below), not a radius: the foot is not the shank.
        s_tip = max(r_tip, config.ankle_fraction * lengths[0] * scale)
    parts = [(s_tip, seg_len[k] - trim_joint), (seg_len[k] + trim_joint, total - root_trim)]
    # A straight-looking limb is still fitted as two lines (split by the length ratio): a limb
    # bent slightly, or bent towards the camera, has its two segments in different planes.
    if hidden:
        # Session 6 (arms): the visible path runs on past the elbow where the upper arm leaves the
        # torso (the arm hangs beside it): the distal line stops a joint trim before the farthest
        # the elbow can be from the tip (the forearm and hand unforeshortened), else its
        # proximal end lay on the upper arm (29 % of forearm lines ended beyond the elbow, p90 1.5
        # forearms, on walk / twisted truth masks) and a bent arm's line took the upper arm's angle.
        s_max = total - root_trim
        if config.hidden_distal_cap and kind == "arm":
            s_max = min(s_max, (lengths[0] + extra) * scale - trim_joint)
        parts = [(r_tip, s_max)]
        reasons.append(f"upper {kind}: hidden (the visible part is straight and short)")
    min_len = config.min_segment_fraction * lengths * scale
    for j, (s0, s1) in enumerate(parts):
        if s1 - s0 < max(3.0, 0.5 * min_len[j]) or (not hidden and (seg_len[k] if j == 0 else total - seg_len[k]) < min_len[j]):
            reasons.append(f"{'lower' if j == 0 else 'upper'} {kind} too foreshortened")
            continue
        i0, i1 = int(np.searchsorted(seg_len, s0)), int(np.searchsorted(seg_len, s1)) + 1
        if on_loop[i0:i1].mean() > config.loop_fraction if i1 > i0 else False:
            reasons.append(f"{'lower' if j == 0 else 'upper'} {kind}: on a loop of the silhouette (touches another part)")
            continue
        a = _at(path, seg_len, s0)
        b = _at(path, seg_len, s1)
        r = float(_median(radii[max(0, int(np.searchsorted(seg_len, s0))): int(np.searchsorted(seg_len, s1)) + 1]))
        start, end, c, _, why = fit_segment_line(mask, a, b, r, config)
        if why:
            reasons.append(f"{'lower' if j == 0 else 'upper'} {kind}: {why}")
            continue
        segs[j] = [start, end]
        conf[j] = c
    one_line = False
    if whole_short:
        conf[1] *= config.short_straight_confidence
    if whole_short and config.short_straight_one_line and not np.all(np.isfinite(segs[1])):
        # The upper part too short for its own (trimmed) fit: one line through the whole straight
        # arm, cut where the length ratio puts the elbow (both segments' planes are the line's).
        a, b = _at(path, seg_len, r_tip), _at(path, seg_len, total - root_trim)
        r = float(_median(radii))
        start, end, c, _, why = fit_segment_line(mask, a, b, r, config) if on_loop.mean() <= config.loop_fraction \
            else (NAN2, NAN2, 0.0, 0, "on a loop of the silhouette (touches another part)")
        L = float(_norm(end - start)) if not why else 0.0
        d = (end - start) / max(L, 1e-9)
        t = float(np.clip((path[k] - start) @ d, 0.0, L)) if not why else 0.0
        if not why and L - t >= 3.0 and t >= 3.0:
            reasons = [w for w in reasons if not w.startswith(f"upper {kind}")]
            one_line = True
            segs[1] = [start + t * d, end]
            conf[1] = c * config.short_straight_confidence
            if not np.all(np.isfinite(segs[0])):
                reasons = [w for w in reasons if not w.startswith(f"lower {kind}")]
                segs[0] = [start, start + t * d]
                conf[0] = c
    # The tip: march from the skeleton's end outwards along the distal line to the silhouette's edge.
    if np.all(np.isfinite(segs[0])):
        d_out = segs[0, 0] - segs[0, 1]
        axis_pt = segs[0, 0]
    else:
        d_out = path[0] - path[min(k, N - 1)]
        axis_pt = path[0]
    d_out = d_out / max(_norm(d_out), 1e-9)
    base = axis_pt + ((path[0] - axis_pt) @ d_out) * d_out
    steps = np.arange(0.0, 4.0 * r_tip + 6.0, 0.5)
    ins = _sample(mask, base[None] + steps[:, None] * d_out)
    n_in = int(np.argmin(ins)) if not ins.all() else len(steps)
    tip_edge = base + steps[max(n_in - 1, 0)] * d_out
    elbow = bend if not straight else _at(path, seg_len, ratio * total)
    if hidden:
        elbow = _at(path, seg_len, min(total, (lengths[0] + extra) * scale))
    if kind == "arm":
        tip = tip_edge + (elbow - tip_edge) * (extra / (extra + lengths[0]))
    elif ankle is not None and not config.ankle_from_sole:
        tip = ankle
    else:
        # The ankle joint lies a fixed share of the lower leg above the sole (anthropometry:
        # config.ankle_fraction), and the sole is where the shank's axis, continued down, leaves
        # the silhouette (tip_edge). With a foot seen bent at the ankle this is the heel's
        # underside below the bend: the bend itself is the corner of the foot's and shank's
        # medial axes, about a foot half-thickness above the sole, i.e. below the joint (round 8).
        tip = tip_edge - d_out * max(r_tip, config.ankle_fraction * lengths[0] * scale)
        if not config.ankle_from_sole and np.all(np.isfinite(segs[0])):
            # (Round 7: the foot seen end-on: where the silhouette widens from the shank into the foot.)
            a0, a1 = segs[0, 1], tip_edge
            L = float(_norm(a1 - a0))
            if L > 6.0:
                d = (a1 - a0) / L
                st = np.arange(0.0, L, 1.0)
                _, width = _sections(mask, a0, d, st, 4.0 * r_tip + 4.0)
                half = st < 0.6 * L
                w0 = float(np.nanmedian(width[half])) if np.isfinite(width[half]).any() else np.nan
                if np.isfinite(w0):
                    wide = (~np.isfinite(width) | (width > config.foot_widening * w0)) & ~half
                    if wide.any():
                        tip = a0 + d * float(st[int(np.argmax(wide))])
    if np.all(np.isfinite(segs[0])) and np.all(np.isfinite(tip)):
        # The wrist / ankle lies on the lower segment's axis: keep only its position along it.
        d = segs[0, 1] - segs[0, 0]
        d = d / _norm(d)
        tip = segs[0, 0] + ((tip - segs[0, 0]) @ d) * d
    tip_conf = float(min(1.0, conf[0] + 0.3)) if np.all(np.isfinite(segs[0])) else 0.3
    if whole_short:
        reasons.append(f"upper {kind}: short straight path, whole (it enters the torso at the shoulder)"
                       + ("; one line with the lower segment" if one_line else ""))
    return LimbCandidate(kind, segs, conf, tip, tip_conf, elbow, path[-1], bool(straight and not hidden), path,
                         tuple(reasons), toe)


def _root_at_shoulder(root: np.ndarray, neck: np.ndarray, axis: np.ndarray, body: Body, scale: float,
                      config: CenterlineConfig) -> bool:
    """Whether an arm's skeleton path enters the torso (at ``root`` (2,) px) where a shoulder is.

    The shoulders lie about the neck's height, half the shoulder width to either side of it
    (``neck`` (2,) px, the narrowest section of the head's skeleton path; ``axis`` (2,) the
    torso's image axis, pointing up). A straight path entering the torso lower down (a hanging
    forearm's elbow, a forearm in front of the trunk) or higher up (raised arms' elbows beside
    the head) is not the whole arm. The tolerance is ``config.shoulder_root_fraction`` of the
    upper arm's image length, below, above and beyond the shoulder half width (the path enters
    the torso core inside the shoulder; the neck's narrowest point lies above the shoulder line).
    Without a neck: False (the upper arm stays hidden).
    """
    f = config.shoulder_root_fraction
    if f <= 0 or not (np.all(np.isfinite(root)) and np.all(np.isfinite(neck))):
        return False
    tol = f * float(body.upper_arm.mean()) * scale
    d = root - neck
    along = float(d @ axis)
    across = abs(float(d @ np.array([-axis[1], axis[0]])))
    return -tol <= along <= tol and across <= 0.5 * float(body.shoulder_width) * scale + tol


def _direction(pts: np.ndarray) -> np.ndarray:
    """Unit principal direction (2,) of points (N, 2), pointing from the first to the last."""
    d = _principal(pts - pts.mean(0))
    return d if (pts[-1] - pts[0]) @ d >= 0 else -d


def _at(path: np.ndarray, seg_len: np.ndarray, s: float) -> np.ndarray:
    """The point (2,) at arc length ``s`` along ``path`` (N, 2) with cumulative lengths
    ``seg_len`` (N,) (strictly increasing): linear interpolation, clamped to the ends."""
    s = min(max(float(s), 0.0), float(seg_len[-1]))
    i = int(np.searchsorted(seg_len, s, side="right"))
    if i >= len(seg_len):
        return path[-1].astype(float)
    s0, s1 = float(seg_len[i - 1]), float(seg_len[i])
    t = (s - s0) / (s1 - s0)
    return path[i - 1] + t * (path[i] - path[i - 1])


# -- the view --------------------------------------------------------------------------------------

def extract_view(mask: np.ndarray, camera: Camera, body: Body, *, config: CenterlineConfig = CenterlineConfig(),
                 hint_m: np.ndarray | None = None) -> ViewFeatures:
    """Unlabelled limb candidates, wrist / ankle points and a navel guess of one silhouette.

    Parameters
    ----------
    mask : (H, W) bool
        The subject's silhouette in ``camera``'s raw image.
    camera : Camera
    body : Body
        The subject's dimensions (length ratios, scale-relative thresholds).
    config : CenterlineConfig
    hint_m : (3,) float64, optional
        The subject's rough world position (e.g. the previous frame's pelvis), metres.

    Returns
    -------
    ViewFeatures
        Candidates ``arms`` / ``legs`` (0-2 each), each with its two segment lines (distal
        first), tip point and confidences; reasons for what this view cannot show.
    """
    mask = np.asarray(mask, bool)
    name = camera.name
    H, W = mask.shape
    rows, cols = np.nonzero(np.any(mask, axis=1))[0], np.nonzero(np.any(mask, axis=0))[0]
    if rows.size == 0:
        return ViewFeatures(name, reasons=("empty silhouette",))
    pad = 3
    xa, ya = max(0, int(cols[0]) - pad), max(0, int(rows[0]) - pad)
    xb, yb = min(W, int(cols[-1]) + 1 + pad), min(H, int(rows[-1]) + 1 + pad)
    # The largest component (the subject), within the foreground's bounding box. Its contours
    # first (cheap): one outer contour means one (8-connected) component, the box is its box,
    # and no inner contour means no holes to fill.
    sub = np.ascontiguousarray(mask[ya:yb, xa:xb])
    cs, hier = cv2.findContours(sub.view(np.uint8), cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    outer = [c for c, hc in zip(cs, hier[0]) if hc[3] < 0]
    if len(outer) == 1:
        crop, outer_contour = sub, outer[0]
        holes = [c for c, hc in zip(cs, hier[0]) if hc[3] >= 0]
        w, h = int(cols[-1] - cols[0]) + 1, int(rows[-1] - rows[0]) + 1
    else:
        n, labels, stats, _ = cv2.connectedComponentsWithStats(sub.view(np.uint8), connectivity=8)
        k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        x0, y0, w, h = (int(v) for v in stats[k, :4])
        crop = labels[max(0, y0 - pad):y0 + h + pad, max(0, x0 - pad):x0 + w + pad] == k
        xa, ya = xa + max(0, x0 - pad), ya + max(0, y0 - pad)
        crop = np.ascontiguousarray(crop)
        cs, hier = cv2.findContours(crop.view(np.uint8), cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
        outer_contour = max((c for c, hc in zip(cs, hier[0]) if hc[3] < 0), key=len)
        holes = [c for c, hc in zip(cs, hier[0]) if hc[3] >= 0]
    offset = np.array([xa, ya], float)
    rows, cols = np.nonzero(crop[::2, ::2])
    pix = np.empty((len(rows), 2), order="F")
    pix[:, 0] = cols * 2 + offset[0]
    pix[:, 1] = rows * 2 + offset[1]
    _, up, scale = subject_frame(pix, camera, body, config, hint_m)
    max_hole = (config.hole_fraction * body.shoulder_width * scale) ** 2
    if holes:
        crop = _fill_small_holes_from(crop, holes, max_hole)
    crop = _open_slivers(crop, config.sliver_fraction * body.shoulder_width * scale)
    fullmask = np.zeros_like(mask)
    fullmask[ya:ya + crop.shape[0], xa:xa + crop.shape[1]] = crop
    if max(w, h) < 20:
        return ViewFeatures(name, up_px=up, scale_px_per_m=scale, reasons=("silhouette too small",))
    factor = min(1.0, config.skeleton_max_px / float(max(crop.shape)))
    spur_px = config.spur_fraction * float(body.lower_arm.mean()) * scale
    sk = _skeleton(crop, factor, spur_px)
    if sk is None:
        return ViewFeatures(name, up_px=up, scale_px_per_m=scale, reasons=("no skeleton",))
    dt = cv2.distanceTransform(crop.view(np.uint8), cv2.DIST_L2, 5)
    # Skeleton coordinates (row, col) of the small image -> (u, v) of the full image.
    rc = sk.coordinates.astype(float)
    uv_crop = (rc[:, ::-1] + 0.5) / factor - 0.5
    uv = uv_crop + offset
    ri = np.clip(np.rint(uv_crop[:, 1]).astype(int), 0, crop.shape[0] - 1)
    ci = np.clip(np.rint(uv_crop[:, 0]).astype(int), 0, crop.shape[1] - 1)
    radius = dt[ri, ci].astype(float)
    torso = int(np.argmax(radius))
    r_torso = float(radius[torso])
    # (The graph is symmetric: directed=True gives the undirected result, without scipy
    # symmetrising it first: 30 us against 110 us.)
    dist, pred = dijkstra(sk.graph, directed=True, indices=torso, return_predecessors=True)
    tips = np.nonzero((sk.degrees == 1) & np.isfinite(dist))[0]
    skeleton_px = tuple(uv[p] for p in sk.paths if len(p) > 1)
    reasons: list[str] = []
    core = radius >= config.torso_core * r_torso

    def height(i: int | np.ndarray) -> np.ndarray:
        return ((uv[i] - uv[torso]) @ up) / scale

    pred_l = pred.tolist()
    paths = {int(t): _trace(pred_l, int(t), torso) for t in tips}
    branches_of: dict[int, np.ndarray] = {}

    def branch(t: int) -> np.ndarray:
        # Each tip's branch once (the head, leg and arm choices ask for it several times).
        b = branches_of.get(t)
        if b is None:
            p = paths[t]
            inside = np.flatnonzero(core[p])
            end = int(inside[0]) if inside.size else len(p) - 1
            b = branches_of[t] = p[: end + 1]
        return b

    attached: dict[int, float] = {}

    # The torso's axis: principal direction of the core skeleton pixels, pointing up. Limbs
    # attached below its middle are legs, above are arms (whatever their tips' heights).
    cpts = uv[core]
    if len(cpts) >= 3:
        cc = cpts.mean(0)
        v0 = _principal(cpts - cc)
        axis = v0 if v0 @ up >= 0 else -v0
        if abs(float(axis @ up)) < 0.5:
            axis = up
    else:
        cc, axis = uv[torso], up
    proj = (cpts - cc) @ axis if len(cpts) else np.zeros(1)
    mid = 0.5 * (float(proj.min()) + float(proj.max()))

    def attach(t: int) -> float:
        a = attached.get(t)
        if a is None:
            a = attached[t] = float((uv[branch(t)[-1]] - cc) @ axis) - mid
        return a

    # Head: an upward, thick, short branch attached above the middle.
    head = None
    best = 0.5
    for t in paths:
        v = uv[t] - uv[torso]
        cos = float(v @ up / max(_norm(v), 1e-9))
        p = paths[t]
        # The head is thicker than a hand or a wrist (about a fifth of the shoulder width in
        # radius, against at most ~0.12 for a wrist or hand), whatever the view.
        thick_m = float(radius[p[: max(2, len(p) // 3)]].max()) / scale
        reach = dist[t] / factor / scale
        if cos > best and thick_m > config.head_radius_fraction * body.shoulder_width \
                and reach < body.chest_height + body.waist_height + 0.45 and attach(t) > 0:
            head, best = t, cos
    rest = [t for t in paths if t != head]
    low = [t for t in rest if attach(t) < 0]
    low.sort(key=lambda t: float(height(t)))
    leg_tips = low[:2]
    # Arms attach above the torso's middle; extra low tips (a toe and a heel, a shadow) are not arms.
    rest = [t for t in rest if t not in low]

    legs: list[LimbCandidate] = []
    pelvis = NAN2
    if len(leg_tips) == 2:
        pa, pb = paths[leg_tips[0]], paths[leg_tips[1]]
        common = np.isin(pa, pb)
        ia = int(np.argmax(common))
        merge = int(pa[ia])
        ib = int(np.nonzero(pb == merge)[0][0])
        # The hip joints sit about a thigh's radius above the crotch, where the legs' skeleton
        # paths meet (the radius at the junction itself is the torso's, much larger).
        # (The thigh: 55-85 % of the way from the leg's tip to the junction.)
        thigh = []
        for p, i in ((pa, ia), (pb, ib)):
            lo = int(0.55 * (i + 1))
            thigh.append(radius[p[lo: max(int(0.85 * (i + 1)), lo + 1)]])
        pelvis = uv[merge] + up * float(_median(np.concatenate(thigh)))
        # The legs part at the torso (not lower down, overlapping): each path is a whole leg.
        separate = float((uv[merge] - cc) @ axis) - float(proj.min()) < config.leg_merge_fraction * float(body.upper_leg.mean()) * scale
        for p, i in ((pa, ia), (pb, ib)):
            p = p[: i + 1]
            legs.append(_limb("leg", fullmask, uv[p], radius[p], body, scale, config, reaches_root=separate,
                              on_loop=sk.on_loop[p]))
    elif len(leg_tips) == 1:
        reasons.append("legs: one leg tip only (legs merged or one behind the other)")
    else:
        reasons.append("legs: no leg tips found")
    # The shoulders' height: the neck's narrowest section, the least radius on the head's path
    # (tip -> torso centre) before the path widens into the trunk (radius beyond 1.2 times the
    # head's at the tip; the torso core may take in the head).
    shoulder_ref = NAN2
    if head is not None:
        p = paths[head]
        rp = radius[p]
        wide = np.flatnonzero(rp > 1.2 * float(rp[:3].max()))
        j = int(wide[0]) if wide.size else max(1, len(p) // 2)
        shoulder_ref = uv[p[int(np.argmin(rp[: max(j, 1)]))]]
    arm_tips = sorted(rest, key=lambda t: -len(branch(t)))
    arm_len = float(body.upper_arm.mean() + body.lower_arm.mean())
    arms: list[LimbCandidate] = []
    arm_paths: list[np.ndarray] = []
    for t in arm_tips:
        p = branch(t)
        seg = uv[p]
        plen = float(_sum(_steps(seg))) if len(p) > 1 else 0.0
        if plen < 0.3 * arm_len * scale:
            continue
        if len(arms) == 2:
            reasons.append("arms: more than two arm-like branches; kept the two longest")
            break
        at_sh = _root_at_shoulder(seg[-1], shoulder_ref, axis, body, scale, config)
        arms.append(_limb("arm", fullmask, seg, radius[p], body, scale, config, on_loop=sk.on_loop[p],
                          root_at_shoulder=at_sh))
        arm_paths.append(p)
    if arms and config.upper_arm_from_edge:
        contour = outer_contour[:, 0, :].astype(float) + offset
        top = cc + axis * float(proj.max())
        for i, (a, p) in enumerate(zip(arms, arm_paths)):
            # The arm's radius near the elbow: its skeleton path's (an arm's path_px is uv[p]).
            r_el = float(_median(radius[p[: max(3, len(p) // 2)]]))
            arms[i] = _outer_upper_arm(a, contour, cc, axis, top, r_el, body, scale, config)
    if len(arms) < 2:
        reasons.append(f"arms: {len(arms)} arm branch(es) seen (others cross the torso or are foreshortened)")
    # Navel guess (rough): between the pelvis and the neck at h2 / (h1 + h2).
    neck = NAN2
    if head is not None:
        p = paths[head]
        inside = np.nonzero(core[p])[0]
        neck = uv[p[int(inside[0])]] if inside.size else uv[torso]
    h1, h2 = body.chest_height, body.waist_height
    if np.all(np.isfinite(neck)) and np.all(np.isfinite(pelvis)):
        navel, nconf = pelvis + (neck - pelvis) * h2 / (h1 + h2), 0.8
    elif np.all(np.isfinite(pelvis)):
        navel, nconf = pelvis + up * h2 * scale, 0.5
    elif np.all(np.isfinite(neck)):
        navel, nconf = neck - up * h1 * scale, 0.5
    else:
        navel, nconf = uv[torso], 0.3
    return ViewFeatures(name, tuple(arms), tuple(legs), navel, nconf, uv[torso], up, scale, skeleton_px, tuple(reasons))


__all__ = ["extract_view", "fit_segment_line", "subject_frame"]
