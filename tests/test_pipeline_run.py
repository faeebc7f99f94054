import json
import shutil

import cv2
import jsonschema
import numpy as np
import pytest

from pipeline.cli import main
from pipeline.log import POSE_SCHEMA
from pipeline.logread import read_log
from pipeline.session import load_session
from pipeline.stages import ViewSettings, iter_views, split_cameras
from pipeline_helpers import foxglove_schema_problems, read_messages
from pipeline_session import make_session
from solver.names import JOINTS

try:
    from centerline import Labeller  # noqa: F401
    HAVE_LABELLER = True
except ImportError:
    try:
        from centerline.label import Labeller  # noqa: F401
        HAVE_LABELLER = True
    except ImportError:
        HAVE_LABELLER = False
needs_labeller = pytest.mark.skipif(not HAVE_LABELLER, reason="centerline.Labeller (task 'centerline') has not landed yet")


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    root, truth = make_session(tmp_path_factory.mktemp("run") / "sess", 4, n_cameras=3, video=False)
    return root


def _run(*argv):
    return main(["-q", "run", *map(str, argv)])


@needs_labeller
def test_run_writes_every_topic(session, tmp_path):
    out = tmp_path / "run.mcap"
    assert _run(session, "-o", out, "--images", "--workers", "1") == 0
    msgs, schemas = read_messages(out)
    cams = ("cam0", "cam1", "cam2")
    for c in cams:
        assert len(msgs[f"/{c}/mask"]) == 4 and len(msgs[f"/{c}/image"]) == 4 and len(msgs[f"/{c}/annotations"]) == 4
        assert msgs[f"/{c}/calibration"][0][1].width == 320
        mask = cv2.imdecode(np.frombuffer(msgs[f"/{c}/mask"][0][1].data, np.uint8), cv2.IMREAD_UNCHANGED)
        assert mask.shape == (240, 320) and set(np.unique(mask)) <= {0, 255} and (mask > 0).sum() > 200
    assert [t for t, _ in msgs["/pose"]] == [0, 33_333_333, 66_666_667, 100_000_000]
    for t, m in msgs["/pose"]:
        jsonschema.validate(m, POSE_SCHEMA)
        assert list(m["joints"]) == list(JOINTS)
        assert {k for k, v in m["joints"].items() if v is None} == set(m["reasons"])
    # Every frame's topics share the frame's log time.
    times = {t for t, _ in msgs["/pose"]}
    assert {t for t, _ in msgs["/metrics"]} == times and {t for t, _ in msgs["/cam1/mask"]} == times
    metrics = msgs["/metrics"][0][1]
    assert {"segmentation", "centerline", "label", "solve"} <= set(metrics["timings_s"])
    # CPU seconds beside the wall ones (on shared cores the wall includes waiting for a core).
    assert {"segmentation", "centerline", "encode", "label", "solve", "log"} <= set(metrics["cpu_s"])
    assert all(v >= 0 for v in metrics["cpu_s"].values()) and metrics["cpu_s"]["segmentation"] > 0
    assert set(metrics["views"]) == set(cams)
    # The silhouette check (on by default) logs its per-frame counts and its CPU.
    assert "silhouette" in metrics["cpu_s"]
    counts = [m["silhouette"] for _, m in msgs["/metrics"]]
    assert all({"checked", "repaired_tip", "repaired_drop", "nulled", "torso_nulled"} <= set(c) for c in counts)
    assert sum(c["checked"] for c in counts) > 0
    # The left / right repair (on by default) lists the pairs it exchanged back: none in these
    # unrelated random poses (no sequence: neither labelling is a motion).
    assert all(m["left_right_exchanged"] == [] for _, m in msgs["/metrics"])
    assert contents_meta_check(out)
    for topic in ("/pose", "/metrics"):
        assert foxglove_schema_problems(json.loads(schemas[topic].data)) == [], topic
    contents = read_log(out)
    assert contents.metadata["silmocap"]["background"] == "plate"
    assert "calibration.toml" in contents.attachments


def contents_meta_check(out) -> bool:
    meta = read_log(out).metadata["silmocap"]
    return meta["silhouette_check"] == "repair" and meta["swap_repair"] == "arms"


@needs_labeller
def test_hull_check(session, tmp_path):
    out = tmp_path / "hull.mcap"
    assert _run(session, "-o", out, "--frames", "0:2", "--hull-check", "--workers", "1") == 0
    msgs, _ = read_messages(out)
    assert len(msgs["/hull"]) == 2 and len(msgs["/hull"][0][1].data) > 0
    assert {"axis_inside", "hull_near", "flagged"} <= set(msgs["/hull/score"][0][1])
    assert read_log(out).hull is not None


@needs_labeller
def test_an_interrupted_run_leaves_a_finished_log(session, tmp_path, monkeypatch, capsys):
    import pipeline.runner

    def interrupt(frame):
        if frame == 1:
            raise KeyboardInterrupt

    monkeypatch.setattr(pipeline.runner, "frame_delay_hook", interrupt)
    out = tmp_path / "cut.mcap"
    assert _run(session, "-o", out, "--workers", "1", "--batch", "1") == 130
    assert "interrupted" in capsys.readouterr().err
    contents = read_log(out)
    assert not contents.truncated and contents.poses.frames.tolist() == [0, 1]


@needs_labeller
def test_observe_then_solve(session, tmp_path, capsys):
    obs = tmp_path / "obs.json"
    assert main(["-q", "observe", str(session), "-o", str(obs), "--frames", "1:3", "--workers", "1"]) == 0
    doc = json.loads(obs.read_text())
    assert [f["frame"] for f in doc["frames"]] == [1, 2] and doc["fps"] == pytest.approx(30.0)
    out = tmp_path / "obs.mcap"
    assert main(["-q", "solve", "--calibration", str(session / "calibration.toml"), "--body", str(session / "body.toml"),
                 str(obs), "-o", str(out)]) == 0
    assert read_log(out).poses.frames.tolist() == [1, 2]
    assert main(["-q", "observe", str(session), "-o", str(obs)]) == 2
    assert "already exists" in capsys.readouterr().err


@needs_labeller
def test_demo_runs_twice(session, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("SILMOCAP_SAMPLE", str(session))
    monkeypatch.chdir(tmp_path)
    for _ in range(2):
        assert main(["demo", "--workers", "1"]) == 0
    text = capsys.readouterr().out
    assert (tmp_path / "out" / "demo.mcap").is_file() and "frames: 4" in text
    # The closing lines give the CPU of the main process and of the workers (the wall time on
    # shared cores includes waiting for one).
    assert "CPU s (user + system, start-up included): main process" in text
    # Where to go next, naming a camera the session has.
    assert "next: 'silmocap review out/demo.mcap'" in text and "--overlay cam0" in text


@pytest.mark.parametrize("start", ["fork", "spawn"])
def test_views_in_worker_processes_match_one_process(session, monkeypatch, caplog, start):
    import logging
    import threading

    from pipeline.stages import START_METHOD_ENV

    monkeypatch.setenv(START_METHOD_ENV, start)
    s = load_session(session)
    settings = ViewSettings(background="plate", extract=False, masks=True)
    one = list(iter_views(s, range(1, 4), settings, workers=1))
    # Forked only from a single-threaded process (another test may have left a thread behind).
    alone = threading.active_count() == 1
    with caplog.at_level(logging.DEBUG, logger="pipeline.stages"):
        two = list(iter_views(s, range(1, 4), settings, workers=2, block=2))
    assert f"2 worker processes started by {start if alone else 'spawn'}" in caplog.text
    assert [f for f, _ in two] == [1, 2, 3] == [f for f, _ in one]
    for (_, a), (_, b) in zip(one, two):
        assert [v.camera for v in b] == ["cam0", "cam1", "cam2"]
        for va, vb in zip(a, b):
            assert np.array_equal(va.mask(320), vb.mask(320)) and va.area_px > 200


def test_split_cameras():
    assert split_cameras(["a", "b", "c", "d", "e"], 2) == [["a", "c", "e"], ["b", "d"]]
    assert split_cameras(["a"], 4) == [["a"]]


def _no_video(root):
    shutil.rmtree(root / "frames" / "cam2")


def _no_background(root):
    (root / "background" / "cam1.png").unlink()


@pytest.mark.parametrize("breaker, extra, words", [
    (_no_video, [], "camera 'cam2' of calibration.toml has no video or images"),
    (_no_background, ["--background", "plate"], "no background image of camera 'cam1'"),
    (None, ["--frames", "10:20"], "selects no frame of the 4"),
    (None, ["--cameras", "cam0,cam9"], "no camera named 'cam9'"),
])
def test_run_bad_input_is_one_line(session, tmp_path, capsys, breaker, extra, words):
    root = tmp_path / "s"
    shutil.copytree(session, root)
    if breaker:
        breaker(root)
    out = tmp_path / "x.mcap"
    assert _run(root, "-o", out, *extra) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err and not out.exists()


def test_run_refuses_an_existing_output(session, tmp_path, capsys):
    out = tmp_path / "x.mcap"
    out.write_bytes(b"old")
    assert _run(session, "-o", out) == 2
    assert "already exists" in capsys.readouterr().err and out.read_bytes() == b"old"


@needs_labeller
def test_a_failing_view_or_frame_does_not_stop_the_run(session, tmp_path, monkeypatch, caplog):
    import centerline
    import pipeline.commands.run as run_cmd

    real = centerline.extract_view
    calls = {"n": 0}

    def flaky(mask, camera, body, **kw):
        calls["n"] += 1
        if camera.name == "cam1":
            raise RuntimeError("boom")
        return real(mask, camera, body, **kw)

    monkeypatch.setattr(centerline, "extract_view", flaky)
    real_label = run_cmd.label_frame

    def label(labeller, s, frame, views, logger):
        if frame == 2:
            labeller = None  # AttributeError inside: the frame is left unobserved
        return real_label(labeller, s, frame, views, logger)

    monkeypatch.setattr(run_cmd, "label_frame", label)
    out = tmp_path / "flaky.mcap"
    assert _run(session, "-o", out, "--workers", "1") == 0
    msgs, _ = read_messages(out)
    assert [m["frame"] for _, m in msgs["/pose"]] == [0, 1, 2, 3]
    assert msgs["/pose"][2][1]["status"] == "failed"
    assert "centre-line extraction failed" in msgs["/metrics"][0][1]["views"]["cam1"]["reason"]
    assert "labelling failed" in msgs["/metrics"][2][1]["labelling"]["reasons"][0]


@needs_labeller
def test_a_damaged_image_mid_run_keeps_the_frames_before(session, tmp_path, capsys):
    root = tmp_path / "s"
    shutil.copytree(session, root)
    (root / "frames" / "cam1" / "000002.png").write_bytes(b"not a png")
    out = tmp_path / "cut.mcap"
    assert _run(root, "-o", out, "--workers", "1", "--batch", "1") == 2
    err = capsys.readouterr().err
    assert "000002.png: cannot read the image" in err and "holds the 2 frames done so far" in err
    assert read_log(out).poses.frames.tolist() == [0, 1]


def test_a_stuck_worker_fails_the_run_instead_of_hanging_it(session, monkeypatch):
    import multiprocessing
    import time

    from pipeline.stages import TEST_STALL_ENV
    from solver.errors import SilmocapError

    # Spawned workers inherit the environment: each one sleeps for good when asked for frame 2.
    monkeypatch.setenv(TEST_STALL_ENV, "2")
    s = load_session(session)
    settings = ViewSettings(background="plate", extract=False)
    got = []
    t0 = time.monotonic()
    with pytest.raises(SilmocapError, match=r"worker process 1 of 2 \(cameras cam0,cam2\) produced nothing for 10 s and was stopped"):
        for frame, _ in iter_views(s, range(0, 4), settings, workers=2, block=1, stall_timeout=10.0):
            got.append(frame)
    assert got == [0, 1]
    # The stuck workers were stopped (killed), not left behind to hang the interpreter's exit.
    assert time.monotonic() - t0 < 60 and not multiprocessing.active_children()


def test_batches_are_counted_from_the_first_frame_whatever_the_timing(tmp_path, monkeypatch):
    """Slow workers do not cut a batch short: the robust torso's Viterbi backtracks over its batch,
    so where a batch ends changes joints, and a run's result must not depend on the machine's load."""
    import time

    from pipeline import runner, stages

    root, _ = make_session(tmp_path / "sess", 10, n_cameras=2, video=False)
    slow = stages.ViewWorker.next_block

    def next_block(self, n):  # forked workers inherit the patch: each block of frames takes 0.7 s
        time.sleep(0.7)
        return slow(self, n)

    batches: list[list[int]] = []
    solve = runner.FrameWriter._solve_pending

    def record(self):
        batches.append([f for f, *_ in self.pending])
        return solve(self)

    monkeypatch.setattr(stages.ViewWorker, "next_block", next_block)
    monkeypatch.setattr(runner.FrameWriter, "_solve_pending", record)
    monkeypatch.setenv("SILMOCAP_WORKER_START", "fork")
    assert _run(root, "-o", tmp_path / "out.mcap", "--workers", "2", "--batch", "6") == 0
    assert batches == [[0, 1, 2, 3, 4, 5], [6, 7, 8, 9]]
