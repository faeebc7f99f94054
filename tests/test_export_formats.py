"""silmocap export: CSV, JSON and TRC read back against a log of known content; overwrite rules."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from pipeline.cli import main
from pipeline.export import TRC_AXES
from solver.names import JOINTS
from test_review_helpers import FPS, write_known_log, truncate


@pytest.fixture(scope="module")
def known(tmp_path_factory):
    return write_known_log(tmp_path_factory.mktemp("exp") / "known.mcap", n_frames=10, images=False)


def _export(capsys, *argv):
    code = main(["export", *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


def test_csv(known, tmp_path, capsys):
    out = tmp_path / "p.csv"
    code, msg, _ = _export(capsys, known.path, "--format", "csv", "-o", out)
    assert code == 0 and "10 frames" in msg
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 10
    assert list(rows[0])[:4] == ["frame", "time", "status", "posture"]
    assert list(rows[0])[4:7] == ["left_wrist_x", "left_wrist_y", "left_wrist_z"] and len(rows[0]) == 4 + 45
    for i, r in enumerate(rows):
        assert int(r["frame"]) == known.frames[i]
        assert float(r["time"]) == pytest.approx(known.frames[i] / FPS, abs=1e-6)
        assert r["posture"] == (known.posture[i] or "")
        for j, n in enumerate(JOINTS):
            vals = [r[f"{n}_{a}"] for a in "xyz"]
            if np.isnan(known.joints_m[i, j, 0]):
                assert vals == ["", "", ""]
            else:
                np.testing.assert_allclose([float(v) for v in vals], known.joints_m[i, j], atol=1e-6)
    assert rows[2]["status"] == "partial" and rows[5]["status"] == "failed"


def test_json(known, tmp_path, capsys):
    out = tmp_path / "p.json"
    assert _export(capsys, known.path, "-o", out)[0] == 0  # format from the suffix
    doc = json.loads(out.read_text())
    assert doc["joints"] == list(JOINTS) and doc["fps"] == pytest.approx(FPS)
    fr = doc["frames"]
    assert [f["frame"] for f in fr] == known.frames.tolist()
    assert fr[2]["joints"]["left_elbow"] is None and fr[2]["reasons"] == {"left_elbow": known.null_reason}
    np.testing.assert_allclose(fr[3]["joints"]["navel"], known.joints_m[3, JOINTS.index("navel")], atol=1e-6)
    assert fr[7]["posture"] is None and fr[5]["status"] == "failed"


def test_trc(known, tmp_path, capsys):
    out = tmp_path / "p.trc"
    assert _export(capsys, known.path, "--format", "trc", "-o", out)[0] == 0
    lines = out.read_text().split("\n")
    assert lines[0].split("\t")[:3] == ["PathFileType", "4", "(X/Y/Z)"] and lines[0].endswith("p.trc")
    keys, vals = lines[1].split("\t"), lines[2].split("\t")
    head = dict(zip(keys, vals))
    assert float(head["DataRate"]) == pytest.approx(FPS) and float(head["CameraRate"]) == pytest.approx(FPS)
    assert int(head["NumFrames"]) == 10 and int(head["NumMarkers"]) == 15 and head["Units"] == "m"
    names = [c for c in lines[3].split("\t")[2:] if c]
    assert names == list(JOINTS)
    assert lines[4].split("\t")[2:5] == ["X1", "Y1", "Z1"] and lines[4].split("\t")[-1] == "Z15"
    data = [l.split("\t") for l in lines[6:] if l]
    assert len(data) == 10 and all(len(r) == 2 + 45 for r in data)
    for i, r in enumerate(data):
        assert int(r[0]) == i + 1
        assert float(r[1]) == pytest.approx(known.frames[i] / FPS, abs=1e-6)
        for j in range(15):
            cell = r[2 + 3 * j: 5 + 3 * j]
            p = known.joints_m[i, j]
            if np.isnan(p[0]):
                assert cell == ["", "", ""]
            else:
                # OpenSim is Y up: X_osim = X, Y_osim = Z, Z_osim = -Y.
                np.testing.assert_allclose([float(c) for c in cell], [p[0], p[2], -p[1]], atol=1e-6)
                np.testing.assert_allclose(TRC_AXES @ p, [p[0], p[2], -p[1]])
    assert np.linalg.det(TRC_AXES) == pytest.approx(1.0)


def test_default_output_beside_the_log_and_force(known, tmp_path, capsys):
    import shutil

    log = tmp_path / "run.mcap"
    shutil.copy(known.path, log)
    assert _export(capsys, log, "--format", "trc")[0] == 0
    target = tmp_path / "run.trc"
    assert target.is_file()
    before = target.read_bytes()
    target.write_text("keep me")
    code, out, err = _export(capsys, log, "--format", "trc")
    assert code == 2 and "already exists" in err and "--force" in err and len(err.strip().splitlines()) == 1
    assert target.read_text() == "keep me"
    assert _export(capsys, log, "--format", "trc", "--force")[0] == 0
    assert target.read_bytes() == before
    # No temporary file is left behind.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mcap", "run.trc"]


def test_killed_log_exports_what_was_written(known, tmp_path, capsys):
    raw = write_known_log(tmp_path / "raw.mcap", n_frames=10, writer="raw")
    cut = tmp_path / "cut.mcap"
    truncate(raw.path, cut, 0.7)
    out = tmp_path / "cut.csv"
    code, msg, err = _export(capsys, cut, "-o", out)
    assert code == 0 and "ends early" in err
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    assert 0 < len(rows) < 10


@pytest.mark.parametrize("case", ["missing", "not_mcap", "suffix_mismatch", "no_folder"])
def test_bad_inputs(known, tmp_path, capsys, case):
    argv = {"missing": [tmp_path / "nope.mcap", "--format", "csv"],
            "not_mcap": [tmp_path / "bad.mcap", "--format", "json"],
            "suffix_mismatch": [known.path, "--format", "csv", "-o", tmp_path / "x.trc"],
            "no_folder": [known.path, "-o", tmp_path / "no" / "x.csv"]}[case]
    (tmp_path / "bad.mcap").write_bytes(b"\x00" * 64)
    code, out, err = _export(capsys, *argv)
    assert code == 2 and len(err.strip().splitlines()) == 1 and err.startswith("silmocap export: error:")
