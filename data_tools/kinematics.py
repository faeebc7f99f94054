"""Forward kinematics of the paper's body model (§2.1.1), and random poses within human ranges.

The body: a rigid waist (pelvis p2, hips p2 +- (hip_width/2) n2) and a rigid chest (neck p1,
shoulders p1 +- l n1) joined at the navel by a ball joint; each limb two rigid segments.

Frames (columns of the rotation matrices, world coordinates):
``x`` = the subject's left (n1 for the chest, n2 for the waist), ``y`` = forward, ``z`` = up along
the part (pelvis -> navel for the waist, navel -> neck for the chest). Limb axes are unit vectors
distal -> proximal (the solver's ``a``), in :data:`solver.names.SEGMENTS` order.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.body import Body
from solver.names import JOINT_INDEX, JOINTS, POSTURES

J = JOINT_INDEX
#: Lowest height of an ankle joint above the floor in sampled poses, as a fraction of the lower
#: leg: a barefoot ankle is 0.039 of the stature above the sole and the lower leg 0.246 of it
#: (0.16; Drillis & Contini 1966), plus a thin shoe sole.
FLOOR_ANKLE_FRACTION = 0.2


def rot_x(a: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations about x by angles (...,) radians."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def rot_y(a: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations about y by angles (...,) radians."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def rot_z(a: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations about z by angles (...,) radians."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


@dataclass(frozen=True, eq=False)
class PoseParams:
    """Kinematic state of ``F`` frames.

    Attributes
    ----------
    pelvis_m : (F, 3) float64
        p2, world, metres.
    waist_rot, chest_rot : (F, 3, 3) float64
        Orientation of waist and chest (columns x = left, y = forward, z = up along the part).
    axes : (F, 8, 3) float64
        Unit limb-segment axes, distal -> proximal, world frame.
    """

    pelvis_m: np.ndarray
    waist_rot: np.ndarray
    chest_rot: np.ndarray
    axes: np.ndarray


def forward(body: Body, params: PoseParams) -> np.ndarray:
    """The 15 joints (F, 15, 3), metres, of poses ``params`` of ``body`` (contract order)."""
    p2 = np.asarray(params.pelvis_m, dtype=float)
    Rw, Rc, a = params.waist_rot, params.chest_rot, params.axes
    F = p2.shape[0]
    out = np.empty((F, len(JOINTS), 3))
    navel = p2 + body.h2 * Rw[:, :, 2]
    p1 = navel + body.h1 * Rc[:, :, 2]
    out[:, J["pelvis"]] = p2
    out[:, J["navel"]] = navel
    out[:, J["neck"]] = p1
    l, w = body.shoulder_half, body.hip_half
    roots = {
        "left_shoulder": p1 + l * Rc[:, :, 0], "right_shoulder": p1 - l * Rc[:, :, 0],
        "left_hip": p2 + w * Rw[:, :, 0], "right_hip": p2 - w * Rw[:, :, 0],
    }
    lengths = body.limb_lengths()  # (4, 2): distal, proximal
    chains = (("left_shoulder", "left_elbow", "left_wrist"), ("right_shoulder", "right_elbow", "right_wrist"),
              ("left_hip", "left_knee", "left_ankle"), ("right_hip", "right_knee", "right_ankle"))
    for k, (root, mid, end) in enumerate(chains):
        out[:, J[root]] = roots[root]
        out[:, J[mid]] = roots[root] - lengths[k, 1] * a[:, 2 * k + 1]
        out[:, J[end]] = out[:, J[mid]] - lengths[k, 0] * a[:, 2 * k]
    return out


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def limb_axes(chest_rot: np.ndarray, waist_rot: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Segment axes (F, 8, 3) from anatomical angles (F, 4, 4), radians.

    ``angles[:, k] = (flexion, abduction, rotation, bend)`` of limb k (arms in the chest frame,
    legs in the waist frame): flexion swings the proximal segment forward from hanging straight
    down, abduction swings it outward, ``rotation`` turns the bend plane about the segment, and
    ``bend`` is the elbow / knee angle (elbows bend forward/inward, knees backward).
    """
    F = angles.shape[0]
    axes = np.empty((F, 8, 3))
    for k in range(4):
        frame = chest_rot if k < 2 else waist_rot
        side = 1.0 if k % 2 == 0 else -1.0  # left limbs abduct towards +x
        flex, abd, twist, bend = (angles[:, k, i] for i in range(4))
        # Local (part frame) direction proximal -> distal: down, swung forward then outward.
        down = np.stack([side * np.sin(abd) * np.cos(flex), np.sin(flex) * np.cos(abd), -np.cos(flex) * np.cos(abd)], -1)
        down = _unit(down)
        # Bend direction: forward for elbows, backward for knees, turned by `twist` about the segment.
        pref = np.array([0.0, 1.0, 0.0]) if k < 2 else np.array([0.0, -1.0, 0.0])
        b0 = _unit(pref - (down @ pref)[:, None] * down)
        b1 = np.cross(down, b0)
        bdir = np.cos(twist)[:, None] * b0 + side * np.sin(twist)[:, None] * b1
        lower = np.cos(bend)[:, None] * down + np.sin(bend)[:, None] * bdir
        axes[:, 2 * k + 1] = -np.einsum("fij,fj->fi", frame, down)   # distal -> proximal
        axes[:, 2 * k] = -np.einsum("fij,fj->fi", frame, lower)
    return axes


def _abs_cos_phi(body: Body, rel: np.ndarray) -> np.ndarray:
    """|cos phi| of §2.3 (mid-plane line vs. connection plane) for chest-in-waist rotations (n, 3, 3)."""
    n1, n2 = rel[:, :, 0], np.array([1.0, 0.0, 0.0])
    d = body.h2 * np.array([0.0, 0.0, 1.0]) + body.h1 * rel[:, :, 2]  # p1 - p2, waist frame
    m = np.cross(n1, n2)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.einsum("ni,ni->n", m, d) / (np.linalg.norm(m, axis=-1) * np.linalg.norm(d, axis=-1))
    return np.abs(np.nan_to_num(c, nan=0.0))


def sample_poses(body: Body, n: int, rng: np.random.Generator, posture: str = "mixed",
                 *, straight_limbs: float = 0.05) -> tuple[PoseParams, np.ndarray]:
    """Random poses within human ranges, and their posture labels (n,) str.

    ``posture``: one of :data:`solver.names.POSTURES` or ``"mixed"`` (a third each).
    ``upright``: chest and waist share their left axis (n1 = n2; bowing allowed);
    ``lateral``: the chest leans sideways relative to the waist (no twist, no relative bow);
    ``twisted``: a relative twist of 15-50 degrees plus lean and bow, redrawn where the paper's
    line/plane test would call it lateral (|cos phi| < 0.1).
    ``straight_limbs`` is the share of limbs drawn fully straight (the §2.2.3 fallback).
    """
    if posture == "mixed":
        labels = rng.choice(np.array(POSTURES, dtype=object), size=n)
    elif posture in POSTURES:
        labels = np.full(n, posture, dtype=object)
    else:
        raise ValueError(f"unknown posture {posture!r}")
    deg = np.pi / 180.0
    yaw = rng.uniform(0, 2 * np.pi, n)
    tilt = rng.uniform(-8, 8, n) * deg
    roll = rng.uniform(-5, 5, n) * deg
    Rw = rot_z(yaw) @ rot_x(tilt) @ rot_y(roll)
    twist = np.where(labels == "twisted", rng.choice([-1, 1], n) * rng.uniform(15, 50, n), 0.0) * deg
    lean = np.where(labels == "upright", 0.0, rng.choice([-1, 1], n) * rng.uniform(8, 30, n)) * deg
    bow = np.where(labels == "lateral", 0.0, rng.uniform(-10, 45, n)) * deg
    # Chest relative to waist: bow is a rotation about the left axis (x) tipping z forward (+y).
    Rrel = rot_z(twist) @ rot_y(lean) @ rot_x(-bow)
    # A twist whose mid-plane line happens to lie almost in the connection plane (|cos phi| small,
    # about 1 frame in 20,000) is "lateral" by the paper's own test (§2.3): redraw those so that
    # the label matches the paper's classification with a margin (extra draws only when needed).
    bad = (labels == "twisted") & (_abs_cos_phi(body, Rrel) < 0.1)
    while np.any(bad):
        k = int(bad.sum())
        tw = rng.choice([-1, 1], k) * rng.uniform(15, 50, k) * deg
        le = rng.choice([-1, 1], k) * rng.uniform(8, 30, k) * deg
        bo = rng.uniform(-10, 45, k) * deg
        Rrel[bad] = rot_z(tw) @ rot_y(le) @ rot_x(-bo)
        bad = (labels == "twisted") & (_abs_cos_phi(body, Rrel) < 0.1)
    Rc = Rw @ Rrel
    angles = np.empty((n, 4, 4))
    angles[:, :2, 0] = rng.uniform(-40, 120, (n, 2)) * deg   # shoulder flexion
    angles[:, :2, 1] = rng.uniform(5, 100, (n, 2)) * deg     # shoulder abduction
    angles[:, :2, 2] = rng.uniform(-60, 60, (n, 2)) * deg
    angles[:, :2, 3] = rng.uniform(10, 130, (n, 2)) * deg    # elbow
    angles[:, 2:, 0] = rng.uniform(-20, 70, (n, 2)) * deg    # hip flexion
    angles[:, 2:, 1] = rng.uniform(0, 30, (n, 2)) * deg      # hip abduction
    angles[:, 2:, 2] = rng.uniform(-20, 20, (n, 2)) * deg
    angles[:, 2:, 3] = rng.uniform(5, 100, (n, 2)) * deg     # knee
    straight = rng.random((n, 4)) < straight_limbs
    angles[:, :, 3] = np.where(straight, 0.0, angles[:, :, 3])
    axes = limb_axes(Rc, Rw, angles)
    pelvis = np.stack([rng.uniform(-0.5, 0.5, n), rng.uniform(-0.5, 0.5, n),
                       np.full(n, float(body.upper_leg.mean() + body.lower_leg.mean()) * 0.95)], -1)
    # The contract's floor is z = 0: a flexed hip or knee would put the feet below it at this
    # pelvis height (no extra random draws).
    return above_floor(body, PoseParams(pelvis, Rw, Rc, axes)), labels


def above_floor(body: Body, params: PoseParams) -> PoseParams:
    """``params`` with each frame raised (pelvis z only) until its lower ankle is at least
    :data:`FLOOR_ANKLE_FRACTION` of the lower leg above the floor z = 0 (frames already there
    unchanged): poses are physically valid, their feet on or above the contract's floor."""
    ankles = forward(body, params)[:, [J["left_ankle"], J["right_ankle"]], 2]
    floor = FLOOR_ANKLE_FRACTION * np.asarray(body.lower_leg, float)[None, :]  # (1, 2) per leg
    pelvis = np.array(params.pelvis_m, dtype=float)
    pelvis[:, 2] += np.maximum(0.0, (floor - ankles).max(1))
    return PoseParams(pelvis, params.waist_rot, params.chest_rot, params.axes)


__all__ = ["FLOOR_ANKLE_FRACTION", "PoseParams", "above_floor", "forward", "limb_axes", "sample_poses", "rot_x", "rot_y", "rot_z"]
