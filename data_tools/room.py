"""A procedural room around the capture area: textured floor, walls, ceiling, some furniture.

Everything here is static: each camera's view of the empty room (the background plate) is ray
cast once, 2 x 2 supersampled, with the same light as the subject.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

FLOOR, CEILING, WALL0 = 0, 1, 2  # surface kinds; walls 2..5, then boxes


@dataclass(frozen=True, eq=False)
class Light:
    """A point light (metres) plus ambient light; intensities unitless (image = albedo x light)."""

    position: np.ndarray
    ambient: float
    diffuse: float
    falloff_m: float

    def shade(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """Lambert + ambient factor (N,) at ``points`` (N, 3) with unit ``normals`` (N, 3)."""
        to = self.position - points
        d = np.linalg.norm(to, axis=-1)
        cos = np.maximum(0.0, np.sum(to * normals, -1) / np.maximum(d, 1e-9))
        return self.ambient + self.diffuse * cos / (1.0 + (d / self.falloff_m) ** 2)


@dataclass(frozen=True, eq=False)
class Room:
    """An axis-aligned room centred on ``centre`` (x, y), floor at z = 0.

    Attributes
    ----------
    half : (2,) float64
        Half extents along x and y, metres.
    height : float
        Ceiling height, metres.
    floor_texture : (Hf, Wf, 3) uint8
        BGR texture over the floor rectangle (rows along y, columns along x).
    wall_textures : list of (Hw, Ww, 3) uint8
        Per wall (-y, +x, +y, -x), columns along the wall (counter-clockwise), rows top to bottom.
    boxes : (B, 2, 3) float64
        Furniture: min and max corners, metres. ``box_colours`` (B, 3) BGR in [0, 1].
    light : Light
    """

    centre: np.ndarray
    half: np.ndarray
    height: float
    floor_texture: np.ndarray
    wall_textures: list
    ceiling_colour: np.ndarray
    boxes: np.ndarray
    box_colours: np.ndarray
    light: Light

    def corners(self) -> np.ndarray:
        """(4, 2) floor corners counter-clockwise from (-x, -y)."""
        c, h = self.centre, self.half
        return np.array([[c[0] - h[0], c[1] - h[1]], [c[0] + h[0], c[1] - h[1]],
                         [c[0] + h[0], c[1] + h[1]], [c[0] - h[0], c[1] + h[1]]])

    def meshes(self) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """(kind, vertices (N, 3) float32, triangles (T, 3) uint32) per surface, for ray casting."""
        q = self.corners()
        H = self.height
        quad = np.array([[0, 1, 2], [0, 2, 3]], np.uint32)
        out = [(FLOOR, np.array([[*p, 0.0] for p in q], np.float32), quad),
               (CEILING, np.array([[*p, H] for p in q], np.float32), quad)]
        for i in range(4):
            a, b = q[i], q[(i + 1) % 4]
            out.append((WALL0 + i, np.array([[*a, 0], [*b, 0], [*b, H], [*a, H]], np.float32), quad))
        box_tris = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                             [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], np.uint32)
        for k, (lo, hi) in enumerate(self.boxes):
            v = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])], np.float32)
            out.append((WALL0 + 4 + k, v, box_tris))
        return out

    def albedo(self, kind: np.ndarray, points: np.ndarray) -> np.ndarray:
        """BGR albedo (N, 3) float32 in [0, 1] of surface ``kind`` (N,) at world ``points`` (N, 3)."""
        out = np.zeros(points.shape[:-1] + (3,), np.float32)
        c, h = self.centre, self.half
        sel = kind == FLOOR
        if np.any(sel):
            tex = self.floor_texture
            u = (points[sel, 0] - (c[0] - h[0])) / (2 * h[0]) * (tex.shape[1] - 1)
            v = (points[sel, 1] - (c[1] - h[1])) / (2 * h[1]) * (tex.shape[0] - 1)
            out[sel] = _sample(tex, u, v)
        out[kind == CEILING] = self.ceiling_colour
        q = self.corners()
        for i in range(4):
            sel = kind == WALL0 + i
            if not np.any(sel):
                continue
            a, b = q[i], q[(i + 1) % 4]
            length = float(np.linalg.norm(b - a))
            tex = self.wall_textures[i]
            s = np.clip(((points[sel, :2] - a) @ (b - a)) / length, 0, length)
            u = s / length * (tex.shape[1] - 1)
            v = (1.0 - points[sel, 2] / self.height) * (tex.shape[0] - 1)
            out[sel] = _sample(tex, u, v)
        for k in range(len(self.boxes)):
            out[kind == WALL0 + 4 + k] = self.box_colours[k]
        return out


def _sample(tex: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Nearest texel (N, 3) in [0, 1] at texel coordinates ``u`` (columns), ``v`` (rows)."""
    ui = np.clip(np.rint(u).astype(np.int64), 0, tex.shape[1] - 1)
    vi = np.clip(np.rint(v).astype(np.int64), 0, tex.shape[0] - 1)
    return tex[vi, ui].astype(np.float32) / 255.0


def _blotches(rng: np.random.Generator, shape: tuple[int, int], scale_px: float, amount: float,
              scale_y_px: float | None = None) -> np.ndarray:
    noise = rng.normal(0, 1, shape).astype(np.float32)
    noise = cv2.GaussianBlur(noise, (0, 0), scale_px, sigmaY=scale_px if scale_y_px is None else scale_y_px)
    noise /= noise.std() + 1e-9
    return 1.0 + amount * noise


def _floor_texture(rng: np.random.Generator, size_m: np.ndarray, texel_m: float = 0.01) -> np.ndarray:
    W, H = int(size_m[0] / texel_m), int(size_m[1] / texel_m)
    if rng.random() < 0.6:  # wooden planks along x
        base = np.array([0.32, 0.48, 0.62]) * rng.uniform(0.7, 1.15)
        img = np.empty((H, W, 3), np.float32)
        width = int(rng.uniform(0.12, 0.2) / texel_m)
        grain = _blotches(rng, (H, W), 14.0, 0.035, scale_y_px=2.0)  # streaks along the planks * (1 + 0.05 * np.sin(np.arange(H)[:, None] * 0.9 + rng.uniform(0, 6)))
        for r0 in range(0, H, width):
            x = -int(rng.uniform(0, 1.5) / texel_m)
            while x < W:
                length = int(rng.uniform(0.8, 2.0) / texel_m)
                img[r0:r0 + width, max(x, 0):x + length] = base * rng.uniform(0.88, 1.12)
                img[r0:r0 + width, max(x, 0):max(x, 0) + 1] *= 0.75
                x += length
            img[r0:r0 + 1] *= 0.72
        img *= grain[..., None]
    else:  # tiles with grout
        tile = int(rng.uniform(0.3, 0.6) / texel_m)
        base = rng.uniform(0.45, 0.8, 3)
        ty, tx = np.meshgrid(np.arange(H) // tile, np.arange(W) // tile, indexing="ij")
        shade = rng.uniform(0.88, 1.12, (ty.max() + 1, tx.max() + 1))
        img = base[None, None] * shade[ty, tx][..., None]
        img *= _blotches(rng, (H, W), 4.0, 0.04)[..., None]
        grout = ((np.arange(H) % tile) < 2)[:, None] | ((np.arange(W) % tile) < 2)[None, :]
        img[grout] = base * 0.7
    return np.clip(img * 255, 0, 255).astype(np.uint8)


def _wall_texture(rng: np.random.Generator, length_m: float, height_m: float, texel_m: float = 0.01) -> np.ndarray:
    W, H = int(length_m / texel_m), int(height_m / texel_m)
    base = rng.uniform(0.5, 0.85, 3)
    img = np.broadcast_to(base, (H, W, 3)).astype(np.float32).copy()
    img *= _blotches(rng, (H, W), 25.0, 0.05)[..., None] * _blotches(rng, (H, W), 3.0, 0.015)[..., None]
    if rng.random() < 0.5:  # wallpaper stripes
        period = int(rng.uniform(0.08, 0.25) / texel_m)
        img[:, (np.arange(W) % period) < period // 3] *= 0.93
    px = lambda m: int(m / texel_m)  # noqa: E731
    floor_row = H  # rows grow downwards from the ceiling
    x = px(rng.uniform(0.3, 1.0))
    while x < W - px(1.0):
        item = rng.choice(["door", "window", "picture", "shelf", "none"], p=[0.15, 0.25, 0.3, 0.15, 0.15])
        wid = px(rng.uniform(0.6, 1.6))
        if item == "door":
            wid = px(0.9)
        wid = min(wid, W - x - 2)
        if item == "door":
            col = rng.uniform(0.15, 0.45, 3)
            cv2.rectangle(img, (x, floor_row - px(2.05)), (x + wid, floor_row), tuple(float(c) for c in col), -1)
            cv2.rectangle(img, (x, floor_row - px(2.05)), (x + wid, floor_row), tuple(float(c) * 0.6 for c in col), 3)
            cv2.circle(img, (x + wid - px(0.1), floor_row - px(1.0)), 3, (0.7, 0.7, 0.7), -1)
        elif item == "window":
            top, bottom = floor_row - px(rng.uniform(2.0, 2.4)), floor_row - px(rng.uniform(0.8, 1.0))
            sky = np.array([0.95, 0.9, 0.8]) * rng.uniform(0.9, 1.05)
            cv2.rectangle(img, (x, top), (x + wid, bottom), tuple(float(c) for c in sky), -1)
            cv2.rectangle(img, (x, top), (x + wid, bottom), (0.9, 0.9, 0.9), 4)
            cv2.line(img, (x + wid // 2, top), (x + wid // 2, bottom), (0.9, 0.9, 0.9), 3)
            cv2.line(img, (x, (top + bottom) // 2), (x + wid, (top + bottom) // 2), (0.9, 0.9, 0.9), 3)
        elif item == "picture":
            hgt = px(rng.uniform(0.4, 1.0))
            top = floor_row - px(rng.uniform(1.3, 1.9)) - hgt // 2
            pic = np.clip(cv2.GaussianBlur(rng.uniform(0, 1, (hgt, wid, 3)).astype(np.float32), (0, 0), rng.uniform(3, 15)) * 2 - 0.5, 0, 1)
            img[top:top + hgt, x:x + wid] = pic * rng.uniform(0.5, 1.0, 3)
            cv2.rectangle(img, (x, top), (x + wid, top + hgt), (0.1, 0.1, 0.1), 3)
        elif item == "shelf":
            for k in range(int(rng.integers(2, 5))):
                row = floor_row - px(0.4 + 0.35 * k)
                cv2.rectangle(img, (x, row), (x + wid, row + px(0.03)), (0.2, 0.3, 0.4), -1)
                bx = x
                while bx < x + wid - px(0.05):
                    bw = px(rng.uniform(0.02, 0.06))
                    cv2.rectangle(img, (bx, row - px(rng.uniform(0.15, 0.28))), (bx + bw, row),
                                  tuple(float(c) for c in rng.uniform(0.1, 0.8, 3)), -1)
                    bx += bw + 1
        x += wid + px(rng.uniform(0.3, 1.5))
    img[H - px(0.1):] = base * 0.5  # skirting board
    return np.clip(img * 255, 0, 255).astype(np.uint8)


def make_room(rng: np.random.Generator, centre: np.ndarray, min_half_m: np.ndarray, *, min_height_m: float = 0.0) -> Room:
    """A room around ``centre`` (x, y) at least ``min_half_m`` (2,) from it to each wall and at
    least ``min_height_m`` high (above the cameras)."""
    half = np.asarray(min_half_m, float) + rng.uniform(1.2, 2.5, 2)
    height = max(float(rng.uniform(2.9, 3.6)), min_height_m)
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * half
    walls = [_wall_texture(rng, float(np.linalg.norm(corners[(i + 1) % 4] - corners[i])), height) for i in range(4)]
    boxes, colours = [], []
    for _ in range(int(rng.integers(3, 7))):
        wall = int(rng.integers(4))
        along = rng.uniform(-0.8, 0.8)
        w, d, h = rng.uniform(0.5, 1.8), rng.uniform(0.35, 0.6), rng.uniform(0.5, 2.0)
        if wall % 2 == 0:  # a wall at y = -+half
            y0 = (-half[1] if wall == 0 else half[1] - d)
            lo = np.array([along * half[0] - w / 2, y0, 0.0])
            hi = lo + np.array([w, d, h])
        else:
            x0 = (half[0] - d if wall == 1 else -half[0])
            lo = np.array([x0, along * half[1] - w / 2, 0.0])
            hi = lo + np.array([d, w, h])
        lo[:2] += centre
        hi[:2] += centre
        boxes.append([lo, hi])
        colours.append(rng.uniform(0.15, 0.7, 3))
    light = Light(position=np.array([centre[0] + rng.uniform(-1.5, 1.5), centre[1] + rng.uniform(-1.5, 1.5), height - 0.15]),
                  ambient=float(rng.uniform(0.35, 0.5)), diffuse=float(rng.uniform(0.7, 0.9)), falloff_m=float(rng.uniform(5, 8)))
    return Room(np.asarray(centre, float), half, height, _floor_texture(rng, 2 * half), walls,
                rng.uniform(0.8, 0.95, 3).astype(np.float32), np.array(boxes), np.array(colours, np.float32), light)


__all__ = ["Light", "Room", "make_room", "FLOOR", "CEILING", "WALL0"]
