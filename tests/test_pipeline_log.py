import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from data_tools.synthetic import random_rig
from pipeline.log import (HULL_SCORE_SCHEMA, POSE_LOG_SCHEMA, POSE_SCHEMA, LogWriter, Overlay, _quaternion, check_output, pose_message, recover)
from pipeline.logread import read_log
from pipeline_helpers import foxglove_schema_problems, read_messages
from solver.camera import rodrigues
from solver.errors import InputError
from solver.names import JOINTS

REPO = Path(__file__).resolve().parents[1]


def _joints(rng, missing=()):
    j = rng.normal(0, 0.5, (15, 3)) + [0, 0, 1]
    for name in missing:
        j[JOINTS.index(name)] = np.nan
    return j


@pytest.mark.parametrize("missing, status", [((), "ok"), (("left_elbow", "navel"), "partial"), (JOINTS, "failed")])
def test_pose_message_follows_the_contract(missing, status):
    rng = np.random.default_rng(0)
    reasons = ["seen in fewer than 2 views" if n in missing else "" for n in JOINTS]
    msg = pose_message(12, 400_000_000, _joints(rng, missing), reasons, "twisted" if status != "failed" else None)
    jsonschema.validate(msg, POSE_SCHEMA)
    assert list(msg["joints"]) == list(JOINTS)
    assert msg["status"] == status and msg["timestamp"] == {"sec": 0, "nsec": 400000000} and msg["frame"] == 12
    assert set(msg["reasons"]) == set(missing)
    assert all(msg["joints"][n] is None for n in missing)
    assert all(msg["reasons"][n] == "seen in fewer than 2 views" for n in missing)


def test_log_schemas_are_readable_by_foxglove():
    assert foxglove_schema_problems(POSE_LOG_SCHEMA) == []
    assert foxglove_schema_problems(HULL_SCORE_SCHEMA) == []
    # The strict schema uses unions, which Foxglove's reader rejects: that is why the log stores the other.
    assert foxglove_schema_problems(POSE_SCHEMA) != []


def test_diagnostics_are_named_by_what_they_index():
    from pipeline.process import frame_diagnostics

    d = {"segment_views": np.arange(16).reshape(2, 8), "limb_joint_sigma_m": np.ones((2, 4, 3)),
         "navel_guess_m": np.zeros((2, 3)), "torso_corrected": np.array(["no", "yes"], object), "other": np.ones((2, 8))}
    got = frame_diagnostics(d, 1)
    assert got["segment_views"]["left_lower_arm"] == 8 and got["segment_views"]["right_upper_leg"] == 15
    assert got["limb_joint_sigma_m"]["right_leg"] == {"end": 1.0, "middle": 1.0, "root": 1.0}
    assert got["navel_guess_m"] == {"x": 0.0, "y": 0.0, "z": 0.0}
    assert got["torso_corrected"] == "yes" and got["other"] == [1.0] * 8


def test_pose_schema_rejects_a_missing_joint():
    msg = pose_message(0, 0, np.zeros((15, 3)), [""] * 15, "upright")
    del msg["joints"]["navel"]
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(msg, POSE_SCHEMA)


def test_quaternion_matches_rotation():
    rng = np.random.default_rng(1)
    for _ in range(50):
        R = rodrigues(rng.normal(0, 2, 3))
        x, y, z, w = _quaternion(R)
        Q = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        assert np.allclose(Q, R, atol=1e-9)


def test_every_topic_round_trips(tmp_path):
    rng = np.random.default_rng(2)
    rig = random_rig(rng, 2, size=(64, 48))
    out = tmp_path / "log.mcap"
    with LogWriter(out, rig=rig, metadata={"torso": "robust"}, attachments={"calibration.toml": "x = 1", "body.toml": b"y = 2"}) as w:
        for f in range(3):
            t = f * 33_333_333
            w.write_pose(f, t, _joints(rng, ("navel",) if f == 1 else ()), ["" if n != "navel" else "no torso" for n in JOINTS], "lateral")
            w.write_metrics(f, t, {"timings_s": {"solve": 0.001}, "solver": {"rms_px": np.array([1.0, np.nan])}})
            for cam in rig.names:
                mask = np.zeros((48, 64), bool)
                mask[10:30, 20:40] = True
                w.write_mask(cam, t, mask)
                w.write_image(cam, t, np.full((48, 64, 3), 100, np.uint8))
                w.write_annotations(cam, t, Overlay(lines=[(np.array([[1, 2], [3, 4], [np.nan, 1]]), (1, 0, 0, 1))],
                                                    points=[(np.array([[5.0, 6.0]]), (0, 1, 0, 1))],
                                                    texts=[(np.array([7.0, 8.0]), "left_wrist", (1, 1, 1, 1))]))
            w.write_hull(f, t, rng.normal(0, 1, (100, 3)), {"axis_inside": 0.9, "hull_near": 0.8, "flagged": False})
            w.end_frame()
    msgs, schemas = read_messages(out)
    expected = {"/pose", "/metrics", "/skeleton", "/tf", "/hull", "/hull/score"}
    for cam in rig.names:
        expected |= {f"/{cam}/calibration", f"/{cam}/mask", f"/{cam}/image", f"/{cam}/annotations"}
    assert set(msgs) == expected
    assert schemas["/pose"].name == "silmocap.Pose" and schemas["/pose"].encoding == "jsonschema"
    poses = msgs["/pose"]
    assert [t for t, _ in poses] == [0, 33_333_333, 66_666_666]
    assert poses[1][1]["status"] == "partial" and poses[1][1]["reasons"] == {"navel": "no torso"}
    assert msgs["/metrics"][0][1]["solver"]["rms_px"] == [1.0, None]
    calib = msgs[f"/{rig.names[0]}/calibration"][0][1]
    assert calib.distortion_model == "plumb_bob" and calib.frame_id == rig.names[0]
    assert np.allclose(np.array(calib.K).reshape(3, 3), rig.cameras[0].matrix)
    tf = msgs["/tf"][0][1].transforms[0]
    assert tf.parent_frame_id == "world" and np.allclose([tf.translation.x, tf.translation.y, tf.translation.z], rig.cameras[0].center)
    ann = msgs[f"/{rig.names[0]}/annotations"][0][1]
    assert len(ann.points) == 2 and len(ann.points[0].points) == 2 and ann.texts[0].text == "left_wrist"
    assert msgs["/hull"][0][1].point_stride == 12 and len(msgs["/hull"][0][1].data) == 1200
    sk = msgs["/skeleton"][0][1].entities[0]
    assert len(sk.spheres) == 15 and len(sk.triangles) == 2 and len(sk.lines[0].points) == 2 * 14
    for topic in ("/pose", "/metrics", "/hull/score"):
        assert foxglove_schema_problems(json.loads(schemas[topic].data)) == [], topic
    assert msgs["/metrics"][0][1]["solver"]["rms_px"] == [1.0, None]
    contents = read_log(out)
    assert contents.metadata["silmocap"]["torso"] == "robust"
    assert contents.attachment_text("body.toml") == "y = 2"
    assert not list(tmp_path.glob(".*partial"))


def test_existing_output_needs_force(tmp_path):
    out = tmp_path / "old.mcap"
    out.write_bytes(b"old log")
    with pytest.raises(InputError, match="already exists"):
        check_output(out, force=False)
    assert check_output(out, force=True) == out


def test_force_keeps_the_old_file_until_the_first_frame(tmp_path):
    rig = random_rig(np.random.default_rng(3), 2)
    out = tmp_path / "old.mcap"
    out.write_bytes(b"old log")
    with pytest.raises(RuntimeError):
        with LogWriter(out, rig=rig, force=True):
            assert out.read_bytes() == b"old log"
            raise RuntimeError("crash before the first frame")
    assert out.read_bytes() == b"old log"
    assert not list(tmp_path.glob(".*partial"))
    with LogWriter(out, rig=rig, force=True) as w:
        w.write_pose(0, 0, np.zeros((15, 3)), [""] * 15, "upright")
        assert out.read_bytes() == b"old log"
        w.end_frame()
        assert out.read_bytes()[:8] == b"\x89MCAP0\r\n"
    assert read_log(out).poses.n_frames == 1


def test_an_exception_after_frames_leaves_a_finished_log(tmp_path):
    rig = random_rig(np.random.default_rng(4), 2)
    out = tmp_path / "log.mcap"
    with pytest.raises(KeyboardInterrupt):
        with LogWriter(out, rig=rig) as w:
            for f in range(5):
                w.write_pose(f, f * 10**8, np.zeros((15, 3)), [""] * 15, "upright")
                w.end_frame()
            raise KeyboardInterrupt
    contents = read_log(out)
    assert contents.poses.frames.tolist() == [0, 1, 2, 3, 4] and not contents.truncated


_KILLED_WRITER = textwrap.dedent("""
    import sys, time
    import numpy as np
    from data_tools.synthetic import random_rig
    from pipeline.log import LogWriter
    rig = random_rig(np.random.default_rng(0), 3)
    with LogWriter(sys.argv[1], rig=rig, flush_interval_s=0.25) as w:
        for f in range(100000):
            w.write_pose(f, f * 33_333_333, np.full((15, 3), f, float), [""] * 15, "upright")
            w.write_metrics(f, f * 33_333_333, {"timings_s": {"solve": 0.0}})
            w.end_frame()
            print(f, flush=True)
            time.sleep(0.004)
""")


def test_a_killed_writer_leaves_all_but_the_last_second(tmp_path):
    out = tmp_path / "killed.mcap"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(out)], stdout=subprocess.PIPE, text=True, env=env)
    last = -1
    try:
        for line in proc.stdout:  # type: ignore[union-attr]
            last = int(line)
            if last >= 150:
                break
        time.sleep(0.3)
    finally:
        proc.kill()
        proc.wait()
    # Frames printed after our read are also written: count them as done.
    rest = proc.stdout.read().split()  # type: ignore[union-attr]
    proc.stdout.close()  # type: ignore[union-attr]
    last = int(rest[-1]) if rest else last
    contents = read_log(out)
    frames = contents.poses.frames
    assert contents.truncated
    assert frames.tolist() == list(range(frames.size))
    # Written at most one flush interval (0.25 s, ~50 frames at ~4-5 ms each) before the kill.
    assert frames.size >= last + 1 - 100
    assert np.allclose(contents.poses.joints_m[-1], frames[-1])
    fixed = tmp_path / "fixed.mcap"
    n = recover(out, fixed)
    assert n > frames.size
    msgs, _ = read_messages(fixed)
    assert [m["frame"] for _, m in msgs["/pose"]] == frames.tolist()


def test_annotations_in_wire_format_equal_the_protobuf_messages():
    from foxglove_schemas_protobuf.Color_pb2 import Color
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
    from foxglove_schemas_protobuf.Point2_pb2 import Point2
    from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
    from google.protobuf.timestamp_pb2 import Timestamp

    from pipeline.log import annotations_bytes

    rng = np.random.default_rng(4)
    strip = np.vstack([rng.uniform(0, 640, (300, 2)), [[0.0, 0.0], [np.nan, 5.0]]])
    pairs = np.array([[1.0, 2.0], [3.0, 4.0], [np.nan, 1.0], [5.0, 6.0], [-7.5, 8.25], [9.0, 1e-300]])
    overlay = Overlay(lines=[(strip, (1, 0, 0, 1)), (np.array([[1.0, 1.0]]), (1, 0, 0, 1)), (np.full((3, 2), np.nan), (1, 0, 0, 1)),
                             (np.zeros((0, 2)), (1, 0, 0, 1))],
                      line_lists=[(np.vstack([pairs, [[1.0, 1.0]]]), (0, 0, 1, 0.5))],  # an odd point is no pair
                      points=[(np.array([[5.0, 6.0]]), (0, 1, 0, 1))], texts=[(np.array([7.0, 8.0]), "left_wrist", (1, 1, 1, 1))])
    t_ns = 3_033_333_333
    got = ImageAnnotations.FromString(annotations_bytes(overlay, t_ns))
    ts = Timestamp(seconds=3, nanos=33_333_333)

    def points(kind, pts, thickness, rgba):
        return PointsAnnotation(timestamp=ts, type=kind, thickness=thickness, outline_color=Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
                                points=[Point2(x=x, y=y) for x, y in pts])

    T = PointsAnnotation.Type
    assert list(got.points) == [points(T.LINE_STRIP, strip[:-1], 1.5, (1, 0, 0, 1)),  # NaN dropped, a 1-point strip too
                                points(T.LINE_LIST, pairs[[0, 1, 4, 5]], 3.0, (0, 0, 1, 0.5)),  # the pair with a NaN dropped
                                points(T.POINTS, [[5.0, 6.0]], 8.0, (0, 1, 0, 1))]
    assert [t.text for t in got.texts] == ["left_wrist"] and got.texts[0].position == Point2(x=7.0, y=8.0)
