"""Background models: a given plate, a temporal-median plate, OpenCV's MOG2 / KNN.

Each model is created by :func:`make_background_model` and has ``.segment(image_bgr) -> Silhouette``.
Models keep a little state per camera (the previous silhouette, for ``iou_previous`` and the
quality checks; the plate's slow adaptation; MOG2 / KNN's mixture), so use one model per camera
and feed it the frames in order; ``.reset()`` forgets the temporal state (after a seek).
"""
from __future__ import annotations

import logging
import math
from typing import Sequence

import cv2
import numpy as np

from .cleanup import clean, drop_small_pieces, refine_boundary
from .config import SegmentationConfig
from .difference import (Grid, classify, classify_region, estimate_edge_noise, estimate_gain_noise, image_noise,
                         plate_gradient)
from .silhouette import Silhouette, assess, iou, mask_bbox

_MAD = 1.4826

log = logging.getLogger(__name__)

KINDS: tuple[str, ...] = ("plate", "median", "mog2", "knn")
"""The background model kinds :func:`make_background_model` knows."""

Box = tuple[int, int, int, int]


def _check_image(image: np.ndarray, shape: tuple[int, int] | None, what: str = "image") -> None:
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        got = f"{image.dtype} {image.shape}" if isinstance(image, np.ndarray) else type(image).__name__
        raise ValueError(f"{what} must be a (H, W, 3) uint8 BGR array, got {got}")
    if shape is not None and image.shape[:2] != shape:
        raise ValueError(f"{what} is {image.shape[1]}x{image.shape[0]} pixels but the background model is "
                         f"{shape[1]}x{shape[0]}")


class _Tracked:
    """Temporal state shared by all models: the previous silhouette."""

    def __init__(self, shape: tuple[int, int], config: SegmentationConfig) -> None:
        self.shape = shape
        self.config = config
        self.reset()

    def reset(self) -> None:
        """Forget the previous frame (call after seeking in the video)."""
        self._prev_mask: np.ndarray | None = None
        self._prev_bbox: Box = (0, 0, 0, 0)
        self._prev_area: int | None = None
        self._n_frames = 0

    def _finish(self, mask: np.ndarray, n_components: int, shadow_px: int, *, sigma: float = math.nan,
                gain: float = math.nan, extra: tuple[tuple[float, str], ...] = (),
                area_bbox: "tuple[int, Box] | None" = None) -> Silhouette:
        # ``area_bbox``: the mask's area and box when the caller knows them (from the region it
        # segmented: the mask is zero outside it), to save two passes over the full frame.
        if area_bbox is None:
            area = int(np.count_nonzero(mask))
            bbox = mask_bbox(mask) if area else (0, 0, 0, 0)
        else:
            area, bbox = area_bbox
        prev_iou = math.nan
        if self._prev_mask is not None and self._prev_area:
            prev_iou = iou(mask, self._prev_mask, bbox, self._prev_bbox) if area else 0.0
        quality, reason = assess(mask, area, bbox, prev_iou, self._prev_area, self.config, extra=extra)
        self._prev_mask, self._prev_bbox, self._prev_area = mask, bbox, area
        self._n_frames += 1
        return Silhouette(mask=mask, area_px=area, n_components=n_components if area else 0,
                          iou_previous=float(prev_iou), bbox=bbox, shadow_px=int(shadow_px),
                          quality=quality, reason=reason, noise_sigma=float(sigma), gain=float(gain))


class PlateModel(_Tracked):
    """Differencing against an image of the empty scene (``background/<camera>.png``).

    Per frame: (1) on a sparse grid over the whole image, estimate the exposure gain and the noise
    sigma on background samples (away from the previous silhouette; on the first frame two
    passes, the second without what the first found), and locate the person coarsely (the
    biggest cluster of changed samples and the clusters near it); (2) classify the pixels of a
    region around it (brightness / chromatic distortion against ``noise_k`` sigma, shadows
    removed, see :mod:`segmentation.difference`), the whole frame if the silhouette reaches the
    region's edge; (3) clean up (:func:`segmentation.cleanup.clean`) and settle the boundary pixels
    (:func:`segmentation.cleanup.refine_boundary`); (4) every ``adaptation_every`` frames let the
    plate follow slow lighting changes away from the person and their shadow.

    Parameters
    ----------
    plate : (H, W, 3) uint8
        The empty scene, BGR.
    config : SegmentationConfig
    kind : str
        Name reported by :attr:`kind` (``"median"`` for a plate estimated from the video).
    """

    def __init__(self, plate: np.ndarray, config: SegmentationConfig = SegmentationConfig(), *,
                 kind: str = "plate") -> None:
        _check_image(plate, None, "plate")
        self.kind = kind
        self._plate0 = np.ascontiguousarray(plate)
        self._plate_sigma = image_noise(plate)
        self.plate_support: np.ndarray | None = None
        """(H, W) float32 for a median plate: fraction of frames agreeing with it (see :func:`plate_support`)."""
        self._grid = Grid.for_shape(plate.shape[:2], config.grid_samples)
        super().__init__(plate.shape[:2], config)

    def reset(self) -> None:
        super().reset()
        self._plate = self._plate0.astype(np.float32)
        self._beta = 0.0
        self._sampled()

    def _sampled(self, gradient: bool = True) -> None:
        """Refresh what is derived from the plate: grid samples, rounded plate, gradient map."""
        self._plate_s = self._grid.take(self._plate).reshape(-1, 3)
        if not gradient:
            pass
        elif self.config.edge_noise:
            self._grad = plate_gradient(self._plate)
        else:
            self._grad = np.zeros(self.shape, np.float32)
        self._grad_s = self._grid.take(self._grad).ravel()
        # Derived full-frame arrays that only the non-default passes use: computed on demand.
        self._sq3_cache: np.ndarray | None = None
        self._half_cache: np.ndarray | None = None

    @property
    def _plate_sq3(self) -> np.ndarray:
        """(H, W, 3) float32 per-channel squares of the plate: |gain * plate|^2 of a region is then
        one weighted channel sum (cv2.transform), not a multiplication of the region per frame."""
        if self._sq3_cache is None:
            self._sq3_cache = cv2.multiply(self._plate, self._plate)
        return self._sq3_cache

    @property
    def _plate_half(self) -> np.ndarray:
        """(ceil(H/2), ceil(W/2), 3) float32: the plate averaged over 2 x 2 pixels (coarse to fine)."""
        if self._half_cache is None:
            H, W = self.shape
            self._half_cache = cv2.resize(self._plate, ((W + 1) // 2, (H + 1) // 2), interpolation=cv2.INTER_AREA)
        return self._half_cache

    @property
    def plate(self) -> np.ndarray:
        """(H, W, 3) uint8: the current (adapted) plate."""
        return np.clip(self._plate + 0.5, 0, 255).astype(np.uint8)

    def segment(self, image_bgr: np.ndarray) -> Silhouette:
        """The silhouette of one frame; see the class docstring for the steps."""
        _check_image(image_bgr, self.shape)
        cfg = self.config
        H, W = self.shape
        gain, sigma, beta, coarse = self._global_estimates(image_bgr)
        extra: list[tuple[float, str]] = []
        if cfg.gain_compensation and np.any((gain <= cfg.gain_limits[0] + 1e-9) | (gain >= cfg.gain_limits[1] - 1e-9)):
            extra.append((0.5, f"exposure changed beyond the gain limits (gain {np.round(gain, 2).tolist()})"))
        if coarse is None and self._prev_area:
            coarse = self._prev_bbox
        height = float(np.clip((coarse[3] - coarse[1]) if coarse else H, 0.1 * H, H))
        roi: Box = (0, 0, W, H)
        if cfg.use_roi and coarse is not None:
            roi = self._region(coarse)
        mask, n_comp, shadow_px = self._segment_region(image_bgr, roi, gain, sigma, beta, height)
        if roi != (0, 0, W, H) and _reaches_inner_edge(mask, roi, (H, W)):
            # The silhouette goes on beyond the region: first a region grown by a quarter of the
            # person's height on every side (a limb the grid missed), then the whole frame.
            g = max(int(0.25 * height), 4 * self._grid.step)
            roi = (0, 0, W, H) if cfg.roi_fallback_full else \
                (max(roi[0] - g, 0), max(roi[1] - g, 0), min(roi[2] + g, W), min(roi[3] + g, H))
            mask, n_comp, shadow_px = self._segment_region(image_bgr, roi, gain, sigma, beta, height)
            if roi != (0, 0, W, H) and _reaches_inner_edge(mask, roi, (H, W)):
                roi = (0, 0, W, H)
                mask, n_comp, shadow_px = self._segment_region(image_bgr, roi, gain, sigma, beta, height)
        area_bbox = self._region_area_bbox()
        self._adapt(image_bgr, mask, gain, bbox=area_bbox[1])
        extra.extend(_elsewhere(self._discarded_px, mask, area=area_bbox[0]))
        return self._finish(mask, n_comp, shadow_px, sigma=sigma, gain=float(np.mean(gain)), extra=tuple(extra),
                            area_bbox=area_bbox)

    def _region_area_bbox(self) -> tuple[int, Box]:
        """Area (px) and end-exclusive box of the last :meth:`_segment_region` mask, from its region
        (``self._last_sub``: the mask is that region's pixels, zero elsewhere)."""
        (x0, y0), sub = self._last_sub
        area = int(np.count_nonzero(sub))
        if not area:
            return 0, (0, 0, 0, 0)
        bx0, by0, bx1, by1 = mask_bbox(sub)
        return area, (bx0 + x0, by0 + y0, bx1 + x0, by1 + y0)

    def _global_estimates(self, image: np.ndarray) -> tuple[np.ndarray, float, float, Box | None]:
        """Gain (3,), sigma0, beta (edge noise), and the coarse box of the person on the grid (None if nothing)."""
        cfg = self.config
        grid = self._grid
        img_s = grid.take(image).reshape(-1, 3).astype(np.float32)
        plate_s = self._plate_s
        gshape = (len(grid.ys), len(grid.xs))
        if self._prev_area:
            # Background = away from the previous silhouette: one pass is enough (the estimator
            # itself drops what differs by more than 4 sigma, shadows included).
            prev = cv2.dilate(grid.take(self._prev_mask).astype(np.uint8), np.ones((3, 3), np.uint8))
            passes, background = (True,), ~prev.astype(bool).ravel()
        else:
            # First pass on everything, the second without what the first found.
            passes, background = (False, True), np.ones(len(img_s), bool)
        beta = self._beta
        for last in passes:
            # Every other sample: 2000 are plenty for medians (standard error ~3 % of sigma).
            gain, sigma = estimate_gain_noise(img_s[::2], plate_s[::2], background[::2], cfg)
            if last and cfg.edge_noise and self._n_frames % 10 == 0:
                # The codec's / optics' share changes slowly: refit it every 10 frames.
                beta = self._beta = estimate_edge_noise(img_s, plate_s, self._grad_s, background, gain, sigma)
            sigma_s = np.sqrt(sigma * sigma + (beta * self._grad_s) ** 2)
            fg, shadow = classify(img_s, plate_s * gain.astype(np.float32), sigma_s, cfg, texture=False)
            if not last:
                changed = (fg | shadow).reshape(gshape).astype(np.uint8)
                background = ~cv2.dilate(changed, np.ones((3, 3), np.uint8)).astype(bool).ravel()
        # Isolated grid hits are noise: a person covers several neighbouring samples. Shadow
        # candidates count too: the dense pass decides which of them are shadows.
        g = (fg | shadow).reshape(gshape).astype(np.uint8)
        neighbours = cv2.filter2D(g, -1, np.ones((3, 3), np.float32), borderType=cv2.BORDER_CONSTANT)
        hits = (g > 0) & (neighbours >= 2)
        if not hits.any():
            return gain, sigma, beta, None
        if self._prev_area and not cfg.roi_shadow:
            # Tracking: the region need not hold the cast shadow (often several times the
            # person's box on a floor): the person's own changed samples, joined with the
            # previous box, locate them; the full-frame fallback catches what they miss.
            fg_hits = hits & fg.reshape(gshape)
            if fg_hits.any():
                hits = fg_hits
        # The person is the biggest cluster of hits, plus clusters near it (a part split off by
        # a garment of the background's colour); far, small clusters are other changes.
        n, _, stats, _ = cv2.connectedComponentsWithStats(hits.astype(np.uint8), connectivity=8)
        stats = stats[1:]
        big = int(np.argmax(stats[:, cv2.CC_STAT_AREA]))
        bx, by, bw, bh = (int(v) for v in stats[big, :4])
        gx = np.maximum.reduce([bx - (stats[:, 0] + stats[:, 2]), stats[:, 0] - (bx + bw), np.zeros(n - 1, int)])
        gy = np.maximum.reduce([by - (stats[:, 1] + stats[:, 3]), stats[:, 1] - (by + bh), np.zeros(n - 1, int)])
        near = (np.maximum(gx, gy) <= max(2, bh // 4)) & (stats[:, cv2.CC_STAT_AREA] >= 3)
        near[big] = True
        c0 = int(stats[near, 0].min())
        r0 = int(stats[near, 1].min())
        c1 = int((stats[near, 0] + stats[near, 2]).max()) - 1
        r1 = int((stats[near, 1] + stats[near, 3]).max()) - 1
        s = grid.step
        H, W = self.shape
        box = (max(int(grid.xs[c0]) - s, 0), max(int(grid.ys[r0]) - s, 0),
               min(int(grid.xs[c1]) + s + 1, W), min(int(grid.ys[r1]) + s + 1, H))
        return gain, sigma, beta, box

    def _region(self, coarse: Box) -> Box:
        """Region of interest: the coarse box joined with the previous silhouette's, plus a margin."""
        H, W = self.shape
        x0, y0, x1, y1 = coarse
        if self._prev_area:
            px0, py0, px1, py1 = self._prev_bbox
            x0, y0, x1, y1 = min(x0, px0), min(y0, py0), max(x1, px1), max(y1, py1)
        m = int(self.config.roi_margin_frac * max(x1 - x0, y1 - y0)) + self.config.roi_margin_steps * self._grid.step
        return (max(x0 - m, 0), max(y0 - m, 0), min(x1 + m, W), min(y1 + m, H))

    def _half_sigma(self, image: np.ndarray, gain: np.ndarray, sigma: float) -> float:
        """Noise of the 2 x 2 averaged frame, grey levels: sigma / 2 for independent pixel noise,
        more for a codec's spatially correlated noise. Measured on the grid's background (ratio
        to sigma refitted every 10 frames, like the edge noise)."""
        if self._n_frames % 10 == 0 or not hasattr(self, "_half_ratio"):
            g = self._grid
            ys, xs = g.ys // 2, g.xs // 2
            half = cv2.resize(image, (self._plate_half.shape[1], self._plate_half.shape[0]),
                              interpolation=cv2.INTER_AREA)
            img_s = half[ys[:, None], xs[None, :]].reshape(-1, 3).astype(np.float32)
            plate_s = self._plate_half[ys[:, None], xs[None, :]].reshape(-1, 3)
            bg = np.ones(len(img_s), bool)
            if self._prev_area:
                prev = cv2.dilate(g.take(self._prev_mask).astype(np.uint8), np.ones((3, 3), np.uint8))
                bg = ~prev.astype(bool).ravel()
            _, s_half = estimate_gain_noise(img_s, plate_s, bg, self.config)
            self._half_ratio = float(np.clip(s_half / max(sigma, 1e-6), 0.5, 1.0))
        return max(self._half_ratio * sigma, self.config.min_noise_sigma)

    def _segment_region_c2f(self, image: np.ndarray, roi: Box, gain: np.ndarray, sigma: float, beta: float,
                            height: float) -> tuple[np.ndarray, int, int]:
        """Coarse to fine: classify at half resolution, then at full resolution only in a band
        of 2 pixels either side of the half-resolution boundary (and near small parts). The
        texture test of shadows runs on the half-resolution frame; band pixels that are shadow
        candidates take its verdict from the nearest half-resolution pixel."""
        cfg = self.config
        H, W = self.shape
        x0, y0, x1, y1 = roi
        # Even-aligned region: a half-resolution pixel is exactly a 2 x 2 block.
        x0, y0 = x0 - (x0 & 1), y0 - (y0 & 1)
        x1, y1 = min(x1 + (x1 & 1), W), min(y1 + (y1 & 1), H)
        w, h = x1 - x0, y1 - y0
        hw, hh = (w + 1) // 2, (h + 1) // 2
        img8 = image[y0:y1, x0:x1]
        gains = (float(gain[0]), float(gain[1]), float(gain[2]), 0.0) if cfg.gain_compensation else (1.0, 1.0, 1.0, 0.0)
        img_h = cv2.resize(img8, (hw, hh), interpolation=cv2.INTER_AREA).astype(np.float32)
        plate_h = cv2.multiply(self._plate_half[y0 // 2:y0 // 2 + hh, x0 // 2:x0 // 2 + hw], gains)
        sigma_h = self._half_sigma(image, gain, sigma)
        fg_h, shadow_h, rejected_h = classify(img_h, plate_h, sigma_h, cfg, with_rejected=True, texture_reduce=False,
                                              plate_sigma=min(self._plate_sigma / 2.0, sigma_h))
        up = lambda m: cv2.resize(m.view(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST)  # noqa: E731
        fg = up(fg_h)
        shadow = up(shadow_h)
        # The band: where the half-resolution label may be wrong at full resolution.
        k5 = np.ones((5, 5), np.uint8)
        band = cv2.subtract(cv2.dilate(fg, k5), cv2.erode(fg, k5))
        pts = cv2.findNonZero(band)
        g3 = np.asarray(gains[:3], np.float32)
        if pts is not None:
            pts = pts.reshape(-1, 2)
            local = pts[:, 1] * w + pts[:, 0]
            # Flat indices into the contiguous full-size arrays: far cheaper than 2-D gathers.
            full = (pts[:, 1] + y0) * W + (pts[:, 0] + x0)
            fg_b, cand_b = classify(image.reshape(-1, 3)[full].astype(np.float32),
                                    self._plate.reshape(-1, 3)[full] * g3, sigma, cfg, texture=False)
            # The texture verdict of the half-resolution pixel (row // 2, column // 2).
            rej = rejected_h.reshape(-1)[(pts[:, 1] // 2) * hw + pts[:, 0] // 2]
            # A full-resolution shadow candidate is foreground where the texture test said so.
            fg.reshape(-1)[local] = fg_b | (cand_b & rej)
            shadow.reshape(-1)[local] = cand_b & ~rej
        previous = self._prev_mask[y0:y1, x0:x1] if self._prev_area else None
        sub, n_comp, self._discarded_px = clean(fg, height, cfg, previous=previous, shadow=shadow)
        if n_comp > 1:
            sub, n_comp = self._drop_edge_noise(sub, n_comp, image, (x0, y0, x1, y1), gain, sigma, beta)
        sub = refine_boundary(sub, img8, self._plate[y0:y1, x0:x1], sigma, cfg, gain=g3)
        mask = np.zeros(self.shape, bool)
        mask[y0:y1, x0:x1] = sub
        self._last_sub = ((x0, y0), sub)
        shadow = shadow.astype(bool) & ~sub
        self._last_shadow = ((x0, y0, x1, y1), shadow.view(np.uint8))
        return mask, n_comp, int(np.count_nonzero(shadow))

    def _drop_edge_noise(self, sub: np.ndarray, n_comp: int, image: np.ndarray, roi: Box, gain: np.ndarray,
                         sigma: float, beta: float) -> tuple[np.ndarray, int]:
        """Drop separate pieces (not the largest) that the edge-noise model explains.

        Near the plate's edges a codec and sub-pixel camera motion change pixels by about
        ``beta * |grad plate|`` (fitted on the frame's background, :func:`estimate_edge_noise`):
        a speck on a bookshelf is that, a hand is not. The largest piece is never judged (the
        silhouette's own edges are high-gradient too).
        """
        if beta <= 0 or not self.config.edge_noise or not self.config.component_edge_noise:
            return sub, n_comp
        # The pieces from their outer contours (cheaper than labelling the whole region).
        contours, _ = cv2.findContours(sub.view(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        if len(contours) <= 1:
            return sub, n_comp
        x0, y0, x1, y1 = roi
        main = int(np.argmax([cv2.contourArea(c) for c in contours]))
        g3 = np.asarray(gain if self.config.gain_compensation else np.ones(3), np.float32)
        out = sub
        for j, c in enumerate(contours):
            if j == main:
                continue
            cx, cy, cw, ch = cv2.boundingRect(c)
            piece8 = np.zeros((ch, cw), np.uint8)
            cv2.drawContours(piece8, [c], -1, 1, thickness=cv2.FILLED, offset=(-cx, -cy))
            piece = (piece8 > 0) & sub[cy:cy + ch, cx:cx + cw]
            sl = (slice(y0 + cy, y0 + cy + ch), slice(x0 + cx, x0 + cx + cw))
            d = np.abs(image[sl].astype(np.float32) - self._plate[sl] * g3).max(axis=2)[piece]
            bound = self.config.noise_k * np.sqrt(sigma * sigma + np.square(beta * self._grad[sl][piece]))
            if d.size and np.mean(d <= bound) >= 0.5:
                if out is sub:
                    out = sub.copy()
                out[cy:cy + ch, cx:cx + cw][piece] = False
                n_comp -= 1
        return out, n_comp

    def _segment_region(self, image: np.ndarray, roi: Box, gain: np.ndarray, sigma: float, beta: float,
                        height: float) -> tuple[np.ndarray, int, int]:
        x0, y0, x1, y1 = roi
        if self.config.coarse_to_fine and min(x1 - x0, y1 - y0) >= 16:
            return self._segment_region_c2f(image, roi, gain, sigma, beta, height)
        if not (self.config.edge_noise_dense and beta > 0):
            return self._segment_region_fast(image, roi, gain, sigma, beta, height)
        img = image[y0:y1, x0:x1].astype(np.float32)
        plate = self._plate[y0:y1, x0:x1]
        g2 = np.ones((1, 3), np.float32)
        if self.config.gain_compensation:
            plate = cv2.multiply(plate, (float(gain[0]), float(gain[1]), float(gain[2]), 0.0))
            g2 = np.square(np.asarray(gain, np.float32)).reshape(1, 3)
        plate_sq = cv2.transform(self._plate_sq3[y0:y1, x0:x1], g2)
        # Noise per pixel: the sensor's, plus what edges of the plate add (codec, blur, jitter).
        sigma_map = sigma if (beta <= 0 or not self.config.edge_noise_dense) else \
            np.sqrt(sigma * sigma + np.square(beta * self._grad[y0:y1, x0:x1]))
        fg, shadow = classify(img, plate, sigma_map, self.config, plate_sigma=min(self._plate_sigma, sigma),
                              plate_sq=plate_sq)
        previous = self._prev_mask[y0:y1, x0:x1] if self._prev_area else None
        sub, n_comp, self._discarded_px = clean(fg, height, self.config, previous=previous, shadow=shadow)
        if n_comp > 1:
            sub, n_comp = self._drop_edge_noise(sub, n_comp, image, roi, gain, sigma, beta)
        sub = refine_boundary(sub, img, plate, sigma, self.config)
        mask = np.zeros(self.shape, bool)
        mask[y0:y1, x0:x1] = sub
        self._last_sub = ((x0, y0), sub)
        shadow &= ~sub
        self._last_shadow = (roi, shadow.view(np.uint8))
        return mask, n_comp, int(np.count_nonzero(shadow))

    def _segment_region_fast(self, image: np.ndarray, roi: Box, gain: np.ndarray, sigma: float, beta: float,
                             height: float) -> tuple[np.ndarray, int, int]:
        """The default dense pass (one noise level): :func:`classify_region` on the region."""
        cfg = self.config
        x0, y0, x1, y1 = roi
        img8 = np.ascontiguousarray(image[y0:y1, x0:x1])
        gains = (float(gain[0]), float(gain[1]), float(gain[2]), 0.0) if cfg.gain_compensation else (1.0, 1.0, 1.0, 0.0)
        # gain * plate per channel as a diagonal colour transform: the same float32 products as
        # cv2.multiply by the scalar (the off-diagonal terms add exact zeros), in half its time.
        raw = np.ascontiguousarray(self._plate[y0:y1, x0:x1])
        plate = cv2.transform(raw, np.diag(np.asarray(gains[:3], np.float32)))
        plate8 = cv2.convertScaleAbs(plate)
        # |gain * plate|^2 from the per-channel squares: one weighted channel sum. (The squares of
        # the region, as _plate_sq3 holds them, from the copy just made: cheaper than reading
        # the cached full-frame squares' region from memory.)
        g2 = np.square(np.asarray(gains[:3], np.float32)).reshape(1, 3)
        plate_sq = cv2.transform(cv2.multiply(raw, raw), g2)
        fg, shadow = classify_region(img8, plate, sigma, cfg, plate_sigma=min(self._plate_sigma, sigma), plate8=plate8,
                                     plate_sq=plate_sq)
        previous = self._prev_mask[y0:y1, x0:x1] if self._prev_area else None
        sub, n_comp, self._discarded_px = clean(fg, height, cfg, previous=previous, shadow=shadow)
        if n_comp > 1:
            sub, n_comp = self._drop_edge_noise(sub, n_comp, image, roi, gain, sigma, beta)
        # The outer ring does not take the bulk of the cast shadow (3 x 3 opening: the thin strips
        # of shadow-like mixed pixels along dark garments go, extended shadow stays).
        no_grow = cv2.morphologyEx(shadow.view(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)) \
            if cfg.boundary_grow_shadow is False else None
        # The boundary pass gathers few pixels but sums blocks of the silhouette's box: uint8.
        sub = refine_boundary(sub, img8, plate8, sigma, cfg, no_grow=no_grow)
        sub, n_comp = drop_small_pieces(sub, cfg.component_min_frac)
        mask = np.zeros(self.shape, bool)
        mask[y0:y1, x0:x1] = sub
        self._last_sub = ((x0, y0), sub)
        shadow = shadow & ~sub
        self._last_shadow = (roi, shadow.view(np.uint8))
        return mask, n_comp, int(np.count_nonzero(shadow))

    def _adapt(self, image: np.ndarray, mask: np.ndarray, gain: np.ndarray, *, bbox: "Box | None" = None) -> None:
        """Slow plate update everywhere but near the silhouette and its shadow.

        Everything that is not the person is background by definition, even where it changed
        (a lamp switched on, a chair moved): that is what the plate must learn. Only the person
        and their shadow, with a margin of a quarter of the person's height, are left alone.
        """
        cfg = self.config
        if cfg.adaptation_rate <= 0 or (self._n_frames + 1) % max(cfg.adaptation_every, 1):
            return
        x0, y0, x1, y1 = mask_bbox(mask) if bbox is None else bbox
        k = max(3, int(0.25 * (y1 - y0)) | 1)
        person = mask.view(np.uint8).copy()
        (rx0, ry0, rx1, ry1), shadow = self._last_shadow
        person[ry0:ry1, rx0:rx1] |= shadow
        near = cv2.dilate(person, cv2.getStructuringElement(cv2.MORPH_RECT, (k, k)))
        frame = cv2.transform(image, np.diag((1.0 / np.asarray(gain, np.float64)).astype(np.float32)).astype(np.float32))
        cv2.accumulateWeighted(frame, self._plate, cfg.adaptation_rate * max(cfg.adaptation_every, 1),
                               mask=cv2.compare(near, 0, cv2.CMP_EQ))
        # The plate moves by a few per cent per update: its gradient (the edge-noise model's
        # input) is refreshed at every tenth update only.
        self._n_adapted = getattr(self, "_n_adapted", 0) + 1
        self._sampled(gradient=self._n_adapted % 10 == 0)


def _elsewhere(discarded_px: int, mask: np.ndarray, *, area: "int | None" = None) -> list[tuple[float, str]]:
    """Penalty when big changes were found away from the silhouette (another object, a lamp, ...)."""
    area = int(np.count_nonzero(mask)) if area is None else area
    if area and discarded_px > 0.25 * area:
        return [(0.7, f"big changes away from the silhouette (~{discarded_px} px): lighting or another object?")]
    return []


def _max_channel(image: np.ndarray) -> np.ndarray:
    """(H, W) per-pixel maximum over the channels of an (H, W, 3) array (cv2: much faster than np.max)."""
    b, g, r = cv2.split(image)
    return cv2.max(cv2.max(b, g), r)


def _reaches_inner_edge(mask: np.ndarray, roi: Box, shape: tuple[int, int]) -> bool:
    """True if the silhouette touches an edge of ``roi`` that is not an image border."""
    x0, y0, x1, y1 = roi
    H, W = shape
    return bool((x0 > 0 and mask[y0:y1, x0].any()) or (y0 > 0 and mask[y0, x0:x1].any())
                or (x1 < W and mask[y0:y1, x1 - 1].any()) or (y1 < H and mask[y1 - 1, x0:x1].any()))


def median_plate(frames: Sequence[np.ndarray] | np.ndarray, max_frames: int = 31) -> np.ndarray:
    """Empty-scene estimate: the per-pixel temporal median of (at most ``max_frames``, evenly spaced) frames.

    Each pixel's median is the background when the subject covers that pixel in fewer than half
    of the frames used.

    Parameters
    ----------
    frames : sequence of (H, W, 3) uint8, or (N, H, W, 3) uint8
    max_frames : int

    Returns
    -------
    (H, W, 3) uint8
    """
    n = len(frames)
    if n == 0:
        raise ValueError("the median background model needs frames; got none")
    idx = np.unique(np.linspace(0, n - 1, min(n, max_frames)).round().astype(int))
    first = frames[int(idx[0])]
    _check_image(first, None, "frame")
    for i in idx:
        _check_image(frames[int(i)], first.shape[:2], f"frame {int(i)}")
    # Pixel-major layout, so that the selection runs over contiguous memory.
    stack = np.stack([np.asarray(frames[int(i)]).reshape(-1) for i in idx], axis=1)
    k = (len(idx) - 1) // 2
    return np.ascontiguousarray(np.partition(stack, k, axis=1)[:, k].reshape(first.shape))


def refined_median_plate(frames: Sequence[np.ndarray] | np.ndarray, config: SegmentationConfig,
                         passes: int | None = None) -> np.ndarray:
    """Empty-scene estimate robust to a subject who covers the same pixels in many frames.

    The plain temporal median (:func:`median_plate`) keeps the subject wherever they stay for
    half of the frames or more. Here it is only the start: each pass segments the sample frames
    against the current plate (a :class:`PlateModel`, shadows included in what is excluded), and
    re-estimates every pixel as the median of the frames in which neither the person, nor their
    shadow, nor a margin around them (``median_exclusion_frac`` of the person's height) covers
    it. Pixels covered in every sample frame have no estimate: they are filled from the
    surrounding plate (OpenCV's Telea inpainting), a guess that is right on walls and floors.
    Each pass finds more of the person (the plate behind them improves), so the exclusion grows
    toward the whole person; ``config.median_passes`` passes.

    Parameters
    ----------
    frames : sequence of (H, W, 3) uint8, or (N, H, W, 3) uint8
    config : SegmentationConfig
    passes : int, optional
        Overrides ``config.median_passes`` (0 = the plain median).

    Returns
    -------
    (H, W, 3) uint8
    """
    n = len(frames)
    idx = np.unique(np.linspace(0, n - 1, min(n, config.median_max_frames)).round().astype(int)) if n else []
    plate = median_plate(frames, config.median_max_frames)
    passes = config.median_passes if passes is None else passes
    if passes <= 0 or len(idx) < 3:
        return plate
    H, W = plate.shape[:2]
    # Pixel-major uint16 stack; excluded samples become 1000, sorted past every real value.
    stack = np.stack([np.asarray(frames[int(i)]).reshape(-1, 3) for i in idx], axis=1).astype(np.uint16)
    if config.median_ghosts:
        plate = _resolve_ghosts(stack, plate, config)
    for _ in range(passes):
        model = PlateModel(plate, config, kind="median")
        excluded = np.zeros((len(idx), H * W), bool)
        for j, i in enumerate(idx):
            sil = model.segment(np.asarray(frames[int(i)]))
            if not sil.area_px:
                continue
            person = sil.mask.astype(np.uint8)
            (rx0, ry0, rx1, ry1), shadow = model._last_shadow
            person[ry0:ry1, rx0:rx1] |= shadow
            k = max(3, int(config.median_exclusion_frac * (sil.bbox[3] - sil.bbox[1])) | 1)
            excluded[j] = cv2.dilate(person, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))).ravel() > 0
        valid = (~excluded).sum(axis=0)
        masked = np.where(excluded[:, :, None].transpose(1, 0, 2), np.uint16(1000), stack)
        masked.sort(axis=1)
        k_med = np.maximum(valid - 1, 0) // 2
        new = np.take_along_axis(masked, k_med[:, None, None].repeat(3, axis=2), axis=1)[:, 0, :]
        none = valid == 0
        new[none] = plate.reshape(-1, 3)[none]
        new = new.astype(np.uint8).reshape(H, W, 3)
        if none.any():
            hole = none.reshape(H, W).astype(np.uint8)
            new = cv2.inpaint(new, hole, 3, cv2.INPAINT_TELEA)
        plate = new
    return plate


def _masked_median(stack: np.ndarray, excluded: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel median of the samples not excluded: (P, 3) uint16 and the count of samples used (P,)."""
    masked = np.where(excluded[:, :, None], np.uint16(1000), stack)
    masked.sort(axis=1)
    valid = (~excluded).sum(axis=1)
    k = np.maximum(valid - 1, 0) // 2
    return np.take_along_axis(masked, k[:, None, None].repeat(3, axis=2), axis=1)[:, 0, :], valid


def _resolve_ghosts(stack: np.ndarray, plate: np.ndarray, config: SegmentationConfig) -> np.ndarray:
    """Where the median is a subject who stayed, take the other value the pixel showed.

    At a pixel the subject covered in more than half of the frames, the median is the subject
    and the frames without them disagree with it. Each such pixel has two candidates: the median
    (of the agreeing frames) and the median of the disagreeing frames. The background is the one
    continuous with the static scene around it: both are compared with the plate inpainted
    (OpenCV Telea) from the pixels (nearly) every frame agrees on, and the other value replaces
    the median only if it is at most half as far from that guess (the decision smoothed by a
    median filter of 1 % of the image height). Pixels that disagree in fewer than a fifth of
    the frames (a subject passing by) keep the median.

    Parameters
    ----------
    stack : (P, N, 3) uint16
        The N sample frames, pixel-major.
    plate : (H, W, 3) uint8
        Their temporal median.
    """
    H, W = plate.shape[:2]
    grid = Grid.for_shape((H, W), config.grid_samples)
    flat = plate.reshape(-1, 3).astype(np.int16)
    # Noise from the frames' grid samples against the median (robust, all frames pooled).
    sel = (grid.ys[:, None] * W + grid.xs[None, :]).ravel()
    d = np.abs(stack[sel].astype(np.int16) - flat[sel, None, :]).max(axis=2).ravel()
    sigma = max(_MAD * float(np.median(d)) / 1.2, config.min_noise_sigma)  # max of 3 |normal| ~ 1.2 sigma median
    far = np.abs(stack.astype(np.int16) - flat[:, None, :]).max(axis=2) > config.noise_k * sigma   # (P, N)
    n_far = far.sum(axis=1)
    # A subject passing by covers a pixel in a few frames; one who stayed leaves it in a fifth
    # of them or more (else the pixel is theirs in practice and nothing can tell).
    ambiguous = n_far >= max(2, int(0.2 * stack.shape[1]))
    if not ambiguous.any() or ambiguous.mean() > 0.6:
        return plate
    other, _ = _masked_median(stack[ambiguous], ~far[ambiguous])
    hole = ambiguous.reshape(H, W).astype(np.uint8)
    guess = cv2.inpaint(plate, hole, 5, cv2.INPAINT_TELEA).reshape(-1, 3)[ambiguous].astype(np.int32)
    d_med = np.abs(flat[ambiguous].astype(np.int32) - guess).sum(axis=1)
    d_other = np.abs(other.astype(np.int32) - guess).sum(axis=1)
    choose = np.zeros(H * W, np.uint8)
    # Only a clear preference overturns the majority (the guess is poor across a wide region).
    choose[np.flatnonzero(ambiguous)] = (2 * d_other < d_med).astype(np.uint8) * 255
    k = max(3, int(0.01 * H) | 1)
    choose = (cv2.medianBlur(choose.reshape(H, W), k).ravel() > 127) & ambiguous
    out = plate.reshape(-1, 3).copy()
    pick = np.flatnonzero(choose)
    if pick.size:
        full_other = np.zeros((H * W, 3), np.uint16)
        full_other[np.flatnonzero(ambiguous)] = other
        out[pick] = np.clip(full_other[pick], 0, 255).astype(np.uint8)
    return out.reshape(H, W, 3)


def plate_support(frames: Sequence[np.ndarray] | np.ndarray, plate: np.ndarray, config: SegmentationConfig,
                  max_frames: int = 31) -> np.ndarray:
    """Per pixel, the fraction of frames that agree with ``plate`` within the noise threshold.

    Near 1 where the scene is static; near 0.5 where the median was a close vote (the subject or
    something else covered that pixel in about half of the frames), a sign that more frames, or
    frames spread over a longer time, are needed. A subject who stood still in more than half of
    the frames becomes part of the plate and scores high too: this cannot be detected from the
    frames alone.

    Returns
    -------
    (H, W) float32 in [0, 1]
    """
    n = len(frames)
    idx = np.unique(np.linspace(0, n - 1, min(n, max_frames)).round().astype(int))
    plate_f = plate.astype(np.float32)
    grid = Grid.for_shape(plate.shape[:2], config.grid_samples)
    agree = np.zeros(plate.shape[:2], np.float32)
    for i in idx:
        frame = np.asarray(frames[int(i)])
        gain, sigma = estimate_gain_noise(grid.take(frame).reshape(-1, 3).astype(np.float32),
                                          grid.take(plate_f).reshape(-1, 3),
                                          np.ones(grid.ys.size * grid.xs.size, bool), config)
        d = _max_channel(cv2.absdiff(frame.astype(np.float32), cv2.multiply(plate_f, (*gain.tolist(), 0.0))))
        agree += d <= config.noise_k * sigma
    return agree / len(idx)


class OpenCVModel(_Tracked):
    """OpenCV's adaptive mixture models (``BackgroundSubtractorMOG2`` / ``KNN``), for changing scenes.

    Shadows: OpenCV's ``detectShadows`` marks them 127 (darker by a ratio in
    ``config.shadow_ratio[0]``..1, same colour); they are counted in ``shadow_px`` and left out.
    The model learns continuously: a subject standing still for about ``opencv_history`` frames
    fades into the background.

    Parameters
    ----------
    kind : "mog2" or "knn"
    shape : (H, W) or None
        Image size; None = that of the first frame.
    plate : (H, W, 3) uint8, optional
        The empty scene, fed ``opencv_init_repeats`` times before the first frame.
    frames : sequence of (H, W, 3) uint8, optional
        Without ``plate``: frames of the video, whose temporal median (:func:`median_plate`) is
        fed instead.
    """

    def __init__(self, kind: str, shape: tuple[int, int] | None, config: SegmentationConfig = SegmentationConfig(), *,
                 plate: np.ndarray | None = None, frames: Sequence[np.ndarray] | None = None) -> None:
        self.kind = kind
        if plate is None and frames is not None and len(frames):
            # Frames of the video itself hold the subject: fed one by one they would teach the
            # mixture that the subject is background. Their temporal median is the empty scene.
            plate = median_plate(frames, config.median_max_frames)
        self._start = plate
        super().__init__(shape, config)

    def reset(self) -> None:
        super().reset()
        self._sub = None  # built at the first frame, once the noise level can be measured

    def _build(self, first: np.ndarray) -> None:
        """Create the subtractor; prime it with the start plate at the noise level measured on ``first``."""
        cfg = self.config
        sigma = math.nan
        if self._start is not None:
            grid = Grid.for_shape(self.shape, cfg.grid_samples)
            _, sigma = estimate_gain_noise(grid.take(first).reshape(-1, 3).astype(np.float32),
                                           grid.take(self._start).reshape(-1, 3).astype(np.float32),
                                           np.ones(grid.ys.size * grid.xs.size, bool), cfg)
        if self.kind == "mog2":
            sub = cv2.createBackgroundSubtractorMOG2(history=cfg.opencv_history, varThreshold=cfg.mog2_var_threshold,
                                                     detectShadows=cfg.shadow)
            if math.isfinite(sigma):
                # A plate fed repeatedly has no variance of its own: without a floor at the measured
                # noise, the mixture would shrink to OpenCV's varMin and flag the noise itself.
                sub.setVarMin(max(sub.getVarMin(), sigma ** 2))
                sub.setVarInit(max(sub.getVarInit(), sigma ** 2))
        else:
            dist2 = cfg.knn_dist2_threshold
            if math.isfinite(sigma):
                dist2 = max(dist2, 2.0 * (cfg.noise_k * sigma) ** 2)
            sub = cv2.createBackgroundSubtractorKNN(history=cfg.opencv_history, dist2Threshold=dist2,
                                                    detectShadows=cfg.shadow)
        sub.setShadowThreshold(float(cfg.shadow_ratio[0]))
        sub.setShadowValue(127)
        if self._start is not None:
            for i in range(max(cfg.opencv_init_repeats, 1)):
                sub.apply(self._start, learningRate=1.0 / (i + 1))
        self._sub = sub
        self._sigma = sigma
        self._rate = cfg.opencv_learning_rate if cfg.opencv_learning_rate >= 0 else 1.0 / max(cfg.opencv_history, 1)

    def segment(self, image_bgr: np.ndarray) -> Silhouette:
        """The silhouette of one frame (the model also learns from it)."""
        _check_image(image_bgr, self.shape)
        if self.shape is None:
            self.shape = image_bgr.shape[:2]
        if self._sub is None:
            self._build(image_bgr)
        raw = self._sub.apply(image_bgr, learningRate=self._rate)
        H = self.shape[0]
        height = float(np.clip((self._prev_bbox[3] - self._prev_bbox[1]) if self._prev_area else 0.5 * H, 0.1 * H, H))
        previous = self._prev_mask if self._prev_area else None
        mask, n_comp, discarded = clean(raw == 255, height, self.config, previous=previous)
        extra = _elsewhere(discarded, mask)
        shadow_px = int(np.count_nonzero((raw == 127) & ~mask))
        return self._finish(mask, n_comp, shadow_px, sigma=self._sigma, extra=extra)


def make_background_model(kind: str, *, plate: np.ndarray | None = None,
                          frames: Sequence[np.ndarray] | np.ndarray | None = None,
                          config: SegmentationConfig = SegmentationConfig()) -> PlateModel | OpenCVModel:
    """A background model for one camera.

    Parameters
    ----------
    kind : {"plate", "median", "mog2", "knn"}
        ``"plate"``: difference against ``plate`` (required), the image of the empty scene.
        ``"median"``: a plate estimated from ``frames`` (required) as their per-pixel temporal
        median, then as ``"plate"``; needs the subject to leave each pixel in more than half of
        the frames (see docs/segmentation.md). ``"mog2"`` / ``"knn"``: OpenCV's adaptive models,
        primed with ``plate`` and/or ``frames`` when given.
    plate : (H, W, 3) uint8, optional
        The empty scene, BGR (``background/<camera>.png``).
    frames : sequence of (H, W, 3) uint8 or (N, H, W, 3) uint8, optional
        Frames of the video (any spacing; at most ``config.median_max_frames`` evenly spaced ones
        are used).
    config : SegmentationConfig

    Raises
    ------
    ValueError
        Unknown kind, a missing plate / frames, or images that are not (H, W, 3) uint8 of one size.
    """
    if kind not in KINDS:
        raise ValueError(f"unknown background model {kind!r}; choose from {', '.join(KINDS)}")
    if kind == "plate":
        if plate is None:
            raise ValueError("the 'plate' background model needs plate= (the empty scene image)")
        return PlateModel(plate, config, kind="plate")
    if kind == "median":
        if frames is None or len(frames) == 0:
            raise ValueError("the 'median' background model needs frames= (frames of the video)")
        estimate = refined_median_plate(frames, config)
        model = PlateModel(estimate, config, kind="median")
        model.plate_support = plate_support(frames, estimate, config, config.median_max_frames)
        weak = float(np.mean(model.plate_support < 0.6))
        if weak > 0.01:
            log.warning("median background: %.1f%% of the pixels agree with the median in fewer than 60%% of the "
                        "frames; use more frames, spread over the whole video", 100 * weak)
        return model
    if plate is not None:
        _check_image(plate, None, "plate")
        shape = plate.shape[:2]
    elif frames is not None and len(frames):
        _check_image(np.asarray(frames[0]), None, "frame 0")
        shape = np.asarray(frames[0]).shape[:2]
    else:
        shape = None  # learnt from the first frame
    return OpenCVModel(kind, shape, config, plate=plate, frames=frames)


__all__ = ["KINDS", "PlateModel", "OpenCVModel", "make_background_model", "median_plate", "refined_median_plate", "plate_support"]
