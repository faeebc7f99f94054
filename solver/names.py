"""Joint, segment and observed-point names of the contract, in their one place.

Everything that needs an index into a joint or segment array imports it from here.
"""
from __future__ import annotations

JOINTS: tuple[str, ...] = (
    "left_wrist", "left_elbow", "left_shoulder",
    "right_wrist", "right_elbow", "right_shoulder",
    "left_ankle", "left_knee", "left_hip",
    "right_ankle", "right_knee", "right_hip",
    "neck", "pelvis", "navel",
)
"""The 15 joints, in the contract's order (``neck`` = p1, ``pelvis`` = p2, ``navel`` = connection point)."""

SEGMENTS: tuple[str, ...] = (
    "left_lower_arm", "left_upper_arm", "right_lower_arm", "right_upper_arm",
    "left_lower_leg", "left_upper_leg", "right_lower_leg", "right_upper_leg",
)
"""The 8 limb segments, each oriented distal -> proximal."""

POINTS: tuple[str, ...] = ("left_wrist", "right_wrist", "left_ankle", "right_ankle", "navel")
"""The image points observed per view (wrists, ankles, the rough navel guess)."""

SIDES: tuple[str, ...] = ("left", "right")
LIMBS: tuple[str, ...] = ("left_arm", "right_arm", "left_leg", "right_leg")
"""The 4 limbs; limb ``k`` is made of segments ``2k`` (distal) and ``2k + 1`` (proximal)."""

JOINT_INDEX: dict[str, int] = {n: i for i, n in enumerate(JOINTS)}
SEGMENT_INDEX: dict[str, int] = {n: i for i, n in enumerate(SEGMENTS)}
POINT_INDEX: dict[str, int] = {n: i for i, n in enumerate(POINTS)}

SEGMENT_JOINTS: dict[str, tuple[str, str]] = {
    "left_lower_arm": ("left_wrist", "left_elbow"),
    "left_upper_arm": ("left_elbow", "left_shoulder"),
    "right_lower_arm": ("right_wrist", "right_elbow"),
    "right_upper_arm": ("right_elbow", "right_shoulder"),
    "left_lower_leg": ("left_ankle", "left_knee"),
    "left_upper_leg": ("left_knee", "left_hip"),
    "right_lower_leg": ("right_ankle", "right_knee"),
    "right_upper_leg": ("right_knee", "right_hip"),
}
"""Each segment's (distal, proximal) joint."""

SEGMENT_JOINT_INDEX: tuple[tuple[int, int], ...] = tuple(
    (JOINT_INDEX[a], JOINT_INDEX[b]) for a, b in (SEGMENT_JOINTS[s] for s in SEGMENTS)
)

LIMB_JOINTS: dict[str, tuple[str, str, str]] = {
    "left_arm": ("left_wrist", "left_elbow", "left_shoulder"),
    "right_arm": ("right_wrist", "right_elbow", "right_shoulder"),
    "left_leg": ("left_ankle", "left_knee", "left_hip"),
    "right_leg": ("right_ankle", "right_knee", "right_hip"),
}
"""Each limb's (end, middle, root) joint: wrist/elbow/shoulder, ankle/knee/hip."""

BONES: tuple[tuple[str, str], ...] = tuple(SEGMENT_JOINTS[s] for s in SEGMENTS) + (
    ("left_shoulder", "neck"), ("neck", "right_shoulder"),
    ("left_hip", "pelvis"), ("pelvis", "right_hip"),
    ("neck", "navel"), ("navel", "pelvis"),
)
"""Joint pairs drawn as lines in overlays and 3D scenes."""

POSTURES: tuple[str, ...] = ("twisted", "lateral", "upright")
"""The paper's three torso cases (§2.3), as the contract spells them."""

__all__ = [
    "JOINTS", "SEGMENTS", "POINTS", "SIDES", "LIMBS", "JOINT_INDEX", "SEGMENT_INDEX", "POINT_INDEX",
    "SEGMENT_JOINTS", "SEGMENT_JOINT_INDEX", "LIMB_JOINTS", "BONES", "POSTURES",
]
