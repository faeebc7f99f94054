"""The segmentation's output record and the checks that say when a view should be distrusted."""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .config import SegmentationConfig


@dataclass(frozen=True, eq=False)
class Silhouette:
    """The foreground of one image.

    Attributes
    ----------
    mask : (H, W) bool
        True on the person.
    area_px : int
        Number of True pixels.
    n_components : int
        Connected components kept (the body, plus separated parts near it).
    iou_previous : float
        Intersection over union with the previous frame's silhouette of the same model;
        NaN for the first frame (or after an empty one).
    bbox : (int, int, int, int)
        ``(x0, y0, x1, y1)`` pixels, end-exclusive (``mask[y0:y1, x0:x1]`` holds the silhouette);
        ``(0, 0, 0, 0)`` when empty.
    shadow_px : int
        Pixels that differed from the background but were rejected as shadow.
    quality : float
        In [0, 1]: 1 = nothing suspicious; lower when the view should be distrusted.
    reason : str
        Why the quality is below 1 (``"; "``-separated), ``""`` otherwise.
    noise_sigma : float
        Noise level used for the threshold, grey levels per channel (NaN for mog2 / knn).
    gain : float
        Mean exposure gain applied to the plate (1 = none; NaN for mog2 / knn).
    """

    mask: np.ndarray
    area_px: int
    n_components: int
    iou_previous: float
    bbox: tuple[int, int, int, int]
    shadow_px: int
    quality: float
    reason: str
    noise_sigma: float = math.nan
    gain: float = math.nan

    @property
    def empty(self) -> bool:
        """No foreground at all (``area_px == 0``)."""
        return self.area_px == 0


def mask_bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    """End-exclusive ``(x0, y0, x1, y1)`` of a (H, W) bool mask's True pixels; zeros when empty."""
    m = np.ascontiguousarray(mask)
    x, y, w, h = cv2.boundingRect(m.view(np.uint8) if m.dtype == bool else (m != 0).view(np.uint8))
    return (0, 0, 0, 0) if w == 0 else (int(x), int(y), int(x + w), int(y + h))


def iou(a: np.ndarray, b: np.ndarray, box_a: tuple[int, int, int, int], box_b: tuple[int, int, int, int]) -> float:
    """IoU of two (H, W) bool masks, computed only over the union of their boxes (fast); NaN if both empty."""
    x0, y0 = min(box_a[0], box_b[0]), min(box_a[1], box_b[1])
    x1, y1 = max(box_a[2], box_b[2]), max(box_a[3], box_b[3])
    if x1 <= x0 or y1 <= y0:
        return math.nan
    sa, sb = a[y0:y1, x0:x1], b[y0:y1, x0:x1]
    union = int(np.count_nonzero(sa | sb))
    return math.nan if union == 0 else int(np.count_nonzero(sa & sb)) / union


def assess(mask: np.ndarray, area_px: int, bbox: tuple[int, int, int, int], iou_previous: float,
           previous_area_px: int | None, config: SegmentationConfig, *,
           extra: tuple[tuple[float, str], ...] = ()) -> tuple[float, str]:
    """Quality in [0, 1] and the reason(s) of a silhouette.

    Parameters
    ----------
    mask : (H, W) bool
    area_px, bbox, iou_previous
        As in :class:`Silhouette`.
    previous_area_px : int or None
        The previous frame's area, None for the first frame.
    extra : tuple of (factor, reason)
        Model-specific penalties (exposure gain at its limit, ...).

    Returns
    -------
    quality : float
        Product of the penalty factors of the checks that fired.
    reason : str
        Their reasons joined by ``"; "``.
    """
    h, w = mask.shape
    image_px = h * w
    checks: list[tuple[float, str]] = []
    if area_px < config.min_area_frac * image_px:
        what = "no foreground" if area_px == 0 else f"only {area_px} px of foreground"
        return 0.0, f"empty frame: {what}"
    frac = area_px / image_px
    if frac > config.max_area_frac:
        checks.append((0.1, f"foreground covers {100 * frac:.0f}% of the image (lighting change or camera moved?)"))
    x0, y0, x1, y1 = bbox
    touching = [x0 == 0, y0 == 0, x1 == w, y1 == h]
    if sum(touching) >= 3:
        checks.append((0.2, "silhouette touches 3 or more image borders"))
    elif any(touching):
        checks.append((0.8, "silhouette touches the image border (subject partly out of view?)"))
    if previous_area_px:
        jump = area_px / previous_area_px - 1.0
        if abs(jump) > config.area_jump:
            checks.append((0.3, f"area jumped {100 * jump:+.0f}% since the previous frame"))
    if math.isfinite(iou_previous) and iou_previous < config.min_iou_previous:
        checks.append((0.5, f"IoU with the previous frame is {iou_previous:.2f}"))
    checks.extend(extra)
    quality = 1.0
    for factor, _ in checks:
        quality *= factor
    return float(np.clip(quality, 0.0, 1.0)), "; ".join(r for _, r in checks)


__all__ = ["Silhouette", "mask_bbox", "iou", "assess"]
