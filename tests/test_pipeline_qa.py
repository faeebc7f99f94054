"""QA regressions: outputs that cannot be written, folders given as outputs, and other hand-made mistakes.

Every case must end in one line ``silmocap CMD: error: FILE: problem; fix``, exit status 2, no
traceback, and leave nothing half-written.
"""
from __future__ import annotations

import tempfile

import pytest

from pipeline.cli import main
from pipeline_helpers import solve_inputs
from pipeline_session import make_session
from test_review_helpers import write_known_log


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
