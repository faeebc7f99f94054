"""A fixed-lag temporal pass over solved joints: gross outliers out, short gaps filled, each flagged.

The paper's closed form (§2.2, §2.3) solves every frame on its own; it has no memory, so one bad
centre line gives a joint far off in that frame alone, and a joint seen in fewer than two views is
undetermined for a few frames. Motion-capture tools (Vicon, anipose, Pose2Sim) clean both with the
neighbouring frames; this module does the same, and says per joint and frame what it did.

The pass, per joint, on joints (F, 15, 3) metres with frame times (F,) seconds:

1. **Outliers** (:func:`outlier_residuals`). For every frame, a robust local polynomial in time
   (quadratic, tricube-weighted in time, Tukey-bisquare reweighted) is fitted to the joint's
   *other* determined frames within ``window_s`` on either side (a window shifted inwards at the
   ends of the sequence, never shrunk) and predicts the frame. The prediction error is compared
   with a threshold taken from the data itself: ``k_scatter`` times the joint's robust scatter
   (median of the same prediction errors over the last ``scatter_s`` seconds), and never below the
   distance a joint moving at ``max_speed_m_s`` covers in the time to its nearest determined
   neighbour, so a fast but smooth move is never removed. A joint above the threshold is set
   undetermined.
2. **Gaps** (:func:`fill_gaps`). A run of at most ``max_gap_s`` seconds of undetermined frames with a
   determined frame on both sides, no farther apart than ``max_speed_m_s`` allows, is interpolated (cubic Hermite, end velocities from the
   neighbouring frames; linear when a side has only one frame); never extrapolated past the last
   determined frame.
3. **Smoothing** (``smooth``, on by default): every kept joint becomes the average of itself and
   the robust fit of its cleaned neighbours (measured: -3 mm mean, -10 to -15 mm p95 end to end).
4. **Flags** ``(F, 15) int8``: :data:`ORIGINAL`, :data:`MISSING`, :data:`REMOVED`, :data:`FILLED`,
   :data:`REPLACED` (removed, then filled).

Every output frame depends only on the input frames within :meth:`TemporalOptions.lag_frames`
after it (and a bounded stretch before it), so :mod:`pipeline.runner` runs the same function on a
sliding buffer, holding that many frames before writing, and gets the offline result exactly.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from .body import Body

logger = logging.getLogger(__name__)

ORIGINAL = 0
"""The solver's value, kept (lightly smoothed with its neighbours when ``TemporalOptions.smooth`` > 0)."""
MISSING = 1
"""Undetermined by the solver and left so (gap too long, or open on one side)."""
REMOVED = 2
"""Determined by the solver, removed as a temporal outlier, left undetermined."""
FILLED = 3
"""Undetermined by the solver, interpolated from its determined neighbours."""
REPLACED = 4
"""Removed as a temporal outlier, then interpolated from its determined neighbours."""
FLAG_NAMES: tuple[str, ...] = ("original", "missing", "removed", "filled", "replaced")
"""Name of each flag value, indexed by the value."""


@dataclass(frozen=True)
class TemporalOptions:
    """Settings of :func:`temporal_pass` (seconds and metres, so they hold at any frame rate).

    Attributes
    ----------
    window_s : float
        Half-width of the outlier fit's window, seconds (0.1 s = 3 frames each side at 30 fps).
    max_gap_s : float
        Longest run of undetermined frames that is filled, seconds (0 = no filling).
    k_scatter : float
        Threshold in units of the joint's robust scatter (the median prediction error).
    max_speed_m_s : float
        A physically plausible joint speed, m/s: the threshold is never below this speed times
        the time to the nearest determined neighbour (a fast smooth move stays); and a gap is
        filled only if its two ends are within this speed times the gap's time of each other
        (farther apart, one end is wrong: interpolating would spread its error over the gap).
    max_accel_m_s2 : float
        A physically plausible acceleration, m/s^2 (40 = 4 g): the threshold is never above
        ``0.5 * max_accel_m_s2 * window_s**2`` (0.2 m by default), the deviation from a straight
        line such an acceleration gives over the window (the speed floor still wins).
    scatter_s : float
        How far back the robust scatter is taken, seconds.
    min_support : int
        Fewest determined neighbours in the window to judge a frame (fewer: kept as is).
    remove_outliers : bool
        Step 1 on / off.
    interpolation : {"linear", "cubic"}
        How gaps are filled: straight between the bracketing frames, or cubic Hermite.
    smooth : float
        Light smoothing of the kept (:data:`ORIGINAL`) joints: ``(x + smooth * fit) / (1 + smooth)``
        with ``fit`` the robust local fit of the joint's cleaned neighbours (0 = off; 1 = the
        average of the joint and its neighbours' prediction).
    """

    window_s: float = 0.1
    max_gap_s: float = 0.2
    k_scatter: float = 5.0
    max_speed_m_s: float = 2.0
    max_accel_m_s2: float = 40.0
    scatter_s: float = 1.0
    min_support: int = 4
    remove_outliers: bool = True
    interpolation: str = "linear"
    smooth: float = 1.0

    def __post_init__(self) -> None:
        for name in ("window_s", "max_gap_s", "k_scatter", "max_speed_m_s", "max_accel_m_s2", "scatter_s", "smooth"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"TemporalOptions.{name} = {value}: give a finite value >= 0")

    def frames(self, dt_s: float) -> tuple[int, int, int]:
        """``(W, G, S)``: window half-width, longest filled gap, scatter span, in frames of ``dt_s`` seconds."""
        dt = float(dt_s)
        w = max(2, int(round(self.window_s / dt)))
        g = max(0, int(math.floor(self.max_gap_s / dt + 1e-6)))
        s = max(2 * w, int(round(self.scatter_s / dt)))
        return w, g, s

    def lag_frames(self, dt_s: float) -> int:
        """Frames after a frame that its output depends on: hold this many before writing it.

        The outlier test of frame u reads frames up to u + 2W (the shifted window and the scatter
        of the frames up to u + W); the fill of frame t reads outlier results up to t + G + 1.
        """
        w, g, _ = self.frames(dt_s)
        return (g + 1 if g > 0 else 0) + 2 * w + (2 if self.interpolation == "cubic" else 0)

    def history_frames(self, dt_s: float) -> int:
        """Frames before a frame that its output depends on (what a sliding buffer keeps)."""
        w, g, s = self.frames(dt_s)
        return s + 2 * w + g + 3


@dataclass(frozen=True, eq=False)
class TemporalResult:
    """What :func:`temporal_pass` returns.

    Attributes
    ----------
    joints_m : (F, 15, 3) float64
        The joints after the pass, metres; NaN = undetermined.
    flags : (F, 15) int8
        :data:`ORIGINAL`, :data:`MISSING`, :data:`REMOVED`, :data:`FILLED` or :data:`REPLACED`.
    residual_m : (F, 15) float64
        The solver's joint's distance from its neighbours' robust fit, metres; NaN where not judged.
    threshold_m : (F, 15) float64
        The outlier threshold it was compared with, metres; NaN where not judged.
    """

    joints_m: np.ndarray
    flags: np.ndarray
    residual_m: np.ndarray
    threshold_m: np.ndarray

    def reason(self, f: int, j: int) -> str:
        """Why joint ``j`` of frame ``f`` was removed (``""`` if it was not)."""
        if self.flags[f, j] != REMOVED:
            return ""
        return f"temporal outlier: {self.residual_m[f, j]:.2f} m from its neighbours' fit (threshold {self.threshold_m[f, j]:.2f} m)"


def _nanmedian(a: np.ndarray, axis: int, keepdims: bool = False) -> np.ndarray:
    """``np.nanmedian`` that gives NaN for an all-NaN slice without a warning.

    The same values as ``np.nanmedian`` (bit for bit: the mean of the two middle values, or the
    middle value, of the sorted non-NaN ones, as numpy's masked median takes them for slices
    shorter than 600), from one sort along the last axis: numpy goes through masked arrays
    there, ~5x slower on the temporal pass's (F, pairs, J, 3) slopes.
    """
    x = np.asarray(a)
    x = np.moveaxis(x if x.dtype.kind == "f" else x.astype(float), axis, -1)  # float32 stays float32, as in numpy
    if x.shape[-1] == 0:
        med = np.full(x.shape[:-1], np.nan)
        return np.expand_dims(med, axis) if keepdims else med
    s = np.sort(x, axis=-1)  # NaN sorted last
    n = np.count_nonzero(~np.isnan(x), axis=-1)[..., None]
    h = n // 2
    lo = np.take_along_axis(s, np.where(n % 2 == 1, h, h - 1).clip(0), axis=-1)
    hi = np.take_along_axis(s, h.clip(0, x.shape[-1] - 1), axis=-1)
    with np.errstate(invalid="ignore"):
        med = np.where(n > 0, (lo + hi) / 2.0, np.nan)[..., 0]
    return np.expand_dims(med, axis) if keepdims else med


def _frame_step(times_s: np.ndarray) -> float:
    d = np.diff(times_s)
    d = d[np.isfinite(d) & (d > 0)]
    return float(np.median(d)) if d.size else 1.0 / 30.0


def _windows(n: int, w: int) -> np.ndarray:
    """(F, 2w) indices of each frame's neighbours: ``t-w..t+w`` without ``t``, shifted inwards at the ends."""
    k = 2 * w
    if n <= k:  # a short sequence: every other frame (padded with the frame itself, masked later)
        idx = np.array([[s for s in range(n) if s != t] + [t] * (k - n + 1) for t in range(n)], dtype=np.intp)
        return idx.reshape(n, k)
    start = np.clip(np.arange(n) - w, 0, n - 1 - k)
    full = start[:, None] + np.arange(k + 1)[None, :]  # (F, 2w+1), contains t
    t = np.arange(n)[:, None]
    keep = full != t
    return full[keep].reshape(n, k)


def outlier_residuals(joints_m: np.ndarray, times_s: np.ndarray, *, window: int, min_support: int = 4,
                      iterations: int = 3, robust_floor_m: float = 0.1,
                      with_prediction: bool = False) -> tuple[np.ndarray, ...]:
    """Each joint's distance from a robust local fit of its neighbouring frames (leave one out).

    Parameters
    ----------
    joints_m : (F, J, 3) float64
        Metres; NaN = undetermined.
    times_s : (F,) float64
        Frame times, seconds, increasing.
    window : int
        Half-width of the window, frames (``2 * window`` neighbours; shifted inwards at the ends).
    min_support : int
        Fewest determined neighbours to fit; fewer gives NaN.
    iterations : int
        Bisquare reweighting rounds after the first weighted least-squares fit.
    robust_floor_m : float
        Smallest bisquare scale, metres (a neighbour this far from the fit gets weight 0).

    Returns
    -------
    residual_m : (F, J) float64
        ``|x_t - fit_t(t)|``, metres; NaN where the joint is undetermined or the fit lacks support.
    nearest_s : (F, J) float64
        Time from the frame to its nearest determined neighbour in the window, seconds (NaN: none).
    spread : (F, J) float64
        ``sqrt(1 + sum_k l_k^2)``, the residual's standard deviation in units of the joint's
        noise, where ``l`` are the fit's weights on the neighbours (>= 1; NaN where not judged).
    prediction_m : (F, J, 3) float64
        Only with ``with_prediction``: the fit at each frame, metres (NaN where it lacks support).
    """
    x = np.asarray(joints_m, dtype=float)
    t = np.asarray(times_s, dtype=float)
    F, J = x.shape[:2]
    if F < 2:
        empty = np.full((F, J), np.nan)
        return (empty, empty, empty, np.full((F, J, 3), np.nan)) if with_prediction else (empty, empty, empty)
    idx = _windows(F, window)  # (F, K)
    K = idx.shape[1]
    tau = t[idx] - t[:, None]  # (F, K) s
    xn = x[idx]  # (F, K, J, 3)
    valid = np.all(np.isfinite(xn), axis=-1) & (idx != np.arange(F)[:, None])[:, :, None]  # (F, K, J)
    xn = np.where(valid[..., None], xn, 0.0)
    # Time scaled by the window's reach: a well-conditioned quadratic in s = tau / reach.
    # (1.5 x the farthest neighbour: the far neighbours keep weight, a fit is not three points.)
    reach = np.max(np.abs(tau), axis=1, keepdims=True) * 1.5  # (F, 1)
    s = tau / np.where(reach > 0, reach, 1.0)
    tricube = (1.0 - np.clip(np.abs(s), 0.0, 1.0) ** 3) ** 3  # (F, K)
    V = np.stack([np.ones_like(s), s, s * s], axis=-1)  # (F, K, 3)
    n = np.sum(valid, axis=1)  # (F, J)
    # Quadratic with 5 or more neighbours (also one-sided at the ends: a shifted window), else a line.
    ridge = np.where(n >= 5, 1e-9, 1e6)  # (F, J)
    # Robust start: bisquare weights from each neighbour's distance to a Theil-Sen line (median of
    # the pairwise slopes, per coordinate), so that one gross neighbour (often the nearest, which
    # the time weights favour) cannot pull the first fit and with it the frames beside it.
    a, b = np.triu_indices(K, 1)
    dtau = tau[:, b] - tau[:, a]  # (F, P)
    pair = valid[:, a] & valid[:, b] & (np.abs(dtau) > 0)[:, :, None]  # (F, P, J)
    xnan = np.where(valid[..., None], xn, np.nan)
    with np.errstate(all="ignore"):
        slopes = (xnan[:, b] - xnan[:, a]) / np.where(dtau != 0, dtau, 1.0)[:, :, None, None]
        slopes = np.where(pair[..., None], slopes, np.nan)
        slope = np.nan_to_num(_nanmedian(slopes, axis=1))  # (F, J, 3) m/s
        icpt = np.nan_to_num(_nanmedian(xnan - slope[:, None] * tau[:, :, None, None], axis=1))
        r0 = np.linalg.norm(xn - (icpt[:, None] + slope[:, None] * tau[:, :, None, None]), axis=-1)
        med0 = _nanmedian(np.where(valid, r0, np.nan), axis=1)
    c0 = np.maximum(6.0 * np.nan_to_num(med0), robust_floor_m)
    robust = (1.0 - np.clip(r0 / c0[:, None, :], 0.0, 1.0) ** 2) ** 2
    coef = np.zeros((F, J, 3, 3))
    w = valid * tricube[:, :, None]
    M = np.zeros((F, J, 3, 3))
    for it in range(iterations + 1):
        w = valid * tricube[:, :, None] * robust  # (F, K, J)
        M = np.einsum("fkj,fka,fkb->fjab", w, V, V)
        M[..., 0, 0] += 1e-12
        M[..., 1, 1] += 1e-9
        M[..., 2, 2] += ridge
        rhs = np.einsum("fkj,fka,fkjc->fjac", w, V, xn)  # (F, J, 3 coef, 3 xyz)
        coef = np.linalg.solve(M, rhs)
        fit = np.einsum("fka,fjac->fkjc", V, coef)  # (F, K, J, 3)
        r = np.linalg.norm(xn - fit, axis=-1)  # (F, K, J)
        if it == iterations:
            break
        rv = np.where(valid, r, np.nan)
        with np.errstate(all="ignore"):
            med = _nanmedian(np.where(valid.any(axis=1, keepdims=True), rv, 0.0), axis=1)  # (F, J)
        # Bisquare scale: 6 median residuals (Cleveland's), but never below robust_floor_m: with a
        # handful of neighbours the median is the fit's own tiny misfit, and would zero honest ones.
        c = np.maximum(6.0 * np.nan_to_num(med), robust_floor_m)
        u = np.clip(r / c[:, None, :], 0.0, 1.0)
        robust = (1.0 - u * u) ** 2
    # The prediction is linear in the neighbours, pred = sum_k l_k x_k with l = w V M^-1 e0: a
    # residual's spread is sigma * sqrt(1 + sum l_k^2) (larger when extrapolating at the ends).
    m0 = np.linalg.solve(M, np.broadcast_to(np.array([1.0, 0.0, 0.0]), M.shape[:-1])[..., None])[..., 0]  # (F, J, 3)
    lk = w * np.einsum("fka,fja->fkj", V, m0)
    spread = np.sqrt(1.0 + np.sum(lk * lk, axis=1))  # (F, J)
    pred = coef[..., 0, :]  # (F, J, 3): the fit at s = 0
    res = np.linalg.norm(x - pred, axis=-1)
    ok = np.all(np.isfinite(x), axis=-1) & (n >= min_support)
    res = np.where(ok, res, np.nan)
    near = np.where(valid, np.abs(tau)[:, :, None], np.inf).min(axis=1)
    near = np.where(np.isfinite(near), near, np.nan)
    if with_prediction:
        return res, near, np.where(ok, spread, np.nan), np.where((n >= min_support)[..., None], pred, np.nan)
    return res, near, np.where(ok, spread, np.nan)


def _trailing_median(values: np.ndarray, back: int, ahead: int) -> np.ndarray:
    """(F, J) median of ``values`` over frames ``f-back .. f+ahead`` (NaN ignored; NaN if none)."""
    F = values.shape[0]
    if F == 0:
        return values.copy()
    offs = np.arange(-back, ahead + 1)
    idx = np.arange(F)[:, None] + offs[None, :]
    inside = (idx >= 0) & (idx < F)
    v = values[np.clip(idx, 0, F - 1)]  # (F, L, J)
    v = np.where(inside[:, :, None], v, np.nan)
    out = np.full(values.shape, np.nan)
    has = np.isfinite(v).any(axis=1)
    if has.any():
        with np.errstate(all="ignore"):
            med = _nanmedian(np.where(has[:, None, :], v, 0.0), axis=1)
        out = np.where(has, med, np.nan)
    return out


def _trailing_count(values: np.ndarray, back: int, ahead: int) -> np.ndarray:
    """(F, J) number of finite ``values`` over frames ``f-back .. f+ahead``."""
    c = np.concatenate([np.zeros((1,) + values.shape[1:]), np.cumsum(np.isfinite(values), axis=0)])
    F = values.shape[0]
    hi = np.minimum(np.arange(F) + ahead + 1, F)
    lo = np.maximum(np.arange(F) - back, 0)
    return c[hi] - c[lo]


def fill_gaps(joints_m: np.ndarray, times_s: np.ndarray, *, max_gap: int,
              cubic: bool = False, max_speed_m_s: float = float("inf")) -> tuple[np.ndarray, np.ndarray]:
    """Interpolate runs of at most ``max_gap`` undetermined frames between determined frames.

    Cubic Hermite between the gap's two bracketing frames, with end velocities from one more
    determined frame on each side (the bracket's finite difference; a side without one takes the
    chord's velocity, which makes that end linear). Never extrapolates: a run open at either end
    of the sequence, or longer than ``max_gap``, stays NaN.

    Parameters
    ----------
    joints_m : (F, J, 3) float64
        Metres; NaN = undetermined.
    times_s : (F,) float64
        Seconds, increasing.
    max_gap : int
        Longest run filled, frames.
    cubic : bool
        Cubic Hermite instead of linear interpolation.
    max_speed_m_s : float
        A gap whose two ends are farther apart than this speed times their time apart stays open.

    Returns
    -------
    filled_m : (F, J, 3) float64
    was_filled : (F, J) bool
    """
    x = np.array(joints_m, dtype=float, copy=True)
    t = np.asarray(times_s, dtype=float)
    F, J = x.shape[:2]
    det = np.all(np.isfinite(x), axis=-1)  # (F, J)
    was = np.zeros((F, J), bool)
    if F < 3 or max_gap < 1:
        return x, was
    ar = np.arange(F)[:, None]
    # Previous / next determined frame of every frame (-1 / F where none).
    prev = np.maximum.accumulate(np.where(det, ar, -1), axis=0)
    nxt = np.minimum.accumulate(np.where(det, ar, F)[::-1], axis=0)[::-1]
    gap = ~det & (prev >= 0) & (nxt < F) & (nxt - prev - 1 <= max_gap)
    if not gap.any():
        return x, was
    if math.isfinite(max_speed_m_s):
        # Ends farther apart than a plausible move over the gap: one of them is wrong, so
        # interpolating between them would only spread the error over the gap.
        pc, qc = np.clip(prev, 0, F - 1), np.clip(nxt, 0, F - 1)
        jj = np.arange(J)[None, :]
        with np.errstate(invalid="ignore"):
            chord = np.linalg.norm(x[qc, jj] - x[pc, jj], axis=-1)
            gap &= chord <= max_speed_m_s * (t[qc] - t[pc])
        if not gap.any():
            return x, was
    f, j = np.nonzero(gap)
    p, q = prev[f, j], nxt[f, j]
    # The determined frame before p and after q (for the end velocities), if adjacent-ish.
    pp = prev[np.maximum(p - 1, 0), j]
    pp = np.where(p - 1 >= 0, pp, -1)
    qq = nxt[np.minimum(q + 1, F - 1), j]
    qq = np.where(q + 1 < F, qq, F)
    tp, tq = t[p], t[q]
    xp, xq = x[p, j], x[q, j]
    h = tq - tp
    chord = (xq - xp) / h[:, None]
    ok_pp = (pp >= 0) & (p - pp <= 2) & cubic
    ok_qq = (qq < F) & (qq - q <= 2) & cubic
    vp = np.where(ok_pp[:, None], (xp - x[np.maximum(pp, 0), j]) / np.where(ok_pp, tp - t[np.maximum(pp, 0)], 1.0)[:, None], chord)
    vq = np.where(ok_qq[:, None], (x[np.minimum(qq, F - 1), j] - xq) / np.where(ok_qq, t[np.minimum(qq, F - 1)] - tq, 1.0)[:, None], chord)
    s = ((t[f] - tp) / h)[:, None]
    h00 = 2 * s**3 - 3 * s**2 + 1
    h10 = s**3 - 2 * s**2 + s
    h01 = -2 * s**3 + 3 * s**2
    h11 = s**3 - s**2
    x[f, j] = h00 * xp + h10 * h[:, None] * vp + h01 * xq + h11 * h[:, None] * vq
    was[f, j] = True
    return x, was


def _judge(x: np.ndarray, t: np.ndarray, options: "TemporalOptions", dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(residual_m (F, J), threshold_m (F, J), prediction_m (F, J, 3)) of :func:`temporal_pass`'s outlier test."""
    w, _, span = options.frames(dt)
    res, near, spread, pred = outlier_residuals(x, t, window=w, min_support=options.min_support,
                                                robust_floor_m=2.0 * options.max_speed_m_s * dt, with_prediction=True)
    # The robust scatter of the standardised residuals (all joints pooled while a joint has few
    # frames of its own: at the start of a sequence they may be mostly its outliers), in metres.
    z = res / spread
    pooled = _trailing_median(_nanmedian(z, axis=1, keepdims=True), span, w)
    own = _trailing_median(z, span, w)
    scatter = np.where(_trailing_count(z, span, w) >= 2 * w + 1, own, pooled)
    # Never above the deviation a joint accelerating at max_accel_m_s2 could have from a straight
    # line over the window (the fit is a quadratic, so this is generous): a noisy session's wide
    # scatter would otherwise let gross failures pass.
    cap = 0.5 * options.max_accel_m_s2 * options.window_s ** 2
    thr = np.minimum(options.k_scatter * scatter * spread, cap)
    thr = np.maximum(thr, options.max_speed_m_s * near)
    return res, np.where(np.isfinite(res), thr, np.nan), pred


@dataclass(frozen=True)
class SwapOptions:
    """Settings of :func:`repair_swaps`.

    Attributes
    ----------
    window_s : float
        How old a joint's last determined value may be to serve as its reference, seconds. 0.3 s:
        turning the trunk by half a turn, which exchanges the shoulders' (hips') places, takes
        longer (600 degrees/s is beyond a human pirouette), so within it a pair's roots cannot
        trade places; hands can cross, so the distal joints alone decide only with the speed
        margin below.
    max_speed_m_s : float
        How fast a joint may move, m/s (2: :attr:`TemporalOptions.max_speed_m_s`): within it,
        unswapped labels keep ``keep - swap`` below ``sum(2 max_speed age - apart)``, so only a
        larger difference is a swap (:func:`repair_swaps`). Two hands passing each other are close
        at the crossing, so neither assignment is far from the references there.
    min_joints : int
        Fewest joints of the pair (of 6) with a current value and both references to decide.
    link_m : float
        Metres: the frame is judged only if the joints outside the pair moved, in median, within
        ``max_speed_m_s`` times their references' ages plus this (a few centimetres of solver
        error): unrelated poses in one call are not a motion.
    pairs : tuple of str
        The pairs judged, of ``("arms", "legs")``. Default the arms only: legs stand and step
        close together (ankles a hand's width apart in a stance, crossing at every step of a
        walk), where the test's margin is of the size of the solver's own error; on the
        development renders (seeds 4040, 8181) legs gave false swaps that then carried on, and
        the arms none.
    """

    window_s: float = 0.3
    max_speed_m_s: float = 2.0
    min_joints: int = 1
    pairs: tuple = ("arms",)
    link_m: float = 0.05

    def __post_init__(self) -> None:
        for name in ("window_s", "max_speed_m_s", "link_m"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"SwapOptions.{name} = {value}: give a finite value >= 0")
        if not set(self.pairs) <= {"arms", "legs"}:
            raise ValueError(f"SwapOptions.pairs = {self.pairs}: give some of ('arms', 'legs')")
        if int(self.min_joints) < 1:
            raise ValueError(f"SwapOptions.min_joints = {self.min_joints}: give an integer >= 1")


# The limb pairs (arms, legs) as (left joints, right joints), solver.names.JOINTS order:
# wrist, elbow, shoulder / ankle, knee, hip.
_PAIRS = ((np.arange(0, 3), np.arange(3, 6)), (np.arange(6, 9), np.arange(9, 12)))
# Per pair: its 6 joints (left then right), each one's partner, and the 9 joints outside it.
_PAIR_JOINTS = tuple((np.concatenate([l, r]), np.concatenate([r, l]), np.setdiff1d(np.arange(15), np.concatenate([l, r])))
                     for l, r in _PAIRS)


def swap_permutation(swapped: np.ndarray) -> np.ndarray:
    """(F, 15) int: per frame, the joint index each output joint is taken from (``swapped`` (F, 2)
    bool: arms, legs exchanged left / right)."""
    sw = np.asarray(swapped, bool).reshape(-1, 2)
    perm = np.tile(np.arange(15), (sw.shape[0], 1))
    for k, (left, right) in enumerate(_PAIRS):
        perm[np.ix_(sw[:, k], left)] = right
        perm[np.ix_(sw[:, k], right)] = left
    return perm


def exchange_reasons(reasons: np.ndarray, perm: np.ndarray) -> np.ndarray:
    """(F, 15) object: ``reasons`` taken along ``perm`` (:func:`swap_permutation`), with "left" and
    "right" exchanged in the moved ones, so that a reason still names its own joint's side (the
    right wrist's "left_wrist seen in 1 view" becomes "right_wrist seen in 1 view")."""
    out = np.take_along_axis(np.asarray(reasons, dtype=object), perm, axis=1)
    moved = perm != np.arange(perm.shape[1])
    for f, j in zip(*np.nonzero(moved)):
        r = out[f, j]
        if r:
            out[f, j] = r.replace("left", "\0").replace("right", "left").replace("\0", "right")
    return out


@dataclass(frozen=True, eq=False)
class SwapState:
    """What :func:`repair_swaps` carries from one piece of a sequence to the next.

    Attributes
    ----------
    ref_m : (15, 3) float64
        Every joint's last determined value (after repair), metres; NaN = none yet.
    ref_t : (15,) float64
        Its time, seconds (-inf = none).
    """

    ref_m: np.ndarray
    ref_t: np.ndarray

    @classmethod
    def empty(cls) -> "SwapState":
        return cls(np.full((15, 3), np.nan), np.full(15, -np.inf))


def repair_swaps(joints_m: np.ndarray, times_s: np.ndarray, state: "SwapState | None" = None, *,
                 options: SwapOptions = SwapOptions()) -> "tuple[np.ndarray, SwapState]":
    """Which frames' arms / legs carry each other's labels, judged against the frames before.

    Centre lines cannot tell a left arm from a right one; the labeller decides per view with
    anatomical cues and continuity, and after an arm was hidden it can attach the labels the
    wrong way round in every view at once: the solved pair is then consistent and plausible, but
    swapped, which no single frame shows. Across frames it does show: each joint of the pair sits
    where its *partner* was a moment before. Frame by frame, in order, each joint's reference is
    its last determined value (after this function's own decisions) at most ``window_s`` before;
    ``keep`` and ``swap`` sum the pair's distances to the references of the same and of the other
    side, over the joints that have a value and both references; the pair is swapped when
    ``keep - swap`` exceeds what the unswapped labels allow, ``sum(2 max_speed age - apart)`` (the
    triangle inequality with each joint within ``max_speed_m_s`` times its reference's age of its
    own reference), plus a quarter of the summed distances between the two sides' references (a
    real swap makes ``keep - swap`` about twice their sum; a solver error of a few centimetres
    cannot pass). Only frames of a sequence are judged: the joints outside the pair must have
    moved, in median, within ``max_speed_m_s`` times their references' ages plus ``link_m`` (with
    none of them determined, the pair's own joints under the closer of the two assignments). A frame without both sides' references (a side unseen for longer
    than the window) is not judged and keeps its labels: carrying the last decision over would
    also carry a wrong one on for ever.

    Parameters
    ----------
    joints_m : (F, 15, 3) float64
        Solved joints, metres, :data:`solver.names.JOINTS` order; NaN = undetermined.
    times_s : (F,) float64
        Their times, seconds, increasing.
    state : SwapState or None
        The state returned for the frames before (a sequence processed in pieces gives exactly
        the result of the whole sequence at once); None at the start.
    options : SwapOptions

    Returns
    -------
    swapped : (F, 2) bool
        Per frame: arms swapped, legs swapped. Apply with :func:`swap_permutation`.
    state : SwapState
        To pass with the next frames.
    """
    x = np.asarray(joints_m, float)
    t = np.asarray(times_s, float)
    st = state if state is not None else SwapState.empty()
    ref, ref_t = st.ref_m.copy(), st.ref_t.copy()
    swapped = np.zeros((x.shape[0], 2), bool)
    win = options.window_s + 1e-9
    for f in range(x.shape[0]):
        xf = x[f]
        fresh = (t[f] - ref_t) <= win
        r = np.where(fresh[:, None], ref, np.nan)
        age = np.where(fresh, t[f] - ref_t, np.nan)
        perm = np.arange(15)
        for k, ((left, right), (both, partner, rest)) in enumerate(zip(_PAIRS, _PAIR_JOINTS)):
            if ("arms", "legs")[k] not in options.pairs:
                continue
            # Only frames of a sequence: the joints outside the pair (label-independent here)
            # must have moved, in median, no more than max_speed allows plus a solver error
            # (link_m); unrelated poses in one call are left alone.
            seen_rest = np.isfinite(xf[rest]).all(-1) & np.isfinite(r[rest]).all(-1)
            cur, same, other = xf[both], r[both], r[partner]
            ok = np.isfinite(cur).all(-1) & np.isfinite(same).all(-1) & np.isfinite(other).all(-1)
            if seen_rest.any():
                moved = np.linalg.norm(xf[rest][seen_rest] - r[rest][seen_rest], axis=-1)
            elif ok.sum() >= options.min_joints:
                # Nothing outside the pair determined (a frame with only the arms solved): the
                # pair's own joints under the closer of the two assignments, which does not
                # depend on the labels, show whether the frame continues the sequence
                # (walk_4cam_40f_s9404 frame 37: arms only, left unjudged, its swap carried on).
                d_keep = np.linalg.norm(cur[ok] - same[ok], axis=-1)
                d_swap = np.linalg.norm(cur[ok] - other[ok], axis=-1)
                moved = d_keep if d_keep.sum() <= d_swap.sum() else d_swap
                seen_rest = None
            else:
                continue
            ages = age[rest][seen_rest] if seen_rest is not None else age[both][ok]
            if np.median(moved - options.max_speed_m_s * ages) > options.link_m:
                continue
            if ok.sum() >= options.min_joints:
                keep = np.linalg.norm(cur[ok] - same[ok], axis=-1).sum()
                swap = np.linalg.norm(cur[ok] - other[ok], axis=-1).sum()
                apart = np.linalg.norm(same[ok] - other[ok], axis=-1)
                # Without a swap, |x - own ref| <= v age and so |x - other ref| >= apart - v age:
                # keep - swap <= sum(2 v age - apart). The pair is swapped only beyond that bound
                # (where the sides are far apart against what they can move, it is negative and
                # the floor rules) plus a quarter of the sides' distance for the solver's own error.
                ambiguous = np.maximum(2.0 * options.max_speed_m_s * age[both][ok] - apart, 0.0).sum()
                swapped[f, k] = keep - swap > ambiguous + 0.25 * apart.sum()
            if swapped[f, k]:
                perm[left], perm[right] = right, left
        xf = xf[perm]
        det = np.isfinite(xf).all(-1)
        ref[det], ref_t[det] = xf[det], t[f]
    return swapped, SwapState(ref, ref_t)


def temporal_pass(joints_m: np.ndarray, times_s: np.ndarray, body: "Body | None" = None, *,
                  options: TemporalOptions = TemporalOptions(),
                  smooth_frames: "tuple[int, int] | None" = None) -> TemporalResult:
    """Remove gross temporal outliers, then fill short gaps; flag what was done (module docstring).

    Parameters
    ----------
    joints_m : (F, 15, 3) float64
        The solver's joints, metres, :data:`solver.names.JOINTS` order; NaN = undetermined.
    times_s : (F,) float64
        Frame times, seconds, strictly increasing (frames may be missing: the times say so).
    body : Body or None
        The subject (reserved for length checks; the thresholds are in metres and m/s).
    options : TemporalOptions
    smooth_frames : (int, int) or None
        Frames ``[a, b)`` whose output is wanted (a sliding buffer writes only those): the smoothing
        fit is then computed on those frames and ``W`` on either side only, which gives them exactly
        the whole buffer's values (each fit reads its own window alone), and the other frames'
        joints are left unsmoothed. None: every frame.

    Returns
    -------
    TemporalResult
    """
    x = np.asarray(joints_m, dtype=float)
    t = np.asarray(times_s, dtype=float)
    if x.ndim != 3 or x.shape[-1] != 3 or t.shape != (x.shape[0],):
        raise ValueError(f"joints_m (F, J, 3) and times_s (F,) expected, got {x.shape} and {t.shape}")
    F, J = x.shape[:2]
    dt = _frame_step(t)
    w, g, span = options.frames(dt)
    det = np.all(np.isfinite(x), axis=-1)
    res = np.full((F, J), np.nan)
    thr = np.full((F, J), np.nan)
    removed = np.zeros((F, J), bool)
    if options.remove_outliers and F >= 3:
        res, thr, _ = _judge(x, t, options, dt)
        with np.errstate(invalid="ignore"):
            removed = np.isfinite(res) & np.isfinite(thr) & (res > thr)
    cleaned = np.where(removed[..., None], np.nan, x)
    out, was = fill_gaps(cleaned, t, max_gap=g, cubic=options.interpolation == "cubic",
                         max_speed_m_s=options.max_speed_m_s)
    if options.smooth > 0 and F >= 3:
        # Light smoothing of the kept joints: the average (weight ``smooth``) of the joint and its
        # neighbours' robust fit, the neighbours being the cleaned ones (no outlier, no fill).
        lo, hi = 0, F
        if smooth_frames is not None:
            # A frame's fit reads the 2W neighbours of its (end-shifted) window only, so W frames of
            # context on either side give the same windows as the whole buffer (while the slice
            # keeps more than 2W frames; else the short-sequence windows would differ).
            a, b = smooth_frames
            lo, hi = max(0, int(a) - w), min(F, int(b) + w)
            if hi - lo <= 2 * w:
                lo, hi = 0, F
        fit = np.full_like(x, np.nan)
        _, _, _, fit[lo:hi] = outlier_residuals(cleaned[lo:hi], t[lo:hi], window=w, min_support=options.min_support,
                                                robust_floor_m=2.0 * options.max_speed_m_s * dt, with_prediction=True)
        if smooth_frames is not None:
            fit[:max(lo, int(smooth_frames[0]))] = np.nan  # the context frames: not wanted, not smoothed
            fit[min(hi, int(smooth_frames[1])):] = np.nan
        keep = det & ~removed & np.all(np.isfinite(fit), axis=-1)
        out = np.where(keep[..., None], (out + options.smooth * fit) / (1.0 + options.smooth), out)
    flags = np.full((F, J), ORIGINAL, np.int8)
    flags[~det] = MISSING
    flags[removed] = REMOVED
    flags[was & ~det] = FILLED
    flags[was & removed] = REPLACED
    for a in (out, flags, res, thr):
        a.setflags(write=False)
    return TemporalResult(out, flags, res, thr)
