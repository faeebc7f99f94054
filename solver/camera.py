"""Pinhole cameras with OpenCV distortion, and a rig of them (anipose's calibration layout).

Conventions (CONTRACT.md): world -> camera is ``X_cam = R @ X_world + t``; ``R`` from the
Rodrigues vector ``rotation``; distortion ``[k1, k2, p1, p2, k3]`` in OpenCV's order, applied to
normalised image coordinates. Pixels are of the raw (distorted) image. numpy only.

Array conventions: ``C`` cameras, ``...`` any leading batch shape. A missing 2D point is NaN and
propagates to NaN results; callers turn NaN into reasons.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from .errors import InputError


def rodrigues(rvec: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a Rodrigues vector (3,) (axis * angle, radians)."""
    r = np.asarray(rvec, dtype=float).reshape(3)
    theta = float(np.linalg.norm(r))
    if theta < 1e-12:
        k = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
        return np.eye(3) + k
    k = r / theta
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(theta) * kx + (1.0 - np.cos(theta)) * (kx @ kx)


def rodrigues_vector(rot: np.ndarray) -> np.ndarray:
    """Rodrigues vector (3,) of a rotation matrix (3, 3); inverse of :func:`rodrigues`."""
    rot = np.asarray(rot, dtype=float)
    cos = np.clip((np.trace(rot) - 1.0) / 2.0, -1.0, 1.0)
    w = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])  # 2 sin(theta) k
    # atan2 of sine and cosine, not arccos: arccos near +-1 loses half the digits of theta.
    theta = float(np.arctan2(np.linalg.norm(w) / 2.0, cos))
    if theta < 1e-12:
        return np.zeros(3)
    if theta > np.pi / 2:
        # Near 180 degrees sin(theta) -> 0 and w loses its digits: take the axis from the
        # symmetric part, (R + R^T)/2 - cos(theta) I = (1 - cos(theta)) k k^T, and only its sign from w.
        m = (rot + rot.T) / 2.0 - cos * np.eye(3)
        axis = m[:, int(np.argmax(np.diag(m)))]
        axis = axis / np.linalg.norm(axis)
        if axis @ w < 0:
            axis = -axis
        return axis * theta
    return w / (2.0 * np.sin(theta)) * theta


def undistort_normalised(xd: np.ndarray, yd: np.ndarray, distortion: np.ndarray, *, iterations: int = 100,
                         tol: float = 1e-15) -> tuple[np.ndarray, np.ndarray]:
    """Invert the Brown-Conrady distortion: undistorted normalised ``x, y`` of distorted ``xd, yd``.

    Newton's method with the analytic 2x2 Jacobian from ``(xd, yd)``: quadratic convergence, 4-6
    rounds to machine precision for the usual lenses. A point Newton leaves with a residual above
    1e-13 (a strongly distorted corner) is finished by OpenCV's fixed-point iteration
    (``undistortPoints``) run to convergence (at most ``iterations`` rounds, steps below ``tol``).

    Parameters
    ----------
    xd, yd : (...) float64
        Distorted normalised coordinates (NaN = missing, returned NaN).
    distortion : (5,) or (..., 5) float64
        ``k1, k2, p1, p2, k3``, broadcast against ``xd`` (one lens per point allowed: several
        cameras in one call).
    """
    tx, ty = np.asarray(xd, float), np.asarray(yd, float)
    d = np.asarray(distortion, float)
    k1, k2, p1, p2, k3 = (d[..., i] for i in range(5))
    x, y = tx.copy(), ty.copy()

    def residual(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        fx = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - tx
        fy = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - ty
        return fx, fy, r2, radial

    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        for _ in range(min(iterations, 12)):
            fx, fy, r2, radial = residual(x, y)
            drad = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
            jxx = radial + 2.0 * x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x
            jyy = radial + 2.0 * y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x
            jxy = 2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y
            det = jxx * jyy - jxy * jxy
            dx = (jyy * fx - jxy * fy) / det
            dy = (jxx * fy - jxy * fx) / det
            x, y = x - dx, y - dy
            if not np.any(np.abs(dx) + np.abs(dy) > tol):  # NaN (missing points) compare False
                break
        fx, fy, _, _ = residual(x, y)
        slow = np.isfinite(tx) & np.isfinite(ty) & ~(np.abs(fx) + np.abs(fy) < 1e-13)
    if np.any(slow):
        x, y = np.array(x, copy=True), np.array(y, copy=True)
        sx, sy = tx[slow], ty[slow]
        c = [np.broadcast_to(v, tx.shape)[slow] for v in (k1, k2, p1, p2, k3)]
        ux, uy = sx.copy(), sy.copy()
        for _ in range(iterations):
            r2 = ux * ux + uy * uy
            radial = 1.0 + r2 * (c[0] + r2 * (c[1] + r2 * c[4]))
            ddx = 2.0 * c[2] * ux * uy + c[3] * (r2 + 2.0 * ux * ux)
            ddy = c[2] * (r2 + 2.0 * uy * uy) + 2.0 * c[3] * ux * uy
            nx, ny = (sx - ddx) / radial, (sy - ddy) / radial
            change = np.maximum(np.abs(nx - ux), np.abs(ny - uy))
            ux, uy = nx, ny
            finite = change[np.isfinite(change)]
            if finite.size == 0 or finite.max() < tol:
                break
        x[slow], y[slow] = ux, uy
    return x, y


@dataclass(frozen=True, eq=False)
class Camera:
    """One calibrated camera.

    Attributes
    ----------
    name : str
        The camera's ``name`` in calibration.toml; also the video's file stem.
    size : (2,) int
        Image width, height in pixels.
    matrix : (3, 3) float64
        Intrinsics K, pixels.
    distortion : (5,) float64
        ``k1, k2, p1, p2, k3`` (OpenCV order).
    rotation : (3,) float64
        Rodrigues vector of R (world -> camera), radians.
    translation : (3,) float64
        t (world -> camera), metres.
    """

    name: str
    size: tuple[int, int]
    matrix: np.ndarray
    distortion: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    R: np.ndarray = field(init=False, repr=False)
    center: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        K = np.asarray(self.matrix, dtype=float).reshape(3, 3)
        dist = np.zeros(5)
        d = np.asarray(self.distortion, dtype=float).ravel()
        dist[: min(5, d.size)] = d[:5]
        rvec = np.asarray(self.rotation, dtype=float).reshape(3)
        t = np.asarray(self.translation, dtype=float).reshape(3)
        R = rodrigues(rvec)
        for name, value in (("matrix", K), ("distortion", dist), ("rotation", rvec), ("translation", t), ("R", R)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        c = -R.T @ t
        c.setflags(write=False)
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "size", (int(self.size[0]), int(self.size[1])))

    # -- geometry ---------------------------------------------------------------------------------
    def world_to_camera(self, points_m: np.ndarray) -> np.ndarray:
        """Camera-frame coordinates (..., 3) of world points (..., 3), metres."""
        return np.asarray(points_m, dtype=float) @ self.R.T + self.translation

    def distort(self, xy: np.ndarray) -> np.ndarray:
        """Distorted normalised coordinates (..., 2) of undistorted normalised ones (..., 2)."""
        k1, k2, p1, p2, k3 = self.distortion
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def project(self, points_m: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) of world points (..., 3); NaN for points at or behind the camera."""
        pc = self.world_to_camera(points_m)
        z = pc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = pc[..., :2] / z[..., None]
        xy = np.where((z > 1e-9)[..., None], xy, np.nan)
        xd = self.distort(xy)
        K = self.matrix
        u = K[0, 0] * xd[..., 0] + K[0, 1] * xd[..., 1] + K[0, 2]
        v = K[1, 1] * xd[..., 1] + K[1, 2]
        return np.stack([u, v], axis=-1)

    def undistort(self, pixels: np.ndarray, *, iterations: int = 100, tol: float = 1e-15) -> np.ndarray:
        """Undistorted normalised coordinates (..., 2) of raw pixels (..., 2).

        Newton's method on ``distort(xy) = target`` with the analytic 2x2 Jacobian, from
        ``xy = target``: quadratic convergence, about 4-6 rounds to machine precision for lenses in
        the usual ranges. Any point Newton leaves with a residual above 1e-13 (a strongly distorted
        corner) is finished by the fixed-point iteration of OpenCV's ``undistortPoints``, run to
        convergence (``iterations`` rounds at most, steps below ``tol``). Exact projections give
        planes exact to ~1e-12.
        """
        px = np.asarray(pixels, dtype=float)
        K = self.matrix
        yd = (px[..., 1] - K[1, 2]) / K[1, 1]
        xd = (px[..., 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
        if not np.any(self.distortion):
            return np.stack([xd, yd], axis=-1)
        x, y = undistort_normalised(xd, yd, self.distortion, iterations=iterations, tol=tol)
        return np.stack([x, y], axis=-1)

    def rays(self, pixels: np.ndarray) -> np.ndarray:
        """Unit viewing-ray directions (..., 3) in the world frame through raw pixels (..., 2)."""
        xy = self.undistort(pixels)
        d = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1) @ self.R  # R.T @ d
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def segment_planes(self, start_px: np.ndarray, end_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Back-projected planes of 2D segments (§2.1.2): ``m . x = d`` contains the 3D axis.

        Parameters
        ----------
        start_px, end_px : (..., 2) float64
            The segment's two image points (raw pixels), distal first.

        Returns
        -------
        normal : (..., 3) float64
            Unit normals ``m``, oriented so that ``m = unit(ray(start) x ray(end))``. NaN where a
            point is missing or the two points coincide (no plane).
        offset : (...,) float64
            ``d = m . c``, metres.
        """
        ra = self.rays(start_px)
        rb = self.rays(end_px)
        n = np.cross(ra, rb)
        norm = np.linalg.norm(n, axis=-1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            n = np.where(norm > 1e-12, n / norm, np.nan)
        return n, n @ self.center

    # -- anipose layout --------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """This camera as one ``[cam_N]`` table of anipose's calibration.toml."""
        return {
            "name": self.name,
            "size": [int(self.size[0]), int(self.size[1])],
            "matrix": self.matrix.tolist(),
            "distortions": self.distortion.tolist(),
            "rotation": self.rotation.tolist(),
            "translation": self.translation.tolist(),
        }

    @classmethod
    def from_dict(cls, table: Mapping[str, Any], *, source: str = "calibration.toml", key: str = "cam") -> "Camera":
        """A camera from one ``[cam_N]`` table; :class:`InputError` names the key that is wrong."""
        required = ("name", "size", "matrix", "distortions", "rotation", "translation")
        missing = [k for k in required if k not in table]
        if missing:
            raise InputError(source, f"[{key}] lacks {', '.join(missing)}",
                             "give every camera name, size, matrix, distortions, rotation, translation")
        unknown = sorted(set(table) - set(required) - {"fisheye"})
        if unknown:
            raise InputError(source, f"[{key}] has unknown key {unknown[0]!r}",
                             f"remove it or rename it to one of {', '.join(required)}")
        if table.get("fisheye"):
            raise InputError(source, f"[{key}] is a fisheye camera", "only the pinhole model is supported; recalibrate with fisheye = false")
        shapes = {"size": (2,), "matrix": (3, 3), "rotation": (3,), "translation": (3,)}
        values: dict[str, np.ndarray] = {}
        for k, shape in shapes.items():
            try:
                arr = np.asarray(table[k], dtype=float)
            except (TypeError, ValueError):
                raise InputError(source, f"[{key}].{k} is not numeric", f"write it as numbers of shape {shape}") from None
            if arr.shape != shape or not np.all(np.isfinite(arr)):
                raise InputError(source, f"[{key}].{k} has shape {arr.shape}", f"it must be finite numbers of shape {shape}")
            values[k] = arr
        try:
            dist = np.asarray(table["distortions"], dtype=float).ravel()
        except (TypeError, ValueError):
            raise InputError(source, f"[{key}].distortions is not numeric", "write [k1, k2, p1, p2, k3]") from None
        if dist.size < 4 or not np.all(np.isfinite(dist)):
            raise InputError(source, f"[{key}].distortions has {dist.size} values", "write [k1, k2, p1, p2, k3]")
        if dist.size > 5 and np.any(dist[5:]):
            raise InputError(source, f"[{key}].distortions has a rational model ({dist.size} values)", "recalibrate with 5 coefficients")
        K = values["matrix"]
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise InputError(source, f"[{key}].matrix has non-positive focal lengths", "fx and fy must be > 0")
        w, h = values["size"]
        if w <= 0 or h <= 0:
            raise InputError(source, f"[{key}].size is {[w, h]}", "size is [width, height] in pixels, both > 0")
        return cls(name=str(table["name"]), size=(int(w), int(h)), matrix=K, distortion=dist[:5],
                   rotation=values["rotation"], translation=values["translation"])


_CAM_KEY = re.compile(r"^cam_(\d+)$")


@dataclass(frozen=True, eq=False)
class Rig:
    """The cameras of a session, in calibration order (``cam_0, cam_1, ..., cam_10``: by number).

    Vectorised helpers take arrays whose camera axis is ``C`` (see each docstring).
    """

    cameras: tuple[Camera, ...]

    def __post_init__(self) -> None:
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            dup = next(n for n in names if names.count(n) > 1)
            raise InputError("calibration.toml", f"camera name {dup!r} appears twice", "give every camera its own name")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    @property
    def centers(self) -> np.ndarray:
        """(C, 3) camera centres, metres."""
        return np.stack([c.center for c in self.cameras])

    def __len__(self) -> int:
        return len(self.cameras)

    def __getitem__(self, name: str) -> Camera:
        for c in self.cameras:
            if c.name == name:
                return c
        raise KeyError(name)

    def subset(self, names: "list[str] | tuple[str, ...]") -> "Rig":
        """The rig of the named cameras, in the given order."""
        return Rig(tuple(self[n] for n in names))

    def project(self, points_m: np.ndarray) -> np.ndarray:
        """Pixels (C, ..., 2) of world points (..., 3) in every camera."""
        return np.stack([c.project(points_m) for c in self.cameras])

    def rays(self, pixels: np.ndarray) -> np.ndarray:
        """Unit world rays (C, ..., 3) of pixels (C, ..., 2)."""
        return np.stack([c.rays(p) for c, p in zip(self.cameras, pixels)])

    def segment_planes(self, start_px: np.ndarray, end_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Planes of segments seen in every camera: inputs (C, ..., 2); normals (C, ..., 3), offsets (C, ...)."""
        out = [c.segment_planes(a, b) for c, a, b in zip(self.cameras, start_px, end_px)]
        return np.stack([o[0] for o in out]), np.stack([o[1] for o in out])

    def triangulate(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Least-squares point nearest to the viewing rays (§2.2.2).

        Parameters
        ----------
        pixels : (C, ..., 2) float64
            Raw pixels per camera; NaN = not seen in that camera.

        Returns
        -------
        points : (..., 3) float64
            World points, metres; NaN where seen in fewer than 2 views or the rays are parallel.
        views : (...,) int
            Number of views used.
        rms_m : (...,) float64
            Root-mean-square distance of the point to its rays, metres.
        """
        rays = self.rays(pixels)  # (C, ..., 3)
        seen = np.all(np.isfinite(rays), axis=-1)  # (C, ...)
        rays = np.where(seen[..., None], rays, 0.0)
        centers = self.centers.reshape((len(self),) + (1,) * (rays.ndim - 2) + (3,))
        eye = np.eye(3)
        proj = eye - rays[..., :, None] * rays[..., None, :]  # (C, ..., 3, 3)
        proj = proj * seen[..., None, None]
        A = proj.sum(axis=0)
        b = (proj @ np.broadcast_to(centers, rays.shape)[..., None]).sum(axis=0)[..., 0]
        views = seen.sum(axis=0)
        # Conditioning: the smallest eigenvalue of A is ~ sin^2 of the widest angle between rays.
        evals = np.linalg.eigvalsh(A)
        ok = (views >= 2) & (evals[..., 0] > 1e-10)
        A_safe = np.where(ok[..., None, None], A, eye)
        x = np.linalg.solve(A_safe, np.where(ok[..., None], b, 0.0)[..., None])[..., 0]
        x = np.where(ok[..., None], x, np.nan)
        diff = x[None] - centers
        perp = diff - (diff * rays).sum(-1, keepdims=True) * rays
        d2 = np.where(seen, (perp**2).sum(-1), 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            rms = np.sqrt(d2.sum(0) / np.maximum(views, 1))
        rms = np.where(ok, rms, np.nan)
        return x, views, rms

    # -- anipose layout --------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The rig as anipose's calibration.toml tables (``cam_0`` ... plus ``metadata``)."""
        out: dict[str, Any] = {f"cam_{i}": c.to_dict() for i, c in enumerate(self.cameras)}
        out["metadata"] = {}
        return out

    @classmethod
    def from_dict(cls, tables: Mapping[str, Any], *, source: str = "calibration.toml") -> "Rig":
        """A rig from parsed calibration.toml; cameras ordered by the number in ``cam_N``."""
        keyed = []
        for key, value in tables.items():
            if key == "metadata":
                continue
            m = _CAM_KEY.match(key)
            if not m or not isinstance(value, Mapping):
                raise InputError(source, f"unexpected table or key {key!r}",
                                 "calibration.toml holds [cam_0], [cam_1], ... and an optional [metadata]")
            keyed.append((int(m.group(1)), key, value))
        if not keyed:
            raise InputError(source, "no cameras", "add [cam_0], [cam_1], ... tables (anipose layout)")
        keyed.sort()
        cams = tuple(Camera.from_dict(v, source=source, key=k) for _, k, v in keyed)
        names = [c.name for c in cams]
        if len(set(names)) != len(names):
            dup = next(n for n in names if names.count(n) > 1)
            raise InputError(source, f"camera name {dup!r} appears twice", "give every camera its own name")
        return cls(cams)


__all__ = ["Camera", "Rig", "rodrigues", "rodrigues_vector", "undistort_normalised"]
