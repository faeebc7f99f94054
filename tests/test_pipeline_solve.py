import json
import jsonschema
import numpy as np
import pytest

from pipeline.cli import main
from pipeline.log import POSE_SCHEMA
from pipeline_helpers import read_messages, signal_and_drain, solve_inputs, wait_for_frame, write_toml
from solver.names import JOINTS

try:  # the agreed export of task "solver" (solver/solve.py)
    from solver import SolverOptions, solve  # noqa: F401
    HAVE_SOLVER = True
except ImportError:
    HAVE_SOLVER = False
needs_solver = pytest.mark.skipif(not HAVE_SOLVER, reason="solver.solve (task 'solver', solver/solve.py) has not landed yet")


def _solve(tmp_path, *extra):
    return main(["-q", "solve", "--calibration", str(tmp_path / "calibration.toml"), "--body", str(tmp_path / "body.toml"),
                 str(tmp_path / "obs.json"), "-o", str(tmp_path / "out.mcap"), *extra])


def _break_calibration(tmp_path):
    text = (tmp_path / "calibration.toml").read_text()
    # Drop the last camera's table: the observations still name it.
    cut = text.rindex("[cam_3]")
    (tmp_path / "calibration.toml").write_text(text[:cut])


def _body_missing_key(tmp_path):
    (tmp_path / "body.toml").write_text("[body]\nupper_arm = 0.3\nlower_arm = 0.25\n")


def _body_negative(tmp_path):
    text = (tmp_path / "body.toml").read_text().replace("upper_leg = 0.44", "upper_leg = -0.44")
    (tmp_path / "body.toml").write_text(text)


def _json_malformed(tmp_path):
    (tmp_path / "obs.json").write_text('{"frames": [\n  {"frame": 0, "views": {}}\n  {"frame": 1}]}')


def _coincident(tmp_path):
    doc = json.loads((tmp_path / "obs.json").read_text())
    view = doc["frames"][2]["views"]["cam1"]
    name = next(iter(view["segments"]))
    view["segments"][name] = [[100.0, 200.0], [100.0, 200.0]]
    (tmp_path / "obs.json").write_text(json.dumps(doc))


def _toml_syntax(tmp_path):
    (tmp_path / "body.toml").write_text("[body]\nupper_arm = 0.3\nlower_arm = = 0.25\n")


def _no_frames(tmp_path):
    (tmp_path / "obs.json").write_text('{"frames": []}')


@pytest.mark.parametrize("breaker, words", [
    (_no_frames, "holds no frames"),
    (_break_calibration, "names camera 'cam3', which the calibration lacks"),
    (_body_missing_key, "lacks upper_leg"),
    (_body_negative, "upper_leg is -0.44"),
    (_json_malformed, "not valid JSON: Expecting ',' delimiter at line 3, column 3"),
    (_coincident, "coincident ends"),
    (_toml_syntax, "TOML syntax error"),
])
@pytest.mark.parametrize("existing", [False, True])
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, capsys, breaker, words, existing):
    solve_inputs(tmp_path, 4)
    breaker(tmp_path)
    out = tmp_path / "out.mcap"
    if existing:
        out.write_bytes(b"previous log")
    rc = _solve(tmp_path, *(["--force"] if existing else []))
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and words in err and err.startswith("silmocap solve: error: ")
    assert "Traceback" not in err
    assert (out.read_bytes() == b"previous log") if existing else not out.exists()
    assert not list(tmp_path.glob(".*partial"))


def test_existing_output_without_force_is_refused(tmp_path, capsys):
    solve_inputs(tmp_path, 2)
    (tmp_path / "out.mcap").write_bytes(b"keep me")
    assert _solve(tmp_path) == 2
    err = capsys.readouterr().err
    assert "already exists" in err and "--force" in err and err.count("\n") == 1
    assert (tmp_path / "out.mcap").read_bytes() == b"keep me"


@needs_solver
def test_solve_writes_the_contract_log(tmp_path):
    rig, obs, truth = solve_inputs(tmp_path, 12)
    # A frame seen by one camera only: nothing can be determined there.
    doc = json.loads((tmp_path / "obs.json").read_text())
    doc["frames"][5]["views"] = {"cam0": doc["frames"][5]["views"]["cam0"]}
    (tmp_path / "obs.json").write_text(json.dumps(doc))
    assert _solve(tmp_path, "--fps", "25") == 0
    msgs, schemas = read_messages(tmp_path / "out.mcap")
    assert {"/pose", "/skeleton", "/tf", "/metrics"} <= set(msgs)
    assert all(f"/{c}/calibration" in msgs for c in rig.names)
    assert schemas["/pose"].name == "silmocap.Pose" and schemas["/pose"].encoding == "jsonschema"
    poses = msgs["/pose"]
    assert [m["frame"] for _, m in poses] == list(range(12))
    assert [t for t, _ in poses] == [round(f * 1e9 / 25) for f in range(12)]
    for t, m in poses:
        jsonschema.validate(m, POSE_SCHEMA)
        assert list(m["joints"]) == list(JOINTS)
        assert m["timestamp"]["sec"] * 10**9 + m["timestamp"]["nsec"] == t
        nulls = {k for k, v in m["joints"].items() if v is None}
        assert nulls == set(m["reasons"]) and all(m["reasons"].values())
    bad = poses[5][1]
    assert bad["status"] in ("failed", "partial") and bad["reasons"]
    good = [m for i, (_, m) in enumerate(poses) if i != 5 and m["status"] == "ok"]
    assert len(good) >= 8
    for _, m in poses:
        if m["status"] == "ok":
            got = np.array([[m["joints"][j][k] for k in "xyz"] for j in JOINTS])
            assert np.abs(got - truth[m["frame"]]).max() < 1e-3


def _start_solve(tmp_path, delay_s):
    import os
    import subprocess
    import sys

    repo = str(__import__("pathlib").Path(__file__).resolve().parents[1])
    env = dict(os.environ, PYTHONPATH=repo, SILMOCAP_TEST_FRAME_DELAY_S=str(delay_s))
    cmd = [sys.executable, "-m", "pipeline.cli", "-q", "solve", "--calibration", str(tmp_path / "calibration.toml"),
           "--body", str(tmp_path / "body.toml"), str(tmp_path / "obs.json"), "-o", str(tmp_path / "out.mcap"), "--batch", "16"]
    # A shell without job control starts background commands with SIGINT ignored, and Python then
    # installs no KeyboardInterrupt handler: give the child the default disposition, as a terminal does.
    import signal

    return subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


@needs_solver
@pytest.mark.parametrize("sig", ["SIGINT", "SIGKILL"])
def test_a_signalled_solve_keeps_its_frames(tmp_path, sig):
    """Ctrl-C finishes the log; SIGKILL leaves all but about the last flush interval (1 s) readable."""
    import signal

    from pipeline.logread import read_log

    solve_inputs(tmp_path, 400, n_cameras=3)
    delay = 0.01
    proc = _start_solve(tmp_path, delay)
    last = signal_and_drain(proc, getattr(signal, sig), wait_for_frame(proc, 250 if sig == "SIGKILL" else 40))
    contents = read_log(tmp_path / "out.mcap")
    frames = contents.poses.frames.tolist()
    assert frames == list(range(len(frames)))
    if sig == "SIGINT":
        assert last < 399, "the run ended before the signal: nothing was tested"
        assert proc.returncode == 130 and not contents.truncated
        assert len(frames) == last + 1
    else:
        assert contents.truncated
        # Flushed about once a second: at most ~1 s of frames (at >= 10 ms each) is lost.
        assert last >= 250 and last + 1 - len(frames) <= 1.2 / delay
