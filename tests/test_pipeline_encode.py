"""The worker's encode step: mask PNGs byte for byte as OpenCV writes them, decoded to the same pixels."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from pipeline.log import encode_mask


def _opencv_png(mask: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", mask.view(np.uint8) * np.uint8(255),
                           [cv2.IMWRITE_PNG_BILEVEL, 1, cv2.IMWRITE_PNG_COMPRESSION, 1])
    assert ok
    return buf.tobytes()


@pytest.mark.parametrize("shape, share", [((480, 640), 0.5), ((480, 640), 0.02), ((480, 640), 0.0), ((240, 320), 0.0),
                                          ((17, 13), 0.5), ((1, 1), 1.0), ((7, 9), 0.0), ((101, 203), 0.3),
                                          ((1080, 1920), 0.3)])
def test_mask_png_is_opencvs_bilevel_png_byte_for_byte(shape: tuple[int, int], share: float) -> None:
    rng = np.random.default_rng(len(shape) * shape[0] + shape[1])
    mask = rng.random(shape) < share
    png = encode_mask(mask)
    assert png == _opencv_png(mask)
    back = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE)
    assert back.shape == shape
    np.testing.assert_array_equal(back, mask.view(np.uint8) * np.uint8(255))


def test_mask_png_of_a_silhouette_blob() -> None:
    mask = np.zeros((480, 640), np.uint8)
    cv2.ellipse(mask, (320, 240), (60, 180), 10.0, 0.0, 360.0, 1, -1)
    cv2.line(mask, (300, 120), (180, 260), 1, 14)
    m = mask.view(bool)
    assert encode_mask(m) == _opencv_png(m)
    # A non-contiguous view encodes the same pixels.
    big = np.zeros((480, 1280), bool)
    big[:, ::2] = m
    assert encode_mask(big[:, ::2]) == _opencv_png(m)


def test_mask_png_rejects_what_is_not_an_image() -> None:
    with pytest.raises(ValueError):
        encode_mask(np.zeros((0, 5), bool))
    with pytest.raises(ValueError):
        encode_mask(np.zeros(5, bool))
