"""silmocap centre lines: silhouette masks -> per-view limb centre lines, labelled across views."""
from .config import CenterlineConfig
from .extract import extract_view
from .features import FrameObservation, LimbCandidate, ViewFeatures, ViewLabels
from .label import Labeller

__all__ = ["CenterlineConfig", "extract_view", "Labeller", "FrameObservation", "LimbCandidate", "ViewFeatures", "ViewLabels"]
