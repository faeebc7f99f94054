"""silmocap: segmentation. Image -> silhouette, knowing nothing about bodies.

``make_background_model(kind, plate=..., frames=..., config=...)`` gives a per-camera model whose
``.segment(image_bgr)`` returns a :class:`Silhouette` (mask, area, components, IoU with the previous
frame, box, shadow pixels, quality and reason). See docs/segmentation.md.
"""
from .cleanup import clean, fill_holes, refine_boundary
from .config import SegmentationConfig
from .models import KINDS, OpenCVModel, PlateModel, make_background_model, median_plate, plate_support
from .silhouette import Silhouette, iou, mask_bbox

__all__ = [
    "KINDS", "SegmentationConfig", "Silhouette", "PlateModel", "OpenCVModel", "make_background_model",
    "median_plate", "plate_support", "clean", "fill_holes", "refine_boundary", "iou", "mask_bbox",
]
