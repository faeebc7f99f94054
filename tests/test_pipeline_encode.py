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


def test_annotation_texts_are_the_bytes_protobuf_writes() -> None:
    from foxglove_schemas_protobuf.Color_pb2 import Color
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
    from foxglove_schemas_protobuf.Point2_pb2 import Point2
    from foxglove_schemas_protobuf.TextAnnotation_pb2 import TextAnnotation
    from google.protobuf.timestamp_pb2 import Timestamp

    from pipeline.log import Overlay, annotations_bytes

    texts = [((12.5, 300.25), "left_wrist", (1.0, 0.45, 0.1, 1.0)), ((0.0, 0.0), "at the origin", (0.2, 1.0, 0.3, 0.9)),
             ((-0.0, 7.0), "", (0.0, 0.0, 0.0, 0.0)), ((float("nan"), 3.0), "dropped", (1, 1, 1, 1)),
             (np.array([8.0, 468.0]), "cam0  frame 12  silhouette 9000 px, quality 0.93: überbelichtet", (1, 1, 1, 1))]
    for t_ns in (0, 1_500_000_000, 123_456_789):
        data = annotations_bytes(Overlay(texts=texts), t_ns)
        ts = Timestamp(seconds=t_ns // 1_000_000_000, nanos=t_ns % 1_000_000_000)
        color = lambda c: Color(r=float(c[0]), g=float(c[1]), b=float(c[2]), a=float(c[3]))  # noqa: E731
        ref = ImageAnnotations(texts=[
            TextAnnotation(timestamp=ts, position=Point2(x=float(p[0]), y=float(p[1])), text=s, font_size=12.0,
                           text_color=color(c), background_color=color((0, 0, 0, 0.5)))
            for p, s, c in texts if np.isfinite(np.asarray(p, float)).all()])
        assert data == ref.SerializeToString()
