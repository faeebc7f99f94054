"""A person-shaped triangle mesh that moves exactly as the paper's body model (§2.1.1).

Every piece of the mesh is rigidly attached to one *driver* frame of the kinematics:

- chest (neck, head): the chest frame (origin the navel, columns left / forward / up);
- waist: the waist frame (origin the pelvis p2);
- each of the 8 limb segments: a frame whose z axis is the segment's axis (distal -> proximal),
  origin the distal joint. Segments are surfaces of revolution about that axis (tapered tubes
  closed by spheres at the joints), so the 3D axis is the centre line of the part and the 2D
  centre line of its silhouette is the projected axis;
- the 2 feet: origin the ankle, z along the shank, y the waist's forward direction made
  perpendicular to the shank (a foot at a right angle to the lower leg, toes forward).

The template is built once per subject (:class:`Figure`); :meth:`Figure.vertices` places it for
each frame from the joints of :func:`data_tools.kinematics.forward`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.body import Body
from solver.names import JOINT_INDEX as J
from solver.names import SEGMENT_JOINT_INDEX

from .bodies import Look
from .kinematics import PoseParams, forward

# Drivers: 0 chest, 1 waist, 2..9 segments (SEGMENTS order), 10 left foot, 11 right foot.
CHEST, WAIST, SEG0, LFOOT, RFOOT = 0, 1, 2, 10, 11
N_DRIVERS = 12

COLOUR_KEYS = ("shirt", "sleeve", "trousers", "shin", "skin", "shoes", "hair")


def _grid_triangles(rows: int, cols: int, wrap: bool = True) -> np.ndarray:
    r, c = np.meshgrid(np.arange(rows - 1), np.arange(cols if wrap else cols - 1), indexing="ij")
    c1 = (c + 1) % cols
    a, b, d, e = r * cols + c, (r + 1) * cols + c, (r + 1) * cols + c1, r * cols + c1
    return np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, e], -1).reshape(-1, 3)])


def _signed_pow(x: np.ndarray, e: float) -> np.ndarray:
    return np.sign(x) * np.abs(x) ** e


def superellipsoid(center: np.ndarray, radii: np.ndarray, e1: float = 1.0, e2: float = 1.0, *,
                   rows: int = 16, cols: int = 24, taper: tuple[float, float] = (1.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (N, 3) and triangles (T, 3) of a superellipsoid ``(e1, e2)`` (1, 1 = ellipsoid).

    ``taper = (bottom, top)`` scales x linearly from the bottom to the top (a torso wider at
    the shoulders than at the waist).
    """
    eta = np.linspace(-np.pi / 2, np.pi / 2, rows)
    om = np.linspace(-np.pi, np.pi, cols, endpoint=False)
    ce, se = np.cos(eta)[:, None], np.sin(eta)[:, None]
    co, so = np.cos(om)[None, :], np.sin(om)[None, :]
    x = radii[0] * _signed_pow(ce, e1) * _signed_pow(co, e2)
    y = radii[1] * _signed_pow(ce, e1) * _signed_pow(so, e2)
    z = radii[2] * _signed_pow(se, e1) * np.ones_like(co)
    t = (z / radii[2] + 1.0) / 2.0
    x = x * (taper[0] + (taper[1] - taper[0]) * t)
    v = np.stack([x, y, z], -1).reshape(-1, 3) + center
    return v, _grid_triangles(rows, cols)


def tube(length: float, radii: tuple[float, float, float], *, rows: int = 9, cols: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """An open surface of revolution about +z from z = 0 to ``length``.

    ``radii = (at z=0, middle, at z=length)``, interpolated by a parabola: the axis is exactly
    the centre line.
    """
    t = np.linspace(0.0, 1.0, rows)
    r0, rm, r1 = radii
    r = r0 * (1 - t) * (1 - 2 * t) + 4 * rm * t * (1 - t) + r1 * t * (2 * t - 1)
    om = np.linspace(0, 2 * np.pi, cols, endpoint=False)
    v = np.stack([r[:, None] * np.cos(om)[None], r[:, None] * np.sin(om)[None],
                  np.broadcast_to(length * t[:, None], (rows, cols))], -1).reshape(-1, 3)
    return v, _grid_triangles(rows, cols)


def _vertex_normals(v: np.ndarray, tri: np.ndarray) -> np.ndarray:
    fn = np.cross(v[tri[:, 1]] - v[tri[:, 0]], v[tri[:, 2]] - v[tri[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, tri[:, k], fn)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(norm > 0, norm, 1.0)


@dataclass(frozen=True, eq=False)
class Figure:
    """The mesh template of one subject.

    Attributes
    ----------
    local : (V, 3) float64
        Vertices in their driver's frame, metres.
    local_normals : (V, 3) float64
        Unit outward vertex normals in the driver's frame.
    driver : (V,) int64
        Driver index of each vertex (see the module docstring).
    triangles : (T, 3) uint32
        Vertex indices, counter-clockwise seen from outside.
    colour_index : (T,) int64
        Index into :data:`COLOUR_KEYS` per triangle.
    part_starts : (P + 1,) int64
        Vertex index ranges of the convex pieces (torso parts, tubes, spheres, hands, feet): piece
        ``k`` is ``local[part_starts[k]:part_starts[k + 1]]`` (for conservative image coverage).
    """

    body: Body
    look: Look
    local: np.ndarray
    local_normals: np.ndarray
    driver: np.ndarray
    triangles: np.ndarray
    colour_index: np.ndarray
    part_starts: np.ndarray

    @property
    def n_vertices(self) -> int:
        return int(self.local.shape[0])

    def palette(self) -> np.ndarray:
        """(K, 3) float64 BGR colours in [0, 1], :data:`COLOUR_KEYS` order."""
        return np.stack([np.asarray(self.look.colours[k], float) for k in COLOUR_KEYS])

    def frames(self, params: PoseParams, joints_m: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Driver rotations (F, 12, 3, 3) (columns = axes) and origins (F, 12, 3), world, metres."""
        if joints_m is None:
            joints_m = forward(self.body, params)
        F = joints_m.shape[0]
        R = np.empty((F, N_DRIVERS, 3, 3))
        o = np.empty((F, N_DRIVERS, 3))
        R[:, CHEST], o[:, CHEST] = params.chest_rot, joints_m[:, J["navel"]]
        R[:, WAIST], o[:, WAIST] = params.waist_rot, joints_m[:, J["pelvis"]]
        for s, (d, p) in enumerate(SEGMENT_JOINT_INDEX):
            z = params.axes[:, s]
            ref = (params.chest_rot if s < 4 else params.waist_rot)[:, :, 0]
            x = ref - np.sum(ref * z, -1, keepdims=True) * z
            alt = (params.chest_rot if s < 4 else params.waist_rot)[:, :, 1]
            weak = np.linalg.norm(x, axis=-1) < 1e-6
            x = np.where(weak[:, None], alt - np.sum(alt * z, -1, keepdims=True) * z, x)
            x /= np.linalg.norm(x, axis=-1, keepdims=True)
            R[:, SEG0 + s] = np.stack([x, np.cross(z, x), z], -1)
            o[:, SEG0 + s] = joints_m[:, d]
        fwd = params.waist_rot[:, :, 1]
        for drv, seg, ankle in ((LFOOT, 4, "left_ankle"), (RFOOT, 6, "right_ankle")):
            z = params.axes[:, seg]
            y = fwd - np.sum(fwd * z, -1, keepdims=True) * z
            y /= np.linalg.norm(y, axis=-1, keepdims=True)
            R[:, drv] = np.stack([np.cross(y, z), y, z], -1)
            o[:, drv] = joints_m[:, J[ankle]]
        return R, o

    def vertices(self, R: np.ndarray, o: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World vertices (V, 3) and unit normals (V, 3) of one frame's drivers ``R`` (12, 3, 3), ``o`` (12, 3)."""
        Rv = R[self.driver]
        v = np.einsum("vij,vj->vi", Rv, self.local) + o[self.driver]
        n = np.einsum("vij,vj->vi", Rv, self.local_normals)
        return v, n

    def lowest_z(self, params: PoseParams) -> np.ndarray:
        """(F,) lowest vertex height of each frame, metres."""
        R, o = self.frames(params)
        sel = np.isin(self.driver, (LFOOT, RFOOT, SEG0 + 4, SEG0 + 6, SEG0, SEG0 + 2))
        loc = self.local[sel]
        drv = self.driver[sel]
        z = np.einsum("fvj,vj->fv", R[:, drv, 2, :], loc) + o[:, drv, 2]
        return z.min(axis=1)


def build_figure(body: Body, look: Look) -> Figure:
    """The mesh template of a subject (about 6,000 triangles)."""
    parts: list[tuple[np.ndarray, np.ndarray, int, int]] = []  # vertices, triangles, driver, colour

    def add(vt: tuple[np.ndarray, np.ndarray], driver: int, colour: str) -> None:
        parts.append((vt[0], vt[1], driver, COLOUR_KEYS.index(colour)))

    l, w, h1, h2 = body.shoulder_half, body.hip_half, body.h1, body.h2
    rad = look.limb_radii
    # Chest: from just below the navel to above the shoulder line, widest at the shoulders.
    z0, z1 = -0.05, h1 + 0.055
    add(superellipsoid(np.array([0, 0, (z0 + z1) / 2]), np.array([l + 0.02, look.chest_depth, (z1 - z0) / 2]),
                       0.45, 0.8, rows=18, cols=28, taper=(0.78, 1.0)), CHEST, "shirt")
    # Waist: hips and buttocks below the hip joints, narrowest at the navel.
    z0, z1 = -0.13 * (h2 / 0.2) ** 0.5, h2 + 0.04
    add(superellipsoid(np.array([0, -0.01, (z0 + z1) / 2]), np.array([w + 0.85 * rad[2, 0], look.waist_depth, (z1 - z0) / 2]),
                       0.5, 0.8, rows=16, cols=28, taper=(1.0, 0.82)), WAIST, "trousers")
    # Neck and head, in the chest frame above p1.
    neck_r = 0.052 * look.girth ** 0.5
    nv, nt = tube(0.13, (neck_r, neck_r * 0.95, neck_r * 0.9), rows=4, cols=16)
    add((nv + np.array([0, 0, h1 - 0.03]), nt), CHEST, "skin")
    hr = look.head_radii
    hv, ht = superellipsoid(np.array([0, 0.012, h1 + 0.09 + 0.85 * hr[2]]), hr, 1.0, 1.0, rows=16, cols=22)
    head_centre = np.array([0, 0.012, h1 + 0.09 + 0.85 * hr[2]])
    parts.append((hv, ht, CHEST, -1))  # colour per triangle below (hair on top and back)
    # Limbs: tubes along each segment's axis (distal at z=0), radii from the look.
    lengths = body.segment_lengths()
    kind = (1, 0, 1, 0, 3, 2, 3, 2)  # limb type per segment: lower arm, upper arm, lower leg, upper leg
    colour = ("sleeve", "shirt", "sleeve", "shirt", "shin", "trousers", "shin", "trousers")
    for s in range(8):
        r = rad[kind[s]]
        add(tube(float(lengths[s]), (r[2], r[1], r[0])), SEG0 + s, colour[s])
    # Joint spheres close the tubes: shoulders, elbows, wrists, hips, knees, ankles.
    def sphere(radius: float, z: float, driver: int, col: str) -> None:
        add(superellipsoid(np.array([0, 0, z]), np.full(3, radius), rows=10, cols=16), driver, col)

    for arm in (0, 2):
        sphere(rad[0, 0], float(lengths[arm + 1]), SEG0 + arm + 1, "shirt")               # shoulder
        sphere(max(rad[0, 2], rad[1, 0]), float(lengths[arm]), SEG0 + arm, "sleeve")     # elbow
        sphere(rad[1, 2], 0.0, SEG0 + arm, "sleeve")                                    # wrist
        # Hand: beyond the wrist, along the lower arm's axis.
        hand = float(body.hand[arm // 2])
        add(superellipsoid(np.array([0, 0, -hand / 2]), np.array([0.042, 0.02, hand / 2 + 0.01]) * (hand / 0.09),
                           0.9, 0.9, rows=10, cols=14), SEG0 + arm, "skin")
    for leg in (4, 6):
        sphere(rad[2, 0] * 0.9, float(lengths[leg + 1]), SEG0 + leg + 1, "trousers")     # hip
        sphere(max(rad[2, 2], rad[3, 0]), float(lengths[leg]), SEG0 + leg, "shin")       # knee
        sphere(rad[3, 2], 0.0, SEG0 + leg, "shin")                                       # ankle
        fl, ah = look.foot_length, look.ankle_height
        add(superellipsoid(np.array([0, 0.27 * fl, -ah + 0.04]), np.array([0.047 * fl / 0.255, fl / 2, 0.045]),
                           0.6, 0.8, rows=12, cols=18), LFOOT if leg == 4 else RFOOT, "shoes")

    verts, tris, drv, col, norms = [], [], [], [], []
    offset = 0
    for v, t, d, c in parts:
        n = _vertex_normals(v, t)
        centroid = v.mean(axis=0)
        if np.sum(n * (v - centroid)) < 0:  # make the winding (and so the normals) point outwards
            t = t[:, ::-1]
            n = -n
        if c < 0:  # the head: hair on the top and back
            tc = v[t].mean(axis=1) - head_centre
            c_tri = np.where((tc[:, 2] > 0.25 * hr[2]) | ((tc[:, 1] < -0.3 * hr[1]) & (tc[:, 2] > -0.3 * hr[2])),
                             COLOUR_KEYS.index("hair"), COLOUR_KEYS.index("skin"))
        else:
            c_tri = np.full(len(t), c)
        verts.append(v)
        norms.append(n)
        tris.append(t + offset)
        drv.append(np.full(len(v), d))
        col.append(c_tri)
        offset += len(v)
    starts = np.cumsum([0] + [len(v) for v in verts])
    return Figure(body, look, np.concatenate(verts), np.concatenate(norms), np.concatenate(drv),
                  np.concatenate(tris).astype(np.uint32), np.concatenate(col), starts)


__all__ = ["Figure", "build_figure", "superellipsoid", "tube", "COLOUR_KEYS"]
