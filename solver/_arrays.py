"""Small array helpers of the solver: numpy's conveniences without their per-call overhead.

``np.nan_to_num``, ``np.linalg.norm`` and ``np.cross`` spend more time in their Python wrappers than
in the arithmetic on the tiny arrays of a one-frame solve; these compute the same values (the same
formulas and summation order) in a few ufunc calls. Float arrays only.
"""
from __future__ import annotations

import numpy as np

FMAX = float(np.finfo(float).max)
EYE3 = np.eye(3)
EYE3.setflags(write=False)


def nan0(a: np.ndarray) -> np.ndarray:
    """``np.nan_to_num(a)``: NaN -> 0, +-inf -> +-max."""
    return np.minimum(np.maximum(np.where(np.isnan(a), 0.0, a), -FMAX), FMAX)


def nanto(a: np.ndarray, nan: float) -> np.ndarray:
    """``np.nan_to_num(a, nan=nan)``."""
    return np.minimum(np.maximum(np.where(np.isnan(a), nan, a), -FMAX), FMAX)


def nan_pinf0(a: np.ndarray) -> np.ndarray:
    """``np.nan_to_num(a, nan=0.0, posinf=0.0)``."""
    return np.maximum(np.where(np.isnan(a) | (a == np.inf), 0.0, a), -FMAX)


def norm(v: np.ndarray, axis: int = -1, keepdims: bool = False) -> np.ndarray:
    """``np.linalg.norm(v, axis=axis, keepdims=keepdims)`` (the same sum of squares)."""
    return np.sqrt((v * v).sum(axis=axis, keepdims=keepdims))


def unit(v: np.ndarray) -> np.ndarray:
    """``v`` (..., 3) over :func:`norm` along the last axis (NaN for zero vectors, no warning)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / norm(v, axis=-1, keepdims=True)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross`` of (..., 3) arrays (the same formula)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def nanmedian_rows(values: np.ndarray) -> np.ndarray:
    """``np.nanmedian(values, axis=1)`` of (F, K) (NaN for all-NaN rows), without its masked-array
    overhead: sorted with NaN last, the middle finite entry (mean of the two middle ones)."""
    F = values.shape[0]
    if F == 0:
        return np.zeros(0)
    srt = np.sort(values, axis=1)  # NaN sort last
    n = np.isfinite(values).sum(axis=1)
    rows = np.arange(F)
    lo = np.maximum((n - 1) // 2, 0)
    hi = np.maximum(n // 2, 0)
    med = (srt[rows, lo] + srt[rows, hi]) / 2.0
    return np.where(n > 0, med, np.nan)


__all__: list[str] = []  # private to the solver package
