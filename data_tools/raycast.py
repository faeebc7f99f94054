"""Images of the subject in the room by ray casting (open3d ``RaycastingScene``, CPU).

Per camera, once: the viewing ray of every raw (distorted) pixel centre, from
:meth:`solver.camera.Camera.undistort` (so lens distortion is exact), and the background plate
(the empty room, 2 x 2 supersampled). Per frame: one scene holding the subject's mesh; for each
camera only the rays inside the subject's projected bounding box are cast (the room is static and
always behind the subject), so the exact silhouette is the set of pixels whose ray hits the mesh.
Shading: per-part colours, Lambert + ambient from one point light, the subject's shadow on the
floor and on itself (shadow rays toward the light), then exposure flicker and sensor noise.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np
import open3d as o3d

from solver.camera import Camera, Rig

from .room import FLOOR, Room

_O3C = o3d.core
_NOISE_MARGIN = 128  # pixels: the noise pool is this much larger than an image


@dataclass(frozen=True)
class Effects:
    """Switches and strengths of the image effects (all on by default)."""

    shadows: bool = True
    noise: bool = True
    flicker: bool = True
    texture: bool = True
    noise_sigma: float = 2.0      # grey levels, per channel
    flicker_amount: float = 0.02  # relative exposure change
    antialias: bool = True        # the subject's edge pixels blend with the room (inside the mask only)
    camera_response: bool = True  # per-camera gain and white balance
    supersample: int = 2          # background plate: n x n rays per pixel
    plate_blur_px: float = 0.9    # background plate: Gaussian blur, pixels


@dataclass(frozen=True, eq=False)
class View:
    """One camera's cached rays and empty-room images.

    Attributes
    ----------
    dirs : (H, W, 3) float32
        Unit world directions of the pixel-centre rays (distortion included).
    plate : (H, W, 3) uint8
        The empty room, BGR.
    plate_shadowed : (H, W, 3) uint8
        The same with the point light blocked (ambient only): the colour of a shadow.
    floor_points : (H, W, 3) float32
        Where each pixel's ray meets the floor; NaN where it meets something else first.
    gain : (3,) float64
        The camera's response (exposure x white balance, BGR), already applied to the plates.
    """

    camera: Camera
    dirs: np.ndarray
    plate: np.ndarray
    plate_shadowed: np.ndarray
    floor_points: np.ndarray
    gain: np.ndarray = field(default_factory=lambda: np.ones(3))
    floor_valid: np.ndarray = field(init=False, repr=False)
    ddir: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "floor_valid", np.isfinite(self.floor_points[..., 0]).ravel())
        # d(direction)/du and /dv per pixel, for sub-pixel rays at the subject's edges.
        grads = np.stack([np.gradient(self.dirs, axis=1), np.gradient(self.dirs, axis=0)])
        object.__setattr__(self, "ddir", grads.reshape(2, -1, 3).astype(np.float32))


@dataclass
class StageTimes:
    """Seconds spent per stage, accumulated."""

    raycast: float = 0.0
    shading: float = 0.0
    compose: float = 0.0
    calls: int = 0
    extra: dict = field(default_factory=dict)


def pixel_rays(camera: Camera, offsets: np.ndarray | None = None) -> np.ndarray:
    """Unit world ray directions (H, W, 3) float64 of the raw pixel centres of ``camera``.

    With ``offsets`` (S, 2) pixel offsets, (S + 1, H, W, 3): first the centres, then the offsets;
    the normalised coordinates are undistorted exactly at the centres and moved by the local
    Jacobian to the offsets (the distortion is smooth at sub-pixel scale).
    """
    w, h = camera.size
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    xy = camera.undistort(np.stack([u, v], -1))
    if offsets is None:
        stack = xy[None]
    else:
        offsets = np.concatenate([np.zeros((1, 2)), np.asarray(offsets, float)])
        dx = np.gradient(xy, axis=1)  # d(xy)/du
        dy = np.gradient(xy, axis=0)  # d(xy)/dv
        stack = np.stack([xy + o[0] * dx + o[1] * dy for o in np.asarray(offsets, float)])
    d = np.concatenate([stack, np.ones(stack.shape[:-1] + (1,))], -1) @ camera.R
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return d if offsets is not None else d[0]


def _rays_tensor(origin: np.ndarray, dirs: np.ndarray) -> "o3d.core.Tensor":
    o = np.broadcast_to(np.asarray(origin, np.float32), dirs.shape)
    return _O3C.Tensor(np.ascontiguousarray(np.concatenate([o, dirs.astype(np.float32, copy=False)], -1)))


def room_scene(room: Room) -> tuple["o3d.t.geometry.RaycastingScene", dict[int, int]]:
    """The room's ray-casting scene and a map geometry id -> surface kind."""
    scene = o3d.t.geometry.RaycastingScene()
    kinds = {}
    for kind, v, t in room.meshes():
        gid = scene.add_triangles(_O3C.Tensor(v), _O3C.Tensor(t))
        kinds[int(gid)] = kind
    return scene, kinds


def make_view(camera: Camera, room: Room, effects: Effects, scene=None, kinds=None,
              gain: np.ndarray | None = None) -> View:
    """Cast one camera's view of the empty room: rays, plate, shadow colours, floor points."""
    gain = np.ones(3) if gain is None else np.asarray(gain, float)
    if scene is None:
        scene, kinds = room_scene(room)
    n = max(1, effects.supersample)
    grid = (np.arange(n) + 0.5) / n - 0.5
    offsets = np.array([[a, b] for b in grid for a in grid])
    both = pixel_rays(camera, offsets)                # (1 + S, H, W, 3)
    centre, dirs_all = both[0], both[1:]
    lit = np.zeros(centre.shape, np.float64)
    amb = np.zeros(centre.shape, np.float64)
    lut = np.full(max(kinds) + 1, -1, np.int64)
    for gid, kind in kinds.items():
        lut[gid] = kind
    light = room.light
    floor_pts = np.full(centre.shape, np.nan, np.float32)
    for s, dirs in enumerate(list(dirs_all) + [centre]):
        hit = scene.cast_rays(_rays_tensor(camera.center, dirs))
        t = hit["t_hit"].numpy().astype(np.float64)
        gid = hit["geometry_ids"].numpy().astype(np.int64)
        ok = np.isfinite(t)
        kind = np.where(ok, lut[np.where(ok, gid, 0)], -1)
        pts = camera.center + dirs * np.where(ok, t, 0.0)[..., None]
        if s == len(dirs_all):  # the centre ray: where the floor is, for the subject's shadow
            floor_pts[kind == FLOOR] = pts[kind == FLOOR]
            break
        nrm = hit["primitive_normals"].numpy().astype(np.float64)
        nrm = np.where((np.sum(nrm * dirs, -1) > 0)[..., None], -nrm, nrm)
        alb = room.albedo(kind.ravel(), pts.reshape(-1, 3)).reshape(pts.shape).astype(np.float64)
        if not effects.texture:
            alb = _flat_albedo(room, kind)
        f = light.shade(pts.reshape(-1, 3), nrm.reshape(-1, 3)).reshape(kind.shape)
        lit += alb * f[..., None]
        amb += alb * light.ambient
    S = len(dirs_all)
    # A slight optical blur of the room (lenses are not perfectly sharp; it also keeps fine
    # texture from aliasing and from costing the video encoder most of its bits).
    lit, amb = lit * gain, amb * gain
    lit = cv2.GaussianBlur((lit / S).astype(np.float32), (0, 0), effects.plate_blur_px) if effects.plate_blur_px > 0 else lit / S
    amb = cv2.GaussianBlur((amb / S).astype(np.float32), (0, 0), effects.plate_blur_px) if effects.plate_blur_px > 0 else amb / S
    plate = np.clip(lit * 255.0, 0, 255).round().astype(np.uint8)
    shadowed = np.clip(amb * 255.0, 0, 255).round().astype(np.uint8)
    return View(camera, centre.astype(np.float32), plate, shadowed, floor_pts, gain)


def _flat_albedo(room: Room, kind: np.ndarray) -> np.ndarray:
    """Untextured albedo: the mean colour of each surface's texture."""
    table = [room.floor_texture.reshape(-1, 3).mean(0) / 255.0, room.ceiling_colour]
    table += [t.reshape(-1, 3).mean(0) / 255.0 for t in room.wall_textures]
    table += list(room.box_colours)
    table = np.asarray(table, np.float64)
    return table[np.clip(kind, 0, len(table) - 1)]


@dataclass(frozen=True, eq=False)
class RenderedView:
    """One camera's image of one frame.

    Attributes
    ----------
    image : (H, W, 3) uint8
        BGR, with every effect switched on.
    mask : (H, W) bool
        The exact silhouette: pixels whose centre ray hits the subject.
    shadow : (H, W) bool
        Floor pixels darkened by the subject's shadow (outside the mask).
    """

    image: np.ndarray
    mask: np.ndarray
    shadow: np.ndarray


class Renderer:
    """Renders frames of a subject mesh in every camera of a rig (see the module docstring).

    Parameters
    ----------
    rig, room, effects
        The cameras, the room around them, the effect switches.
    rng : numpy Generator
        Source of sensor noise and exposure flicker.
    fps : float
        Frame rate (the flicker's time scale).
    """

    def __init__(self, rig: Rig, room: Room, effects: Effects, rng: np.random.Generator, fps: float = 30.0) -> None:
        self.rig, self.room, self.effects, self.fps = rig, room, effects, fps
        scene, kinds = room_scene(room)
        gains = np.ones((len(rig), 3))
        if effects.camera_response:
            gains = rng.uniform(0.9, 1.1, (len(rig), 1)) * rng.uniform(0.95, 1.05, (len(rig), 3))
        self.views = [make_view(c, room, effects, scene, kinds, g) for c, g in zip(rig.cameras, gains)]
        self.times = StageTimes()
        self._rng = rng
        self._noise: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self._flicker_phase = rng.uniform(0, 2 * np.pi, len(rig))
        self._flicker_freq = rng.uniform(0.3, 1.5, len(rig))
        self._frame = 0

    def _noise_pool(self, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
        key = (h, w)
        if key not in self._noise:
            # One pool read at random offsets (16,384 of them): independent-looking noise per frame
            # at the cost of one addition.
            n = self._rng.normal(0.0, self.effects.noise_sigma, (h + _NOISE_MARGIN, w + _NOISE_MARGIN, 3))
            n = np.rint(n).clip(-255, 255)
            self._noise[key] = (np.maximum(n, 0).astype(np.uint8), np.maximum(-n, 0).astype(np.uint8))
        return self._noise[key]

    @staticmethod
    def _coverage(camera: Camera, points: np.ndarray, starts: np.ndarray, pad: int) -> np.ndarray:
        """(H, W) bool: a superset of the image of the mesh pieces ``points[starts[k]:starts[k+1]]``.

        Each piece is convex, so its image lies in the convex hull of its projected vertices
        (distortion bends edges by far less than ``pad`` pixels, which the dilation covers).
        """
        w, h = camera.size
        cov = np.zeros((h, w), np.uint8)
        # OpenCV's projectPoints: the same camera model as Camera.project, ten times faster; the
        # subject is always in front of every camera (rigs are fitted to it).
        px = cv2.projectPoints(np.ascontiguousarray(points, np.float64), camera.rotation, camera.translation,
                               camera.matrix, camera.distortion)[0].reshape(-1, 2)
        finite = np.isfinite(px[:, 0]) & np.isfinite(px[:, 1])
        all_finite = bool(finite.all())
        px = np.clip(np.where(finite[:, None], px, 0.0), -4 * w, 4 * w).astype(np.float32)
        for a, b in zip(starts[:-1], starts[1:]):
            q = px[a:b] if all_finite else px[a:b][finite[a:b]]
            if len(q) < 3:
                continue
            hull = cv2.convexHull(q)
            # One polygon per call: fillPoly of several overlapping polygons leaves holes.
            cv2.fillConvexPoly(cov, np.rint(hull * 16).astype(np.int32), 1, lineType=cv2.LINE_8, shift=4)
        cov = cv2.dilate(cov, np.ones((2 * pad + 1, 2 * pad + 1), np.uint8))
        return cov.astype(bool)

    @staticmethod
    def _floor_coverage(camera: Camera, floor_points: np.ndarray, starts: np.ndarray, pad: int) -> np.ndarray:
        """Like :meth:`_coverage` for points on the floor (z = 0): the hull is taken on the floor
        first (a convex polygon of a plane stays convex in the image), and only its corners are
        projected."""
        corners = []
        for a, b in zip(starts[:-1], starts[1:]):
            q = floor_points[a:b, :2].astype(np.float32)
            if len(q) >= 3:
                corners.append(cv2.convexHull(q)[:, 0])
        if not corners:
            return np.zeros(camera.size[::-1], bool)
        sizes = np.cumsum([0] + [len(c) for c in corners])
        pts = np.concatenate(corners).astype(np.float64)
        pts = np.concatenate([pts, np.zeros((len(pts), 1))], 1)
        return Renderer._coverage(camera, pts, sizes, pad)

    def render(self, vertices: np.ndarray, normals: np.ndarray, triangles: np.ndarray,
               colours: np.ndarray, part_starts: np.ndarray | None = None) -> list[RenderedView]:
        """One frame in every camera.

        Parameters
        ----------
        vertices, normals : (V, 3) float64
            World positions (metres) and unit vertex normals of the subject's mesh.
        triangles : (T, 3) uint32
        colours : (T, 3) float64
            BGR albedo in [0, 1] per triangle.
        part_starts : (P + 1,) int, optional
            Vertex ranges of convex pieces (:attr:`data_tools.figure.Figure.part_starts`): only
            rays inside their projected hulls are cast. Default: the whole mesh's bounding box.
        """
        eff, light = self.effects, self.room.light
        if part_starts is None:
            part_starts = np.array([0, len(vertices)])
        t0 = time.perf_counter()
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(_O3C.Tensor(vertices.astype(np.float32)), _O3C.Tensor(triangles))
        t1 = time.perf_counter()
        # Primary rays of every camera in one batch, only where the subject can be.
        idx, rays = [], []
        for view in self.views:
            cov = self._coverage(view.camera, vertices, part_starts, 2)
            i = np.flatnonzero(cov)
            idx.append(i)
            d = view.dirs.reshape(-1, 3)[i]
            rays.append(np.concatenate([np.broadcast_to(view.camera.center.astype(np.float32), d.shape), d], -1))
        t2 = time.perf_counter()
        res = scene.cast_rays(_O3C.Tensor(np.concatenate(rays)))
        t_hit, prim_all, uv_all = res["t_hit"].numpy(), res["primitive_ids"].numpy(), res["primitive_uvs"].numpy()
        t3 = time.perf_counter()
        # Shading, and the shadow rays (self-shadow and the floor) of every camera.
        splits = np.cumsum([0] + [len(i) for i in idx])
        per_view, shadow_rays = [], []
        Lz = light.position[2]
        below = vertices[:, 2] < Lz - 1e-3
        footprint = light.position + (vertices - light.position) * (Lz / np.where(below, Lz - vertices[:, 2], 1.0))[:, None]
        for ci, view in enumerate(self.views):
            cam = view.camera
            sl = slice(splits[ci], splits[ci + 1])
            hit = np.isfinite(t_hit[sl])
            pix = idx[ci][hit]
            prim = prim_all[sl][hit]
            uv = uv_all[sl][hit].astype(np.float64)
            tri = triangles[prim]
            w0 = (1.0 - uv[:, 0] - uv[:, 1])[:, None]
            n = w0 * normals[tri[:, 0]] + uv[:, :1] * normals[tri[:, 1]] + uv[:, 1:] * normals[tri[:, 2]]
            n /= np.linalg.norm(n, axis=-1, keepdims=True)
            d = view.dirs.reshape(-1, 3)[pix].astype(np.float64)
            p = cam.center + d * t_hit[sl][hit][:, None].astype(np.float64)
            f = light.shade(p, n)
            lit = f > light.ambient + 1e-6
            item = {"pix": pix, "prim": prim, "f": f, "lit": np.flatnonzero(lit), "floor": None}
            if eff.shadows:
                o = p[lit] + n[lit] * 2e-3
                shadow_rays.append(np.concatenate([o, light.position - o], -1))
                w, h = cam.size
                body = np.zeros(h * w, bool)
                body[pix] = True
                cand = self._floor_coverage(cam, footprint, part_starts, 1).ravel()
                cand &= view.floor_valid & ~body
                fi = np.flatnonzero(cand)
                fo = view.floor_points.reshape(-1, 3)[fi].astype(np.float64)
                shadow_rays.append(np.concatenate([fo, light.position - fo], -1))
                item["floor"] = fi
            per_view.append(item)
        # Edge pixels (in the mask, next to its outside): 4 sub-pixel rays each measure how much
        # of the pixel the subject covers; the rest of the pixel shows the room.
        edge_rays = []
        if eff.antialias:
            sub = np.array([[-0.25, -0.25], [0.25, -0.25], [-0.25, 0.25], [0.25, 0.25]], np.float32)
            for view, item in zip(self.views, per_view):
                w, h = view.camera.size
                pix = item["pix"]
                if len(pix) == 0:
                    item["edge"] = pix
                    continue
                rows, cols = pix // w, pix % w  # within the silhouette's bounding box, 1 px border
                r0, c0 = max(int(rows.min()) - 1, 0), max(int(cols.min()) - 1, 0)
                r1, c1 = min(int(rows.max()) + 2, h), min(int(cols.max()) + 2, w)
                m = np.zeros((r1 - r0, c1 - c0), np.uint8)
                m[rows - r0, cols - c0] = 1
                er, ec = np.nonzero(m & (cv2.erode(m, np.ones((3, 3), np.uint8), borderValue=1) ^ 1))
                edge = np.sort((er + r0) * w + (ec + c0))
                item["edge"] = edge
                d = view.dirs.reshape(-1, 3)[edge]
                du, dv = view.ddir[0][edge], view.ddir[1][edge]
                dd = (d[None] + sub[:, 0, None, None] * du[None] + sub[:, 1, None, None] * dv[None]).reshape(-1, 3)
                edge_rays.append(np.concatenate([np.broadcast_to(view.camera.center.astype(np.float32), dd.shape), dd], -1))
        t4 = time.perf_counter()
        edge_hit = None
        if edge_rays:
            edge_hit = scene.test_occlusions(_O3C.Tensor(np.ascontiguousarray(np.concatenate(edge_rays), np.float32))).numpy()
        occ_all = None
        if shadow_rays:
            occ_all = scene.test_occlusions(_O3C.Tensor(np.concatenate(shadow_rays).astype(np.float32)),
                                            tnear=1e-4, tfar=1.0).numpy()
        t5 = time.perf_counter()
        out, k, ke = [], 0, 0
        for ci, (view, item) in enumerate(zip(self.views, per_view)):
            cam = view.camera
            w, h = cam.size
            f = item["f"]
            shadow = np.zeros(h * w, bool)
            image = view.plate.reshape(-1, 3).copy()
            if occ_all is not None:
                nl = len(item["lit"])
                f[item["lit"][occ_all[k:k + nl]]] = light.ambient  # the light is blocked by the body
                k += nl
                nf = len(item["floor"])
                dark = item["floor"][occ_all[k:k + nf]]
                k += nf
                shadow[dark] = True
                image[dark] = view.plate_shadowed.reshape(-1, 3)[dark]
            rgb = colours[item["prim"]] * (f[:, None] * 255.0) * view.gain
            if edge_hit is not None and len(item["edge"]):
                ne = len(item["edge"])
                cover = (1.0 + edge_hit[ke:ke + 4 * ne].reshape(4, ne).sum(0)) / 5.0  # centre + 4 sub-rays
                ke += 4 * ne
                pos = np.searchsorted(item["pix"], item["edge"])  # pix is sorted (flatnonzero)
                rgb[pos] = rgb[pos] * cover[:, None] + image[item["edge"]] * (1.0 - cover[:, None])
            image[item["pix"]] = np.clip(rgb, 0, 255).round().astype(np.uint8)
            image = image.reshape(h, w, 3)
            mask = np.zeros(h * w, bool)
            mask[item["pix"]] = True
            if eff.flicker:
                g = 1.0 + eff.flicker_amount * (0.7 * np.sin(2 * np.pi * self._flicker_freq[ci] * self._frame / self.fps
                                                              + self._flicker_phase[ci]) + 0.3 * self._rng.uniform(-1, 1))
                image = cv2.LUT(image, np.clip(np.arange(256) * g, 0, 255).round().astype(np.uint8))
            if eff.noise and eff.noise_sigma > 0:
                pos, neg = self._noise_pool(h, w)
                y, x = self._rng.integers(0, _NOISE_MARGIN, 2)
                image = cv2.subtract(cv2.add(image, pos[y:y + h, x:x + w]), neg[y:y + h, x:x + w])
            out.append(RenderedView(image, mask.reshape(h, w), shadow.reshape(h, w)))
        t6 = time.perf_counter()
        self.times.raycast += (t1 - t0) + (t3 - t2) + (t5 - t4)
        self.times.shading += (t2 - t1) + (t4 - t3)
        self.times.compose += t6 - t5
        self.times.calls += 1
        self._frame += 1
        return out


__all__ = ["Effects", "View", "RenderedView", "Renderer", "StageTimes", "pixel_rays", "make_view", "room_scene"]
