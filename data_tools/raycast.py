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


@dataclass(frozen=True)
class Effects:
    """Switches and strengths of the image effects (all on by default)."""

    shadows: bool = True
    noise: bool = True
    flicker: bool = True
    texture: bool = True
    noise_sigma: float = 2.0      # grey levels, per channel
    flicker_amount: float = 0.02  # relative exposure change
    supersample: int = 2          # background plate: n x n rays per pixel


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
    """

    camera: Camera
    dirs: np.ndarray
    plate: np.ndarray
    plate_shadowed: np.ndarray
    floor_points: np.ndarray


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

    With ``offsets`` (S, 2) pixel offsets, (S, H, W, 3): the normalised coordinates are
    undistorted exactly at the centres and moved by the local Jacobian to the offsets (the
    distortion is smooth at sub-pixel scale).
    """
    w, h = camera.size
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    xy = camera.undistort(np.stack([u, v], -1))
    if offsets is None:
        stack = xy[None]
    else:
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


def make_view(camera: Camera, room: Room, effects: Effects, scene=None, kinds=None) -> View:
    """Cast one camera's view of the empty room: rays, plate, shadow colours, floor points."""
    if scene is None:
        scene, kinds = room_scene(room)
    n = max(1, effects.supersample)
    grid = (np.arange(n) + 0.5) / n - 0.5
    offsets = np.array([[a, b] for b in grid for a in grid])
    dirs_all = pixel_rays(camera, offsets)            # (S, H, W, 3)
    centre = pixel_rays(camera)                       # (H, W, 3)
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
    plate = np.clip(lit / S * 255.0, 0, 255).round().astype(np.uint8)
    shadowed = np.clip(amb / S * 255.0, 0, 255).round().astype(np.uint8)
    return View(camera, centre.astype(np.float32), plate, shadowed, floor_pts)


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
        self.views = [make_view(c, room, effects, scene, kinds) for c in rig.cameras]
        self.times = StageTimes()
        self._rng = rng
        self._noise: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self._flicker_phase = rng.uniform(0, 2 * np.pi, len(rig))
        self._flicker_freq = rng.uniform(0.3, 1.5, len(rig))
        self._frame = 0

    def _noise_pool(self, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
        key = (h, w)
        if key not in self._noise:
            n = self._rng.normal(0.0, self.effects.noise_sigma, (h + 48, w + 48, 3))
            n = np.rint(n).clip(-255, 255)
            self._noise[key] = (np.maximum(n, 0).astype(np.uint8), np.maximum(-n, 0).astype(np.uint8))
        return self._noise[key]

    def render(self, vertices: np.ndarray, normals: np.ndarray, triangles: np.ndarray,
               colours: np.ndarray) -> list[RenderedView]:
        """One frame in every camera.

        Parameters
        ----------
        vertices, normals : (V, 3) float64
            World positions (metres) and unit vertex normals of the subject's mesh.
        triangles : (T, 3) uint32
        colours : (T, 3) float64
            BGR albedo in [0, 1] per triangle.
        """
        t0 = time.perf_counter()
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(_O3C.Tensor(vertices.astype(np.float32)), _O3C.Tensor(triangles))
        light = self.room.light
        # The shadow's footprint on the floor: the mesh projected from the light onto z = 0.
        Lz = light.position[2]
        below = vertices[:, 2] < Lz - 1e-3
        scale = Lz / (Lz - vertices[below, 2])
        footprint = light.position + (vertices[below] - light.position) * scale[:, None]
        self.times.raycast += time.perf_counter() - t0
        out = []
        for ci, view in enumerate(self.views):
            out.append(self._render_view(ci, view, scene, vertices, normals, triangles, colours, footprint))
        self._frame += 1
        self.times.calls += 1
        return out

    def _bbox(self, camera: Camera, pts: np.ndarray, pad: int) -> tuple[int, int, int, int] | None:
        px = camera.project(pts)
        px = px[np.all(np.isfinite(px), -1)]
        if px.size == 0:
            return None
        w, h = camera.size
        u0, v0 = np.floor(px.min(0)).astype(int) - pad
        u1, v1 = np.ceil(px.max(0)).astype(int) + pad + 1
        u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, w), min(v1, h)
        return None if u0 >= u1 or v0 >= v1 else (u0, v0, u1, v1)

    def _render_view(self, ci: int, view: View, scene, vertices, normals, triangles, colours, footprint) -> RenderedView:
        cam, eff, light = view.camera, self.effects, self.room.light
        w, h = cam.size
        t0 = time.perf_counter()
        image = view.plate.copy()
        mask = np.zeros((h, w), bool)
        shadow = np.zeros((h, w), bool)
        box = self._bbox(cam, vertices, 3)
        hit_info = None
        if box is not None:
            u0, v0, u1, v1 = box
            dirs = view.dirs[v0:v1, u0:u1]
            res = scene.cast_rays(_rays_tensor(cam.center, dirs))
            t = res["t_hit"].numpy()
            m = np.isfinite(t)
            mask[v0:v1, u0:u1] = m
            hit_info = (m, t[m], res["primitive_ids"].numpy()[m], res["primitive_uvs"].numpy()[m], dirs[m])
        t1 = time.perf_counter()
        self.times.raycast += t1 - t0
        if hit_info is not None:
            m, t, prim, uv, d = hit_info
            tri = triangles[prim]
            w0 = (1.0 - uv[:, 0] - uv[:, 1])[:, None]
            n = w0 * normals[tri[:, 0]] + uv[:, :1] * normals[tri[:, 1]] + uv[:, 1:] * normals[tri[:, 2]]
            n /= np.linalg.norm(n, axis=-1, keepdims=True)
            p = cam.center + d.astype(np.float64) * t[:, None].astype(np.float64)
            f = light.shade(p, n)
            if eff.shadows:  # self-shadowing: is the light blocked by another part of the body?
                t2 = time.perf_counter()
                o = p + n * 2e-3
                rays = np.concatenate([o, light.position - o], -1).astype(np.float32)
                occ = scene.test_occlusions(_O3C.Tensor(rays), tnear=0.0, tfar=1.0).numpy()
                self.times.raycast += time.perf_counter() - t2
                f = np.where(occ, light.ambient, f)
            rgb = np.clip(colours[prim] * f[:, None] * 255.0, 0, 255).round().astype(np.uint8)
            image[v0:v1, u0:u1][m] = rgb
        t2 = time.perf_counter()
        self.times.shading += t2 - t1
        if eff.shadows and footprint.size:
            sbox = self._bbox(cam, footprint, 2)
            if sbox is not None:
                a0, b0, a1, b1 = sbox
                fp = view.floor_points[b0:b1, a0:a1]
                cand = np.isfinite(fp[..., 0]) & ~mask[b0:b1, a0:a1]
                if np.any(cand):
                    o = fp[cand].astype(np.float64)
                    rays = np.concatenate([o, light.position - o], -1).astype(np.float32)
                    t3 = time.perf_counter()
                    occ = scene.test_occlusions(_O3C.Tensor(rays), tnear=1e-4, tfar=1.0).numpy()
                    self.times.raycast += time.perf_counter() - t3
                    sh = np.zeros(cand.shape, bool)
                    sh[cand] = occ
                    shadow[b0:b1, a0:a1] = sh
                    image[shadow] = view.plate_shadowed[shadow]
        t3 = time.perf_counter()
        self.times.shading += t3 - t2
        if eff.flicker:
            g = 1.0 + eff.flicker_amount * (0.7 * np.sin(2 * np.pi * self._flicker_freq[ci] * self._frame / self.fps
                                                          + self._flicker_phase[ci]) + 0.3 * self._rng.uniform(-1, 1))
            lut = np.clip(np.arange(256) * g, 0, 255).round().astype(np.uint8)
            image = cv2.LUT(image, lut)
        if eff.noise and eff.noise_sigma > 0:
            pos, neg = self._noise_pool(h, w)
            y, x = self._rng.integers(0, 48, 2)
            image = cv2.subtract(cv2.add(image, pos[y:y + h, x:x + w]), neg[y:y + h, x:x + w])
        self.times.compose += time.perf_counter() - t3
        return RenderedView(image, mask, shadow)


__all__ = ["Effects", "View", "RenderedView", "Renderer", "StageTimes", "pixel_rays", "make_view", "room_scene"]
