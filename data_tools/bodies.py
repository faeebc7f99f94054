"""Random subjects for rendering: the model's dimensions (a :class:`solver.body.Body`) and a look.

The kinematic dimensions follow human proportions scaled by a stature of 1.55-1.95 m with a few
per-cent jitter per length (both sides equal); the look (:class:`Look`) adds what the paper's model
does not measure: girths, head size, foot size and clothes colours.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.body import Body
from .synthetic import DEFAULT_BODY

# Dimensions of a 1.75 m subject (metres), the reference the random ones are scaled from.
# (DEFAULT_BODY's lengths, in its field order: the random draws below follow that order.)
_REFERENCE = dict(DEFAULT_BODY.to_dict()["body"])
_REFERENCE_STATURE_M = 1.75


@dataclass(frozen=True)
class Look:
    """What a subject looks like beyond the model's lengths (metres; colours BGR in [0, 1]).

    Attributes
    ----------
    girth : float
        Scale of every radius and depth (1 = average build), unitless.
    limb_radii : (4, 3) float64
        Per limb type (upper arm, lower arm, upper leg, lower leg): radius at the proximal end,
        mid-segment and distal end, metres.
    chest_depth, waist_depth : float
        Front-to-back half-depth of the chest and waist, metres.
    head_radii : (3,) float64
        Half-width, half-depth, half-height of the head, metres.
    foot_length, ankle_height : float
        Heel to toe, and ankle joint above the sole, metres.
    colours : mapping of part kind to (3,) float64
        ``shirt``, ``sleeve`` (lower arm: shirt or skin), ``trousers``, ``shin`` (lower leg: trousers or
        skin), ``skin``, ``shoes``, ``hair``.
    """

    girth: float
    limb_radii: np.ndarray
    chest_depth: float
    waist_depth: float
    head_radii: np.ndarray
    foot_length: float
    ankle_height: float
    colours: dict


_SHIRTS = np.array([[0.20, 0.25, 0.75], [0.70, 0.35, 0.15], [0.25, 0.60, 0.25], [0.55, 0.55, 0.55],
                    [0.15, 0.15, 0.60], [0.75, 0.70, 0.30], [0.35, 0.20, 0.55], [0.80, 0.80, 0.80]])
_TROUSERS = np.array([[0.45, 0.25, 0.15], [0.15, 0.15, 0.18], [0.50, 0.45, 0.35], [0.30, 0.30, 0.30],
                      [0.20, 0.30, 0.20]])
_SKINS = np.array([[0.55, 0.65, 0.85], [0.45, 0.55, 0.75], [0.30, 0.40, 0.55], [0.20, 0.28, 0.40]])


def random_body(rng: np.random.Generator) -> Body:
    """A subject with human proportions: stature 1.55-1.95 m, each length jittered by ~4 %."""
    scale = rng.uniform(1.55, 1.95) / _REFERENCE_STATURE_M
    dims = {k: float(v * scale * np.clip(rng.normal(1.0, 0.04), 0.9, 1.1)) for k, v in _REFERENCE.items()}
    dims["shoulder_width"] *= float(rng.uniform(0.93, 1.08))
    dims["hip_width"] *= float(rng.uniform(0.92, 1.1))
    return Body(**dims)


def random_look(body: Body, rng: np.random.Generator) -> Look:
    """A look for ``body``: build (girth 0.85-1.3), head and feet sized to it, clothes colours."""
    s = (body.upper_leg.mean() + body.lower_leg.mean()) / 0.86
    g = float(rng.uniform(0.85, 1.3))
    base = np.array([[0.055, 0.047, 0.040],    # upper arm: shoulder, middle, elbow
                     [0.040, 0.036, 0.027],    # lower arm: elbow, middle, wrist
                     [0.090, 0.072, 0.055],    # upper leg: hip, middle, knee
                     [0.053, 0.048, 0.034]])   # lower leg: knee, calf, ankle
    radii = base * s * g * rng.uniform(0.95, 1.05, (4, 1))
    radii[1:2] = np.minimum(radii[1:2], radii[0, 2])  # lower arm no thicker than the elbow end
    long_sleeves = bool(rng.random() < 0.5)
    shirt = _SHIRTS[rng.integers(len(_SHIRTS))] * rng.uniform(0.85, 1.1)
    skin = _SKINS[rng.integers(len(_SKINS))] * rng.uniform(0.9, 1.1)
    colours = {
        "shirt": np.clip(shirt, 0, 1),
        "sleeve": np.clip(shirt if long_sleeves else skin, 0, 1),
        "trousers": (trousers := np.clip(_TROUSERS[rng.integers(len(_TROUSERS))] * rng.uniform(0.85, 1.1), 0, 1)),
        "shin": trousers if rng.random() < 0.7 else np.clip(skin, 0, 1),  # trousers or shorts
        "skin": np.clip(skin, 0, 1),
        "shoes": np.clip(np.array([0.12, 0.12, 0.14]) * rng.uniform(0.6, 2.5), 0, 1),
        "hair": np.clip(np.array([0.08, 0.10, 0.15]) * rng.uniform(0.5, 3.0), 0, 1),
    }
    return Look(girth=g, limb_radii=radii, chest_depth=float(0.105 * s * g), waist_depth=float(0.10 * s * g),
                head_radii=np.array([0.078, 0.098, 0.115]) * s * rng.uniform(0.95, 1.05),
                foot_length=float(0.255 * s * rng.uniform(0.95, 1.05)), ankle_height=float(0.075 * s),
                colours=colours)


__all__ = ["Look", "random_body", "random_look"]
