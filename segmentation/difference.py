"""Image - plate difference: exposure gain, noise level, brightness / chromaticity distortion, shadows.

The colour distance follows Horprasert, Harwood & Davis (1999, "A statistical approach for
real-time robust background subtraction and shadow detection"): with ``I`` the pixel's colour and
``B`` the plate's (3-vectors), the brightness ratio ``alpha = I.B / B.B`` scales the plate colour
to the pixel's brightness, and ``I - B`` splits into two orthogonal parts:

- the chromatic distortion ``CD = |I - alpha B|`` (colour changed),
- the brightness distortion ``BD = (alpha - 1) |B|`` (same colour, lighter or darker),

with ``|I - B|^2 = CD^2 + BD^2``. Both are in grey levels, so both are compared with the noise
level sigma measured on the frame itself (median absolute deviation over background pixels), not
with a constant. A shadow is a pixel that changed by brightness only, darker by a plausible ratio,
and (on textured background) still shows the plate's texture.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .config import SegmentationConfig

_SUM3 = np.ones((1, 3), np.float32)
_MAD_TO_SIGMA = 1.4826  # sigma of a normal distribution per unit of median absolute deviation


@dataclass(frozen=True)
class Grid:
    """A regular sparse grid of pixels over an (H, W) image: rows ``ys``, columns ``xs``."""

    ys: np.ndarray
    xs: np.ndarray
    step: int

    @classmethod
    def for_shape(cls, shape: tuple[int, int], n_samples: int) -> "Grid":
        h, w = shape
        step = max(1, int(round(np.sqrt(h * w / float(n_samples)))))
        return cls(np.arange(step // 2, h, step), np.arange(step // 2, w, step), step)

    def take(self, image: np.ndarray) -> np.ndarray:
        """The grid's pixels of an (H, W, ...) array, shape (len(ys), len(xs), ...) (a copy)."""
        # The grid is regular: a strided slice, far cheaper than fancy indexing.
        s = self.step
        return np.ascontiguousarray(image[self.ys[0]:self.ys[-1] + 1:s, self.xs[0]:self.xs[-1] + 1:s])


def estimate_gain_noise(image_s: np.ndarray, plate_s: np.ndarray, background: np.ndarray,
                        config: SegmentationConfig) -> tuple[np.ndarray, float]:
    """Per-channel exposure gain and the noise sigma, from sampled background pixels.

    Parameters
    ----------
    image_s, plate_s : (N, 3) float32
        Sampled pixels of the frame and of the plate, grey levels.
    background : (N,) bool
        Samples believed to be background.

    Returns
    -------
    gain : (3,) float64
        Multiply the plate by it to match the frame's exposure (ones when disabled or too few samples).
    sigma : float
        Noise standard deviation per channel of ``image - gain * plate``, grey levels, at least
        ``config.min_noise_sigma``.
    """
    bg = background
    if np.count_nonzero(bg) < 30:
        bg = np.ones(len(image_s), bool)
    # Channel-major copies: the medians then run over contiguous rows. (np.compress: several
    # times faster than boolean indexing, same result.)
    img = np.ascontiguousarray(np.compress(bg, image_s, axis=0).T)
    pl = np.ascontiguousarray(np.compress(bg, plate_s, axis=0).T)
    gain, sigma = _gain_noise(img, pl, config)
    # Once more without the outliers (foreground the caller did not know of): MAD is robust but
    # a fifth of outliers still inflates it by a third.
    inliers = np.all(np.abs(img - pl * gain.astype(np.float32)[:, None]) <= 4.0 * max(sigma, config.min_noise_sigma),
                     axis=0)
    if np.count_nonzero(inliers) >= 30:
        gain, sigma = _gain_noise(np.compress(inliers, img, axis=1), np.compress(inliers, pl, axis=1), config)
    return gain, max(sigma, config.min_noise_sigma)


def image_noise(image: np.ndarray) -> float:
    """Noise standard deviation of one image, grey levels per channel (Immerkaer 1996, robust form).

    The image filtered by the 3 x 3 kernel ``[[1,-2,1],[-2,4,-2],[1,-2,1]]`` (blind to planes and
    most smooth shading) is mostly noise, of standard deviation 6 sigma; its median absolute
    value gives sigma, little affected by the edges of a textured scene. A plate rendered or
    averaged over many frames scores near 0; a single photograph its sensor noise.

    Parameters
    ----------
    image : (H, W, 3) uint8 or float32
    """
    kernel = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
    r = cv2.filter2D(np.asarray(image, np.float32), -1, kernel)[1:-1, 1:-1]
    mad = np.median(np.abs(r.reshape(-1, r.shape[-1] if r.ndim == 3 else 1)), axis=0)
    return float(np.sqrt(np.mean((_MAD_TO_SIGMA * mad / 6.0) ** 2)))


def plate_gradient(plate: np.ndarray) -> np.ndarray:
    """(H, W) float32: local grey-level variation of the plate, grey levels per pixel.

    Sobel gradient magnitude of the grey plate, spread to the 3 x 3 neighbourhood: a codec, a
    lens or a camera that moves by a fraction of a pixel changes a pixel near an edge by about
    this much times the displacement, far more than the sensor noise.
    """
    grey = cv2.cvtColor(np.clip(plate, 0, 255).astype(np.uint8), cv2.COLOR_BGR2GRAY).astype(np.float32)
    gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3)
    return cv2.dilate(cv2.magnitude(gx, gy) / 8.0, np.ones((3, 3), np.uint8))


def estimate_edge_noise(image_s: np.ndarray, plate_s: np.ndarray, gradient_s: np.ndarray, background: np.ndarray,
                        gain: np.ndarray, sigma: float) -> float:
    """Extra noise per unit of plate gradient, ``beta``: ``sigma(x)^2 = sigma0^2 + (beta g(x))^2``.

    Fitted on background samples in four bins of plate gradient ``g`` (quartiles), each bin's
    sigma by median absolute deviation; least squares of ``sigma_b^2 - sigma0^2`` on ``g_b^2``
    (non-negative).

    Parameters
    ----------
    image_s, plate_s : (N, 3) float32
    gradient_s : (N,) float32
        :func:`plate_gradient` at the samples.
    background : (N,) bool
    gain : (3,)
    sigma : float
        sigma0, the noise where the plate is flat.

    Returns
    -------
    float, unitless (grey levels of noise per grey level per pixel of gradient)
    """
    bg = background
    if np.count_nonzero(bg) < 200:
        return 0.0
    g = gradient_s[bg]
    diff = image_s[bg] - plate_s[bg] * gain.astype(np.float32)
    n = len(g)
    ks = [n // 4, n // 2, (3 * n) // 4]
    edges = np.partition(g, ks)[ks]
    which = np.searchsorted(edges, g)
    num = den = 0.0
    for b in range(4):
        sel = which == b
        d = diff[sel]
        if len(d) < 30:
            continue
        gs = g[sel]
        gb = float(np.partition(gs, len(gs) // 2)[len(gs) // 2])
        dt = np.ascontiguousarray(d.T)
        mad = _median_rows(np.abs(dt - _median_rows(dt)[:, None]))
        s2 = float(np.mean((_MAD_TO_SIGMA * mad) ** 2))
        num += (s2 - sigma * sigma) * gb * gb
        den += gb ** 4
    return float(np.sqrt(max(num / den, 0.0))) if den > 0 else 0.0


def _gain_noise(img: np.ndarray, pl: np.ndarray, config: SegmentationConfig) -> tuple[np.ndarray, float]:
    """Gain (3,) and sigma from channel-major (3, N) samples of image and plate."""
    gain = np.ones(3)
    if config.gain_compensation:
        # Ratios are meaningless on dark or clipped pixels.
        usable = (pl.min(axis=0) > 12.0) & (img.max(axis=0) < 250.0)
        if np.count_nonzero(usable) >= 30:
            gain = _median_rows(np.compress(usable, img, axis=1) / np.compress(usable, pl, axis=1)).astype(np.float64)
            gain = np.clip(gain, *config.gain_limits)
    diff = img - pl * gain.astype(np.float32)[:, None]
    mad = _median_rows(np.abs(diff - _median_rows(diff)[:, None]))
    return gain, float(np.sqrt(np.mean((_MAD_TO_SIGMA * mad) ** 2)))


def _median_rows(x: np.ndarray) -> np.ndarray:
    """(R,) median of each row of a (R, N) array (the lower middle value for even N; np.median is slower)."""
    k = (x.shape[1] - 1) // 2
    return np.partition(x, k, axis=1)[:, k]


def distortions(image: np.ndarray, plate: np.ndarray, plate_sq: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Brightness ratio and squared distortions of ``image`` against ``plate``.

    Parameters
    ----------
    image, plate : (h, w, 3) float32
        Grey levels (plate already gain-compensated).
    plate_sq : (h, w) float32, optional
        ``|plate|^2`` if already known.

    Returns
    -------
    alpha : (h, w) float32
        Brightness ratio ``I.B / B.B`` (1 = unchanged, 0.6 = 40 % darker).
    cd2 : (h, w) float32
        Squared chromatic distortion, grey levels^2.
    bd2 : (h, w) float32
        Squared brightness distortion, grey levels^2.
    bb : (h, w) float32
        ``|plate|^2``.
    """
    # OpenCV element-wise operations throughout: on a region of a 640 x 480 frame they are
    # several times faster than numpy's (no temporaries, vectorised), with the same results.
    ib = cv2.transform(cv2.multiply(image, plate), _SUM3)
    ii = cv2.transform(cv2.multiply(image, image), _SUM3)
    bb = cv2.transform(cv2.multiply(plate, plate), _SUM3) if plate_sq is None else plate_sq
    alpha = cv2.divide(ib, cv2.max(bb, 1.0))
    cd2 = cv2.max(cv2.subtract(ii, cv2.multiply(alpha, ib)), 0.0)
    am1 = cv2.subtract(alpha, 1.0)
    bd2 = cv2.multiply(cv2.multiply(am1, am1), bb)
    return alpha, cd2, bd2, bb


def classify(image: np.ndarray, plate: np.ndarray, sigma: float | np.ndarray, config: SegmentationConfig, *,
             texture: bool = True, plate_sigma: float = 0.0, with_rejected: bool = False,
             texture_reduce: bool = True, plate_sq: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray] | tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Foreground and shadow pixels of ``image`` against ``plate``.

    Parameters
    ----------
    image, plate : (h, w, 3) or (N, 3) float32
        Grey levels, plate gain-compensated.
    sigma : float, or (h, w) (or (N,)) float32
        Noise level, grey levels per channel; an array gives it per pixel (see
        :func:`noise_map`).
    texture : bool
        Apply the texture test to shadow candidates (needs 2-D images; off for sparse samples).
    plate_sigma : float
        The plate's own noise (:func:`image_noise`), part of ``sigma``: the texture test must not
        take it for texture.

    texture_reduce : bool
        Run the texture test at half the resolution of ``image`` (False when ``image`` is already
        reduced: the plate's fine texture must stay visible).
    with_rejected : bool
        Also return the shadow candidates the texture test rejected (part of ``foreground``).
    plate_sq : (h, w) float32, optional
        ``|plate|^2`` if already known (see :func:`distortions`; 2-D images only).

    Returns
    -------
    foreground, shadow : bool arrays of shape (h, w) (or (N,))
        ``shadow`` pixels differed from the plate but are explained as cast shadow; they are not
        in ``foreground``.
    rejected : bool array of the same shape, only with ``with_rejected``
    """
    flat = image.ndim == 2
    var = np.square(np.asarray(sigma, np.float32))
    if flat:
        image, plate = image[:, None, :], plate[:, None, :]
        var = var[:, None] if var.ndim else var
    alpha, cd2, bd2, bb = distortions(image, plate, None if flat else plate_sq)
    t2 = np.float32(config.noise_k ** 2) * var
    if flat or np.ndim(t2):
        changed = (cd2 > t2) | (bd2 > t2)
    else:
        # A scalar threshold on a region: cv2 comparisons (0 / 255 bytes viewed as bool).
        t2 = float(t2)
        changed = cv2.bitwise_or(cv2.compare(cd2, t2, cv2.CMP_GT), cv2.compare(bd2, t2, cv2.CMP_GT)) != 0
    if config.shadow:
        lo, hi = config.shadow_ratio
        tol2 = cv2.multiply(cv2.multiply(alpha, alpha), bb, scale=config.shadow_chroma_tol ** 2) if not flat else \
            np.float32(config.shadow_chroma_tol ** 2) * alpha * alpha * bb
        candidates = changed & (alpha >= lo) & (alpha <= hi) & (cd2 <= np.maximum(t2, tol2))
        shadow = candidates
        if texture and not flat and shadow.any():
            shadow = candidates & _keeps_texture(image, plate, alpha, candidates, changed & ~candidates, var,
                                                 plate_sigma, config, reduce=texture_reduce)
        foreground = changed & ~shadow
        rejected = candidates & ~shadow
    else:
        shadow = np.zeros_like(changed)
        foreground = changed
        rejected = shadow
    if flat:
        foreground, shadow, rejected = foreground[:, 0], shadow[:, 0], rejected[:, 0]
    if with_rejected:
        return foreground, shadow, rejected
    return foreground, shadow


def classify_region(image: np.ndarray, plate: np.ndarray, sigma: float, config: SegmentationConfig, *,
                    texture: bool = True, plate_sigma: float = 0.0, plate8: np.ndarray | None = None,
                    plate_sq: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`classify` of a dense region with one noise level, in few OpenCV passes.

    The same decisions as :func:`classify` (up to float rounding; the texture test from 2 x 2
    averages in uint8, :func:`_keeps_texture_half`), with the arithmetic rearranged so that
    every step is one OpenCV call on the region (no numpy temporaries): with ``p = alpha I.B``
    (``= alpha^2 |B|^2``), ``CD^2 = |I|^2 - p`` and the shadow's chromaticity allowance
    ``tol^2 alpha^2 |B|^2 = tol^2 p``; the brightness-ratio range is one ``inRange``.

    Parameters
    ----------
    image : (h, w, 3) uint8
    plate : (h, w, 3) float32
        The gain-compensated plate, grey levels.
    sigma : float
        Noise level, grey levels per channel.
    texture, plate_sigma
        As in :func:`classify`.
    plate8 : (h, w, 3) uint8, optional
        ``plate`` rounded (``cv2.convertScaleAbs``), if already made.
    plate_sq : (h, w) float32, optional
        ``|plate|^2``, if already known.

    Returns
    -------
    foreground, shadow : (h, w) bool
    """
    h, w = image.shape[:2]
    t2 = float(config.noise_k * sigma) ** 2
    f32 = cv2.CV_32F
    ib = cv2.transform(cv2.multiply(image, plate, dtype=f32), _SUM3)
    ii = cv2.transform(cv2.multiply(image, image, dtype=f32), _SUM3)
    bb = cv2.transform(cv2.multiply(plate, plate), _SUM3) if plate_sq is None else plate_sq
    alpha = cv2.divide(ib, cv2.max(bb, 1.0))
    p = cv2.multiply(alpha, ib)
    cd2 = cv2.subtract(ii, p)
    am1 = cv2.subtract(alpha, 1.0)
    bd2 = cv2.multiply(cv2.multiply(am1, am1), bb)
    chroma_small = cv2.compare(cd2, t2, cv2.CMP_LE)                  # 255 where CD^2 <= t^2
    changed = cv2.bitwise_or(cv2.bitwise_not(chroma_small), cv2.compare(bd2, t2, cv2.CMP_GT))
    if not config.shadow:
        return changed.view(bool) & True, np.zeros((h, w), bool)
    lo, hi = config.shadow_ratio
    # Shadow candidate: changed, darker by a plausible ratio, chromaticity unchanged within the
    # noise (CD^2 <= t^2) or within tol of its brightness (CD^2 <= tol^2 p, i.e.
    # |I|^2 <= (1 + tol^2) p).
    tint_ok = cv2.compare(ii, cv2.multiply(p, 1.0 + config.shadow_chroma_tol ** 2), cv2.CMP_LE)
    chroma_ok = cv2.bitwise_or(chroma_small, tint_ok)
    cand = cv2.bitwise_and(cv2.bitwise_and(changed, chroma_ok), cv2.inRange(alpha, lo, hi))
    if config.shadow_chroma_local:
        # Only candidates excused by the noise allowance alone (CD^2 > tol^2 p) can fail the
        # local test; candidates within the tint allowance pixel by pixel stay.
        excused = cv2.subtract(cand, tint_ok)
        if cv2.countNonZero(excused):
            cand = _local_chroma(image, plate, alpha, p, cand, excused, sigma, config)
    cand01 = cv2.threshold(cand, 0, 1, cv2.THRESH_BINARY)[1]
    changed01 = cv2.threshold(changed, 0, 1, cv2.THRESH_BINARY)[1]
    cand_m = cand01.view(bool)
    shadow = cand_m
    if texture and cv2.countNonZero(cand01):
        not_cand = cv2.subtract(changed01, cand01).view(bool)
        var = np.float32(sigma * sigma)
        keeps = _keeps_texture_half(image, cv2.convertScaleAbs(plate) if plate8 is None else plate8, plate, alpha,
                                    cand_m, not_cand, var,
                                    plate_sigma, config)
        if keeps is None:
            keeps = _keeps_texture(image, plate, alpha, cand_m, not_cand, var, plate_sigma, config)
        shadow = cand_m & keeps
        if config.speckle_fg_share < 1.0:
            shadow = _fill_speckles(shadow, cv2.subtract(changed01, shadow.view(np.uint8)), config)
    foreground = changed01.view(bool) & ~shadow
    return foreground, shadow


def _fill_speckles(shadow: np.ndarray, foreground: np.ndarray, config: SegmentationConfig) -> np.ndarray:
    """``shadow`` without the isolated shadow pixels that lie inside the foreground (round 8).

    A cast shadow is extended: its pixels form the bulk (what survives a 3 x 3 opening) of
    large regions. Isolated shadow pixels outside that bulk (single pixels, short chains), the
    texture test does not judge (:func:`_texture_votes` leaves them shadow as noise). Inside a
    dark hand or face of the floor's chromaticity about a fifth of the pixels pass the colour
    test of a shadow one by one; left as shadow they perforate it, the opening then erodes it or
    cuts it off at the wrist, and the piece is dropped as too small. Such a speckle (an
    8-connected component of non-bulk shadow pixels) becomes foreground when at least
    ``config.speckle_fg_share`` of its neighbours are foreground, unless

    - it is linked to an extended shadow region (an anchor as in :func:`_isolated_regions`:
      ``shadow_anchor_windows`` windows of area, or the largest) by a chain of shadow pixels
      with gaps of at most ``2 config.speckle_link_px`` pixels, or (optional) lies within
      ``config.speckle_shadow_windows`` texture windows of one: along a cast shadow's tinted
      penumbra and in the dark contact shadow at the feet, foreground and shadow pixels are
      interleaved the same way (colour and texture do not tell them apart on compressed
      video), but there they run into the extended shadow;
    - or, with ``config.speckle_no_loops`` (off by default), filling it would close a loop of
      the foreground (:func:`_without_new_loops`).

    No texture evidence is used, so a flat floor behaves as a textured one.

    Parameters
    ----------
    shadow : (h, w) bool
        Shadow pixels (candidates the texture test kept).
    foreground : (h, w) uint8
        Changed pixels that are not shadow, 0 / 1.
    config : SegmentationConfig

    Returns
    -------
    (h, w) bool
    """
    k3 = np.ones((3, 3), np.uint8)
    sh8 = shadow.view(np.uint8)
    bulk = cv2.morphologyEx(sh8, cv2.MORPH_OPEN, k3)
    speck = cv2.subtract(sh8, bulk)
    if not cv2.countNonZero(speck) or not cv2.countNonZero(foreground):
        return shadow
    n, lab = cv2.connectedComponents(speck, connectivity=8)
    # The share of foreground among each speckle's neighbours, pooled over its pixels (a
    # neighbour of two of its pixels counts twice): box sums read at the speckle pixels only.
    sp = cv2.findNonZero(speck).reshape(-1, 2)
    idx = sp[:, 1].astype(np.intp) * speck.shape[1] + sp[:, 0]
    lab_s = lab.ravel()[idx]
    n_fg = cv2.boxFilter(foreground, cv2.CV_8U, (3, 3), normalize=False, borderType=cv2.BORDER_CONSTANT).ravel()[idx]
    n_sp = cv2.boxFilter(speck, cv2.CV_8U, (3, 3), normalize=False, borderType=cv2.BORDER_CONSTANT).ravel()[idx]
    around = np.bincount(lab_s, weights=(9.0 - n_sp.astype(np.float64)), minlength=n)
    by_fg = np.bincount(lab_s, weights=n_fg.astype(np.float64), minlength=n)
    ok = by_fg >= config.speckle_fg_share * np.maximum(around, 1.0)
    ok[0] = False
    if not ok.any():
        return shadow
    h, w = shadow.shape
    flip_idx = idx[ok[lab_s]]
    win = max(5, int(round(config.texture_window_frac * np.hypot(h, w))) | 1)
    # Clusters: the shadow grown by speckle_link_px, connected. An anchor cluster holds an
    # extended region (its bulk's area), or is the largest.
    k = 2 * int(config.speckle_link_px) + 1
    grown = cv2.dilate(sh8, np.ones((k, k), np.uint8)) if k > 1 else sh8
    nc, clusters = cv2.connectedComponents(grown, connectivity=8, ltype=cv2.CV_16U)
    pts = cv2.findNonZero(bulk)
    if pts is not None:
        pts = pts.reshape(-1, 2)
        area = np.bincount(clusters[pts[:, 1], pts[:, 0]], minlength=nc).astype(np.float64)
        area[0] = 0.0
        anchor = area >= config.shadow_anchor_windows * float(win * win)
        anchor[int(np.argmax(area))] = True
        if config.speckle_link_px > 0:
            flip_idx = flip_idx[~anchor[clusters.ravel()[flip_idx]]]
        if flip_idx.size and config.speckle_shadow_windows > 0:
            # Distance to the anchors' bulk, in a box around the flips only.
            r = int(np.ceil(config.speckle_shadow_windows * win)) + 1
            fy, fx = np.divmod(flip_idx, w)
            y0, y1 = max(int(fy.min()) - r, 0), min(int(fy.max()) + r + 1, h)
            x0, x1 = max(int(fx.min()) - r, 0), min(int(fx.max()) + r + 1, w)
            near = anchor[clusters[y0:y1, x0:x1]] & (bulk[y0:y1, x0:x1] > 0)
            if near.any():
                dist = cv2.distanceTransform(np.ascontiguousarray(~near).view(np.uint8), cv2.DIST_L2, 3)
                flip_idx = flip_idx[dist[fy - y0, fx - x0] > float(config.speckle_shadow_windows * win)]
    if not flip_idx.size:
        return shadow
    flip = np.zeros((h, w), bool)
    flip.ravel()[flip_idx] = True
    if config.speckle_no_loops:
        flip = _without_new_loops(foreground, flip, lab)
    return shadow & ~flip


def _holes(mask: np.ndarray, min_area: float) -> list[np.ndarray]:
    """Contours of the holes (4-connected background enclosed by ``mask``, uint8 0 / 1) of at
    least ``min_area`` pixels."""
    contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    if hierarchy is None:
        return []
    return [c for c, hh in zip(contours, hierarchy[0]) if hh[3] >= 0 and cv2.contourArea(c) >= min_area]


def _without_new_loops(foreground: np.ndarray, flip: np.ndarray, speckles: np.ndarray) -> np.ndarray:
    """``flip`` without the speckle components that would close a loop of the foreground.

    Filling the seam of mixed pixels across a wrist joins the hand to its sleeve; filling the
    same kind of pixels in the gap between a hand and a thigh joins two parts that are already
    joined through the body, and encloses the background between them (the skeleton then runs
    from the arm into the leg). When the flip adds holes of at least 9 pixels (3 x 3, the
    opening's scale) to the foreground, the speckle components that border a hole of the
    flipped foreground stay shadow (a slight excess: a flip on the rim of a hole that was there
    before stays shadow too).

    Parameters
    ----------
    foreground : (h, w) uint8
        0 / 1, before the flip.
    flip : (h, w) bool
        Speckle pixels to become foreground.
    speckles : (h, w) int32
        Their components' labels (0 = none).
    """
    after = cv2.bitwise_or(foreground, flip.view(np.uint8))
    holes_after = _holes(after, 9.0)
    if len(holes_after) <= len(_holes(np.ascontiguousarray(foreground), 9.0)):
        return flip
    h, w = flip.shape
    rim = np.zeros((h, w), np.uint8)
    cv2.drawContours(rim, holes_after, -1, 1, thickness=cv2.FILLED)
    rim = cv2.dilate(rim, np.ones((3, 3), np.uint8))
    touching = np.flatnonzero(rim.view(bool) & flip)
    if not touching.size:
        return flip
    bad = np.zeros(int(speckles.max()) + 1, bool)
    bad[speckles.ravel()[touching]] = True
    bad[0] = False
    return flip & ~bad[speckles]


def _local_chroma(image: np.ndarray, plate: np.ndarray, alpha: np.ndarray, p: np.ndarray, cand: np.ndarray,
                  excused: np.ndarray, sigma: float, config: SegmentationConfig) -> np.ndarray:
    """Shadow candidates (uint8 0 / 255) whose chromaticity is unchanged in the local mean too.

    Per pixel, a dark garment's colour change ``|I - alpha B|`` is only a few grey levels
    (everything dark is close to everything dark), within the noise allowance; but it is the
    same change on every pixel of the garment, while the noise is not. Averaged over the
    candidate pixels of a small window (2 x 2 averages, 3 x 3 of them: 6 x 6 pixels, weighted by
    the candidates), the chromatic residual ``I - alpha B`` of a shadow is within the averaged
    noise (``noise_k sigma / sqrt(n)``) plus the shadow's own tint allowance
    (``shadow_chroma_tol`` of its brightness); a garment's is not. Only the ``excused``
    candidates (uint8 0 / 255: within the per-pixel noise allowance, not within the tint's) are
    judged; the mean is over all candidates.
    """
    bx, by, bw, bh = cv2.boundingRect(excused)
    h, w = cand.shape
    x0, y0 = max(bx - 2, 0), max(by - 2, 0)
    x1, y1 = min(bx + bw + 2, w), min(by + bh + 2, h)
    # Even sides (OpenCV's exact 2 x 2 averaging path); a region of odd side keeps its last row /
    # column as they were.
    x1 -= (x1 - x0) & 1
    y1 -= (y1 - y0) & 1
    if x1 - x0 < 4 or y1 - y0 < 4:
        return cand
    sl = (slice(y0, y1), slice(x0, x1))
    half = ((x1 - x0) // 2, (y1 - y0) // 2)
    area = cv2.INTER_AREA
    wh = cv2.resize(cand[sl], half, interpolation=area).astype(np.float32) * np.float32(1.0 / 255.0)
    ih = cv2.resize(image[sl], half, interpolation=area).astype(np.float32)
    bh3 = cv2.resize(plate[sl], half, interpolation=area)
    ah = cv2.resize(alpha[sl], half, interpolation=area)
    # The residual of the candidates only: (I - alpha B) weighted by their share of the block.
    resid = cv2.multiply(cv2.subtract(ih, cv2.multiply(bh3, cv2.cvtColor(ah, cv2.COLOR_GRAY2BGR))),
                         cv2.cvtColor(wh, cv2.COLOR_GRAY2BGR))
    box = (3, 3)
    n = cv2.blur(wh, box, borderType=cv2.BORDER_CONSTANT)
    mres = cv2.blur(resid, box, borderType=cv2.BORDER_CONSTANT)
    # |mean residual|^2 = |mres|^2 / n^2 against the allowance: the noise of a mean over
    # n_px = 36 n pixels, and the tint (tol^2 alpha^2 |B|^2 = tol^2 p).
    m2 = cv2.transform(cv2.multiply(mres, mres), _SUM3)
    n_px = cv2.max(cv2.multiply(n, 36.0), 1.0)
    ph = cv2.resize(p[sl], half, interpolation=area)
    allow2 = cv2.add(cv2.divide(float((config.noise_k * sigma) ** 2), n_px),
                     cv2.multiply(ph, float(config.shadow_chroma_tol ** 2)))
    ok = cv2.compare(m2, cv2.multiply(cv2.multiply(n, n), allow2), cv2.CMP_LE)
    out = cand.copy()
    fail = cv2.bitwise_and(excused[sl], cv2.bitwise_not(cv2.resize(ok, (x1 - x0, y1 - y0),
                                                                    interpolation=cv2.INTER_NEAREST)))
    out[sl] = cv2.subtract(cand[sl], fail)
    return out


def _texture_box(candidates: np.ndarray, config: SegmentationConfig, *, even: bool
                 ) -> tuple[np.ndarray, int, tuple[int, int, int, int]] | None:
    """The box the texture test of :func:`_keeps_texture` works in: (bulk (h, w) uint8 0 / 1,
    window px (odd), (y0, y1, x0, x1)); None when no candidate survives the opening.

    Isolated candidates are noise, whatever they are called; only the bulk (an opened copy) is
    tested, so the windows cover a small box (the bulk's, grown by half a window), not the whole
    region. ``even``: sides made even where the region allows, for OpenCV's exact 2 x 2
    averaging path (several times faster than its general area resampling).
    """
    h, w = candidates.shape
    bulk = cv2.morphologyEx(candidates.view(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    bx, by, bw, bh = cv2.boundingRect(bulk)
    if bw == 0:
        return None
    win = max(5, int(round(config.texture_window_frac * np.hypot(h, w))) | 1)
    r = win // 2
    y0, y1 = max(by - r, 0), min(by + bh + r, h)
    x0, x1 = max(bx - r, 0), min(bx + bw + r, w)
    if even:
        if (y1 - y0) & 1:
            y1, y0 = (y1 + 1, y0) if y1 < h else (y1, max(y0 - 1, 0))
        if (x1 - x0) & 1:
            x1, x0 = (x1 + 1, x0) if x1 < w else (x1, max(x0 - 1, 0))
    return bulk, win, (y0, y1, x0, x1)


def _keeps_texture(image: np.ndarray, plate: np.ndarray, alpha: np.ndarray, candidates: np.ndarray,
                   foreground: np.ndarray, var: np.ndarray, plate_sigma: float,
                   config: SegmentationConfig, *, reduce: bool = True, plate_gain: np.ndarray | None = None
                   ) -> np.ndarray:
    """(h, w) bool: True where a shadow candidate still shows the plate's local texture.

    A shadow only scales the background (``I = alpha B``): through it the plate's texture stays
    visible, so over a window the regression slope of the image's grey levels on the plate's is
    ``alpha``; a garment of a shadow's colour shows none of the plate's texture (slope near 0).
    A candidate keeps the shadow label if the slope reaches ``config.shadow_texture_slope *
    alpha``. The test is informative only where the texture stands out of the noise: the
    correlation the texture allows, ``rho = alpha sd_B / sqrt(alpha^2 var_B + sigma_g^2)``
    (``sd_B`` the plate's local standard deviation, ``sigma_g`` the grey image's noise), must
    reach ``config.shadow_texture_min_rho``; elsewhere (a flat wall) the colour test decides alone.
    """
    h, w = candidates.shape
    ok = np.ones((h, w), bool)
    box = _texture_box(candidates, config, even=reduce)
    if box is None:
        return ok
    bulk, win, (y0, y1, x0, x1) = box
    gi = cv2.transform(np.asarray(image[y0:y1, x0:x1], np.float32), _SUM3 / 3.0)
    # (``plate_gain``: ``plate`` is not gain-compensated yet; its grey level is the weighted sum.)
    gw = _SUM3 / 3.0 if plate_gain is None else np.asarray(plate_gain, np.float32).reshape(1, 3) / 3.0
    gb = cv2.transform(np.asarray(plate[y0:y1, x0:x1], np.float32), gw)
    wgt = candidates[y0:y1, x0:x1].astype(np.float32)
    a = alpha[y0:y1, x0:x1]
    v = var[y0:y1, x0:x1] if var.ndim else var
    blk = bulk[y0:y1, x0:x1]
    fgd = np.ascontiguousarray(foreground[y0:y1, x0:x1]).view(np.uint8)
    # Noise variances of the grey plate (its own) and of the grey frame (the rest of ``var``).
    pv = np.float32(plate_sigma * plate_sigma / 3.0)
    v = np.maximum(v - np.float32(plate_sigma * plate_sigma), v / np.float32(4.0))
    # The windows are large and the statistics smooth: work at half resolution (4x less work).
    # Averaging 2 x 2 pixels divides independent noise variance by 4.
    size = (x1 - x0, y1 - y0)
    reduced = reduce and min(size) >= 4 * 5
    if reduced:
        half = ((x1 - x0 + 1) // 2, (y1 - y0 + 1) // 2)
        gi, gb, wgt, a = (cv2.resize(x, half, interpolation=cv2.INTER_AREA) for x in (gi, gb, wgt, a))
        v = (cv2.resize(v, half, interpolation=cv2.INTER_AREA) if np.ndim(v) else v) / np.float32(4.0)
        pv = pv / np.float32(4.0)
        win = max(5, (win // 2) | 1)
        # uint8 0 / 255 masks averaged (OpenCV's fast uint8 path): > 128 = more than half of the
        # 2 x 2 block; thin foreground (an arm, a neck) must survive: > 51 = any quarter counts.
        blk = cv2.threshold(cv2.resize(cv2.threshold(blk, 0, 255, cv2.THRESH_BINARY)[1], half,
                                       interpolation=cv2.INTER_AREA), 128, 1, cv2.THRESH_BINARY)[1]
        fgd = cv2.threshold(cv2.resize(cv2.threshold(fgd, 0, 255, cv2.THRESH_BINARY)[1], half,
                                       interpolation=cv2.INTER_AREA), 51, 1, cv2.THRESH_BINARY)[1]
    return _texture_votes(gi, gb, a, wgt, blk, fgd, pv, v, win, config, ok, (slice(y0, y1), slice(x0, x1)), bulk,
                          reduced=reduced)


def _keeps_texture_half(image: np.ndarray, plate8: np.ndarray, plate: np.ndarray, alpha: np.ndarray,
                        candidates: np.ndarray, foreground: np.ndarray, var: float, plate_sigma: float,
                        config: SegmentationConfig) -> np.ndarray | None:
    """:func:`_keeps_texture` from 2 x 2 averages made in uint8 (OpenCV's fast path).

    The test :func:`_keeps_texture` runs at half resolution; here the frame and the plate are
    averaged as uint8 (the plate's rounding enters its noise variance: 1/12 per channel, twice)
    and no full-resolution float copy is made. None when the candidates' box is too small for
    a reduction (the caller runs :func:`_keeps_texture`).

    Parameters
    ----------
    image, plate8 : (h, w, 3) uint8
        Frame and gain-compensated plate (rounded) of the region.
    plate : (h, w, 3) float32
        The same plate unrounded (for the fallback).
    alpha : (h, w) float32
    candidates, foreground : (h, w) bool
        Shadow candidates; changed pixels that are not candidates.
    var : float
        Noise variance per channel, grey levels^2.
    """
    h, w = candidates.shape
    ok = np.ones((h, w), bool)
    box = _texture_box(candidates, config, even=True)
    if box is None:
        return ok
    bulk, win, (y0, y1, x0, x1) = box
    if (y1 - y0) & 1 or (x1 - x0) & 1 or min(x1 - x0, y1 - y0) < 4 * 5:
        return None
    sl = (slice(y0, y1), slice(x0, x1))
    half = ((x1 - x0) // 2, (y1 - y0) // 2)
    area = cv2.INTER_AREA
    gi = cv2.transform(cv2.resize(image[sl], half, interpolation=area).astype(np.float32), _SUM3 / 3.0)
    gb = cv2.transform(cv2.resize(plate8[sl], half, interpolation=area).astype(np.float32), _SUM3 / 3.0)
    a = cv2.resize(alpha[sl], half, interpolation=area)
    to255 = lambda m: cv2.multiply(np.ascontiguousarray(m[sl]).view(np.uint8), 255)  # noqa: E731
    wgt = cv2.resize(to255(candidates), half, interpolation=area).astype(np.float32) * np.float32(1.0 / 255.0)
    # > 128 = more than half of the 2 x 2 block; thin foreground (an arm, a neck) must survive the
    # reduction: > 51 = any quarter counts.
    blk = cv2.threshold(cv2.resize(to255(bulk.view(bool)), half, interpolation=area), 128, 1, cv2.THRESH_BINARY)[1]
    fgd = cv2.threshold(cv2.resize(to255(foreground), half, interpolation=area), 51, 1, cv2.THRESH_BINARY)[1]
    # Noise variances after the 2 x 2 averaging (a quarter), the plate's including its two
    # roundings to integers (1/12 each per channel, a third of that for the grey mean).
    pv = np.float32(plate_sigma * plate_sigma / 3.0 / 4.0 + 2.0 / 12.0 / 3.0)
    v = np.float32(max(var - plate_sigma * plate_sigma, var / 4.0) / 4.0)
    return _texture_votes(gi, gb, a, wgt, blk, fgd, pv, v, max(5, (win // 2) | 1), config, ok, sl, bulk, reduced=True)


def _texture_votes(gi: np.ndarray, gb: np.ndarray, a: np.ndarray, wgt: np.ndarray, blk: np.ndarray, fgd: np.ndarray,
                   pv: np.float32, v: np.float32 | np.ndarray, win: int, config: SegmentationConfig, ok: np.ndarray,
                   sl: tuple[slice, slice], bulk: np.ndarray, *, reduced: bool) -> np.ndarray:
    """The texture statistics and decisions of :func:`_keeps_texture` on prepared (grey) arrays;
    writes them into ``ok[sl]`` (resized back from half resolution when ``reduced``)."""
    # Statistics over the candidate pixels of each window only (weighted by the share of
    # candidates): near a garment's edge the window must not borrow the texture of the
    # unchanged background next to it.
    box = (win, win)
    n = np.maximum(cv2.blur(wgt, box), 1e-3)
    wi, wb = gi * wgt, gb * wgt
    mi, mb = cv2.blur(wi, box) / n, cv2.blur(wb, box) / n
    # The plate's texture: its local variance less its own noise, and less twice the standard
    # error of that noise's variance over the window's (weighted) pixels: on a flat wall the
    # local variance of a noisy plate scatters around its noise, and without the margin one
    # window in six or seven passes for texture.
    n_eff = n * np.float32(win * win)
    pv_eff = pv * (np.float32(1.0) + np.float32(2.0 * np.sqrt(2.0)) / np.sqrt(np.maximum(n_eff, np.float32(1.0))))
    vb = np.maximum(cv2.blur(wb * gb, box) / n - mb * mb - pv_eff, 0.0)
    cov = cv2.blur(wi * gb, box) / n - mi * mb
    # Grey = mean of 3 channels: its noise is sigma / sqrt(3) for independent channel noise.
    rho = a * np.sqrt(vb) / np.sqrt(a * a * vb + v / np.float32(3.0))
    # The regression slope of image on plate, not their correlation: a shadow's own edges add
    # variance to the image that is uncorrelated with the plate; it lowers a correlation but
    # leaves the slope unbiased.
    slope = cov / np.maximum(vb, 1e-6)
    pixel_says = (rho < config.shadow_texture_min_rho) | (slope >= config.shadow_texture_slope * a)
    if config.shadow_texture_regions:
        # Within a factor 1 / shadow_texture_slope of alpha either way (round 7: a shadow's
        # slope is alpha; a hand's shading along a plank's edge can give any slope).
        within = pixel_says & (slope * np.float32(config.shadow_texture_slope) <= a)
        says = _region_decisions(pixel_says, rho, blk, fgd, config, open_foreground=not reduced, window=win,
                                 within=within)
    else:
        says = pixel_says
    size = (sl[1].stop - sl[1].start, sl[0].stop - sl[0].start)
    if config.speckle_texture:
        # Session 5: candidates outside the bulk take their window's texture verdict where it can
        # be judged (informative plate texture, at least a window side's worth of candidate
        # pixels in the window); elsewhere they stay shadow. A bare shin of the floor's colour
        # is perforated by such pixels, and a shin's speckles show none of the floor's texture;
        # a shadow's do (its penumbra lines, the pixels among a shadow's foreground specks).
        judged = (rho >= config.shadow_texture_min_rho) & (n_eff >= np.float32(win))
        iso_says = pixel_says | ~judged
    if reduced:
        says = cv2.resize(says.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)
        if config.speckle_texture:
            iso_says = cv2.resize(iso_says.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)
    if config.speckle_texture:
        ok[sl] = np.where(bulk[sl] == 0, iso_says, says)
    else:
        # Candidates outside the bulk are isolated noise: whatever they are called, they stay shadow.
        ok[sl] = says | (bulk[sl] == 0)
    return ok


def _region_decisions(pixel_says: np.ndarray, rho: np.ndarray, bulk: np.ndarray, foreground: np.ndarray,
                      config: SegmentationConfig, *, open_foreground: bool = True, window: int = 0,
                      within: np.ndarray | None = None) -> np.ndarray:
    """Shadow (True) or not, per pixel, decided once per connected region of candidates.

    Pooling the evidence of a region's pixels where the texture is informative: single windows
    fail at a shadow's own edges and on thin shadows. A region whose pixels disagree (a shadow
    touching a garment of a shadow's colour) keeps the per-pixel decisions. ``window``: the
    texture window's side (pixels of these arrays), the unit of :func:`_isolated_regions`;
    ``within``: the pixels whose slope is also at most ``alpha / shadow_texture_slope``: an
    isolated region (:func:`_isolated_regions`) that the texture could judge stays shadow only
    if at least 70 % of its informative pixels are ``within``.
    """
    n_lab, labels, stats, _ = cv2.connectedComponentsWithStats(bulk, connectivity=8)
    informative = (rho >= config.shadow_texture_min_rho) & (labels > 0)
    lab = labels[informative]
    count = np.bincount(lab, minlength=n_lab).astype(np.float64)
    votes = np.bincount(lab, weights=pixel_says[informative].astype(np.float64), minlength=n_lab)
    size = np.bincount(labels.ravel(), minlength=n_lab).astype(np.float64)
    share = votes / np.maximum(count, 1.0)
    judged = count >= 0.2 * np.maximum(size, 1.0)
    region = np.full(n_lab, -1, np.int8)        # -1: per pixel, 0: not shadow, 1: shadow
    region[~judged | (share >= 0.7)] = 1
    region[judged & (share <= 0.3)] = 0
    # A cast shadow lies on the background: most of its border is unchanged background (or
    # more shadow). A region bordered mostly by foreground is part of the object (a grey shirt
    # between head, arms and trousers on a flat wall).
    if config.shadow_max_enclosure < 1.0:
        # Padded by one pixel: beyond the image border counts as not foreground.
        lab16 = labels.astype(np.uint16) if n_lab < 65536 else labels.astype(np.float32)
        lab16 = cv2.copyMakeBorder(lab16, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
        grown = cv2.dilate(lab16, np.ones((3, 3), np.uint8)).astype(np.int64)
        ring = (grown > 0) & (lab16 == 0)
        fgo = cv2.morphologyEx(foreground, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)) if open_foreground else foreground
        fgo = cv2.copyMakeBorder(fgo, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
        around = np.bincount(grown[ring], minlength=n_lab).astype(np.float64)
        by_fg = np.bincount(grown[ring], weights=(fgo[ring] > 0).astype(np.float64), minlength=n_lab)
        enclosed = by_fg >= config.shadow_max_enclosure * np.maximum(around, 1.0)
        # Only where the texture could not tell: a textured shadow between the legs is enclosed
        # too, and the texture test has already seen it is a shadow.
        region[enclosed & ~judged & (region > 0)] = 0
    if config.shadow_isolated_windows > 0 and window > 0 and n_lab > 2:
        # Only regions the texture could judge and that fail the two-sided slope test are
        # suspects (cheap); the distances are computed only when there is one.
        suspect = judged & (region != 0)
        if within is not None:
            strict = np.bincount(lab, weights=within[informative].astype(np.float64), minlength=n_lab)
            suspect &= strict < 0.7 * np.maximum(count, 1.0)
        suspect[0] = False
        if suspect.any():
            region[_isolated_regions(labels, stats, window, config, suspect)] = 0
    region[0] = 1
    decision = region[labels]
    return np.where(decision < 0, pixel_says, decision > 0)


def _isolated_regions(labels: np.ndarray, stats: np.ndarray, window: int, config: SegmentationConfig,
                      suspects: np.ndarray) -> np.ndarray:
    """(n_labels,) bool: the ``suspects`` that are small regions of candidates far from every large one.

    Round 7.

    A cast shadow is one extended region on the background, attached to the person where they
    touch the surface; the silhouette cuts it into pieces, but every piece lies next to the
    rest. A small region of candidates far from the extended ones is something else: a hand or
    a face of the floor's chromaticity, darker than it, whose shading happens to follow an edge
    of the plate (a plank's edge across a hand); on a few dozen pixels the texture statistics
    cannot tell such shading from the plate's texture. Anchors are the regions of at least
    ``config.shadow_anchor_windows`` texture windows of area, and always the largest region
    (when the shadow is all small, under an overhead lamp, its biggest piece holds the rest);
    a region that is not an anchor and is not linked to one by a chain of regions with gaps
    below ``config.shadow_isolated_windows`` windows is isolated. Label 0 (no region) never is.

    Parameters
    ----------
    labels : (h, w) int32
        Connected regions of candidates (0 = none).
    stats : (n_labels, 5) int32
        Their boxes and areas (``cv2.connectedComponentsWithStats``), pixels.
    window : int
        Texture window side, pixels of ``labels``.
    suspects : (n_labels,) bool
        The regions to judge (the others are returned False).
    """
    win2 = float(window * window)
    area = stats[:, cv2.CC_STAT_AREA].astype(np.float64)
    anchor = area >= config.shadow_anchor_windows * win2
    anchor[0] = False
    anchor[1 + int(np.argmax(area[1:]))] = True
    todo = np.flatnonzero(suspects & ~anchor)
    isolated = np.zeros(len(area), bool)
    if todo.size == 0:
        return isolated
    # Regions closer than the reach to each other form one cluster (a chain of pieces along a
    # foot is one shadow): the candidates grown by half the reach (distance transform of the
    # rest), then connected.
    reach = float(config.shadow_isolated_windows * window)
    grown = cv2.compare(cv2.distanceTransform(cv2.compare(labels, 0, cv2.CMP_EQ), cv2.DIST_L2, 3), 0.5 * reach,
                        cv2.CMP_LE)
    _, clusters = cv2.connectedComponents(grown, connectivity=8)
    held = np.zeros(int(clusters.max()) + 1, bool)
    held[clusters[anchor[labels]]] = True
    for j in todo:
        # One pixel of the region: its first one in the top row of its box.
        x, y, w = int(stats[j, cv2.CC_STAT_LEFT]), int(stats[j, cv2.CC_STAT_TOP]), int(stats[j, cv2.CC_STAT_WIDTH])
        x += int(np.argmax(labels[y, x:x + w] == j))
        isolated[j] = not held[clusters[y, x]]
    return isolated


__all__ = ["Grid", "estimate_gain_noise", "estimate_edge_noise", "plate_gradient", "distortions", "classify",
           "classify_region"]
