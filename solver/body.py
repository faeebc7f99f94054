"""The subject's measured dimensions (§2.1.1; body.toml), metres.

Per-side lengths are arrays indexed ``[left, right]`` (:data:`solver.names.SIDES`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping

import numpy as np

from .errors import InputError

_SIDED = ("upper_arm", "lower_arm", "upper_leg", "lower_leg", "hand")
_REQUIRED = ("upper_arm", "lower_arm", "upper_leg", "lower_leg", "chest_height", "waist_height",
             "shoulder_width", "hip_width")
_OPTIONAL = ("hand",)


@dataclass(frozen=True)
class Body:
    """Dimensions of one subject, metres.

    Attributes
    ----------
    upper_arm, lower_arm, upper_leg, lower_leg : (2,) float64
        ``[left, right]``: elbow-shoulder, wrist-elbow, knee-hip, ankle-knee.
    chest_height : float
        h1 = |connection point - neck (p1)|.
    waist_height : float
        h2 = |connection point - pelvis (p2)|.
    shoulder_width : float
        2l, between the shoulder joints.
    hip_width : float
        Between the hip joints.
    hand : (2,) float64
        Wrist to hand tip (used for drawing and rendering only); default 0.09.
    """

    upper_arm: np.ndarray
    lower_arm: np.ndarray
    upper_leg: np.ndarray
    lower_leg: np.ndarray
    chest_height: float
    waist_height: float
    shoulder_width: float
    hip_width: float
    hand: np.ndarray = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        for name in _SIDED:
            value = getattr(self, name)
            if value is None:
                value = 0.09
            arr = np.broadcast_to(np.asarray(value, dtype=float), (2,)).copy()
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        for name in ("chest_height", "waist_height", "shoulder_width", "hip_width"):
            object.__setattr__(self, name, float(getattr(self, name)))

    @property
    def h1(self) -> float:
        return self.chest_height

    @property
    def h2(self) -> float:
        return self.waist_height

    @property
    def shoulder_half(self) -> float:
        """l: half the shoulder distance (the paper's 2l is :attr:`shoulder_width`)."""
        return self.shoulder_width / 2.0

    @property
    def hip_half(self) -> float:
        return self.hip_width / 2.0

    def limb_lengths(self) -> np.ndarray:
        """(4, 2) lengths ``[limb, (distal, proximal)]`` in :data:`solver.names.LIMBS` order."""
        return np.array([
            [self.lower_arm[0], self.upper_arm[0]],
            [self.lower_arm[1], self.upper_arm[1]],
            [self.lower_leg[0], self.upper_leg[0]],
            [self.lower_leg[1], self.upper_leg[1]],
        ])

    def segment_lengths(self) -> np.ndarray:
        """(8,) lengths in :data:`solver.names.SEGMENTS` order."""
        return self.limb_lengths().reshape(8)

    def to_dict(self) -> dict[str, Any]:
        """body.toml tables: ``[body]`` with the left side's lengths, ``[body.right]`` where it differs."""
        body: dict[str, Any] = {}
        right: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in _SIDED:
                body[f.name] = float(v[0])
                if v[1] != v[0]:
                    right[f.name] = float(v[1])
            else:
                body[f.name] = float(v)
        if right:
            body["right"] = right
        return {"body": body}

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any], *, source: str = "body.toml") -> "Body":
        """A body from parsed body.toml; :class:`InputError` names the key to fix."""
        if "body" not in doc or not isinstance(doc["body"], Mapping):
            raise InputError(source, "no [body] table", "write the lengths under [body] (see the README)")
        extra = sorted(set(doc) - {"body"})
        if extra:
            raise InputError(source, f"unknown table {extra[0]!r}", "only [body], [body.left], [body.right] are read")
        table = doc["body"]
        values: dict[str, Any] = {}
        sides: dict[str, Mapping[str, Any]] = {}
        for key, v in table.items():
            if key in ("left", "right"):
                if not isinstance(v, Mapping):
                    raise InputError(source, f"[body].{key} is not a table", f"write [body.{key}] with per-side lengths")
                sides[key] = v
            elif key in _REQUIRED or key in _OPTIONAL:
                values[key] = _length(v, f"[body].{key}", source)
            else:
                raise InputError(source, f"unknown key {key!r} in [body]",
                                 f"use only {', '.join(_REQUIRED + _OPTIONAL)}")
        missing = [k for k in _REQUIRED if k not in values]
        if missing:
            raise InputError(source, f"[body] lacks {', '.join(missing)}", "add it, in metres")
        per_side = {k: [values.get(k, 0.09 if k == "hand" else None)] * 2 for k in _SIDED}
        for i, side in enumerate(("left", "right")):
            for key, v in sides.get(side, {}).items():
                if key not in _SIDED:
                    raise InputError(source, f"unknown key {key!r} in [body.{side}]",
                                     f"per-side keys are {', '.join(_SIDED)}")
                per_side[key][i] = _length(v, f"[body.{side}].{key}", source)
        kw = {k: per_side[k] for k in _SIDED}
        kw.update({k: values[k] for k in _REQUIRED if k not in _SIDED})
        body = cls(**kw)
        torso = body.chest_height + body.waist_height
        if body.shoulder_half >= torso * 2 or body.hip_half >= torso * 2:
            raise InputError(source, "shoulder or hip width is larger than the torso by far",
                             "check that the widths are in metres")
        return body


def _length(value: Any, where: str, source: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(source, f"{where} is {value!r}, not a number", "write a length in metres, e.g. 0.30")
    v = float(value)
    if not math.isfinite(v) or v <= 0:
        raise InputError(source, f"{where} is {v}", "lengths must be positive, in metres")
    if v > 3.0:
        raise InputError(source, f"{where} is {v} m", "lengths are in metres: check the unit")
    return v


__all__ = ["Body"]
