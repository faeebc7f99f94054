"""Named, seeded motions of the paper's body model: smooth sequences of :class:`PoseParams`.

A motion is a time series of 24 parameters per frame (pelvis x, y; whole-body yaw; waist tilt and
roll; the chest's twist, lean and bow relative to the waist; 4 x 4 limb angles, see
:func:`data_tools.kinematics.limb_axes`), built from random key poses of the scenario's style and
interpolated with a smoothstep (so a parameter that is exactly 0 at two keys stays exactly 0
between them, and the posture labels stay exact). Posture labels follow the model
(:func:`data_tools.kinematics.sample_poses`): ``upright`` = no relative twist and no lean
(n1 = n2, bowing allowed), ``lateral`` = only a sideways lean, else ``twisted``.

Scenarios: ``twisted``, ``lateral``, ``upright``, ``tpose``, ``arms_raised``, ``straight_arms``,
``walk`` (gait along a circular path) and ``mixed`` (several of them in succession with smooth
transitions). The subject turns about the vertical over a sequence, so it faces each camera in turn.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.body import Body

from .figure import Figure
from .kinematics import PoseParams, limb_axes, rot_x, rot_y, rot_z

SCENARIOS: tuple[str, ...] = ("twisted", "lateral", "upright", "tpose", "arms_raised", "straight_arms", "walk", "mixed")

DEG = np.pi / 180.0
# Layout of the parameter vector.
X, Y, YAW, TILT, ROLL, TWIST, LEAN, BOW, ANG = 0, 1, 2, 3, 4, 5, 6, 7, 8
N_PARAMS = 24
KEY_SPACING_S = 0.8
MAX_TURN_RATE = 110 * DEG  # rad/s: at most this fast a steady whole-body turn
FLOOR_CLEARANCE_M = 0.002


@dataclass(frozen=True, eq=False)
class Motion:
    """A rendered subject's motion.

    Attributes
    ----------
    params : PoseParams
        Kinematic state of every frame (pelvis height set so the lowest point is on the floor).
    posture : (F,) object (str)
        ``twisted`` / ``lateral`` / ``upright`` per frame (exact, from the model's parameters).
    phase : (F,) object (str)
        The scenario each frame belongs to (``mixed`` names its parts).
    torso_deg : (F, 3) float64
        The chest's twist, lean and bow relative to the waist, degrees.
    transition : (F,) bool
        The frame blends one part of ``mixed`` into the next (its torso may sit near the border
        between two of the paper's cases, where the closed form is ill-conditioned).
    """

    params: PoseParams
    posture: np.ndarray
    phase: np.ndarray
    torso_deg: np.ndarray
    transition: np.ndarray


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _limbs(rng: np.random.Generator, arms: dict, legs: dict) -> np.ndarray:
    a = np.empty((4, 4))
    for k in range(4):
        style = arms if k < 2 else legs
        a[k] = [_u(rng, *style[name]) * DEG for name in ("flex", "abd", "rot", "bend")]
    return a


_STAND_LEGS = {"flex": (-5, 15), "abd": (0, 10), "rot": (-10, 10), "bend": (5, 25)}


def _key(style: str, rng: np.random.Generator, variant: dict) -> np.ndarray:
    """One random key pose (N_PARAMS,) of ``style``; yaw and position are filled by the caller."""
    p = np.zeros(N_PARAMS)
    p[TILT] = _u(rng, -5, 8) * DEG
    p[ROLL] = _u(rng, -4, 4) * DEG
    legs = dict(_STAND_LEGS)
    torso = variant.get("torso", style)
    if style == "twisted":
        arms = {"flex": (-30, 90), "abd": (10, 80), "rot": (-45, 45), "bend": (15, 110)}
    elif style == "lateral":
        arms = {"flex": (-10, 40), "abd": (10, 80), "rot": (-30, 30), "bend": (10, 80)}
        legs["abd"] = (3, 15)
    elif style == "upright":
        arms = {"flex": (-20, 70), "abd": (5, 35), "rot": (-30, 30), "bend": (10, 100)}
        legs["bend"] = (5, 35)
    elif style == "tpose":
        arms = {"flex": (-5, 5), "abd": (85, 95), "rot": (-10, 10), "bend": (0, 0)}
        legs = {"flex": (-3, 5), "abd": (3, 10), "rot": (-5, 5), "bend": (2, 8)}
    elif style == "arms_raised":
        # Past 90 degrees of flexion a negative abduction swings the arm outwards (limb_axes).
        arms = {"flex": (140, 170), "abd": (-35, -5), "rot": (-20, 20), "bend": (5, 40)}
    elif style == "straight_arms":
        arms = {"flex": (-30, 100), "abd": (5, 100), "rot": (-40, 40), "bend": (0, 0)}
    else:
        raise ValueError(f"unknown style {style!r}")
    p[ANG:] = _limbs(rng, arms, legs).ravel()
    sign_t, sign_l = variant.get("twist_sign", 1.0), variant.get("lean_sign", 1.0)
    if torso == "twisted":
        p[TWIST] = sign_t * _u(rng, 15, 45) * DEG
        p[LEAN] = _u(rng, -12, 12) * DEG
        p[BOW] = _u(rng, 0, 30) * DEG
    elif torso == "lateral":
        p[LEAN] = sign_l * _u(rng, 8, 28) * DEG
    else:  # upright: n1 = n2, bowing allowed
        p[BOW] = (_u(rng, 0, 45) if style == "upright" else _u(rng, 0, 8)) * DEG
    p[X] = _u(rng, -0.12, 0.12)
    p[Y] = _u(rng, -0.12, 0.12)
    return p


def _smoothstep_series(keys: np.ndarray, key_frames: np.ndarray, n: int) -> np.ndarray:
    """(n, P) series through ``keys`` (K, P) at ``key_frames`` (K,), smoothstep between keys."""
    f = np.arange(n, dtype=float)
    seg = np.clip(np.searchsorted(key_frames, f, side="right") - 1, 0, len(key_frames) - 2)
    t = (f - key_frames[seg]) / (key_frames[seg + 1] - key_frames[seg])
    s = (t * t * (3.0 - 2.0 * t))[:, None]
    return keys[seg] * (1.0 - s) + keys[seg + 1] * s


def _posed_part(style: str, n: int, fps: float, rng: np.random.Generator) -> np.ndarray:
    variant: dict = {"twist_sign": float(rng.choice([-1.0, 1.0])), "lean_sign": float(rng.choice([-1.0, 1.0]))}
    if style == "arms_raised":
        variant["torso"] = str(rng.choice(["upright", "lateral"]))
    elif style == "straight_arms":
        variant["torso"] = str(rng.choice(["upright", "twisted"]))
    n_keys = max(2, int(round(n / (KEY_SPACING_S * fps))) + 1)
    key_frames = np.linspace(0.0, max(n - 1, 1), n_keys)
    keys = np.stack([_key(style, rng, variant) for _ in range(n_keys)])
    duration = n / fps
    turn = min(2 * np.pi, MAX_TURN_RATE * duration) * rng.choice([-1.0, 1.0])
    keys[:, YAW] = rng.uniform(0, 2 * np.pi) + turn * key_frames / max(n - 1, 1) + rng.uniform(-10, 10, n_keys) * DEG
    return _smoothstep_series(keys, key_frames, n)


def _walk_part(n: int, fps: float, rng: np.random.Generator, body: Body) -> np.ndarray:
    """A gait along a circle: arms swing against the legs, knees bend in the swing phase."""
    t = np.arange(n) / fps
    leg = float(body.upper_leg.mean() + body.lower_leg.mean())
    cadence = _u(rng, 0.8, 1.0)            # strides per second
    speed = cadence * leg * _u(rng, 1.3, 1.6)  # m/s
    radius = _u(rng, 0.9, 1.4)
    direction = float(rng.choice([-1.0, 1.0]))
    theta = rng.uniform(0, 2 * np.pi) + direction * speed * t / radius
    phi = 2 * np.pi * cadence * t + rng.uniform(0, 2 * np.pi)
    p = np.zeros((n, N_PARAMS))
    p[:, X] = radius * np.cos(theta)
    p[:, Y] = radius * np.sin(theta)
    p[:, YAW] = theta + (0.0 if direction > 0 else np.pi)  # facing along the path
    p[:, TILT] = (4 + 1.5 * np.sin(2 * phi)) * DEG
    p[:, ROLL] = 2.5 * np.sin(phi) * DEG
    p[:, BOW] = _u(rng, 2, 8) * DEG  # upright walk: n1 = n2
    ang = np.zeros((n, 4, 4))
    swing_arm, swing_leg = _u(rng, 15, 30), _u(rng, 18, 26)
    for k, ph in ((0, phi + np.pi), (1, phi), (2, phi), (3, phi + np.pi)):
        if k < 2:  # arms swing opposite to the same-side leg
            ang[:, k, 0] = (swing_arm * np.sin(ph) + 3) * DEG
            ang[:, k, 1] = _u(rng, 6, 12) * DEG
            ang[:, k, 2] = _u(rng, -15, 15) * DEG
            ang[:, k, 3] = (20 + 15 * np.maximum(0, np.sin(ph))) * DEG
        else:
            ang[:, k, 0] = (swing_leg * np.sin(ph) + 6) * DEG
            ang[:, k, 1] = _u(rng, 2, 6) * DEG
            ang[:, k, 2] = _u(rng, -5, 5) * DEG
            ang[:, k, 3] = (6 + 55 * np.maximum(0, np.cos(ph + 0.3)) ** 1.5) * DEG
    p[:, ANG:] = ang.reshape(n, 16)
    return p


def _part(style: str, n: int, fps: float, rng: np.random.Generator, body: Body) -> np.ndarray:
    return _walk_part(n, fps, rng, body) if style == "walk" else _posed_part(style, n, fps, rng)


def _mixed(n: int, fps: float, rng: np.random.Generator, body: Body) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Parts of at least ~0.67 s each; the first three cover the three posture cases."""
    first = [str(rng.choice(["upright", "tpose", "walk"])), "lateral", "twisted"]
    rng.shuffle(first)
    rest = [s for s in SCENARIOS if s not in first and s != "mixed"]
    rng.shuffle(rest)
    order = first + rest
    k = int(np.clip(n // int(round(0.67 * fps)), 1, len(order)))
    order = order[:k]
    bounds = np.linspace(0, n, k + 1).round().astype(int)
    series, phase, blend = [], [], []
    for i, style in enumerate(order):
        m = bounds[i + 1] - bounds[i]
        part = _part(style, m, fps, rng, body)
        if series:
            prev = series[-1][-1]
            # Continue from where the previous part ended: same place and heading (yaw unwrapped).
            part[:, YAW] += prev[YAW] - part[0, YAW]
            part[:, [X, Y]] += prev[[X, Y]] - part[0, [X, Y]] if style == "walk" else 0.0
            # Smooth transition over the first frames of the part (at most 0.4 s).
            b = int(min(round(0.4 * fps), m // 2))
            blend.append(np.arange(m) < b)
            if b >= 1:
                s = np.arange(b) / b
                ss = (s * s * (3 - 2 * s))[:, None]
                target = part[b].copy()
                part[:b] = prev[None] * (1 - ss) + target[None] * ss
                torso = [TWIST, LEAN, BOW]
                if _labels(prev[None])[0] != _labels(target[None])[0] or np.any(prev[torso] * target[torso] < 0):
                    # Between two torso cases: unwind the chest to straight (exactly upright at
                    # mid-transition), then wind it into the new case, so that frames do not mix
                    # the cases (e.g. lean and bow together) more than they must.
                    down = np.clip(1 - 2 * s, 0, 1)
                    up = np.clip(2 * s - 1, 0, 1)
                    down, up = down * down * (3 - 2 * down), up * up * (3 - 2 * up)
                    part[:b, torso] = prev[torso][None] * down[:, None] + target[torso][None] * up[:, None]
        else:
            blend.append(np.zeros(m, bool))
        series.append(part)
        phase += [style] * m
    return np.concatenate(series), np.array(phase, dtype=object), np.concatenate(blend)


def _labels(p: np.ndarray) -> np.ndarray:
    upright = (p[:, TWIST] == 0) & (p[:, LEAN] == 0)
    lateral = (p[:, TWIST] == 0) & (p[:, BOW] == 0) & (p[:, LEAN] != 0)
    return np.where(upright, "upright", np.where(lateral, "lateral", "twisted")).astype(object)


def to_pose_params(p: np.ndarray, pelvis_z: np.ndarray | float = 0.0) -> PoseParams:
    """PoseParams of a parameter series (F, 24) (the same composition as ``sample_poses``)."""
    F = p.shape[0]
    Rw = rot_z(p[:, YAW]) @ rot_x(p[:, TILT]) @ rot_y(p[:, ROLL])
    Rc = Rw @ (rot_z(p[:, TWIST]) @ rot_y(p[:, LEAN]) @ rot_x(-p[:, BOW]))
    axes = limb_axes(Rc, Rw, p[:, ANG:].reshape(F, 4, 4))
    pelvis = np.stack([p[:, X], p[:, Y], np.broadcast_to(np.asarray(pelvis_z, float), (F,))], -1)
    return PoseParams(pelvis, Rw, Rc, axes)


def make_motion(scenario: str, figure: Figure, n_frames: int, fps: float, rng: np.random.Generator) -> Motion:
    """A seeded motion of ``scenario`` for the subject ``figure``, feet on or above the floor.

    Raises ``ValueError`` for an unknown scenario (the command line checks names first).
    """
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; choose from {', '.join(SCENARIOS)}")
    if scenario == "mixed":
        p, phase, transition = _mixed(n_frames, fps, rng, figure.body)
    else:
        p = _part(scenario, n_frames, fps, rng, figure.body)
        phase = np.full(n_frames, scenario, dtype=object)
        transition = np.zeros(n_frames, bool)
    # Pelvis height: the lowest point of the body (a foot, usually) just touches the floor.
    params0 = to_pose_params(p, 0.0)
    z = FLOOR_CLEARANCE_M - figure.lowest_z(params0)
    params = PoseParams(np.concatenate([params0.pelvis_m[:, :2], z[:, None]], 1), params0.waist_rot,
                        params0.chest_rot, params0.axes)
    torso = np.stack([p[:, TWIST], p[:, LEAN], p[:, BOW]], -1) / DEG
    return Motion(params, _labels(p), phase, torso, transition)


__all__ = ["SCENARIOS", "Motion", "make_motion", "to_pose_params"]
