"""Clean-up of a raw foreground mask: morphology, the person's components, holes.

Kernel sizes are fractions of the person's height in pixels, so the same settings hold for a
subject filling the frame and for one far away.
"""
from __future__ import annotations

import cv2
import numpy as np

from .config import SegmentationConfig


def _disk(diameter: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (diameter, diameter))


def kernel_sizes(person_height_px: float, config: SegmentationConfig) -> tuple[int, int]:
    """Opening and closing kernel diameters (odd, pixels, 1 = none) for a person this tall."""
    # Odd diameters: an even kernel's anchor is off-centre and would shift the silhouette.
    # At least 3: noise specks are a pixel-level matter whatever the person's size.
    k_open = max(3, int(round(config.open_frac * person_height_px)) | 1) if config.open_frac > 0 else 1
    k_close = max(1, int(round(config.close_frac * person_height_px)) | 1)
    return k_open, k_close


def clean(raw: np.ndarray, person_height_px: float, config: SegmentationConfig, *,
          previous: np.ndarray | None = None, shadow: np.ndarray | None = None) -> tuple[np.ndarray, int, int]:
    """The person's silhouette from a raw foreground mask.

    Opening removes noise specks, closing (off by default: ``config.close_frac`` = 0) bridges
    cracks (both sized from the person's height);
    then the person's component is kept (the one overlapping the ``previous`` silhouette most
    among the big ones, else the largest) with the big components near it (a hand or a forearm
    separated by a thin gap), and holes smaller than ``config.hole_max_frac`` of the
    silhouette are filled (larger ones are real: an arm akimbo encloses background).

    Parameters
    ----------
    raw : (h, w) bool or uint8
        Raw foreground (nonzero = foreground).
    person_height_px : float
        Rough height of the person in pixels, for the kernel sizes.
    previous : (h, w) bool, optional
        The previous frame's silhouette over the same pixels: keeps the choice on the person when
        something else as big changes in the scene.
    shadow : (h, w) bool, optional
        Pixels classified as shadow: closing does not add them (it bridges cracks where the
        person matches the background, not the shadow between two legs).

    Returns
    -------
    mask : (h, w) bool
    n_components : int
        Components kept (0 when empty).
    discarded_px : int
        Approximate area of the big components (at least ``component_min_frac`` of the kept
        one) that were left out: changes elsewhere in the scene.
    """
    m = raw.view(np.uint8) if raw.dtype == bool and raw.flags.c_contiguous else (np.asarray(raw) != 0).view(np.uint8)
    k_open, k_close = kernel_sizes(person_height_px, config)
    if shadow is not None and config.shadow_crack_px >= 2:
        m = _shadow_cracks_closed(m, shadow, config.shadow_crack_px)
    if k_open >= 2:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _disk(k_open))
    if k_close >= 2:
        # Pad so that closing does not glue the silhouette to the region's edge.
        p = k_close
        closed = cv2.morphologyEx(cv2.copyMakeBorder(m, p, p, p, p, cv2.BORDER_CONSTANT, value=0),
                                  cv2.MORPH_CLOSE, _disk(k_close))[p:-p, p:-p]
        if shadow is None:
            m = np.ascontiguousarray(closed)
        else:
            # Closing adds no shadow pixel (uint8 0 / 1 masks: saturating subtraction).
            sh = shadow.view(np.uint8) if shadow.dtype == bool else (np.asarray(shadow) != 0).view(np.uint8)
            m = cv2.bitwise_or(m, cv2.subtract(closed, sh))
    if m is raw or (raw.dtype == bool and np.shares_memory(m, raw)):
        m = m.copy()
    # Contours rather than connected-component labelling: several times faster on a silhouette.
    contours, hierarchy = cv2.findContours(m, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return np.zeros(raw.shape, bool), 0, 0
    parent = hierarchy[0, :, 3]
    outer = np.flatnonzero(parent < 0)
    areas = np.array([max(cv2.contourArea(contours[i]), 1.0) for i in outer])
    boxes = np.array([cv2.boundingRect(contours[i]) for i in outer])
    main = int(np.argmax(areas))
    if previous is not None and previous.any():
        main = _tracked(contours, outer, areas, boxes, main, previous)
    x, y, w, h = boxes[main]
    dx = np.maximum.reduce([x - (boxes[:, 0] + boxes[:, 2]), boxes[:, 0] - (x + w), np.zeros(len(outer), int)])
    dy = np.maximum.reduce([y - (boxes[:, 1] + boxes[:, 3]), boxes[:, 1] - (y + h), np.zeros(len(outer), int)])
    big = areas >= config.component_min_frac * areas[main]
    keep = big & (np.maximum(dx, dy) <= config.component_gap_frac * h)
    keep[main] = True
    if shadow is not None and config.component_max_shadow_border < 1.0:
        # A separate piece whose surroundings are mostly shadow is a piece of that shadow the
        # colour / texture tests got wrong (wood grain, a penumbra), not a hand: a hand separated
        # by a thin gap is surrounded by background and by the rest of the person.
        ring_shadow = shadow
        if config.component_shadow_bulk and np.count_nonzero(keep) > 1:
            # Round 7: the shadow's bulk only (opened by 3 x 3): the mixed pixels along the edges of
            # a bare leg or arm of the floor's colour are lines of "shadow" one or two pixels wide
            # all around it, and the piece of leg below the shorts went as a piece of shadow.
            sh8 = shadow.view(np.uint8) if shadow.dtype == bool else (np.asarray(shadow) != 0).view(np.uint8)
            ring_shadow = cv2.morphologyEx(np.ascontiguousarray(sh8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        for j in np.flatnonzero(keep):
            if j != main and \
                    _shadow_border(contours[outer[j]], boxes[j], ring_shadow) >= config.component_max_shadow_border:
                keep[j] = False
    discarded = int(areas[big & ~keep].sum())
    kept = [contours[i] for i in outer[keep]]
    filled = np.zeros_like(m)
    cv2.drawContours(filled, kept, -1, 1, thickness=cv2.FILLED)
    mask = (m & filled).astype(bool)
    # Holes: second-level contours of the kept components; fill the small ones.
    kept_ids = set(outer[keep].tolist())
    limit = config.hole_max_frac * float(areas[keep].sum())
    small = [c for c, p in zip(contours, parent) if p in kept_ids and cv2.contourArea(c) <= limit]
    if small and config.hole_changed_share > 0:
        # A hole that shows the plate is a real gap (between an arm and the torso, under a
        # raised arm): keep it. A hole of pixels that differ from the plate (taken for shadow,
        # or removed by the opening) is the person; so is a speck the size of the opening.
        changed = raw.astype(bool) if shadow is None else (raw.astype(bool) | shadow.astype(bool))
        speck = float(k_open * k_close)
        small = [c for c in small if cv2.contourArea(c) <= speck or _share(c, changed) >= config.hole_changed_share]
    if small:
        holes = np.zeros_like(m)
        cv2.drawContours(holes, small, -1, 1, thickness=cv2.FILLED)
        mask |= holes.astype(bool)
    return mask, int(np.count_nonzero(keep)), discarded


def _shadow_cracks_closed(m: np.ndarray, shadow: np.ndarray, k: int) -> np.ndarray:
    """``m`` (uint8 0 / 1) with the isolated shadow pixels a k x k closing of ``m`` adds (uint8 0 / 1).

    Session 5. A bare limb of the floor's chromaticity, darker than it, is perforated by pixels
    that pass the shadow's colour test one by one: pin holes and cracks a pixel or two wide. The
    opening that follows widens every one of them by its kernel, and a perforated shin falls
    apart into pieces that the component rules then drop, with the foot below it. Only shadow
    pixels outside the shadow's 3 x 3-opened bulk join (a gap that shows the plate stays open;
    the bulk of a cast shadow is no crack), and none within ``k`` pixels of that bulk: where a
    foot stands in its shadow, the shadow's mixed edge pixels and the foreground specks in it
    would close over the floor.
    """
    p = k
    closed = cv2.morphologyEx(cv2.copyMakeBorder(m, p, p, p, p, cv2.BORDER_CONSTANT, value=0),
                              cv2.MORPH_CLOSE, np.ones((k, k), np.uint8))[p:-p, p:-p]
    sh = np.ascontiguousarray(shadow.view(np.uint8) if shadow.dtype == bool else (np.asarray(shadow) != 0).view(np.uint8))
    bulk = cv2.morphologyEx(sh, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    near = cv2.dilate(bulk, np.ones((2 * k + 1, 2 * k + 1), np.uint8))
    return cv2.bitwise_or(m, cv2.bitwise_and(closed, cv2.subtract(cv2.subtract(sh, bulk), near)))


def _share(contour: np.ndarray, where: np.ndarray) -> float:
    """Share of the pixels inside ``contour`` (a hole's outline) where ``where`` is True."""
    x, y, w, h = cv2.boundingRect(contour)
    inside = np.zeros((h, w), np.uint8)
    cv2.drawContours(inside, [contour], -1, 1, thickness=cv2.FILLED, offset=(-x, -y))
    n = int(np.count_nonzero(inside))
    return float(np.count_nonzero(inside.astype(bool) & where[y:y + h, x:x + w])) / n if n else 1.0


def _shadow_border(contour: np.ndarray, box: np.ndarray, shadow: np.ndarray) -> float:
    """Share of the 2-pixel ring around one component (a contour) that is shadow."""
    x, y, w, h = (int(v) for v in box)
    H, W = shadow.shape
    p = 2
    x0, y0, x1, y1 = max(x - p, 0), max(y - p, 0), min(x + w + p, W), min(y + h + p, H)
    inside = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.drawContours(inside, [contour], -1, 1, thickness=cv2.FILLED, offset=(-x0, -y0))
    ring = cv2.subtract(cv2.dilate(inside, np.ones((2 * p + 1, 2 * p + 1), np.uint8)), inside)
    n = int(np.count_nonzero(ring))
    if n == 0:
        return 0.0
    return float(np.count_nonzero(ring & (shadow[y0:y1, x0:x1] != 0))) / n


def _tracked(contours: list, outer: np.ndarray, areas: np.ndarray, boxes: np.ndarray, largest: int,
             previous: np.ndarray) -> int:
    """Index (into ``outer``) of the big component that overlaps ``previous`` most; ``largest`` if none does."""
    best, best_overlap = largest, 0
    for j in np.flatnonzero(areas >= 0.25 * areas[largest]):
        x, y, w, h = boxes[j]
        prev = previous[y:y + h, x:x + w]
        if not prev.any():
            continue
        region = np.zeros((h, w), np.uint8)
        cv2.drawContours(region, [contours[outer[j]]], -1, 1, thickness=cv2.FILLED, offset=(-int(x), -int(y)))
        overlap = int(np.count_nonzero(prev & region.astype(bool)))
        if overlap > best_overlap:
            best, best_overlap = int(j), overlap
    return best


def _person_share(d: np.ndarray, plate: np.ndarray, person: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """How far each pixel went from the plate towards a person colour: (share (N,), contrast^2 (N,)).

    ``d = I - B`` (N, 3) and the plate ``B`` and person colour ``F`` (N, 3): ``share`` is the
    projection of ``d`` on ``F - B`` in units of it (0 = plate, 1 = the person colour; a mix of
    the two lies between), ``contrast^2 = |F - B|^2`` (grey levels^2: the share means something
    only where it stands out of the noise).
    """
    fb = person - plate
    c2 = np.einsum("ij,ij->i", fb, fb)
    return np.einsum("ij,ij->i", d, fb) / np.maximum(c2, 1e-6), c2


def refine_boundary(mask: np.ndarray, image: np.ndarray, plate: np.ndarray, sigma: float,
                    config: SegmentationConfig, *, gain: np.ndarray | None = None,
                    no_grow: np.ndarray | None = None) -> np.ndarray:
    """Decide the pixels near the boundary of ``mask`` by whether they are at least half person.

    The threshold test flags a pixel as soon as it differs from the plate by a few noise sigmas,
    so a pixel covered by the person for a tenth (lens blur, pixel footprint, a codec's chroma
    subsampling and ringing) is flagged too: the silhouette comes out a pixel or two too fat.
    For each pixel of the ``config.boundary_ring_px`` wide ring just inside the boundary, the
    person's local colour ``F`` is the mean of the silhouette's interior nearby; the pixel's
    share of person is the projection ``f = (I - B).(F - B) / |F - B|^2`` and the pixel stays
    if ``f >= 0.5``, or if ``F`` and ``B`` differ by less than ``config.boundary_contrast_k``
    sigma (too little contrast to tell). Parts thinner than the ring have no interior and stay.
    With ``config.boundary_grow``, the ring just outside is judged the same way, and its pixels
    that are more than half person join (edges the colour tests gave away, e.g. mixed pixels of
    dark trousers on a textured floor, which look like shadow).

    Parameters
    ----------
    mask : (h, w) bool
    image, plate : (h, w, 3) float32 (or uint8)
        Grey levels, plate gain-compensated.
    sigma : float
        Noise, grey levels per channel.
    gain : (3,) float32, optional
        When given, ``plate`` is not gain-compensated yet: its pixels are multiplied by ``gain``
        (only the few that are needed).
    no_grow : (h, w) bool or uint8, optional
        Pixels the outer ring must not take (the bulk of the cast shadow: next to dark shoes or
        trousers a shadow pixel is as much "towards the person's colour" as a mixed edge pixel,
        but it lies in an extended region of shadow, which a mixed pixel does not).

    Returns
    -------
    (h, w) bool
    """
    r = int(config.boundary_ring_px)
    if r <= 0 or not mask.any():
        return mask
    # Work on the silhouette's box (plus the ring and the window) only.
    half = int(config.boundary_window_px) // 2
    H, W = mask.shape
    bx, by, bw, bh = cv2.boundingRect(mask.view(np.uint8))
    pad = half + r + 1
    bx0, by0, bx1, by1 = max(bx - pad, 0), max(by - pad, 0), min(bx + bw + pad, W), min(by + bh + pad, H)
    # Sides in whole 4 x 4 blocks where the image allows (no padding copies below).
    bx1 = min(bx0 + -(-(bx1 - bx0) // 4) * 4, W)
    bx0 = max(bx1 - -(-(bx1 - bx0) // 4) * 4, 0)
    by1 = min(by0 + -(-(by1 - by0) // 4) * 4, H)
    by0 = max(by1 - -(-(by1 - by0) // 4) * 4, 0)
    m8 = np.ascontiguousarray(mask[by0:by1, bx0:bx1]).view(np.uint8)
    # uint8 OpenCV operations throughout: the box is large, the ring small.
    ring = cv2.subtract(m8, cv2.erode(m8, _disk(2 * r + 1)))
    if config.boundary_grow:
        ring = cv2.bitwise_or(ring, cv2.subtract(cv2.dilate(m8, _disk(2 * r + 1)), m8))
    inner8 = cv2.erode(m8, _disk(2 * r + 3))
    pts = cv2.findNonZero(ring)
    if pts is None:
        return mask
    pts = pts.reshape(-1, 2)
    xs, ys = pts[:, 0], pts[:, 1]
    # The interior's mean colour around each ring pixel, from 4 x 4 block sums blurred over
    # 3 x 3 blocks (a window of about 12 pixels): far cheaper than full-resolution box filters.
    h, w = m8.shape
    q = 4
    hs, ws = -(-h // q), -(-w // q)
    padded = (hs * q, ws * q)
    img_box = image[by0:by1, bx0:bx1]
    if img_box.dtype == np.uint8:
        # The interior's pixels (uint8, zeros elsewhere), padded to whole blocks; exact block sums
        # from the integral image (int32), as means per pixel like INTER_AREA's.
        masked = _pad(cv2.bitwise_and(img_box, img_box, mask=inner8), padded)
        # uint16 x 16: the 4 x 4 block means OpenCV's area resize returns are then exact sums.
        # (numpy's widening multiply: the same values as cv2.multiply(masked, 16, dtype=CV_16U),
        # which takes a slow path for 3 channels and a scalar, ~10x the time.)
        blocks = cv2.resize(masked.astype(np.uint16) * np.uint16(16), (ws, hs),
                            interpolation=cv2.INTER_AREA).astype(np.float32) * np.float32(1.0 / (q * q))
        counts = cv2.resize(_pad(cv2.multiply(inner8, q * q), padded), (ws, hs),
                            interpolation=cv2.INTER_AREA).astype(np.float32) * np.float32(1.0 / (q * q))
    else:
        wsum = np.zeros((padded[0], padded[1], 3), np.float32)
        inner_p = np.zeros(padded, np.float32)
        # The image's interior pixels only (the box padded with zeros to whole blocks).
        cv2.copyTo(np.asarray(img_box, np.float32), inner8, wsum[:h, :w])
        inner_p[:h, :w] = inner8
        blocks = cv2.resize(wsum, (ws, hs), interpolation=cv2.INTER_AREA)
        counts = cv2.resize(inner_p, (ws, hs), interpolation=cv2.INTER_AREA)
    blocks_c = cv2.blur(blocks, (3, 3), borderType=cv2.BORDER_CONSTANT)
    blocks_n = cv2.blur(counts, (3, 3), borderType=cv2.BORDER_CONSTANT)
    # Flat indices and np.take: several times cheaper than 2-D fancy indexing.
    bflat = (ys // q) * ws + xs // q
    count = np.take(blocks_n.reshape(-1), bflat)
    has = count > 1e-3
    if not has.any():
        return mask
    ys, xs, bflat, count = ys[has], xs[has], bflat[has], count[has]
    local = np.take(blocks_c.reshape(-1, 3), bflat, axis=0) / count[:, None]
    flat = ys * w + xs
    full = (ys + by0) * W + (xs + bx0)
    b = np.take(np.asarray(plate).reshape(-1, 3), (ys + by0) * plate.shape[1] + xs + bx0, axis=0).astype(np.float32)
    if gain is not None:
        b = b * np.asarray(gain, np.float32)
    d = np.take(np.asarray(image).reshape(-1, 3), (ys + by0) * image.shape[1] + xs + bx0, axis=0).astype(np.float32) - b
    share, c2 = _person_share(d, b, local)
    decisive = c2 > (config.boundary_contrast_k * sigma) ** 2
    was = np.take(m8.reshape(-1), flat) > 0
    out = np.ascontiguousarray(mask).copy()
    flat_out = out.reshape(-1)
    drop = was & decisive & (share < config.boundary_share)
    if config.boundary_opposite_share > 0:
        # Round 7: only a mix of the local person colour F and the plate B can be "less than half
        # person", and a mix lies between them (share >= 0 up to the noise and the codec's
        # ringing, a few per cent of the edge's contrast). A pixel that moved away from F, by
        # more than ``boundary_opposite_share`` of the contrast and by more than the noise
        # threshold, is no such mix: another part of the person than the window's mean sees (a
        # dark hand's rim or dark hair next to a white sleeve or a face), and it stays.
        opposite = (share < -config.boundary_opposite_share) & (share * np.sqrt(c2) < -config.noise_k * sigma)
        drop &= ~opposite
    if config.boundary_near_block and drop.any():
        # The person's colour from the ring pixel's own 4 x 4 block too (where it holds interior
        # pixels): next to a small part (a hand at a white sleeve's end) the 12-pixel window's
        # mean is mostly another part's colour; a pixel at least half person by either stays.
        di = np.flatnonzero(drop)
        own_n = np.take(counts.reshape(-1), bflat[di])
        ok_n = own_n >= 2.0 / (q * q)
        di = di[ok_n]
        near = np.take(blocks.reshape(-1, 3), bflat[di], axis=0) / own_n[ok_n, None]
        share_n, c2n = _person_share(d[di], b[di], near)
        drop[di[(c2n > (config.boundary_contrast_k * sigma) ** 2) & (share_n >= config.boundary_share)]] = False
    flat_out[full[drop]] = False
    if config.boundary_grow:
        # Just outside: pixels that are more than half person (and differ from the plate) join.
        changed = np.einsum("ij,ij->i", d, d) > (config.noise_k * sigma) ** 2
        add = ~was & decisive & changed & (share >= config.boundary_share)
        if no_grow is not None:
            add &= np.take(np.asarray(no_grow).reshape(-1), (ys + by0) * no_grow.shape[1] + xs + bx0) == 0
        flat_out[full[add]] = True
    return out


def _pad(x: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """``x`` padded with zeros at the bottom / right to ``shape`` (itself when it has it)."""
    dy, dx = shape[0] - x.shape[0], shape[1] - x.shape[1]
    return x if dy == 0 and dx == 0 else cv2.copyMakeBorder(x, 0, dy, 0, dx, cv2.BORDER_CONSTANT, value=0)


def drop_small_pieces(mask: np.ndarray, min_frac: float) -> tuple[np.ndarray, int]:
    """``mask`` without the connected pieces (8-connected) smaller than ``min_frac`` of the largest.

    The boundary pass (:func:`refine_boundary`) can split a pixel-thin bridge; what it splits
    off that is smaller than any part :func:`clean` keeps is not a body part either.

    Returns
    -------
    mask : (h, w) bool
    n_pieces : int
        Pieces left.
    """
    contours, _ = cv2.findContours(mask.view(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if len(contours) <= 1:
        return mask, len(contours)
    areas = np.array([cv2.contourArea(c) for c in contours])
    # contourArea of a one-pixel-wide piece is ~0: count pixels of the few small ones instead.
    small = np.flatnonzero(areas < min_frac * areas.max())
    if small.size == 0:
        return mask, len(contours)
    out = mask.copy()
    erase = np.zeros(mask.shape, np.uint8)
    cv2.drawContours(erase, [contours[i] for i in small], -1, 1, thickness=cv2.FILLED)
    out[erase > 0] = False
    return out, len(contours) - int(small.size)


def _box(mask: np.ndarray) -> tuple[int, int, int, int]:
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    return int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1


def fill_holes(mask: np.ndarray, max_frac: float) -> np.ndarray:
    """``mask`` with its holes up to ``max_frac`` of its area filled.

    A hole is a 4-connected background region not connected to the border of the array (the
    dual of the mask's 8-connectivity).

    Parameters
    ----------
    mask : (h, w) bool
    max_frac : float
        Largest hole filled, fraction of ``mask``'s area.
    """
    area = int(np.count_nonzero(mask))
    if area == 0 or max_frac <= 0:
        return mask
    inv = cv2.copyMakeBorder((~mask).astype(np.uint8), 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=1)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(inv, connectivity=4)
    if n <= 2:
        return mask
    outside = labels[0, 0]
    fill = (stats[:, cv2.CC_STAT_AREA] <= max_frac * area)
    fill[0] = False  # the mask itself
    fill[outside] = False
    if not fill.any():
        return mask
    return mask | fill[labels[1:-1, 1:-1]]


__all__ = ["clean", "refine_boundary", "fill_holes", "kernel_sizes", "drop_small_pieces"]
