"""The temporal pass's NaN-median: np.nanmedian's values bit for bit, NaN for all-NaN slices, no warning."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

from solver.temporal import _nanmedian


@pytest.mark.parametrize("seed", range(6))
def test_nanmedian_equals_numpys_bit_for_bit(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(40):
        shape = tuple(int(v) for v in rng.integers(1, 7, size=rng.integers(1, 5)))
        a = rng.normal(size=shape) * 10.0
        a[rng.random(shape) < rng.random()] = np.nan
        if rng.random() < 0.3:
            a = np.round(a)  # ties
        if rng.random() < 0.1:
            a[rng.random(shape) < 0.1] = np.inf
        for axis in range(a.ndim):
            for keepdims in (False, True):
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)
                    ref = np.nanmedian(a, axis=axis, keepdims=keepdims)
                got = _nanmedian(a, axis=axis, keepdims=keepdims)
                assert got.shape == ref.shape
                np.testing.assert_array_equal(got, ref)


def test_nanmedian_of_all_nan_and_empty_slices_is_nan_without_warning() -> None:
    a = np.array([[np.nan, np.nan], [1.0, np.nan], [2.0, 4.0]])
    np.testing.assert_array_equal(_nanmedian(a, axis=1), [np.nan, 1.0, 3.0])  # pytest: warnings are errors
    assert _nanmedian(np.zeros((3, 0, 2)), axis=1).shape == (3, 2)
    assert np.isnan(_nanmedian(np.zeros((3, 0, 2)), axis=1, keepdims=True)).all()


def test_nanmedian_keeps_numpys_dtype() -> None:
    rng = np.random.default_rng(7)
    a = rng.normal(size=(5, 9, 3)).astype(np.float32)
    a[rng.random(a.shape) < 0.3] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ref = np.nanmedian(a, axis=1)
    got = _nanmedian(a, axis=1)
    assert got.dtype == ref.dtype == np.float32
    np.testing.assert_array_equal(got, ref)
    np.testing.assert_array_equal(_nanmedian(np.array([[1, 2, 4]]), axis=1), [2.0])
