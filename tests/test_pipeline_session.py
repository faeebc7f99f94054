import logging
import shutil

import cv2
import numpy as np
import pytest

from pipeline.session import load_session, parse_frame_range
from pipeline.video import read_frames, read_in_step
from pipeline_session import make_session
from solver.errors import InputError


@pytest.fixture(scope="module")
def video_session(tmp_path_factory):
    root, _ = make_session(tmp_path_factory.mktemp("s") / "video", 5, n_cameras=3, size=(160, 120))
    return root


def _copy(src, tmp_path):
    dst = tmp_path / "s"
    shutil.copytree(src, dst)
    return dst


def _numbered_frames(root, cameras=("cam0", "cam1"), n=6, size=(64, 48)):
    """An image-sequence session whose pixel values encode (camera, frame)."""
    from data_tools.synthetic import DEFAULT_BODY, make_camera
    from pipeline_helpers import write_toml
    from solver.camera import Rig

    rig = Rig(tuple(make_camera(c, np.array([3.0 * (i + 1), 0.0, 1.5]), np.zeros(3), size=size) for i, c in enumerate(cameras)))
    root.mkdir(parents=True, exist_ok=True)
    write_toml(root / "calibration.toml", rig.to_dict())
    write_toml(root / "body.toml", DEFAULT_BODY.to_dict())
    for i, c in enumerate(cameras):
        d = root / "frames" / c
        d.mkdir(parents=True)
        for f in range(n):
            cv2.imwrite(str(d / f"img_{f:04d}.png"), np.full((size[1], size[0], 3), 10 * f + i, np.uint8))
    return root


def test_a_video_session_loads(video_session):
    s = load_session(video_session)
    assert s.cameras == ("cam0", "cam1", "cam2") and s.n_frames == 5 and s.fps == pytest.approx(30.0)
    assert all(src.kind == "video" and src.size == (160, 120) for src in s.sources)
    assert set(s.backgrounds) == set(s.cameras) and not s.warnings
    assert s.frame_time_ns(3) == 100_000_000


def test_a_camera_without_video_is_named(video_session, tmp_path):
    root = _copy(video_session, tmp_path)
    (root / "videos" / "cam1.avi").unlink()
    with pytest.raises(InputError, match="camera 'cam1' of calibration.toml has no video or images"):
        load_session(root)


def test_video_size_must_match_the_calibration(video_session, tmp_path):
    root = _copy(video_session, tmp_path)
    text = (root / "calibration.toml").read_text().replace("size = [\n    160,\n    120,\n]", "size = [\n    320,\n    240,\n]", 1)
    if text == (root / "calibration.toml").read_text():
        text = (root / "calibration.toml").read_text().replace("size = [ 160, 120,]", "size = [ 320, 240,]", 1)
    (root / "calibration.toml").write_text(text)
    with pytest.raises(InputError, match="frames are 160x120 but calibration.toml says camera 'cam0' is 320x240"):
        load_session(root)


@pytest.mark.parametrize("keep", [0.5, 0.0])
def test_a_truncated_or_empty_video_is_refused(video_session, tmp_path, keep):
    root = _copy(video_session, tmp_path)
    video = root / "videos" / "cam2.avi"
    data = video.read_bytes()
    video.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(InputError, match="cam2.avi: (the video is truncated|cannot open the video|the video has no readable frame)"):
        load_session(root)


def test_toml_syntax_error_names_the_line(video_session, tmp_path):
    root = _copy(video_session, tmp_path)
    (root / "body.toml").write_text("[body]\nupper_arm = 0.3\nlower_arm 0.25\n")
    with pytest.raises(InputError, match=r"body.toml: TOML syntax error: .*line 3"):
        load_session(root)


def test_missing_calibration(tmp_path):
    (tmp_path / "s").mkdir()
    with pytest.raises(InputError, match="calibration not found"):
        load_session(tmp_path / "s")


def test_different_lengths_warn_and_use_the_common_part(tmp_path, caplog):
    root = _numbered_frames(tmp_path / "s")
    (root / "frames" / "cam1" / "img_0005.png").unlink()
    with caplog.at_level(logging.WARNING):
        s = load_session(root)
    assert s.n_frames == 5 and len(s.warnings) == 1
    assert "frames/cam0: 6" in s.warnings[0] and "frames/cam1: 5" in s.warnings[0]
    assert "different numbers of frames" in caplog.text


def test_a_gap_in_an_image_sequence_is_refused(tmp_path):
    root = _numbered_frames(tmp_path / "s")
    (root / "frames" / "cam0" / "img_0003.png").unlink()
    with pytest.raises(InputError, match="img_0002.png is followed by img_0004.png \\(frame 3 is missing\\)"):
        load_session(root)


@pytest.mark.parametrize("threads", [True, False])
def test_cameras_are_decoded_in_step(tmp_path, threads):
    s = load_session(_numbered_frames(tmp_path / "s"))
    got = list(read_in_step(s, range(2, 5), ["cam1", "cam0"], threads=threads))
    assert [f for f, _ in got] == [2, 3, 4]
    for f, images in got:
        assert [int(im[0, 0, 0]) for im in images] == [10 * f + 1, 10 * f]
        assert images[0].shape == (48, 64, 3)


def test_video_frames_start_where_asked(video_session):
    s = load_session(video_session)
    direct = read_frames(s.source("cam0"), [3])[0]
    (f, images), = list(read_in_step(s, range(3, 4), ["cam0"]))
    assert f == 3 and np.abs(images[0].astype(int) - direct.astype(int)).mean() < 1.0
    first = read_frames(s.source("cam0"), [0])[0]
    assert np.abs(first.astype(int) - direct.astype(int)).mean() > 1.0


def test_stopping_early_stops_the_readers(tmp_path):
    import threading

    s = load_session(_numbered_frames(tmp_path / "s", n=6))
    before = threading.active_count()
    it = read_in_step(s, range(6), prefetch=1)
    next(it)
    it.close()
    assert threading.active_count() == before


@pytest.mark.parametrize("text, expected", [(None, range(10)), ("2:5", range(2, 5)), ("7:", range(7, 10)), (":-2", range(0, 8))])
def test_frame_ranges(text, expected):
    assert parse_frame_range(text, 10) == expected


@pytest.mark.parametrize("text", ["5", "8:2", "a:b"])
def test_bad_frame_ranges(text):
    with pytest.raises(InputError):
        parse_frame_range(text, 10)


def test_a_header_overstating_by_a_frame_is_accepted(video_session, monkeypatch, caplog):
    import pipeline.video

    real = pipeline.video.open_capture

    class Overstating:
        def __init__(self, path):
            self.cap = real(path)

        def get(self, prop):
            value = self.cap.get(prop)
            return value + 1 if prop == cv2.CAP_PROP_FRAME_COUNT else value

        def __getattr__(self, name):
            return getattr(self.cap, name)

    monkeypatch.setattr(pipeline.video, "open_capture", Overstating)
    with caplog.at_level(logging.WARNING):
        s = load_session(video_session)
    assert s.n_frames == 5 and "announces 6 frames, 5 can be decoded" in caplog.text
