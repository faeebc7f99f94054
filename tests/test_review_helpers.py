"""Logs of known content for the review / export / logread tests, written with the raw mcap Writer.

The layout follows CONTRACT.md "The log" (``/pose``) and the Foxglove topics the pipeline writes
(``/<camera>/mask``, ``/<camera>/image``, ``/<camera>/annotations``, ``/metrics``, metadata
``silmocap``, attachments ``calibration.toml`` and ``body.toml``).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from data_tools.kinematics import forward, sample_poses
from data_tools.synthetic import DEFAULT_BODY, random_rig
from solver.camera import Rig
from solver.names import JOINTS

FPS = 30.0


@dataclass(frozen=True, eq=False)
class KnownLog:
    path: Path
    rig: Rig
    joints_m: np.ndarray      # (F, 15, 3), NaN where null in the log
    posture: np.ndarray       # (F,) object
    frames: np.ndarray        # (F,)
    null_reason: str


def pose_doc(frame: int, t_s: float, joints: np.ndarray, posture, reason: str) -> dict:
    seen = np.all(np.isfinite(joints), axis=-1)
    status = "ok" if seen.all() else ("failed" if not seen.any() else "partial")
    sec = int(t_s)
    return {
        "frame": int(frame),
        "timestamp": {"sec": sec, "nsec": int(round((t_s - sec) * 1e9))},
        "status": status,
        "posture": posture,
        "joints": {n: ({"x": float(p[0]), "y": float(p[1]), "z": float(p[2])} if s else None)
                   for n, p, s in zip(JOINTS, joints, seen)},
        "reasons": {n: reason for n, s in zip(JOINTS, seen) if not s},
    }


def _known_content(n_frames: int, seed: int):
    rng = np.random.default_rng(seed)
    body = DEFAULT_BODY
    params, labels = sample_poses(body, n_frames, rng)
    joints = forward(body, params)
    posture = labels.astype(object).copy()
    reason = "seen in fewer than 2 views"
    joints[2, JOINTS.index("left_elbow")] = np.nan
    joints[5] = np.nan
    posture[5] = None
    posture[7] = None
    rig = random_rig(rng, 3, distortion=False)
    frames = np.arange(n_frames) + 10
    return body, joints, posture, reason, rig, frames


def _metrics(i: int, fr: int, hull: bool) -> dict:
    m = {"frame": int(fr), "residuals": {"torso_eig": 0.001 * (i + 1), "limb_plane_m": 0.002},
         "timings_s": {"segmentation": 0.010, "centerline": 0.020 + 0.001 * i, "solve": 0.003},
         # As pipeline.runner writes them: per view, a reason when the view gave little.
         "views": {"cam0": {"area_px": 0 if i == 5 else 5000 + i, "quality": 0.0 if i == 5 else 1.0,
                            "reason": f"empty frame: only {i} px of foreground" if i in (5, 6) else ""},
                   "cam1": {"area_px": 4000, "quality": 0.8, "reason": ""}},
         "labelling": {"cost": 1.5, "reasons": ["legs: no candidates in any view", "arms: weak"] if i == 5 else []}}
    if hull:
        m["hull"] = _hull_score(i)
    return m


def _hull_score(i: int) -> dict:
    return {"axis_inside": 0.95, "hull_near": 0.9 if i != 4 else 0.3,
            "flagged": i == 4, "reason": "hull far from skeleton" if i == 4 else ""}


def write_known_log(path: Path, *, n_frames: int = 12, seed: int = 3, images: bool = True,
                    finish: bool = True, metrics: bool = True, hull: bool = False,
                    writer: str = "pipeline") -> KnownLog:
    """A log of ``n_frames`` (>= 8) random poses; frame 2 lacks left_elbow, frame 5 failed, frame 7 posture None.

    ``writer="pipeline"`` writes it with :class:`pipeline.log.LogWriter` (the run's own writer, hull
    scores on ``/hull/score``); ``"raw"`` with the bare mcap Writer (hull scores inside ``/metrics``),
    which can also leave the file unfinished (``finish=False``: a killed run).
    """
    if writer == "pipeline" and finish:
        return _write_with_log_writer(path, n_frames=n_frames, seed=seed, images=images, metrics=metrics, hull=hull)
    from mcap.writer import CompressionType, Writer

    body, joints, posture, reason, rig, frames = _known_content(n_frames, seed)
    f = open(path, "wb")
    w = Writer(f, chunk_size=2048, compression=CompressionType.ZSTD)
    w.start(profile="", library="silmocap-test")
    sid = w.register_schema("silmocap.Pose", "jsonschema", json.dumps({"type": "object"}).encode())
    pose_ch = w.register_channel("/pose", "json", sid)
    met_sid = w.register_schema("silmocap.Metrics", "jsonschema", b'{"type": "object"}')
    met_ch = w.register_channel("/metrics", "json", met_sid)
    img_chs = {}
    if images:
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
        from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
        from mcap_protobuf.schema import register_schema

        ci = register_schema(w, CompressedImage)
        ia = register_schema(w, ImageAnnotations)
        for cam in rig.names[:1]:
            img_chs[cam] = (w.register_channel(f"/{cam}/image", "protobuf", ci),
                            w.register_channel(f"/{cam}/mask", "protobuf", ci),
                            w.register_channel(f"/{cam}/annotations", "protobuf", ia))
    import tomli_w

    w.add_attachment(0, 0, "calibration.toml", "application/toml", tomli_w.dumps(rig.to_dict()).encode())
    w.add_attachment(0, 0, "body.toml", "application/toml", tomli_w.dumps(body.to_dict()).encode())
    w.add_metadata("silmocap", {"version": "0.1.0", "session": "known"})
    for i, fr in enumerate(frames):
        t = fr / FPS
        t_ns = int(round(t * 1e9))
        doc = pose_doc(int(fr), t, joints[i], posture[i], reason)
        w.add_message(pose_ch, t_ns, json.dumps(doc).encode(), t_ns)
        if metrics:
            w.add_message(met_ch, t_ns, json.dumps(_metrics(i, int(fr), hull)).encode(), t_ns)
        for cam, (ich, mch, ach) in img_chs.items():
            _write_views(w, rig[cam], joints[i], ich, mch, ach, t_ns)
    if finish:
        w.finish()
    # Without finish() the open chunk and the summary are never written: a killed run.
    f.close()
    return KnownLog(path, rig, joints, posture, frames, reason)


def _write_with_log_writer(path: Path, *, n_frames: int, seed: int, images: bool, metrics: bool,
                           hull: bool) -> KnownLog:
    import tomli_w

    from pipeline.log import LogWriter, Overlay

    body, joints, posture, reason, rig, frames = _known_content(n_frames, seed)
    atts = {"calibration.toml": tomli_w.dumps(rig.to_dict()), "body.toml": tomli_w.dumps(body.to_dict())}
    reasons = np.where(np.all(np.isfinite(joints), axis=-1), "", reason)
    with LogWriter(path, rig=rig, metadata={"session": "known"}, attachments=atts) as out:
        for i, fr in enumerate(frames):
            t_ns = int(round(fr / FPS * 1e9))
            out.write_pose(int(fr), t_ns, joints[i], list(reasons[i]), posture[i])
            if metrics:
                m = _metrics(i, int(fr), hull)  # as the runner: the scores in /metrics and /hull/score
                del m["frame"]
                out.write_metrics(int(fr), t_ns, m)
            if hull:
                out.write_hull(int(fr), t_ns, joints[i][np.all(np.isfinite(joints[i]), axis=-1)], _hull_score(i))
            if images:
                cam = rig.cameras[0]
                img, mask, px, ok = _views(cam, joints[i])
                out.write_image(cam.name, t_ns, img)
                out.write_mask(cam.name, t_ns, mask > 0)
                lines = [(px[[a, b]], (1.0, 0.2, 0.0, 1.0)) for a, b in ((0, 1), (6, 7)) if ok[a] and ok[b]]
                texts = [(px[a], JOINTS[a], (1.0, 1.0, 1.0, 1.0)) for a, b in ((0, 1), (6, 7)) if ok[a] and ok[b]]
                out.write_annotations(cam.name, t_ns, Overlay(lines=lines, texts=texts))
            out.end_frame()
    return KnownLog(path, rig, joints, posture, frames, reason)


def _views(cam, joints):
    import cv2

    W, H = cam.size
    img = np.full((H, W, 3), 60, np.uint8)
    mask = np.zeros((H, W), np.uint8)
    px = cam.project(joints)
    ok = np.all(np.isfinite(px), axis=-1)
    for a, b in ((0, 1), (1, 2), (6, 7), (7, 8), (12, 13)):
        if ok[a] and ok[b]:
            cv2.line(mask, tuple(int(v) for v in px[a]), tuple(int(v) for v in px[b]), 255, 15)
    img[mask > 0] = (200, 180, 160)
    return img, mask, px, ok


def _write_views(w, cam, joints, ich, mch, ach, t_ns) -> None:
    import cv2
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
    from foxglove_schemas_protobuf.Point2_pb2 import Point2
    from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
    from foxglove_schemas_protobuf.TextAnnotation_pb2 import TextAnnotation

    img, mask, px, ok = _views(cam, joints)
    sec, nsec = divmod(t_ns, 10**9)
    _, jpg = cv2.imencode(".jpg", img)
    _, png = cv2.imencode(".png", mask)
    for ch, data, fmt in ((ich, jpg, "jpeg"), (mch, png, "png")):
        m = CompressedImage(frame_id=cam.name, data=data.tobytes(), format=fmt)
        m.timestamp.seconds, m.timestamp.nanos = sec, nsec
        w.add_message(ch, t_ns, m.SerializeToString(), t_ns)
    ann = ImageAnnotations()
    for a, b in ((0, 1), (6, 7)):
        if ok[a] and ok[b]:
            pa = PointsAnnotation(type=PointsAnnotation.LINE_STRIP, thickness=3.0,
                                  points=[Point2(x=float(px[a, 0]), y=float(px[a, 1])),
                                          Point2(x=float(px[b, 0]), y=float(px[b, 1]))])
            pa.outline_color.r, pa.outline_color.g, pa.outline_color.a = 1.0, 0.2, 1.0
            ann.points.append(pa)
            t = TextAnnotation(text=JOINTS[a], font_size=12.0, position=Point2(x=float(px[a, 0]), y=float(px[a, 1])))
            ann.texts.append(t)
    w.add_message(ach, t_ns, ann.SerializeToString(), t_ns)


def truncate(src: Path, dst: Path, keep: float = 0.6) -> None:
    """Copy the first ``keep`` share of ``src``'s bytes: a log whose writing was killed mid-chunk."""
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * keep)])


import pytest  # noqa: E402


@pytest.mark.parametrize("writer", ["pipeline", "raw"])
def test_known_log_is_a_contract_log(tmp_path, writer):
    from mcap.reader import make_reader

    k = write_known_log(tmp_path / "a.mcap", n_frames=8, writer=writer)
    with open(k.path, "rb") as f:
        r = make_reader(f)
        msgs = [(c, m) for _, c, m in r.iter_messages(topics=["/pose"])]
    assert len(msgs) == 8
    ch, m = msgs[0]
    assert ch.message_encoding == "json"
    doc = json.loads(m.data)
    assert m.log_time == int(round(10 / FPS * 1e9))
    assert set(doc["joints"]) == set(JOINTS)
