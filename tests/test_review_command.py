"""silmocap review: summary, --frame, --plot, --overlay, --truth and bad inputs, on logs of known content."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest

from pipeline.cli import main
from pipeline.logread import read_frame_views, read_log
from solver.errors import InputError
from solver.names import JOINTS
from test_review_helpers import FPS, write_known_log, truncate


@pytest.fixture(scope="module")
def known(tmp_path_factory):
    return write_known_log(tmp_path_factory.mktemp("logs") / "known.mcap", n_frames=12, hull=True)


def _run(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_read_log_round_trip(known):
    c = read_log(known.path)
    assert not c.truncated and c.warnings == ()
    np.testing.assert_array_equal(c.poses.frames, known.frames)
    np.testing.assert_allclose(c.poses.times_s, known.frames / FPS, atol=1e-9)
    np.testing.assert_allclose(c.poses.joints_m, known.joints_m, equal_nan=True)
    assert list(c.poses.status[[0, 2, 5]]) == ["ok", "partial", "failed"]
    assert c.poses.posture[7] is None and c.poses.posture[0] == known.posture[0]
    assert c.poses.reasons[2, JOINTS.index("left_elbow")] == known.null_reason
    assert c.poses.reasons[0, 0] == ""
    assert c.metadata["silmocap"]["session"] == "known"
    assert set(c.attachments) == {"calibration.toml", "body.toml"}
    assert c.rig().names == known.rig.names
    np.testing.assert_allclose(c.metrics.values["residuals.torso_eig"], 0.001 * np.arange(1, 13))
    assert c.hull is not None and c.hull.flagged.sum() == 1 and c.hull.frames[c.hull.flagged][0] == known.frames[4]


def test_frame_views_decoded(known):
    v = read_frame_views(known.path, "cam0", int(known.frames[3]))
    assert v.image_bgr.shape == (480, 640, 3) and v.mask.shape == (480, 640)
    assert v.mask.sum() > 500
    # The annotations are the projected joints the helper drew: the first polyline starts at left_wrist.
    px = known.rig["cam0"].project(known.joints_m[3, 0])
    np.testing.assert_allclose(v.annotations.polylines[0][0], px, atol=1e-3)
    assert v.annotations.texts[0][0] == "left_wrist"


@pytest.mark.parametrize("keep", [0.35, 0.8])
def test_killed_log_reads_what_was_written(known, tmp_path, keep):
    # The raw writer's small chunks put the cut inside the frames, as in a run killed mid-way.
    raw = write_known_log(tmp_path / "raw.mcap", n_frames=12, writer="raw")
    cut = tmp_path / "cut.mcap"
    truncate(raw.path, cut, keep)
    c = read_log(cut)
    assert c.truncated and c.warnings and "ends early" in c.warnings[0]
    assert 0 < c.poses.n_frames < 12
    n = c.poses.n_frames
    np.testing.assert_allclose(c.poses.joints_m, known.joints_m[:n], equal_nan=True)


def test_unfinished_writer_log(tmp_path):
    k = write_known_log(tmp_path / "unfinished.mcap", n_frames=30, finish=False, images=False)
    c = read_log(k.path)
    assert c.truncated and 0 < c.poses.n_frames <= 30
    np.testing.assert_array_equal(c.poses.frames, k.frames[: c.poses.n_frames])


def test_summary_has_the_counts(known, capsys):
    code, out, _ = _run(["review", str(known.path)], capsys)
    assert code == 0
    assert "frames: 12 (index 10..21)" in out
    assert "ok 10 (83.3%)" in out and "partial 1 (8.3%)" in out and "failed 1 (8.3%)" in out
    assert "none 2" in out
    # left_elbow is null in 2 of 12 frames, the others in 1.
    assert re.search(r"left_elbow\s+83\.3%\s+2\s+0\s+seen in fewer than 2 views \(2\)", out)
    assert re.search(r"right_wrist\s+91\.7%\s+1", out)
    # residual median of 0.001..0.012 = 0.0065; centerline timing median 20 + 5.5 ms.
    assert re.search(r"residuals\.torso_eig\s+0\.0065", out)
    assert re.search(r"timings_s\.centerline\s+25\.50 ms", out)
    assert "hull check: 12 frames, 1 flagged" in out and "hull far from skeleton" in out


def test_frame_table(known, capsys):
    fr = int(known.frames[2])
    code, out, _ = _run(["review", str(known.path), "--frame", str(fr)], capsys)
    assert code == 0
    assert f"frame {fr}" in out and "status partial" in out
    x = known.joints_m[2, JOINTS.index("right_knee")]
    assert re.search(rf"right_knee\s+{x[0]:.4f}\s+{x[1]:.4f}\s+{x[2]:.4f}", out)
    assert re.search(r"left_elbow\s+-\s+-\s+-\s+seen in fewer than 2 views", out)
    assert re.search(r"residuals\.torso_eig\s+0\.003", out)


def test_plot_png(known, tmp_path, capsys):
    import cv2

    png = tmp_path / "plot.png"
    code, _, _ = _run(["review", str(known.path), "--plot", str(png)], capsys)
    assert code == 0
    img = cv2.imread(str(png))
    from pipeline.plots import PLOT_SIZE_PX

    assert img.shape[1::-1] == PLOT_SIZE_PX
    # Non-trivial: many distinct colours (the joint lines and the strips), not a blank page.
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50
    assert (img.min(axis=-1) < 200).mean() > 0.02
    # The existing file is not overwritten without --force.
    code, _, err = _run(["review", str(known.path), "--plot", str(png)], capsys)
    assert code == 2 and "already exists" in err and len(err.strip().splitlines()) == 1


def test_overlay_png_draws_on_the_logged_image(known, tmp_path, capsys):
    import cv2

    png = tmp_path / "ov.png"
    fr = int(known.frames[3])
    code, out, _ = _run(["review", str(known.path), "--overlay", "cam0", "--frame", str(fr), "-o", str(png)], capsys)
    assert code == 0 and "logged image" in out
    img = cv2.imread(str(png))
    assert img.shape == (480, 640, 3)
    base = read_frame_views(known.path, "cam0", fr).image_bgr
    changed = np.any(np.abs(img.astype(int) - base.astype(int)) > 40, axis=-1)
    assert changed.sum() > 300
    # The skeleton is drawn where the joints project: around the projected neck the picture changed.
    u, v = np.round(known.rig["cam0"].project(known.joints_m[3, JOINTS.index("neck")])).astype(int)
    assert changed[v - 3:v + 4, u - 3:u + 4].any()


def test_overlay_without_images_uses_the_session(tmp_path, capsys):
    import cv2

    k = write_known_log(tmp_path / "noimg.mcap", n_frames=8, images=False)
    session = tmp_path / "session"
    (session / "frames" / "cam1").mkdir(parents=True)
    for i in range(25):
        cv2.imwrite(str(session / "frames" / "cam1" / f"{i:06d}.png"), np.full((480, 640, 3), 3 * i, np.uint8))
    png = tmp_path / "ov.png"
    fr = int(k.frames[1])
    code, out, _ = _run(["review", str(k.path), "--overlay", "cam1", "--frame", str(fr), "-o", str(png),
                         "--session", str(session)], capsys)
    assert code == 0 and "session" in out
    img = cv2.imread(str(png))
    # Background of frame fr of the sequence (grey level 3 * fr) where nothing is drawn.
    assert np.median(img) == 3 * fr


def test_truth_table(known, tmp_path, capsys):
    session = tmp_path / "rendered"
    (session / "truth").mkdir(parents=True)
    truth = known.joints_m.copy()
    truth[np.isnan(truth)] = 0.0
    offset = np.zeros(3)
    offset[2] = 0.010  # every estimated joint is 10 mm off the truth ...
    truth = truth - offset
    # ... except the left and right lower arms of frame 6, swapped in the truth.
    L, R = [JOINTS.index(n) for n in ("left_wrist", "left_elbow")], [JOINTS.index(n) for n in ("right_wrist", "right_elbow")]
    truth[6, L], truth[6, R] = truth[6, R].copy(), truth[6, L].copy()
    frames = [{"frame": int(f), "joints": {n: truth[i, j].tolist() for j, n in enumerate(JOINTS)},
               "posture": known.posture[i] or "upright"} for i, f in enumerate(known.frames)]
    (session / "truth" / "joints.json").write_text(json.dumps({"joints": list(JOINTS), "fps": FPS, "frames": frames}))
    code, out, _ = _run(["review", str(known.path), "--truth", str(session)], capsys)
    assert code == 0
    assert "12 frames in common" in out
    assert re.search(r"neck\s+10\.0\s+10\.0\s+10\.0\s+10\.0\s+91\.7%", out)
    assert re.search(r"left_elbow\s+\S+\s+10\.0\s+\S+\s+\S+\s+83\.3%", out)
    assert "arms 1" in out and "legs 0" in out
    assert "posture agrees with truth: 83.3%" in out


def test_truth_swaps_counted_with_a_joint_missing():
    from types import SimpleNamespace

    from pipeline.commands.review import compare_with_truth

    rng = np.random.default_rng(0)
    truth = rng.normal(0.0, 0.4, (5, len(JOINTS), 3))
    est = truth + rng.normal(0.0, 0.01, truth.shape)  # 1 cm noise: never a swap
    L, R = [JOINTS.index(n) for n in ("left_wrist", "left_elbow")], [JOINTS.index(n) for n in ("right_wrist", "right_elbow")]
    est[2, L], est[2, R] = est[2, R].copy(), est[2, L].copy()      # arms swapped ...
    est[2, JOINTS.index("left_elbow")] = np.nan                      # ... with one elbow undetermined
    est[3, L + R] = np.nan                                           # no arm at all: not a swap
    poses = SimpleNamespace(frames=np.arange(5), joints_m=est, posture=np.array([None] * 5, object),
                            filled=np.zeros(est.shape[:2], bool))
    cmp = compare_with_truth(poses, np.arange(5), truth, np.array([None] * 5, object))
    assert cmp.swapped[:, 0].tolist() == [False, False, True, False, False]
    assert not cmp.swapped[:, 1].any() and cmp.swaps.tolist() == [1, 1, 0, 0]


def test_truth_reports_filled_joints_on_their_own(tmp_path):
    from types import SimpleNamespace

    from pipeline.commands.review import compare_with_truth, truth_text

    truth = np.zeros((4, len(JOINTS), 3))
    est = truth.copy()
    filled = np.zeros((4, len(JOINTS)), bool)
    est[1, 0] = [0.03, 0.0, 0.04]  # a filled joint 50 mm off; every solved joint exact
    filled[1, 0] = filled[2, 3] = True
    poses = SimpleNamespace(frames=np.arange(4), joints_m=est, posture=np.array([None] * 4, object), filled=filled)
    cmp = compare_with_truth(poses, np.arange(4), truth, np.array([None] * 4, object))
    assert cmp.filled.sum() == 2
    out = truth_text(cmp, tmp_path)
    assert "filled by the temporal pass: 2 joints (3.3% of frames x joints), their error mean 25.0 mm" in out


@pytest.mark.parametrize("case", ["missing", "not_mcap", "no_pose", "bad_frame", "overlay_no_o"])
def test_bad_inputs_exit_2_one_line(tmp_path, capsys, case, known):
    from mcap.writer import Writer

    path = tmp_path / "x.mcap"
    argv = ["review", str(path)]
    if case == "not_mcap":
        path.write_text("frame,time\n1,2\n")
    elif case == "no_pose":
        with open(path, "wb") as f:
            w = Writer(f)
            w.start()
            ch = w.register_channel("/other", "json", 0)
            w.add_message(ch, 0, b"{}", 0)
            w.finish()
    elif case == "bad_frame":
        argv = ["review", str(known.path), "--frame", "999"]
    elif case == "overlay_no_o":
        argv = ["review", str(known.path), "--overlay", "cam0", "--frame", "10"]
    code, out, err = _run(argv, capsys)
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and err.startswith("silmocap review: error:")
    expected = {"missing": "no such file", "not_mcap": "not an MCAP", "no_pose": "no /pose",
                "bad_frame": "frame 999 is not in the log", "overlay_no_o": "needs --frame N and -o"}[case]
    assert expected in err


def test_read_log_raises_input_error_for_a_folder(tmp_path):
    with pytest.raises(InputError, match="folder"):
        read_log(tmp_path)


def test_truth_from_another_runs_json_export(known, tmp_path, capsys):
    other = tmp_path / "other.json"
    assert main(["export", str(known.path), "-o", str(other)]) == 0
    capsys.readouterr()
    code, out, _ = _run(["review", str(known.path), "--truth", str(other)], capsys)
    assert code == 0 and "12 frames in common" in out
    # The same poses: zero error wherever both have the joint.
    assert re.search(r"ALL\s+0\.0\s+0\.0\s+0\.0\s+0\.0", out)
    assert "arms 0" in out


def test_log_without_metrics_or_calibration(tmp_path, capsys):
    k = write_known_log(tmp_path / "bare.mcap", n_frames=8, images=False, metrics=False)
    code, out, _ = _run(["review", str(k.path)], capsys)
    assert code == 0 and "metrics (median" not in out and "timings per frame" not in out and "hull check" not in out
    code, out, _ = _run(["review", str(k.path), "--frame", "12"], capsys)
    assert code == 0 and "diagnostics" not in out


def test_overlay_over_a_session_video(tmp_path, capsys):
    import cv2

    k = write_known_log(tmp_path / "noimg.mcap", n_frames=8, images=False)
    (tmp_path / "s" / "videos").mkdir(parents=True)
    vw = cv2.VideoWriter(str(tmp_path / "s" / "videos" / "cam2.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 30, (640, 480))
    for i in range(16):
        vw.write(np.full((480, 640, 3), 10 * i, np.uint8))
    vw.release()
    png = tmp_path / "v.png"
    fr = int(k.frames[2])  # frame 12 of the video: grey 120
    code, out, _ = _run(["review", str(k.path), "--overlay", "cam2", "--frame", str(fr), "-o", str(png),
                         "--session", str(tmp_path / "s")], capsys)
    assert code == 0
    assert abs(float(np.median(cv2.imread(str(png)))) - 10 * fr) <= 3
