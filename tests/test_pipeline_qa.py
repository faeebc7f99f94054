"""QA regressions: outputs that cannot be written, folders given as outputs, and other hand-made mistakes.

Every case must end in one line ``silmocap CMD: error: FILE: problem; fix``, exit status 2, no
traceback, and leave nothing half-written.
"""
from __future__ import annotations

import builtins
import errno
import json
import shlex
import subprocess
import sys
import tempfile

import numpy as np
import pytest

from pipeline.cli import main
from pipeline_helpers import solve_inputs
from pipeline_session import make_session
from test_review_helpers import write_known_log

builtins_open = builtins.open


@pytest.fixture(scope="module")
def known(tmp_path_factory):
    return write_known_log(tmp_path_factory.mktemp("qa") / "known.mcap", n_frames=12, hull=False)


@pytest.fixture()
def read_only_folders(monkeypatch):
    """Make creating any file fail as in a read-only folder (the tests may run as root, where chmod does not)."""
    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(tempfile, "mkstemp", refuse)


def _one_line_error(capsys, argv, *words):
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


def test_unwritable_output_is_one_line_for_solve(tmp_path, capsys, read_only_folders):
    solve_inputs(tmp_path, n_frames=3)
    out = tmp_path / "out" / "x.mcap"
    out.parent.mkdir()
    _one_line_error(capsys, ["-q", "solve", "--calibration", str(tmp_path / "calibration.toml"), "--body",
                             str(tmp_path / "body.toml"), str(tmp_path / "obs.json"), "-o", str(out)],
                    str(out), "cannot write", "Permission denied", "-o")
    assert list(out.parent.iterdir()) == []


@pytest.mark.parametrize("argv", [
    ["export", "{log}", "-o", "{dir}/x.csv"],
    ["review", "{log}", "--plot", "{dir}/p.png"],
    ["review", "{log}", "--overlay", "cam0", "--frame", "1", "-o", "{dir}/o.png"],
])
def test_unwritable_output_is_one_line_for_review_and_export(known, tmp_path, capsys, read_only_folders, argv):
    argv = [a.format(log=known.path, dir=tmp_path) for a in argv]
    _one_line_error(capsys, ["-q", *argv], str(tmp_path), "cannot write", "Permission denied")
    assert list(tmp_path.iterdir()) == []


def test_observe_output_folder_is_named_a_folder(tmp_path, capsys):
    session, _ = make_session(tmp_path / "s", n_frames=2, n_cameras=2, size=(160, 120))
    folder = tmp_path / "a_folder"
    folder.mkdir()
    for extra in ([], ["--force"]):  # it used to say "already exists; pass --force", also with --force
        _one_line_error(capsys, ["-q", "observe", str(session), "-o", str(folder), "--workers", "1", *extra],
                        str(folder), "is a folder")
    assert list(folder.iterdir()) == []


def test_observe_unwritable_output_fails_before_processing(tmp_path, capsys, monkeypatch):
    session, _ = make_session(tmp_path / "s", n_frames=2, n_cameras=2, size=(160, 120))
    import pipeline.stages

    def no_processing(*args, **kwargs):
        raise AssertionError("processed frames before checking the output")

    monkeypatch.setattr(pipeline.stages, "iter_views", no_processing)
    monkeypatch.setattr(tempfile, "mkstemp", lambda *a, **k: (_ for _ in ()).throw(PermissionError(13, "Permission denied")))
    _one_line_error(capsys, ["-q", "observe", str(session), "-o", str(tmp_path / "o.json"), "--workers", "1"],
                    "o.json", "cannot write")


def test_export_to_a_folder_says_folder_without_force(known, tmp_path, capsys):
    folder = tmp_path / "d.csv"
    folder.mkdir()
    _one_line_error(capsys, ["-q", "export", str(known.path), "-o", str(folder)], "is a folder")
    _one_line_error(capsys, ["-q", "review", str(known.path), "--plot", str(folder)], "is a folder")


def test_metrics_text_leaves_are_read(known):
    from pipeline.logread import read_log

    m = read_log(known.path).metrics
    i5 = int(np.flatnonzero(m.frames == known.frames[5])[0])
    assert m.texts["views.cam0.reason"][i5] == "empty frame: only 5 px of foreground"
    assert m.texts["labelling.reasons"][i5] == "legs: no candidates in any view; arms: weak"
    assert m.texts["views.cam1.reason"][i5] == ""
    assert "views.cam0.reason" not in m.values


def test_review_frame_says_why_a_view_gave_nothing(known, capsys):
    assert main(["-q", "review", str(known.path), "--frame", str(int(known.frames[5]))]) == 0
    out = capsys.readouterr().out
    views = out[out.index("views:"):out.index("diagnostics:")]
    row = next(line for line in views.splitlines() if line.strip().startswith("cam0"))
    assert row.split()[1:3] == ["0", "0.00"] and row.endswith("empty frame: only 5 px of foreground")
    assert "labelling: legs: no candidates in any view; arms: weak" in out
    assert "views.cam0.area_px" not in out  # in the views table, not repeated among the diagnostics


def test_review_summary_groups_view_reasons(known, capsys):
    assert main(["-q", "review", str(known.path)]) == 0
    out = capsys.readouterr().out
    block = out[out.index("views (median over frames):"):]
    row = next(line for line in block.splitlines() if line.strip().startswith("cam0"))
    # Frames 5 and 6 differ only in the pixel count: one reason, counted twice.
    assert row.split()[3] == "2" and row.endswith("empty frame: only N px of foreground (2)")


@pytest.mark.parametrize("argv", [["review", "{log}"], ["export", "{log}", "-o", "-"]])
def test_output_into_a_closed_pipe_is_no_error(known, argv):
    cmd = [sys.executable, "-m", "pipeline.cli", *[a.format(log=known.path) for a in argv]]
    # `true` exits at once without reading: the command writes into a pipe nobody reads any more.
    p = subprocess.run(f"{shlex.join(cmd)} | true", shell=True, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and p.stderr == "", p.stderr


def test_overlay_label_outline_does_not_run_ahead_of_the_text():
    # The status line read doubled: its dark outline was drawn thicker, and OpenCV's glyphs advance
    # further when thicker, so the outline ran ahead of the white text.
    from pipeline.plots import _label

    img = np.full((40, 400, 3), 128, np.uint8)
    _label(img, "cam1  frame 8  silhouette 4806 px, quality 1.00", (8, 25), (255, 255, 255), 1.0)
    white = np.flatnonzero((img > 200).all(axis=-1).any(axis=0))
    dark = np.flatnonzero((img < 40).all(axis=-1).any(axis=0))
    assert white.size and dark.size
    assert dark.max() <= white.max() + 2 and dark.min() >= white.min() - 2


def test_residual_panel_caps_its_legend_and_uses_a_log_axis_for_outliers():
    import types

    import matplotlib

    matplotlib.use("Agg", force=True)
    from matplotlib.figure import Figure

    from pipeline.logread import Metrics
    from pipeline.plots import _MAX_RESIDUALS, _plot_residuals

    F = 30
    rng = np.random.default_rng(1)
    values = {f"solver.limb_joint_sigma_m.limb{i:02d}": 0.01 + 0.01 * rng.random(F) for i in range(25)}
    values["solver.limb_joint_sigma_m.limb00"][7] = 2.5e6  # an ill-conditioned frame
    contents = types.SimpleNamespace(metrics=Metrics(np.arange(F), values), hull=None,
                                     poses=types.SimpleNamespace(frames=np.arange(F), times_s=np.arange(F) / 30.0))
    ax = Figure().add_subplot()
    _plot_residuals(ax, contents)
    assert len(ax.get_lines()) == _MAX_RESIDUALS
    assert len(ax.get_legend().get_texts()) == _MAX_RESIDUALS
    assert "+15 more" in ax.get_legend().get_title().get_text()
    assert ax.get_yscale() == "log"


@pytest.mark.parametrize("command", ["run", "observe", "solve", "review", "export", "demo"])
def test_help_has_examples_defaults_and_quiet(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "Examples:" in out and "-q, --quiet" in out
    # Every option that takes a value says its default (or that it is required).
    import re as _re

    for opt in ("--output", "--frames", "--cameras", "--background", "--workers", "--fps", "--batch", "--torso",
                "--format", "--session"):
        m = _re.search(rf"^  (?:-\w+ \S+, )?{opt}\b.*?(?=^  -|\Z)", out, _re.M | _re.S)
        if m:
            assert "default" in m.group(0), m.group(0)


def test_quiet_after_the_command(known, tmp_path, capsys):
    assert main(["export", str(known.path), "-o", str(tmp_path / "a.csv"), "-q"]) == 0
    assert capsys.readouterr().out == ""
    assert main(["-q", "export", str(known.path), "-o", str(tmp_path / "b.csv")]) == 0
    assert capsys.readouterr().out == ""
    assert main(["export", str(known.path), "-o", str(tmp_path / "c.csv")]) == 0
    assert "frames ->" in capsys.readouterr().out


def test_observe_closing_line_has_the_rate(tmp_path, capsys):
    session, _ = make_session(tmp_path / "s", n_frames=2, n_cameras=2, size=(160, 120))
    assert main(["observe", str(session), "-o", str(tmp_path / "o.json"), "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "2 frames ->" in out and "frames/s)" in out


def test_run_with_one_camera_is_an_input_error(tmp_path, capsys):
    session, _ = make_session(tmp_path / "s", n_frames=2, n_cameras=2, size=(160, 120))
    _one_line_error(capsys, ["-q", "run", str(session), "--cameras", "cam0", "-o", str(tmp_path / "x.mcap")],
                    "--cameras cam0", "2 views")
    assert not (tmp_path / "x.mcap").exists()


def test_stray_background_images_are_warned_about(tmp_path, caplog):
    import shutil

    from pipeline.session import load_session

    session, _ = make_session(tmp_path / "s", n_frames=2, n_cameras=2, size=(160, 120))
    bg = session / "background"
    shutil.copy(bg / "cam0.png", bg / "cam7.png")
    (bg / "cam1.png").rename(bg / "cam1.jpg")
    with caplog.at_level("WARNING"):
        s = load_session(session)
    assert "cam1" not in s.backgrounds
    text = caplog.text
    assert "background/cam7.png: no camera" in text and "background/cam1.jpg ignored" in text


def test_truth_that_is_not_json_is_named(known, tmp_path, capsys):
    # A file given to --truth is read as the truth JSON, whatever its suffix; before, `--truth run.csv`
    # looked for run.csv/truth/joints.json.
    csv = tmp_path / "run.csv"
    assert main(["-q", "export", str(known.path), "-o", str(csv)]) == 0
    _one_line_error(capsys, ["-q", "review", str(known.path), "--truth", str(csv)], str(csv), "not a truth file")
    _one_line_error(capsys, ["-q", "review", str(known.path), "--truth", str(known.path)], "is not JSON text")


def test_truth_without_postures_says_so(known, tmp_path, capsys):
    doc = tmp_path / "other.json"
    assert main(["-q", "export", str(known.path), "-o", str(doc)]) == 0
    data = json.loads(doc.read_text())
    for f in data["frames"]:
        f["posture"] = None
    doc.write_text(json.dumps(data))
    assert main(["-q", "review", str(known.path), "--truth", str(doc)]) == 0
    assert "posture agrees with truth: not compared" in capsys.readouterr().out


def test_overlay_skeleton_uses_the_logs_side_colours():
    # Before, the overlay drew the left limbs blue and the right red, while /skeleton and the
    # annotations draw left orange and right blue.
    from pipeline.log import LEFT_RGBA, RIGHT_RGBA
    from pipeline.logread import FrameViews
    from pipeline.plots import _colour_bgr, draw_overlay
    from solver.names import JOINT_INDEX, JOINTS

    joints = np.full((len(JOINTS), 2), np.nan)
    joints[JOINT_INDEX["left_wrist"]] = (100, 200)
    joints[JOINT_INDEX["left_elbow"]] = (300, 200)
    joints[JOINT_INDEX["right_wrist"]] = (100, 300)
    joints[JOINT_INDEX["right_elbow"]] = (300, 300)
    img = draw_overlay(np.zeros((480, 640, 3), np.uint8), FrameViews("cam0", 0, None, None, None), joints)
    np.testing.assert_allclose(img[200, 200], _colour_bgr(LEFT_RGBA), atol=2)
    np.testing.assert_allclose(img[300, 200], _colour_bgr(RIGHT_RGBA), atol=2)


def test_solve_warns_about_points_outside_the_images(tmp_path, caplog, capsys):
    solve_inputs(tmp_path, n_frames=4)
    doc = json.loads((tmp_path / "obs.json").read_text())
    argv = ["-q", "solve", "--calibration", str(tmp_path / "calibration.toml"), "--body", str(tmp_path / "body.toml"),
            str(tmp_path / "obs.json"), "-o", str(tmp_path / "a.mcap")]
    with caplog.at_level("WARNING"):
        assert main(argv) == 0
    assert "outside their camera's image" not in caplog.text
    caplog.clear()

    def scale(x):  # marked at three times the calibrated resolution
        return [scale(v) for v in x] if isinstance(x, list) else 3.0 * x

    for f in doc["frames"]:
        for v in f["views"].values():
            for key in ("segments", "points"):
                v[key] = {k: scale(p) for k, p in v.get(key, {}).items()}
    (tmp_path / "obs.json").write_text(json.dumps(doc))
    with caplog.at_level("WARNING"):
        assert main([*argv[:-1], str(tmp_path / "b.mcap")]) == 0
    assert "outside their camera's image" in caplog.text and "another resolution" in caplog.text


def test_session_given_as_a_file_says_which_folder(tmp_path, capsys):
    solve_inputs(tmp_path, n_frames=2)
    _one_line_error(capsys, ["-q", "run", str(tmp_path / "calibration.toml")], "is a file, not a session folder",
                    f"(here: {tmp_path})")


def test_summary_folds_per_segment_figures_into_one_row():
    from pipeline.commands.review import _fold_by_name
    from solver.names import LIMBS, SEGMENTS

    series = {f"solver.segment_views.{s}": np.full(3, float(i)) for i, s in enumerate(SEGMENTS)}
    series.update({f"solver.limb_joint_sigma_m.{limb}.end": np.full(3, 0.01) for limb in LIMBS})
    series["solver.joint_sigma_m"] = np.full(3, 0.02)
    series["solver.point_rms_m.navel"] = np.full(3, 0.1)  # alone: no table of one column
    folded, rest = _fold_by_name(series)
    assert list(rest) == ["solver.joint_sigma_m", "point_rms_m.navel"]
    segs = folded[tuple(SEGMENTS)]["segment_views"]
    assert [float(v[0]) for v in segs] == [float(i) for i in range(len(SEGMENTS))]
    assert list(folded[tuple(LIMBS)]) == ["limb_joint_sigma_m.end"]


def test_summary_of_a_run_log_is_short(tmp_path):
    # ~100 lines of per-segment metrics before; every figure is still shown, side by side.
    from solver.names import SEGMENTS

    from pipeline.commands.review import summary_text
    from pipeline.logread import read_log

    contents = read_log(write_known_log(tmp_path / "k.mcap", n_frames=12).path)
    extra = {f"solver.segment_views.{s}": np.ones(contents.metrics.frames.size) for s in SEGMENTS}
    import dataclasses

    m = dataclasses.replace(contents.metrics, values={**contents.metrics.values, **extra})
    text = summary_text(dataclasses.replace(contents, metrics=m))
    row = next(line for line in text.splitlines() if line.strip().startswith("segment_views"))
    assert row.split()[1:] == ["1"] * len(SEGMENTS)
    assert "L.forearm" in text


def test_observe_keeps_the_frames_before_a_damaged_one(tmp_path, capsys):
    session, _ = make_session(tmp_path / "s", n_frames=3, n_cameras=2, size=(160, 120), video=False)
    (session / "frames" / "cam1" / "000002.png").write_bytes(b"not a png")
    out = tmp_path / "o.json"
    line = _one_line_error(capsys, ["-q", "observe", str(session), "-o", str(out), "--workers", "1"],
                           "000002.png", "holds the 2 frames done so far")
    assert str(out) in line
    assert [f["frame"] for f in json.loads(out.read_text())["frames"]] == [0, 1]


def test_an_empty_log_file_is_named_empty(tmp_path, capsys):
    (tmp_path / "x.mcap").write_bytes(b"")
    _one_line_error(capsys, ["-q", "review", str(tmp_path / "x.mcap")], "x.mcap", "is empty (0 bytes)")


class _FullDisk:
    """A binary file that takes ``limit`` bytes and then fails like a full disk."""

    def __init__(self, path, limit: int) -> None:
        self._f = builtins_open(path, "wb")
        self._left = limit

    def write(self, data) -> int:
        if len(data) > self._left:
            raise OSError(errno.ENOSPC, "No space left on device")
        self._left -= len(data)
        return self._f.write(data)

    def __getattr__(self, name):
        return getattr(self._f, name)


def test_a_full_disk_while_solving_is_one_line_and_keeps_the_flushed_frames(tmp_path, capsys, monkeypatch):
    import pipeline.log
    from pipeline.logread import read_log

    solve_inputs(tmp_path, n_frames=40, n_cameras=3)
    out = tmp_path / "out.mcap"
    monkeypatch.setattr(pipeline.log, "open", lambda path, mode="r": _FullDisk(path, 40_000), raising=False)
    monkeypatch.setattr(pipeline.log.LogWriter, "__init__", _small_chunks(pipeline.log.LogWriter.__init__))
    line = _one_line_error(capsys, ["-q", "solve", "--calibration", str(tmp_path / "calibration.toml"), "--body",
                                    str(tmp_path / "body.toml"), str(tmp_path / "obs.json"), "-o", str(out)],
                           str(out), "No space left on device", "'silmocap review' reads them")
    assert "keeps the frames flushed" in line
    kept = read_log(out)
    assert kept.truncated and 0 < kept.poses.n_frames < 40


def _small_chunks(init):
    def wrapped(self, *args, **kwargs):
        kwargs["chunk_size"] = 2000  # a chunk every frame or two, as a long run has
        kwargs["flush_interval_s"] = 0.0
        init(self, *args, **kwargs)
    return wrapped


def test_summary_lines_fit_a_wide_terminal(known, capsys):
    assert main(["review", str(known.path)]) == 0
    out = capsys.readouterr().out
    assert max(len(line) for line in out.splitlines()) <= 130
    assert "session=known" in out


def test_long_overlay_lines_wrap_to_the_image_width():
    # On a 320-pixel image the status line (with its reason) and the colour key ran off the edge.
    from pipeline.plots import _text_width, _wrap

    text = "cam0  frame 6  silhouette 20 px, quality 0.00: empty frame: only 20 px of foreground"
    lines = _wrap(text, 300, 1.0)
    assert len(lines) >= 2 and " ".join(lines) == text
    assert all(_text_width(line, 1.0) <= 300 for line in lines)
    assert _wrap("short", 300, 1.0) == ["short"]
